"""The `sdprt` command: view | render | bake | record | bench | designs.

Each subcommand lives in the module that owns its work and registers itself here through
`add_parser(subparsers)` and `run(args)`; this file only dispatches. A failure exits non-zero
with one line that says why."""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> module that implements add_parser(sub) and run(args)
COMMANDS = {
    "view": "sdprt.viewer",
    "render": "sdprt.render.cli",
    "bake": "sdprt.bake_cli",
    "record": "sdprt.record",
    "bench": "sdprt.bench",
    "designs": "sdprt.designs_cli",
}

HELP = {
    "view": "open the interactive viewer (default scene when no INPUT)",
    "render": "render a mesh or scene to a PNG, headless",
    "bake": "compute per-vertex visibility bits and AO of a mesh or scene",
    "record": "record a video of a mesh or scene, headless and deterministic",
    "bench": "benchmarks: run time against error, backends side by side",
    "designs": "list and verify the shipped spherical designs",
}


class UserError(Exception):
    """An error the user can fix; printed as one line, exit code 1."""


def _not_yet(name: str, issue: str):
    def add_parser(sub):
        p = sub.add_parser(name, help=HELP[name] + f" (coming: {issue})", description=HELP[name])
        p.add_argument("args", nargs=argparse.REMAINDER)
        return p

    def run(args):
        print(f"sdprt {name}: not implemented yet ({issue})", file=sys.stderr)
        return 2

    return add_parser, run


def _load(name: str):
    try:
        mod = importlib.import_module(COMMANDS[name])
    except ModuleNotFoundError as e:
        if e.name and e.name.startswith("sdprt"):
            return _not_yet(name, "a later issue")
        raise
    return mod.add_parser, mod.run


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    parser = argparse.ArgumentParser(
        prog="sdprt",
        description="Exact per-vertex visibility at spherical-design nodes: AO and environment lighting.",
    )
    parser.add_argument("--version", action="version", version=f"sdprt {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="{" + ",".join(COMMANDS) + "}")
    runners = {}
    for name in COMMANDS:
        add, run = _load(name)
        add(sub)
        runners[name] = run
    return parser, runners


def _version() -> str:
    from . import __version__

    return __version__


def main(argv=None) -> int:
    parser, runners = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    try:
        rc = runners[args.command](args)
    except KeyboardInterrupt:
        print(f"sdprt {args.command}: interrupted", file=sys.stderr)
        return 130
    except (UserError, ValueError, FileNotFoundError, RuntimeError, OSError) as e:
        print(f"sdprt {args.command}: error: {e}", file=sys.stderr)
        return 1
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
