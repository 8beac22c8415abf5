"""What a loaded scene holds, and its evaluation at time t (all float64, deterministic)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..mesh import area_weighted_normals
from .animation import Bend, Orbit, Path as PathAnim, Spin, Twist, Wave
from .keys import Keyframes
from .rotation import axis_angle, rigid


@dataclass(frozen=True)
class Material:
    albedo: np.ndarray = field(default_factory=lambda: np.array([0.8, 0.8, 0.8]))  # linear RGB
    specular: float = 0.0  # k_s of the normalized Phong lobe
    exponent: float = 32.0  # Phong exponent s


@dataclass(frozen=True)
class Environment:
    """Distant light. kind "sky" (sun_direction, turbidity, intensity), "constant" (color) or
    "image" (image: an .hdr/.exr file). The environment turns about an axis tilted `tilt`
    degrees from +Y toward +Z, starting at `rotation` degrees, at `rotation_speed` deg/s."""

    kind: str = "sky"
    sun_direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    turbidity: float = 3.0
    intensity: float = 1.0
    color: np.ndarray = field(default_factory=lambda: np.array([1.0, 1.0, 1.0]))
    image: Path | None = None
    rotation_speed: float = 0.0
    tilt: float = 0.0
    rotation: float = 0.0

    @property
    def axis(self) -> np.ndarray:
        a = math.radians(self.tilt)
        return np.array([0.0, math.cos(a), math.sin(a)])

    def rotation_matrix(self, t: float) -> np.ndarray:
        """R(t): the environment's light from world direction x at time t is L0(R(t)^-1 x)."""
        return axis_angle(self.axis, math.radians(self.rotation + self.rotation_speed * t))


