"""`sdprt bench`: run time against error, backends side by side (issue 9)."""

from __future__ import annotations



def add_parser(sub):
    p = sub.add_parser("bench", help="benchmarks: run time against error, backends side by side",
                       description="Benchmarks of run time against error; writes report.md, plots and results.json.")
    p.add_argument("--quick", action="store_true", help="the short run (under 10 minutes here)")
    p.add_argument("--out", default="bench-out", help="output folder")
    p.add_argument("--only", action="append", choices=["accuracy", "methods", "embree", "scaling", "skip", "incremental", "unseen"],
                   help="run only these sections (repeatable); 'embree' is the whole-bake comparison of cpu "
                        "and Embree on spot, stanford-bunny and buddha-100k; 'unseen' the cpu backend's bits "
                        "and AO against Embree's on procedural meshes it was never tuned on")
    p.add_argument("--shared", default=None,
                   help="folder with meshes/ and reference/ (default: $SDPRT_SHARED, else ../shared)")
    return p


def run(args) -> int:
    from . import report

    return report.main(args)
