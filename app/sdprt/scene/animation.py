"""Object animation. Deformations move vertices in the object's local frame; rigid animations
move the frame. Composition, for an object with static transform (translate T, rotation R0):

    world(p, t) = T + sum_i d_i(t) + (prod_i R_i(t)) R0 L_1(t) ... L_m(t) deform_k(...deform_1(p, t))

where the local rigid animations (spin) give L_j (about a centre in the local frame), the world
ones (orbit, path) give a displacement d_i and a rotation R_i about the object's placed origin
(world axes), and deformations (twist, bend, wave) apply in file order."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .keys import Keyframes, Param, read_keyframes, read_param
from .reader import Table
from .rotation import axis_angle, euler_xyz, perpendicular, rigid

RIGID_KINDS = ("spin", "orbit", "path")
DEFORM_KINDS = ("twist", "bend", "wave")
KINDS = RIGID_KINDS + DEFORM_KINDS


def _rotate_about(axis: np.ndarray, v: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Rotate each row of v about the unit axis by its angle (Rodrigues, vectorized)."""
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    return v * c + np.cross(axis, v) * s + np.outer(v @ axis, axis) * (1.0 - c)


@dataclass(frozen=True)
class Twist:
    """Rotation about `axis` through `center` by rate(t) degrees per unit of length along the axis;
    with `start` (a distance along the axis from center), only what lies beyond it turns, by the
    rate times its distance past start."""

    axis: np.ndarray
    center: np.ndarray
    rate: Param
    start: float | None = None

    def apply(self, p: np.ndarray, t: float) -> np.ndarray:
        k = math.radians(self.rate.at(t))
        v = p - self.center
        s = v @ self.axis
        if self.start is not None:
            s = np.maximum(s - self.start, 0.0)
        return self.center + _rotate_about(self.axis, v, k * s)


@dataclass(frozen=True)
class Bend:
    """Bend the `axis` line through `center` into a circular arc curving toward `direction`,
    angle(t) degrees over `length` (Barr 1984, with the arc's curvature k = angle / length).
    Points keep their distance to the arc; k -> 0 is the identity, continuously. With `start`
    (a distance along the axis from center) only what lies beyond it bends, as a neck turns a
    head: the arc leaves the straight part there with the same direction, and what lies before it
    does not move (nor, then, cost an incremental update anything)."""

    axis: np.ndarray
    direction: np.ndarray
    center: np.ndarray
    angle: Param
    length: float
    start: float | None = None

    def apply(self, p: np.ndarray, t: float) -> np.ndarray:
        k = math.radians(self.angle.at(t)) / self.length
        v = p - self.center
        s = v @ self.axis
        d = v @ self.direction
        rest = v - np.outer(s, self.axis) - np.outer(d, self.direction)
        if self.start is None:
            s0, bent, straight = 0.0, s, 0.0
        else:
            s0 = self.start
            bent, straight = np.maximum(s - s0, 0.0), np.minimum(s - s0, 0.0)
        theta = k * bent
        # sin(theta)/k and (1 - cos(theta))/k written so that k = 0 needs no special case
        sin_over_k = bent * np.sinc(theta / math.pi)
        one_minus_cos_over_k = bent * np.sin(theta / 2) * np.sinc(theta / (2 * math.pi))
        along = s0 + straight + sin_over_k - d * np.sin(theta)
        across = one_minus_cos_over_k + d * np.cos(theta)
        return self.center + rest + np.outer(along, self.axis) + np.outer(across, self.direction)


@dataclass(frozen=True)
class Wave:
    """Travelling sine wave: displacement amplitude(t) * ramp * sin(2 pi (s - speed t) / wavelength)
    along `axis`, where s is the coordinate along `direction`. With ramp > 0 the amplitude grows
    linearly from 0 at the rest mesh's lowest s over that length (a flag held at its pole)."""

    amplitude: Param
    wavelength: float
    speed: float
    direction: np.ndarray
    axis: np.ndarray
    ramp: float
    s_min: float

    def apply(self, p: np.ndarray, t: float) -> np.ndarray:
        s = p @ self.direction
        h = self.amplitude.at(t) * np.sin(2.0 * math.pi * (s - self.speed * t) / self.wavelength)
        if self.ramp > 0:
            h = h * np.clip((s - self.s_min) / self.ramp, 0.0, 1.0)
        return p + np.outer(h, self.axis)


