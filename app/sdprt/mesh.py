"""Triangle meshes as sdprt consumes them: read with trimesh in the file's own vertex and face
order (no merging, no reordering), validated, with unit vertex normals."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Mesh:
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int32
    normals: np.ndarray  # (V, 3) float64, unit
    name: str = "mesh"
    normals_from_file: bool = False
    source: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def bounds(self) -> np.ndarray:
        return np.stack([self.vertices.min(0), self.vertices.max(0)])


def validate_geometry(vertices, faces, what: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Check shapes, finiteness and index range; return float64 vertices and int32 faces."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{what}: vertices must have shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"{what}: faces must have shape (F, 3) (triangles), got {f.shape}")
    if len(v) == 0:
        raise ValueError(f"{what}: the mesh has no vertices")
    if len(f) == 0:
        raise ValueError(f"{what}: the mesh has no faces")
    if not np.issubdtype(v.dtype, np.number):
        raise ValueError(f"{what}: vertices must be numbers, got dtype {v.dtype}")
    if not np.issubdtype(f.dtype, np.integer):
        if np.issubdtype(f.dtype, np.floating) and np.all(np.isfinite(f)) and np.all(f == np.round(f)):
            f = f.astype(np.int64)
        else:
            raise ValueError(f"{what}: face indices must be integers, got dtype {f.dtype}")
    v = v.astype(np.float64, copy=False)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{what}: vertex {i} has a non-finite coordinate (NaN or inf): {v[i].tolist()}; "
                         f"{int(bad.sum())} such vertices in all")
    if f.min() < 0:
        i = int(np.flatnonzero((f < 0).any(axis=1))[0])
        raise ValueError(f"{what}: face {i} has a negative vertex index {f[i].tolist()}")
    if f.max() >= len(v):
        i = int(np.flatnonzero((f >= len(v)).any(axis=1))[0])
        raise ValueError(f"{what}: face {i} refers to vertex {int(f[i].max())}, "
                         f"but the mesh has only {len(v)} vertices")
    if np.abs(v).max() >= 3.0e38:
        raise ValueError(f"{what}: coordinates overflow float32")
    return v, f.astype(np.int32)


def area_weighted_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Vertex normals: at each vertex the sum of the cross products (b - a) x (c - a) of its faces
    (twice their areas), in face order, normalized (zero where it is zero). The coordinates are
    first rescaled by a power of two about their centre (exact; no product under- or overflows
    near 1e-154 or 1e154). Computed in the core (cuda_ext/cpu/normals_cpu.cpp): a deforming object
    needs them at every step; tests/test_visibility.py holds the same definition in numpy."""
    from . import _core

    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype=np.int32).reshape(-1, 3)
    return _core.area_weighted_normals(v, f)


def normalize_normals(n: np.ndarray) -> np.ndarray:
    """Unit normals; a vertex with no defined normal (isolated, or only zero-area faces) gets
    the zero vector: it is then open in no direction and traces no rays."""
    n = np.asarray(n, dtype=np.float64)
    length = np.linalg.norm(n, axis=1)
    out = np.zeros_like(n)
    ok = length > 0
    out[ok] = n[ok] / length[ok, None]
    return out


def from_arrays(vertices, faces, normals=None, name: str = "mesh") -> Mesh:
    v, f = validate_geometry(vertices, faces, name)
    if normals is None:
        n = area_weighted_normals(v, f)
        from_file = False
    else:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != v.shape:
            raise ValueError(f"{name}: normals must have the shape of the vertices {v.shape}, got {n.shape}")
        if not np.isfinite(n).all():
            raise ValueError(f"{name}: normals have non-finite values")
        n = normalize_normals(n)
        from_file = True
    return Mesh(v, f, n, name=name, normals_from_file=from_file)


def _ply_has_normals(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(4096)
    end = head.find(b"end_header")
    header = head[: end if end >= 0 else len(head)].decode("ascii", "replace")
    return "property" in header and " nx" in header and " ny" in header and " nz" in header


def mesh_path(path) -> Path:
    """`path` as a Path, or the error that names why no mesh can be read from it (missing, a folder)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"mesh file not found: {p}")
    if p.is_dir():
        raise ValueError(f"{p} is a folder, not a mesh file")
    return p


def load_mesh(path) -> Mesh:
    """Read any mesh file trimesh reads, keeping its vertex and face order. Normals come from the
    file when it has them (PLY nx ny nz; OBJ vn when one per vertex), else area-weighted."""
    import trimesh

    p = mesh_path(path)
    try:
        m = trimesh.load(str(p), process=False, force="mesh", maintain_order=True)
    except Exception as e:  # trimesh raises many kinds for unreadable files
        raise ValueError(f"cannot read mesh file {p}: {type(e).__name__}: {e}") from None
    if not isinstance(m, trimesh.Trimesh):
        raise ValueError(f"cannot read mesh file {p}: no triangle mesh in it")
    vertices = np.asarray(m.vertices)
    faces = np.asarray(m.faces)
    if len(vertices) == 0 or len(faces) == 0:
        raise ValueError(f"mesh file {p} holds no triangles: {_what_it_holds(p, len(vertices), len(faces))}")
    normals = None
    suffix = p.suffix.lower()
    if suffix == ".ply" and _ply_has_normals(p):
        normals = np.asarray(m.vertex_normals)  # trimesh keeps file normals for process=False PLY
    elif suffix == ".obj":
        vn = _obj_vertex_normals(p, len(vertices))
        if vn is not None:
            normals = vn
    mesh = from_arrays(vertices, faces, normals, name=p.stem)
    mesh.source = str(p)
    return mesh


def _what_it_holds(p: Path, n_vertices: int, n_faces: int) -> str:
    """For the error on a file without triangles: what trimesh finds in it when not forced into a
    mesh (a point cloud's points, a path's lines), read again only on this error path."""
    import trimesh

    try:
        g = trimesh.load(str(p), process=False)
    except Exception:
        g = None
    if isinstance(g, trimesh.PointCloud):
        return f"a point cloud of {len(g.vertices)} points"
    if isinstance(g, trimesh.path.Path3D) or isinstance(g, trimesh.path.Path2D):
        return f"a path ({len(g.entities)} lines or curves)"
    return f"an empty mesh ({n_vertices} vertices, {n_faces} faces)"


def _obj_vertex_normals(path: Path, n_vertices: int):
    """OBJ `vn` rows, when there is exactly one per vertex (the usual export with `f v//v`)."""
    rows = []
    with open(path, "r", errors="replace") as fh:
        for line in fh:
            if line.startswith("vn "):
                rows.append(line.split()[1:4])
    if len(rows) != n_vertices:
        return None
    try:
        return np.asarray(rows, dtype=np.float64)
    except ValueError:
        return None
