"""Benchmark of the gl-depth backend against the exact cpu bits: accuracy and cost per face resolution.

    python -m sdprt.bench.gl_depth MESH [MESH ...] [--resolutions 32,64,128,256] [--t 21] [--json OUT]

For every mesh and resolution: normalized-AO RMSE and max abs error against the cpu backend on
the same vertices, normals and nodes; the fraction of front-hemisphere bits that disagree (the
back-hemisphere bits are 0 in both by construction); and the wall time per vertex. One GL context
serves all runs and a small bake warms it first, so shader compilation is not timed."""

from __future__ import annotations

import argparse
import json
import math
import platform
import time

import numpy as np

from .. import designs, gl_depth
from ..mesh import load_mesh
from ..visibility import BakeResult, bake, unpack_bits

COLUMNS = ("mesh", "vertices", "faces", "resolution", "ao_rmse", "ao_max_abs", "bit_disagreement",
           "ms_per_vertex", "seconds_render", "seconds_lookup", "cpu_ms_per_vertex")


def compare(ref: BakeResult, test: BakeResult) -> dict:
    """Accuracy of `test` against `ref` (same receivers and nodes)."""
    err = test.ao_normalized() - ref.ao_normalized()
    front = gl_depth.hemisphere_mask(ref.normals, ref.points)
    a, b = unpack_bits(ref.bits, ref.n_points), unpack_bits(test.bits, test.n_points)
    n_front = int(front.sum())
    return {"ao_rmse": float(np.sqrt(np.mean(err ** 2))), "ao_max_abs": float(np.abs(err).max()),
            "bit_disagreement": float((a != b)[front].sum() / n_front) if n_front else 0.0}


def run(meshes, resolutions=(32, 64, 128, 256), t: int = 21, max_distance: float = math.inf,
        progress: bool = False) -> list[dict]:
    """One row per (mesh, resolution). `meshes`: paths, or sdprt.mesh.Mesh objects."""
    points, weights = designs.load(t)
    ctx = gl_depth.create_context()
    rows = []
    try:
        renderer = ctx.info.get("GL_RENDERER", "?")
        for item in meshes:
            mesh = load_mesh(item) if not hasattr(item, "vertices") else item
            v, f, n = mesh.vertices, mesh.faces, mesh.normals
            t0 = time.perf_counter()
            ref = bake(v, f, n, points, weights, backend="cpu", max_distance=max_distance, progress=progress)
            cpu_s = time.perf_counter() - t0
            gl_depth.bake_depth(v, f, n, points, max_distance, resolutions[0], False, ctx=ctx,
                                receivers=np.arange(min(len(v), 8)))  # warm-up: compile and JIT shaders
            for res in resolutions:
                t0 = time.perf_counter()
                bits, stats = gl_depth.bake_depth(v, f, n, points, max_distance, res, progress, ctx=ctx)
                wall = time.perf_counter() - t0
                test = BakeResult(bits, points, weights, n, "gl-depth", max_distance, stats)
                rows.append({"mesh": mesh.name, "vertices": len(v), "faces": len(f), "resolution": res,
                             **compare(ref, test), "ms_per_vertex": 1e3 * wall / len(v),
                             "seconds_render": stats["seconds_render"], "seconds_lookup": stats["seconds_lookup"],
                             "cpu_ms_per_vertex": 1e3 * cpu_s / len(v), "batch_size": stats["batch_size"],
                             "renderer": renderer, "t": t, "nodes": len(points)})
    finally:
        ctx.release()
    return rows


def format_table(rows: list[dict]) -> str:
    fmt = {"ao_rmse": "{:.4f}", "ao_max_abs": "{:.4f}", "bit_disagreement": "{:.4%}", "ms_per_vertex": "{:.3f}",
           "seconds_render": "{:.2f}", "seconds_lookup": "{:.3f}", "cpu_ms_per_vertex": "{:.4f}"}
    cells = [[fmt.get(c, "{}").format(r[c]) for c in COLUMNS] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(COLUMNS)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(COLUMNS, widths))]
    lines += ["  ".join(x.rjust(w) for x, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sdprt.bench.gl_depth", description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="+", help="mesh files (any format trimesh reads)")
    ap.add_argument("--resolutions", default="32,64,128,256", help="cube-face sizes, comma-separated")
    ap.add_argument("--t", type=int, default=21, help="strength of the spherical design (default 21)")
    ap.add_argument("--max-distance", type=float, default=math.inf, help="ray length (default unbounded)")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    try:
        resolutions = [int(r) for r in args.resolutions.split(",") if r.strip()]
    except ValueError:
        ap.error(f"--resolutions must be integers separated by commas, got {args.resolutions!r}")
    rows = run(args.meshes, resolutions, args.t, args.max_distance)
    print(f"gl-depth vs cpu, t = {args.t} ({rows[0]['nodes']} nodes), renderer: {rows[0]['renderer']}, "
          f"host: {platform.processor() or platform.machine()}")
    print(format_table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
