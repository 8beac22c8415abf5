"""The C++ core never crashes on bad input: random malformed calls into every entry of sdprt._core
(tests/core_fuzz.py), each in a process of its own so that a crash or a hang fails the test with
the case that caused it instead of ending the run. In CI the same cases also run against a build
with AddressSanitizer and UndefinedBehaviorSanitizer (.ci/run), where a read past an array or an
overflowing float-to-int cast ends the process too."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ENTRIES = ["grid", "trace", "retrace", "rule", "sweep", "update", "front", "morton", "hits", "normals", "bound", "ao"]


@pytest.mark.parametrize("seed", [1, 2])
def test_random_malformed_calls_into_the_core_return_or_raise_and_never_crash(seed):
    cases = 300
    p = subprocess.run([sys.executable, str(HERE / "core_fuzz.py"), str(seed), str(cases)], capture_output=True,
                       text=True, timeout=900)
    tail = "\n".join(p.stdout.splitlines()[-3:] + p.stderr.splitlines()[-30:])
    assert p.returncode == 0, f"the core crashed or hung (exit {p.returncode}):\n{tail}"
    info = json.loads(p.stdout.splitlines()[-1])
    assert info["cases"] == cases
    counts = info["counts"]
    for what in ENTRIES:
        ok = counts.get(f"{what} ok", 0)
        refused = sum(n for k, n in counts.items() if k.startswith(what + " ") and not k.endswith(" ok"))
        # each entry both ran to the end on some cases and refused others: the cases reach past
        # the checks at the boundary as well as into them
        assert ok > 0 and refused > 0, (what, counts)
