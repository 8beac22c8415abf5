"""Incremental update against a full rebake, by the fraction of the triangles that move
(issue 7): a compact patch of a mesh bulges out along its normals; one step from the rest state
is compared, in ms and rays, with a full bake of the moved state, and checked bit for bit."""

from __future__ import annotations

import time

import numpy as np

from .. import designs
from ..dynamic import DynamicScene


class _Scene:
    def __init__(self, obj):
        self.name = "bulge"
        self.objects = [obj]
        self.ao_max_distance = None


class _Bulge:
    """One object; at t > 0 the vertices of a patch move along their normals by `amount`."""

    def __init__(self, mesh, patch_vertices, amount):
        self.name = mesh.name
        self.faces = mesh.faces
        self.rest_vertices = mesh.vertices
        self.n_vertices, self.n_faces = mesh.n_vertices, mesh.n_faces
        self._n = mesh.normals
        self._moved = mesh.vertices.copy()
        self._moved[patch_vertices] += amount * mesh.normals[patch_vertices]

    def local_vertices(self, t):
        return (self._moved if t > 0 else self.rest_vertices).copy()

    def local_normals(self, t):
        from ..mesh import area_weighted_normals

        return area_weighted_normals(self.local_vertices(t), self.faces)

    def transform(self, t):
        return np.eye(4)

    def world_vertices(self, t):
        return self.local_vertices(t)


def patch(mesh, fraction: float, seed: int = 0) -> np.ndarray:
    """Vertices of the faces nearest a random face: about `fraction` of all faces."""
    rng = np.random.default_rng(seed)
    c = mesh.vertices[mesh.faces].mean(axis=1)
    centre = c[rng.integers(len(c))]
    k = max(1, int(round(fraction * len(c))))
    faces = np.argsort(np.linalg.norm(c - centre, axis=1))[:k]
    return np.unique(mesh.faces[faces].ravel())


def run(mesh, fractions=(0.01, 0.05, 0.2, 1.0), t: int = 21, log=print, backend: str = "cpu") -> list[dict]:
    x, w = designs.load(t)
    amount = 0.01 * float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    rows = []
    for f in fractions:
        verts = patch(mesh, f) if f < 1.0 else np.arange(mesh.n_vertices)
        obj = _Bulge(mesh, verts, amount)
        inc = DynamicScene(_Scene(obj), x, w, backend=backend)
        inc.bake_full(0.0)
        step = inc.step(1.0)
        full = DynamicScene(_Scene(obj), x, w, backend=backend)
        t0 = time.perf_counter()
        rf = full.bake_full(1.0)
        full_s = time.perf_counter() - t0
        moved_tris = int(step.counters["triangles_moved"])
        row = {"mesh": mesh.name, "backend": backend, "fraction": f, "faces": mesh.n_faces, "triangles_moved": moved_tris,
               "moved_fraction": moved_tris / mesh.n_faces, "step_ms": 1e3 * step.seconds,
               "full_ms": 1e3 * full_s, "step_rays": step.rays_traced, "full_rays": rf.rays_traced,
               "rays_skipped_clean": int(step.counters["rays_skipped_clean"]),
               "dirty_cells": int(step.counters["dirty_cells"]),
               "cost_ratio_ms": step.seconds / full_s, "cost_ratio_rays": step.rays_traced / max(1, rf.rays_traced),
               "bits_equal": bool(np.array_equal(inc.bits(), full.bits()))}
        rows.append(row)
        log(f"  {mesh.name} ({backend}) moved {row['moved_fraction']:.1%}: step {row['step_ms']:.0f} ms / {row['step_rays']} rays, "
            f"full {row['full_ms']:.0f} ms / {row['full_rays']} rays ({row['cost_ratio_ms']:.1%} of the time), "
            f"bits equal: {row['bits_equal']}")
    return rows


def table(rows) -> str:
    out = ["| mesh | backend | moved triangles | step ms | full ms | step / full (time) | step rays | full rays | "
           "step / full (rays) | = full |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['mesh']} | {r.get('backend', 'cpu')} | {r['triangles_moved']} ({r['moved_fraction']:.1%}) | {r['step_ms']:.0f} | "
                   f"{r['full_ms']:.0f} | {r['cost_ratio_ms']:.1%} | {r['step_rays']} | {r['full_rays']} | "
                   f"{r['cost_ratio_rays']:.1%} | {r['bits_equal']} |")
    return "\n".join(out)
