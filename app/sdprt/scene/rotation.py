"""Rotation matrices (float64) for the scene's transforms."""

from __future__ import annotations

import math

import numpy as np


def axis_angle(axis, angle: float) -> np.ndarray:
    """Right-handed rotation by `angle` radians about the unit vector `axis` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=np.float64)
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return np.array([
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ])


def euler_xyz(degrees) -> np.ndarray:
    """Rotate about X, then Y, then Z (fixed world axes): R = Rz @ Ry @ Rx, angles in degrees."""
    rx, ry, rz = (math.radians(float(a)) for a in degrees)
    return (axis_angle((0.0, 0.0, 1.0), rz) @ axis_angle((0.0, 1.0, 0.0), ry)
            @ axis_angle((1.0, 0.0, 0.0), rx))


def rigid(R=None, t=None) -> np.ndarray:
    """4x4 matrix [R t; 0 1]."""
    M = np.eye(4)
    if R is not None:
        M[:3, :3] = R
    if t is not None:
        M[:3, 3] = t
    return M


def perpendicular(axis) -> np.ndarray:
    """A fixed unit vector perpendicular to `axis`: world X projected off the axis (world Z when
    the axis is nearly X), so that orbits about +Y start on +X."""
    a = np.asarray(axis, dtype=np.float64)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    p = ref - a * float(ref @ a)
    return p / np.linalg.norm(p)


def batch_axis_angle(axis, angles: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations about one unit axis by n angles (radians)."""
    x, y, z = np.asarray(axis, dtype=np.float64)
    c, s = np.cos(angles), np.sin(angles)
    C = 1.0 - c
    R = np.empty(angles.shape + (3, 3))
    R[..., 0, 0] = c + x * x * C
    R[..., 0, 1] = x * y * C - z * s
    R[..., 0, 2] = x * z * C + y * s
    R[..., 1, 0] = y * x * C + z * s
    R[..., 1, 1] = c + y * y * C
    R[..., 1, 2] = y * z * C - x * s
    R[..., 2, 0] = z * x * C - y * s
    R[..., 2, 1] = z * y * C + x * s
    R[..., 2, 2] = c + z * z * C
    return R
