"""What gets baked and drawn: the model and a ground plane under it, merged into one vertex and
face array so that one bake gives the plane the model's occlusion (and the model the plane's);
per-vertex materials tell them apart when shading."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MODEL_ALBEDO = (0.80, 0.76, 0.70)
MODEL_SPECULAR = 0.25
PLANE_ALBEDO = (0.55, 0.55, 0.55)


@dataclass
class Stage:
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int32
    normals: np.ndarray  # (V, 3) float64
    material: np.ndarray  # (V, 4) float32: albedo rgb, specular weight k_s
    n_model_vertices: int
    n_model_faces: int
    center: np.ndarray  # of the model's bounding box
    radius: float  # of the model's bounding sphere about `center`
    plane_center: np.ndarray | None = None
    plane_half_size: float = 0.0
    name: str = "model"
    object_offsets: np.ndarray | None = None  # vertex ranges of a scene's objects, in scene order

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)


def ground_plane(center, y: float, half_size: float, cells: int = 64):
    """A (cells+1)^2 grid, denser in the middle where the contact shadow is."""
    u = np.linspace(-1.0, 1.0, cells + 1)
    u = 0.5 * u + 0.5 * u ** 3
    gx, gz = np.meshgrid(center[0] + half_size * u, center[2] + half_size * u)
    verts = np.column_stack([gx.ravel(), np.full(gx.size, y), gz.ravel()])
    i = np.arange(cells)
    a = (i[:, None] * (cells + 1) + i[None, :]).ravel()  # lower-left corner of each cell
    b, c, d = a + 1, a + cells + 1, a + cells + 2
    # counter-clockwise seen from +Y
    faces = np.concatenate([np.column_stack([a, c, b]), np.column_stack([b, c, d])]).astype(np.int32)
    normals = np.tile([0.0, 1.0, 0.0], (len(verts), 1))
    return verts, faces, normals


def build_stage(vertices, faces, normals, plane: bool = True, name: str = "model", albedo=MODEL_ALBEDO,
                specular: float = MODEL_SPECULAR, plane_cells: int = 96) -> Stage:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int32)
    n = np.asarray(normals, dtype=np.float64)
    lo, hi = v.min(0), v.max(0)
    center = 0.5 * (lo + hi)
    radius = float(np.linalg.norm(v - center, axis=1).max()) or 1.0
    mat = np.tile(np.array([*albedo, specular], dtype=np.float32), (len(v), 1))
    stage = Stage(v, f, n, mat, len(v), len(f), center, radius, name=name)
    if plane:
        half = 3.0 * radius
        pv, pf, pn = ground_plane(center, lo[1] - 1e-3 * radius, half, plane_cells)
        pm = np.tile(np.array([*PLANE_ALBEDO, 0.0], dtype=np.float32), (len(pv), 1))
        stage.vertices = np.concatenate([v, pv])
        stage.faces = np.concatenate([f, pf + len(v)]).astype(np.int32)
        stage.normals = np.concatenate([n, pn])
        stage.material = np.concatenate([mat, pm])
        stage.plane_center = np.array([center[0], lo[1], center[2]])
        stage.plane_half_size = half
    return stage


def stage_from_mesh(mesh, plane: bool = True) -> Stage:
    return build_stage(mesh.vertices, mesh.faces, mesh.normals, plane=plane, name=mesh.name)
