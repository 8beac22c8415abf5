"""`sdprt designs list | verify`: the shipped spherical designs and their check."""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from . import designs

# The bar: a shipped t-design has |A_{N,t}| below this (computed from its moments, the
# shipped tables reach ~1e-27; the Gram matrix's sum had stopped at its cancellation, ~1e-13).
TOL = 1e-12
# Without --all, verify stops here: t <= 60 takes about a second, t = 61..125 about 15 s of CPU
# (the residual costs N t^2, about t^4 / 2).
DEFAULT_T_MAX = 60


def add_parser(sub):
    p = sub.add_parser(
        "designs",
        help="list and verify the shipped spherical designs",
        description="The spherical t-designs sdprt ships (R. S. Womersley's efficient designs).",
    )
    cmds = p.add_subparsers(dest="designs_command", metavar="{list,verify}")
    cmds.add_parser("list", help="table of the shipped point sets: kind, t, N",
                    description="Print kind, t and N of every shipped design.")
    v = cmds.add_parser(
        "verify",
        help="check that every shipped table is a t-design",
        description=(
            "Compute the Sloan-Womersley residual A_{N,t} of each shipped design at its t and at "
            f"t+1. A design passes when |A_t| < {TOL:g} and its points are unit vectors; the "
            f"command exits 1 if any fails. By default it checks t = 1..{DEFAULT_T_MAX} (about a "
            "second); --all checks every shipped design, which takes about 15 s of CPU time "
            "(about 8 s on 2 free cores; the cost grows like N t^2, t = 125 alone is ~0.6 s)."
        ),
    )
    which = v.add_mutually_exclusive_group()
    which.add_argument("--t", type=int, metavar="T", help="verify only the design of strength T")
    which.add_argument("--all", action="store_true",
                       help=f"verify every shipped design, not only t <= {DEFAULT_T_MAX}")
    v.add_argument("--jobs", type=int, default=None, metavar="J",
                   help="worker processes (default: the CPUs this process may use)")
    p.set_defaults(_designs_parser=p)
    return p


def run(args) -> int:
    cmd = getattr(args, "designs_command", None)
    if cmd == "list":
        return _list()
    if cmd == "verify":
        return _verify(args.t, args.all, args.jobs)
    args._designs_parser.print_help()
    return 2


def _list() -> int:
    print(f"{'kind':<8} {'t':>4} {'N':>6}")
    for t, n in designs.available():
        print(f"{'design':<8} {t:>4} {n:>6}")
    return 0


def _check(t: int) -> tuple[int, int, float, float, float]:
    """(t, N, A_t, A_{t+1}, largest | |x| - 1 |) of the shipped t-design."""
    pts, w = designs.load(t)
    a = designs.residuals(pts, t + 1, w)
    norm_err = float(np.max(np.abs(np.linalg.norm(pts, axis=1) - 1.0)))
    return t, len(pts), float(a[t]), float(a[t + 1]), norm_err


def _verify(t_only: int | None, everything: bool, jobs: int | None) -> int:
    shipped = dict(designs.available())
    if t_only is not None:
        if t_only not in shipped:
            raise ValueError(f"no shipped design for t = {t_only}; shipped: t = {min(shipped)}..{max(shipped)}")
        todo = [t_only]
    elif everything:
        todo = sorted(shipped)
    else:
        todo = [t for t in sorted(shipped) if t <= DEFAULT_T_MAX]
    if jobs is not None and jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    jobs = jobs or _cpus()

    start = time.perf_counter()
    results = {}
    show = sys.stderr.isatty()
    if jobs == 1 or len(todo) == 1:
        for t in todo:
            results[t] = _check(t)
            _progress(show, len(results), len(todo))
    else:
        # Largest first, so that the long t = 125 job does not start last.
        order = sorted(todo, key=lambda t: -shipped[t] * t * t)
        with ProcessPoolExecutor(max_workers=min(jobs, len(todo))) as ex:
            for fut in as_completed([ex.submit(_check, t) for t in order]):
                r = fut.result()
                results[r[0]] = r
                _progress(show, len(results), len(todo))
    elapsed = time.perf_counter() - start

    failed = []
    print(f"{'kind':<8} {'t':>4} {'N':>6} {'A_t':>11} {'A_t+1':>11}  result")
    for t in todo:
        _, n, a_t, a_next, norm_err = results[t]
        ok = abs(a_t) < TOL and norm_err < TOL
        note = "ok" if ok else "FAIL"
        if not norm_err < TOL:
            note += f" (not unit vectors: {norm_err:.1e})"
        elif ok and abs(a_next) < TOL:
            note += f" (also a {t + 1}-design)"
        print(f"{'design':<8} {t:>4} {n:>6} {a_t:>11.2e} {a_next:>11.2e}  {note}")
        if not ok:
            failed.append(t)
    worst = max(abs(results[t][2]) for t in todo)
    summary = f"{len(todo) - len(failed)}/{len(todo)} designs pass (|A_t| < {TOL:g}; worst {worst:.1e}) in {elapsed:.1f} s"
    if not everything and t_only is None and max(shipped) > DEFAULT_T_MAX:
        summary += f"; t > {DEFAULT_T_MAX} not checked (use --all)"
    if failed:
        print(f"{summary}; failed: t = {', '.join(map(str, failed))}")
        return 1
    print(summary)
    return 0


def _progress(show: bool, done: int, total: int) -> None:
    if show:
        end = "\n" if done == total else ""
        print(f"\rverifying designs: {done}/{total}", end=end, file=sys.stderr, flush=True)


def _cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)