@dataclass(frozen=True)
class Camera:
    """Pinhole camera (vertical fov in degrees) with a path: "fixed", "orbit" about `center`
    (azimuth from +Z toward +X, at `height` above center) or "keyframes" (eye positions and
    optionally targets over time)."""

    position: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: float = 45.0
    kind: str = "fixed"
    center: np.ndarray | None = None
    radius: float = 0.0
    height: float = 0.0
    speed: float = 0.0
    phase: float = 0.0
    positions: Keyframes | None = None
    targets: Keyframes | None = None

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eye, target, up) at time t, float64 3-vectors."""
        if self.kind == "orbit":
            phi = math.radians(self.phase + self.speed * t)
            eye = self.center + np.array([self.radius * math.sin(phi), self.height, self.radius * math.cos(phi)])
            return eye, self.center.copy(), self.up.copy()
        if self.kind == "keyframes":
            target = self.targets.at(t) if self.targets is not None else self.target.copy()
            return self.positions.at(t), target, self.up.copy()
        return self.position.copy(), self.target.copy(), self.up.copy()


class SceneObject:
    """One object: a triangle mesh in its local frame (mesh-file coordinates, less `origin`,
    times the static scale) plus a rigid local -> world transform and deformations over time."""

    def __init__(self, name: str, faces: np.ndarray, rest_vertices: np.ndarray, material: Material,
                 rest_normals: np.ndarray | None = None, translate=None, rotation=None,
                 animations=(), source: str = "", kind: str = "mesh"):
        self.name = name
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        self.rest_vertices = np.ascontiguousarray(rest_vertices, dtype=np.float64)
        self.material = material
        self.translate = np.zeros(3) if translate is None else np.asarray(translate, dtype=np.float64)
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        self.deformations = [a for a in animations if isinstance(a, (Twist, Bend, Wave))]
        self.local_rigid = [a for a in animations if isinstance(a, Spin)]
        self.world_rigid = [a for a in animations if isinstance(a, (Orbit, PathAnim))]
        self.animations = list(animations)
        self.source = source
        self.kind = kind
        self._rest_normals = (area_weighted_normals(self.rest_vertices, self.faces)
                              if rest_normals is None else np.asarray(rest_normals, dtype=np.float64))
        for a in (self.faces, self.rest_vertices, self._rest_normals):
            a.setflags(write=False)

    def __repr__(self) -> str:
        return (f"SceneObject({self.name!r}, {len(self.rest_vertices)} vertices, {len(self.faces)} faces, "
                f"deforming={self.is_deforming}, rigid_animated={self.is_rigid_animated})")

    @property
    def n_vertices(self) -> int:
        return len(self.rest_vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def is_deforming(self) -> bool:
        return bool(self.deformations)

    @property
    def is_rigid_animated(self) -> bool:
        return bool(self.local_rigid or self.world_rigid)

    @property
    def is_animated(self) -> bool:
        return self.is_deforming or self.is_rigid_animated

    def local_vertices(self, t: float) -> np.ndarray:
        """(V, 3) local positions at time t (deformations applied); a fresh array."""
        p = self.rest_vertices.copy()
        for d in self.deformations:
            p = d.apply(p, float(t))
        return p

    def local_normals(self, t: float) -> np.ndarray:
        """(V, 3) unit normals of local_vertices(t): the file's normals (or area-weighted rest
        normals) for an object that does not deform, area-weighted normals of the deformed mesh
        otherwise."""
        if not self.deformations:
            return self._rest_normals.copy()
        return area_weighted_normals(self.local_vertices(t), self.faces)

    def transform(self, t: float) -> np.ndarray:
        """4x4 rigid local -> world matrix at time t (rotation and translation only)."""
        t = float(t)
        translate = self.translate.copy()
        R = np.eye(3)
        for a in self.world_rigid:
            d, Ra = a.world(t)
            translate += d
            R = Ra @ R
        M = rigid(R @ self.rotation, translate)
        for a in self.local_rigid:
            M = M @ a.local(t)
        return M

    def world_vertices(self, t: float) -> np.ndarray:
        M = self.transform(t)
        return self.local_vertices(t) @ M[:3, :3].T + M[:3, 3]

    def world_normals(self, t: float) -> np.ndarray:
        return self.local_normals(t) @ self.transform(t)[:3, :3].T


@dataclass
class Scene:
    name: str
    path: Path | None
    fps: float
    n_frames: int
    points_spec: dict
    ao_max_distance: float
    environment: Environment
    camera: Camera
    objects: list[SceneObject]

    @property
    def duration(self) -> float:
        return self.n_frames / self.fps

    def frame_time(self, i: int) -> float:
        return i / self.fps

    @property
    def is_static(self) -> bool:
        """No object moves or deforms (the light may still turn)."""
        return not any(o.is_animated for o in self.objects)

    def object(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"scene {self.name!r} has no object named {name!r}; "
                       f"it has {', '.join(o.name for o in self.objects)}")

    def points(self, kind: str | None = None, t: int | None = None, n: int | None = None,
               seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The scene's point set (points (N, 3), weights (N,) summing to 1); arguments override
        the file's choice (a t given alone with a non-design kind sets n to that design's N)."""
        from .. import designs

        spec = dict(self.points_spec)
        if kind is not None:
            spec["kind"] = kind
        if t is not None:
            spec["t"] = t
            if n is None:
                spec.pop("n", None)
        if n is not None:
            spec["n"] = n
        if seed is not None:
            spec["seed"] = seed
        return designs.point_set(spec.get("kind", "design"), t=spec.get("t"), n=spec.get("n"),
                                 seed=spec.get("seed", 0))

    def world_vertices(self, obj: SceneObject, t: float) -> np.ndarray:
        return obj.world_vertices(t)

    def world_normals(self, obj: SceneObject, t: float) -> np.ndarray:
        return obj.world_normals(t)

    def world_mesh(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All objects at time t, concatenated in scene order: (vertices, faces, normals)."""
        vs, fs, ns, base = [], [], [], 0
        for o in self.objects:
            vs.append(o.world_vertices(t))
            ns.append(o.world_normals(t))
            fs.append(o.faces.astype(np.int64) + base)
            base += o.n_vertices
        return np.concatenate(vs), np.concatenate(fs).astype(np.int32), np.concatenate(ns)
