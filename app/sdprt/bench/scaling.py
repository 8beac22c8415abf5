"""How the cpu tracer's time grows with the work V.N (several t on one mesh) and with the
triangle count F (bunny, buddha-100k, and buddha subdivided 4x and 16x)."""

from __future__ import annotations

import numpy as np

from .. import designs
from ..visibility import trace_cpu
from .common import best_of


def subdivided(mesh, times: int):
    """The mesh split by midpoint subdivision `times` times (4^times the faces), with its own
    area-weighted normals."""
    import trimesh

    from ..mesh import from_arrays

    m = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    for _ in range(times):
        m = m.subdivide()
    out = from_arrays(np.asarray(m.vertices), np.asarray(m.faces), None, name=f"{mesh.name}-x{4 ** times}")
    return out


def against_work(mesh, ts, repeat: int, log=print) -> list[dict]:
    rows = []
    for t in ts:
        x, _ = designs.load(t)
        (_, st), s = best_of(lambda: trace_cpu(mesh.vertices, mesh.faces, mesh.normals, x, progress=False), repeat)
        rows.append({"mesh": mesh.name, "t": t, "N": len(x), "VN": mesh.n_vertices * len(x),
                     "rays": int(st["rays_traced"]), "seconds": s, "build_s": st["seconds_build"]})
        log(f"  V.N {mesh.name} t={t}: {s:.2f}s")
    return rows


def against_faces(meshes, t: int, receivers: int, repeat: int, log=print) -> list[dict]:
    """Time of the same number of receivers (a random subset of each mesh's vertices) against F,
    and the grid build time (which covers all F)."""
    x, _ = designs.load(t)
    rows = []
    for m in meshes:
        idx = np.sort(np.random.default_rng(0).choice(m.n_vertices, min(receivers, m.n_vertices), replace=False))
        (_, st), s = best_of(lambda: trace_cpu(m.vertices, m.faces, m.normals, x, receivers=idx, progress=False), repeat)
        rows.append({"mesh": m.name, "faces": m.n_faces, "vertices": m.n_vertices, "receivers": len(idx),
                     "rays": int(st["rays_traced"]), "seconds": s, "build_s": st["seconds_build"],
                     "trace_s": st["seconds_trace"], "us_per_ray": 1e6 * st["seconds_trace"] / max(1, st["rays_traced"]),
                     "cells": int(st["occupied_cells"]), "cell_size": float(st["cell_size"])})
        log(f"  F {m.name} ({m.n_faces} faces): build {st['seconds_build']:.2f}s, trace {st['seconds_trace']:.2f}s")
    return rows
