"""An orbit (turntable) camera with a perspective projection: right-handed, +Y up, the camera
looks down its -Z axis. Matrices are numpy row-major; transpose them for GLSL (column-major)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    eye = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    if np.linalg.norm(s) < 1e-9:  # looking straight up or down: any perpendicular will do
        s = np.cross(f, (0.0, 0.0, 1.0))
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    f = 1.0 / math.tan(math.radians(fov_y_deg) / 2)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


@dataclass
class OrbitCamera:
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    distance: float = 3.0
    yaw: float = 30.0  # degrees about +Y; 0 puts the eye on +Z looking towards -Z
    pitch: float = 20.0  # degrees above the target's horizontal plane
    fov_y: float = 35.0
    scene_radius: float = 1.0

    @property
    def eye(self) -> np.ndarray:
        a, b = math.radians(self.yaw), math.radians(self.pitch)
        d = np.array([math.cos(b) * math.sin(a), math.sin(b), math.cos(b) * math.cos(a)])
        return np.asarray(self.target, dtype=np.float64) + self.distance * d

    def view(self) -> np.ndarray:
        return look_at(self.eye, self.target)

    def clip_planes(self) -> tuple[float, float]:
        near = max(self.distance - 4 * self.scene_radius, self.distance * 1e-3, 1e-6)
        far = self.distance + 4 * self.scene_radius
        return near, far

    def projection(self, aspect: float) -> np.ndarray:
        near, far = self.clip_planes()
        return perspective(self.fov_y, aspect, near, far)

    def view_projection(self, aspect: float) -> np.ndarray:
        return self.projection(aspect) @ self.view()

    def frame(self, center, radius, aspect: float = 1.0, margin: float = 1.15):
        """Aim at a bounding sphere and back off until it fits both the height and the width."""
        self.target = np.asarray(center, dtype=np.float64).copy()
        half_y = math.radians(self.fov_y) / 2
        half_x = math.atan(math.tan(half_y) * aspect)
        self.distance = margin * radius / math.sin(min(half_x, half_y))
        self.scene_radius = max(radius, self.distance * 0.5)

    def orbit(self, d_yaw: float, d_pitch: float):
        self.yaw = (self.yaw + d_yaw) % 360.0
        self.pitch = float(np.clip(self.pitch + d_pitch, -89.0, 89.0))

    def pan(self, dx: float, dy: float):
        """Move the target in the view plane by fractions of the view height."""
        v = self.view()
        right, up = v[0, :3], v[1, :3]
        scale = 2 * self.distance * math.tan(math.radians(self.fov_y) / 2)
        self.target = self.target - right * dx * scale + up * dy * scale

    def zoom(self, steps: float):
        self.distance *= 0.9 ** steps
