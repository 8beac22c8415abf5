"""The `sdprt` command: six subcommands, each with --help; failures exit non-zero with one line."""

import subprocess
import sys

import pytest

COMMANDS = ("view", "render", "bake", "record", "bench", "designs")


def sdprt(*args, **kw):
    return subprocess.run([sys.executable, "-m", "sdprt", *args], capture_output=True, text=True, timeout=120, **kw)


def test_help_lists_the_six_commands():
    p = sdprt("--help")
    assert p.returncode == 0
    for c in COMMANDS:
        assert c in p.stdout


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command):
    p = sdprt(command, "--help")
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("usage: sdprt " + command)


def test_failures_are_one_line_without_traceback(tmp_path):
    for args in (("bake", str(tmp_path / "missing.obj")), ("render", str(tmp_path / "missing.obj"), "--out", str(tmp_path / "x.png")),
                 ("bake", "default", "--frame", "-1")):
        p = sdprt(*args)
        assert p.returncode != 0
        assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
