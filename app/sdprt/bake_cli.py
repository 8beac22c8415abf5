"""`sdprt bake`: visibility bits and AO of a mesh file (or, later, a scene) into an .npz.

The last line on stdout is one JSON object with the facts of the bake."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from . import backend_info


def add_parser(sub):
    p = sub.add_parser("bake", help="compute per-vertex visibility bits and AO of a mesh or scene",
                       description="Compute per-vertex visibility bits at the nodes of a point set, and AO.")
    p.add_argument("input", help="a mesh file that trimesh reads (OBJ, PLY, STL, GLB, OFF, ...) or a scene (.toml or shipped name)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--t", type=int, default=None, help="order of the shipped spherical design (default 21)")
    g.add_argument("--points", type=Path, help="a file of 'x y z' unit rows, equal weights")
    p.add_argument("--backend", default="sweep", choices=(*backend_info.NAMES, "auto"),
                   help="sweep (default; exact, the fastest on the CPU), cpu (the hash grid), brute, cuda, gl-depth, auto")
    p.add_argument("--max-distance", type=float, default=math.inf, help="AO ray length (default unbounded)")
    p.add_argument("--cell-size", type=float, default=0.0,
                   help="cell size: cpu, the 3D grid's; sweep, the 2D grid's (default: chosen from the mesh)")
    p.add_argument("--threads", type=int, default=0, help="CPU threads (default: all)")
    p.add_argument("--gl-resolution", type=int, default=None, help="gl-depth: cube face resolution")
    p.add_argument("--frame", type=int, default=None, help="scene: bake the state at this frame")
    p.add_argument("--incremental", action="store_true",
                   help="scene: bake frame 0, then step incrementally to --frame")
    p.add_argument("--out", type=Path, default=None, help="output .npz (default: INPUT stem + .bake.npz)")
    p.add_argument("--target-error", type=float, default=None, metavar="E",
                   help="mesh files: choose the design whose estimated normalized-AO RMSE is at most E, starting "
                        "from --t (default 21) and moving up by the estimate (implies --error-estimate)")
    p.add_argument("--error-estimate", action="store_true",
                   help="also estimate the AO's error against the integral it approximates, from one more bake "
                        "with the points turned by a random rotation (twice the rays); adds ao_normalized_error "
                        "to OUT.npz and the estimated RMSE to the JSON line (exact backends: the cubature's error; "
                        "gl-depth: only the part of its error that changes with the rotation)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _points(args):
    from . import designs

    if args.points is not None:
        return designs.from_file(args.points)
    return designs.load(args.t if args.t is not None else 21)


def write_npz_atomic(path: Path, **arrays) -> None:
    """An .npz that appears whole or not at all (sdprt.atomic)."""
    from .atomic import atomic_file

    with atomic_file(path) as fh:
        np.savez_compressed(fh, **arrays)


def _is_scene(inp: str) -> bool:
    p = Path(inp)
    return p.suffix.lower() == ".toml" or (not p.exists() and p.suffix == "")


def run(args) -> int:
    from . import visibility
    from .mesh import load_mesh

    if _is_scene(args.input):
        from . import dynamic

        if args.target_error is not None:
            raise ValueError("--target-error applies to mesh files; a scene bakes at --t or at its own point set "
                             "(--error-estimate says how far that is)")
        return dynamic.bake_scene_cli(args)
    if args.frame is not None or args.incremental:
        raise ValueError("--frame and --incremental apply to scene files, not to a mesh file")
    if args.target_error is not None and args.points is not None:
        raise ValueError("--target-error chooses a design's t; it does not apply to --points")
    import trimesh  # noqa: F401  (before the clock: its ~0.7 s import is not part of the bake)

    t_start = time.perf_counter()
    mesh = load_mesh(args.input)
    kw = dict(backend=args.backend, max_distance=args.max_distance, cell_size=args.cell_size, threads=args.threads,
              progress=False if args.no_progress else None, gl_resolution=args.gl_resolution)
    extra, est, target = {}, None, None
    if args.target_error is not None:
        from .error_estimate import bake_to_target

        target = bake_to_target(mesh.vertices, mesh.faces, mesh.normals, args.target_error,
                                t_start=args.t if args.t is not None else 21, **kw)
        res, est = target.result, target.estimate
        points, weights = res.points, res.weights
    else:
        points, weights = _points(args)
        res = visibility.bake(mesh.vertices, mesh.faces, mesh.normals, points, weights, **kw)
        if args.error_estimate:
            from .error_estimate import estimate_ao_error

            est = estimate_ao_error(mesh.vertices, mesh.faces, res, **kw)
    ao, aon = res.ao_both()
    if est is not None:
        extra["ao_normalized_error"] = est.per_vertex.astype(np.float32)
    out = args.out or Path(Path(args.input).stem + ".bake.npz")
    write_npz_atomic(out, bits=res.bits, ao=ao.astype(np.float32), ao_normalized=aon.astype(np.float32),
                     directions=points, weights=weights, vertices=mesh.vertices, normals=mesh.normals,
                     faces=mesh.faces, **extra)
    total = time.perf_counter() - t_start
    s = res.stats
    seconds_trace = float(s.get("seconds_trace", s.get("seconds_total", 0.0)))
    info = {
        "input": str(args.input), "out": str(out), "vertices": mesh.n_vertices, "faces": mesh.n_faces,
        "directions": len(points), "backend": res.backend,
        "max_distance": None if math.isinf(args.max_distance) else args.max_distance,
        "rays_traced": int(s.get("rays_traced", 0)),
        "rays_skipped_hemisphere": int(s.get("rays_skipped_hemisphere", 0)),
        "seconds_build": float(s.get("seconds_build", 0.0)), "seconds_trace": seconds_trace,
        "seconds_total": total,
        "mrays_per_s": (s.get("rays_traced", 0) / seconds_trace / 1e6) if seconds_trace > 0 else None,
        "ao_mean": float(ao.mean()), "ao_normalized_mean": float(aon.mean()),
    }
    for k in ("cell_size", "occupied_cells", "grid_entries", "resolution", "device"):
        if k in s:
            info[k] = s[k]
    if est is not None:
        info.update(est.info())
    if target is not None:
        info.update(target_error=args.target_error, t=target.t, target_met=target.met,
                    target_tries=[{"t": t, "directions": n, "ao_normalized_rmse_estimate": e} for t, n, e in target.tries])
        if not target.met:
            print(f"sdprt bake: the estimated AO error {target.estimate.rmse:.4g} at t = {target.t} is still over the "
                  f"target {args.target_error:g} after {len(target.tries)} bakes", file=sys.stderr)
    print(json.dumps(info))
    return 0
