"""Procedural meshes for scene objects, subdivided so that per-vertex quantities (AO, visibility)
have vertices to live on. Deterministic vertex and face order; float64 vertices, int32 faces,
counter-clockwise winding seen from outside."""

from __future__ import annotations

import numpy as np

KINDS = ("plane", "sphere", "box")


def grid(origin, u, v, nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """A (nu x nv)-quad grid spanning origin + [0,1] u + [0,1] v; faces face along u x v."""
    origin, u, v = (np.asarray(a, dtype=np.float64) for a in (origin, u, v))
    a = np.arange(nu + 1) / nu
    b = np.arange(nv + 1) / nv
    A, B = np.meshgrid(a, b, indexing="ij")  # vertex (i, j) at index i * (nv + 1) + j
    verts = origin + A.reshape(-1, 1) * u + B.reshape(-1, 1) * v
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    p00 = (i * (nv + 1) + j).ravel()
    p10 = p00 + (nv + 1)
    p11 = p10 + 1
    p01 = p00 + 1
    faces = np.stack([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)], 1).reshape(-1, 3)
    return verts, faces.astype(np.int32)


def plane(size=(1.0, 1.0), subdivisions=(64, 64)) -> tuple[np.ndarray, np.ndarray]:
    """A plane in XZ centred at the origin, facing +Y: size (x, z), subdivisions quads (x, z)."""
    sx, sz = size
    nx, nz = subdivisions
    return grid((-sx / 2, 0.0, sz / 2), (sx, 0.0, 0.0), (0.0, 0.0, -sz), nx, nz)


def sphere(radius=0.5, subdivisions=3) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere: 20 * 4**subdivisions faces."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=int(subdivisions), radius=float(radius))
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int32)


# (normal, u, v) per box face with u x v == normal
_BOX_FACES = [
    ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    ((-1, 0, 0), (0, 0, 1), (0, 1, 0)),
    ((0, 1, 0), (0, 0, 1), (1, 0, 0)),
    ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    ((0, 0, -1), (0, 1, 0), (1, 0, 0)),
]


def box(size=(1.0, 1.0, 1.0), subdivisions=(8, 8, 8)) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box centred at the origin; each face a grid with subdivisions[axis] quads
    along each axis. Faces keep their own vertices so the normals stay sharp at the edges."""
    size = np.asarray(size, dtype=np.float64)
    subdivisions = np.asarray(subdivisions, dtype=np.int64)
    verts, faces, base = [], [], 0
    for n, u, v in _BOX_FACES:
        n, u, v = (np.asarray(a, dtype=np.float64) for a in (n, u, v))
        ua, va = int(np.argmax(np.abs(u))), int(np.argmax(np.abs(v)))
        U, V = u * size[ua], v * size[va]
        origin = n * (size / 2) - U / 2 - V / 2
        gv, gf = grid(origin, U, V, int(subdivisions[ua]), int(subdivisions[va]))
        verts.append(gv)
        faces.append(gf + base)
        base += len(gv)
    return np.concatenate(verts), np.concatenate(faces).astype(np.int32)
