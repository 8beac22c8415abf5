"""Incremental update against a full rebake, by the fraction of the triangles that move
(issue 7), in two kinds of motion. `bulge`: a compact patch of a mesh deforms (bulges out along its
normals). `rigid`: the same patch is its own object and moves rigidly (a small turn and shift),
beside the rest of the mesh and a ground plane. One step from the rest state is compared, in ms and
rays, with a full bake of the moved state, and checked bit for bit."""

from __future__ import annotations

import time

import numpy as np

from .. import designs
from ..dynamic import DynamicScene, rows_differ
from ..scene.rotation import axis_angle, rigid
from ..visibility import trace_sweep


class _Scene:
    def __init__(self, *objects, name="bulge"):
        self.name = name
        self.objects = list(objects)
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


class _Piece:
    """Some faces of a mesh as an object of their own, still at t = 0 and moved by `motion`
    (a 4 x 4 rigid transform) at t > 0."""

    def __init__(self, name, vertices, faces, normals, motion=None):
        used, inverse = np.unique(faces.ravel(), return_inverse=True)
        self.name = name
        self.faces = np.ascontiguousarray(inverse.reshape(-1, 3), dtype=np.int32)
        self.rest_vertices = np.ascontiguousarray(vertices[used])
        self._n = np.ascontiguousarray(normals[used])
        self.n_vertices, self.n_faces = len(used), len(self.faces)
        self._motion = np.eye(4) if motion is None else motion
        self.is_animated = motion is not None  # a piece without motion occludes as a still object

    def local_vertices(self, t):
        return self.rest_vertices.copy()

    def local_normals(self, t):
        return self._n.copy()

    def transform(self, t):
        return (self._motion if t > 0 else np.eye(4)).copy()

    def world_vertices(self, t):
        M = self.transform(t)
        return self.rest_vertices @ M[:3, :3].T + M[:3, 3]


def _turn_and_shift(centre, axis, degrees, shift):
    """The rigid transform: a turn about `axis` through `centre`, then a shift."""
    R = axis_angle(axis / np.linalg.norm(axis), np.radians(degrees))
    return rigid(R, centre - R @ centre + shift)


def _ground(mesh, n: int = 32):
    """The scene's plane primitive under the mesh, n x n quads, twice its footprint, facing up."""
    from ..scene.primitives import plane

    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    size = 2.0 * float(np.max(hi - lo))
    v, f = plane((size, size), (n, n))
    v = v + [0.5 * (lo[0] + hi[0]), lo[1] - 5e-4 * size, 0.5 * (lo[2] + hi[2])]
    return _Piece("ground", v, f, np.tile([0.0, 1.0, 0.0], (len(v), 1)))


def rigid_scene(mesh, fraction: float, seed: int = 0) -> _Scene:
    """The mesh split into a compact patch of `fraction` of its faces (all of them at 1.0) and the
    rest, on a ground plane; at t > 0 the patch turns by 2 degrees about its centre and shifts by
    0.5% of the diagonal along its mean normal."""
    faces = patch_faces(mesh, fraction, seed) if fraction < 1.0 else np.arange(mesh.n_faces)
    rest = np.setdiff1d(np.arange(mesh.n_faces), faces)
    diag = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    pv = np.unique(mesh.faces[faces].ravel())
    nrm = mesh.normals[pv].mean(0)
    nrm = nrm / (np.linalg.norm(nrm) or 1.0)
    axis = np.cross(nrm, [0.3, 1.0, 0.2])
    M = _turn_and_shift(mesh.vertices[pv].mean(0), axis if np.linalg.norm(axis) > 0 else np.array([0.0, 1.0, 0.0]),
                        2.0, 0.005 * diag * nrm)
    objects = [_Piece("patch", mesh.vertices, mesh.faces[faces], mesh.normals, M)]
    if len(rest):
        objects.append(_Piece("rest", mesh.vertices, mesh.faces[rest], mesh.normals))
    objects.append(_ground(mesh))
    return _Scene(*objects, name="rigid")


def patch_faces(mesh, fraction: float, seed: int = 0) -> np.ndarray:
    """The faces nearest a random face: about `fraction` of all faces."""
    rng = np.random.default_rng(seed)
    c = mesh.vertices[mesh.faces].mean(axis=1)
    centre = c[rng.integers(len(c))]
    k = max(1, int(round(fraction * len(c))))
    return np.argsort(np.linalg.norm(c - centre, axis=1))[:k]


def patch(mesh, fraction: float, seed: int = 0) -> np.ndarray:
    """Vertices of the faces nearest a random face: about `fraction` of all faces."""
    return np.unique(mesh.faces[patch_faces(mesh, fraction, seed)].ravel())


REPEATS = 3  # steps and bakes per row, of which the median is reported


def _median_seconds(fn) -> tuple[float, object]:
    """The median time of REPEATS calls of fn, and the last call's result."""
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def _mirror_bytes(dyn) -> np.ndarray:
    """The bytes the device's mirrors of a dynamic scene's grids have been sent so far: of the
    grids, of the receivers' inputs, of the bits."""
    from .. import _core

    grids = [g for g in list(dyn.local_grids) + list(dyn.world_grids) if g is not None]
    keys = ("bytes_total", "inputs_bytes_total", "bits_bytes_total")
    return np.array([sum(int(_core.cuda_mirror_stats(g)[k]) for g in grids) for k in keys], np.int64)