@dataclass(frozen=True)
class Spin:
    """Rotation about `axis` through `center`, both in the object's local frame."""

    axis: np.ndarray
    center: np.ndarray
    speed: float  # degrees per second
    phase: float  # degrees

    def local(self, t: float) -> np.ndarray:
        R = axis_angle(self.axis, math.radians(self.phase + self.speed * t))
        return rigid(R, self.center - R @ self.center)


@dataclass(frozen=True)
class Orbit:
    """The object's origin circles `center` (world) about `axis` at `radius`, starting (phase 0)
    on the world-X side (world Z when the axis is X); `follow` turns the object with it."""

    center: np.ndarray
    axis: np.ndarray
    radius: float
    speed: float
    phase: float
    follow: bool

    def world(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        R = axis_angle(self.axis, math.radians(self.phase + self.speed * t))
        offset = self.center + R @ (self.radius * perpendicular(self.axis))
        return offset, (R if self.follow else np.eye(3))


@dataclass(frozen=True)
class Path:
    """Key-framed displacement from the rest placement, and optional Euler XYZ rotations (degrees)
    about the object's placed origin."""

    positions: Keyframes
    rotations: Keyframes | None

    def world(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        R = np.eye(3) if self.rotations is None else euler_xyz(self.rotations.at(t))
        return self.positions.at(t), R


def _start(tab: Table, s: np.ndarray) -> float | None:
    """The optional `start` of a twist or bend: where along its axis (from its center) the
    deformation begins; s are the rest mesh's coordinates along that axis."""
    start = tab.number("start", None)
    if start is not None and not start < float(s.max()):
        raise tab.error("start", f"is at or past the mesh's far end along the axis ({float(s.max()):.6g} from "
                                 "center): nothing would move")
    return start


def read_animation(tab: Table, rest: np.ndarray):
    """One animation table; `rest` (V, 3) local rest vertices give data-dependent defaults."""
    kind = tab.string("kind", choices=KINDS)
    center_default = 0.5 * (rest.min(0) + rest.max(0))
    if kind == "spin":
        a = Spin(tab.vector("axis", unit=True, default=[0.0, 1.0, 0.0]),
                 tab.vector("center", default=[0.0, 0.0, 0.0]),
                 tab.number("speed"), tab.number("phase", 0.0))
    elif kind == "orbit":
        a = Orbit(tab.vector("center", default=[0.0, 0.0, 0.0]),
                  tab.vector("axis", unit=True, default=[0.0, 1.0, 0.0]),
                  tab.number("radius", min=0.0), tab.number("speed"), tab.number("phase", 0.0),
                  tab.boolean("follow", False))
    elif kind == "path":
        positions = read_keyframes(tab, "positions", 3)
        rotations = None
        if tab.has("rotations"):
            rot = tab.vectors("rotations", 3)
            if len(rot) != len(positions.times):
                raise tab.error("rotations", f"has {len(rot)} entries but times has {len(positions.times)}")
            rotations = Keyframes(positions.times, rot, positions.interpolation, positions.loop)
        a = Path(positions, rotations)
    elif kind == "twist":
        axis = tab.vector("axis", unit=True, default=[0.0, 1.0, 0.0])
        center = tab.vector("center", default=list(center_default))
        a = Twist(axis, center, read_param(tab, "rate"), _start(tab, (rest - center) @ axis))
    elif kind == "bend":
        axis = tab.vector("axis", unit=True, default=[0.0, 1.0, 0.0])
        direction = tab.vector("direction", unit=True)
        direction = direction - axis * float(direction @ axis)
        if np.linalg.norm(direction) < 1e-9:
            raise tab.error("direction", "must not be parallel to the axis")
        direction = direction / np.linalg.norm(direction)
        center = tab.vector("center", default=list(center_default))
        s = (rest - center) @ axis
        start = _start(tab, s)
        extent = float(s.max() - (s.min() if start is None else max(start, s.min())))
        length = tab.number("length", extent, positive=True)
        if not length > 0:
            raise tab.error("length", "the mesh has no extent along the bend axis; give length")
        a = Bend(axis, direction, center, read_param(tab, "angle"), length, start)
    else:  # wave
        direction = tab.vector("direction", unit=True, default=[1.0, 0.0, 0.0])
        axis = tab.vector("axis", unit=True, default=[0.0, 1.0, 0.0])
        a = Wave(read_param(tab, "amplitude"), tab.number("wavelength", positive=True),
                 tab.number("speed", 0.0), direction, axis, tab.number("ramp", 0.0, min=0.0),
                 float((rest @ direction).min()))
    tab.done()
    return a