def run(mesh, fractions=(0.01, 0.05, 0.2, 1.0), t: int = 21, log=print, backend: str = "cpu",
        motion: str = "bulge") -> list[dict]:
    x, w = designs.load(t)
    amount = 0.01 * float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    rows = []
    for f in fractions:
        if motion == "rigid":
            scene = rigid_scene(mesh, f)
            moved_tris = scene.objects[0].n_faces
        elif motion == "bulge":
            verts = patch(mesh, f) if f < 1.0 else np.arange(mesh.n_vertices)
            scene = _Scene(_Bulge(mesh, verts, amount))
        else:
            raise ValueError(f"motion must be 'bulge' or 'rigid', not {motion!r}")
        inc = DynamicScene(scene, x, w, backend=backend)
        inc.bake_full(0.0)
        # the median of REPEATS steps of the same motion, back and forth (0 -> 1 -> 0 ... -> 1), and
        # of REPEATS full bakes: one step of ~50 ms wanders by 30% on a busy machine
        n_steps = 2 * (REPEATS // 2) + 1
        steps = [inc.step(float((i + 1) % 2)) for i in range(n_steps - 1)]
        copied = _mirror_bytes(inc) if backend == "cuda" else None
        steps.append(inc.step(float(n_steps % 2)))
        step = steps[0]
        step_s = float(np.median([s.seconds for s in steps]))
        full = DynamicScene(scene, x, w, backend=backend)
        full_s, rf = _median_seconds(lambda: full.bake_full(1.0))
        # the fastest exact rebake of the same visibility: the sweep over the whole moved state as one
        # mesh (for `rigid`, the scene's own full bake traces each object's self-visibility and then
        # its rays between objects, by the sweep or the grid as the cost model picks)
        wv = np.concatenate([o.world_vertices(1.0) for o in scene.objects])
        wf = np.concatenate([o.faces + b for o, b in zip(scene.objects, np.cumsum([0] + [o.n_vertices for o in scene.objects]))])
        wn = np.concatenate([o.local_normals(1.0) @ o.transform(1.0)[:3, :3].T for o in scene.objects])
        sweep_s, _ = _median_seconds(lambda: trace_sweep(wv, wf, wn, x, progress=False))
        if motion == "bulge":
            moved_tris = int(step.counters["triangles_moved"])
        # the rays of the receivers that moved, which the update retraces whatever else it skips (the
        # issue's rule): a floor under its rays. Under rigid motion only their cross rays, and no
        # floor: what the object's own triangles block stays blocked.
        floor = 0
        if motion == "bulge":
            o = scene.objects[0]
            n1 = o.local_normals(1.0)
            moved = rows_differ(o.local_vertices(1.0), o.rest_vertices) | rows_differ(n1, o.local_normals(0.0))
            floor = int(np.count_nonzero(n1[moved] @ x.T > 0))
        row = {"mesh": mesh.name, "backend": backend, "motion": motion, "fraction": f, "faces": mesh.n_faces,
               "triangles_moved": moved_tris,
               "moved_fraction": moved_tris / mesh.n_faces, "step_ms": 1e3 * step_s,
               "full_ms": 1e3 * full_s, "sweep_ms": 1e3 * sweep_s, "cost_ratio_sweep_ms": step_s / sweep_s, "step_rays": step.rays_traced, "full_rays": rf.rays_traced,
               "rays_skipped_clean": int(step.counters["rays_skipped_clean"]),
               "dirty_cells": int(step.counters["dirty_cells"]),
               "cost_ratio_ms": step_s / full_s, "cost_ratio_rays": step.rays_traced / max(1, rf.rays_traced),
               "moved_receiver_rays": floor, "floor_ratio_rays": floor / max(1, rf.rays_traced),
               "bits_equal": bool(np.array_equal(inc.bits(), full.bits()))}
        if backend == "cuda":
            # what the last step sent to the device (the mirrors are kept between steps and
            # brought up to date from what changed): of the grids, the receivers' inputs, the bits
            sent = _mirror_bytes(inc) - copied
            row["mirror_bytes_step"], row["inputs_bytes_step"], row["bits_bytes_step"] = (int(b) for b in sent)
        rows.append(row)
        log(f"  {mesh.name} ({backend}, {motion}) moved {row['moved_fraction']:.1%}: step {row['step_ms']:.0f} ms / {row['step_rays']} rays, "
            f"full {row['full_ms']:.0f} ms / {row['full_rays']} rays ({row['cost_ratio_ms']:.1%} of the time), "
            f"sweep of the whole state {row['sweep_ms']:.0f} ms ({row['cost_ratio_sweep_ms']:.1%}), "
            f"bits equal: {row['bits_equal']}"
            + (f", bytes to the device: grid {row['mirror_bytes_step']:,}, inputs {row['inputs_bytes_step']:,}, "
               f"bits {row['bits_bytes_step']:,}" if backend == "cuda" else ""))
    return rows


def table(rows) -> str:
    out = ["| mesh | motion | backend | moved triangles | step ms | full ms | step / full (time) | sweep ms | step / sweep | "
           "step rays | full rays | step / full (rays) | moved receivers' rays / full | = full |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        floor = f"{r['floor_ratio_rays']:.1%}" if r.get("motion", "bulge") == "bulge" and "floor_ratio_rays" in r else "-"
        out.append(f"| {r['mesh']} | {r.get('motion', 'bulge')} | {r.get('backend', 'cpu')} | {r['triangles_moved']} "
                   f"({r['moved_fraction']:.1%}) | {r['step_ms']:.0f} | "
                   f"{r['full_ms']:.0f} | {r['cost_ratio_ms']:.1%} | {r.get('sweep_ms', float('nan')):.0f} | "
                   f"{r.get('cost_ratio_sweep_ms', float('nan')):.1%} | {r['step_rays']} | {r['full_rays']} | "
                   f"{r['cost_ratio_rays']:.1%} | {floor} | {r['bits_equal']} |")
    return "\n".join(out)
