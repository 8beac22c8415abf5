"""Distant environment light: equirectangular HDR maps, a procedural sky with a sun, constant
light and spherical-harmonic probes; their 9 SH coefficients (unshadowed irradiance for the AO
mode) and their values at the rotated design nodes, prefiltered to what N nodes resolve.

Directions are world-space unit vectors, +Y up. An environment is rotated by R: the light seen in
world direction x is L(R^-1 x).

Prefiltering (DESIGN.md: "L must be band-limited to what N nodes resolve"): L_k is the
convolution of L with a spherical Gaussian (von Mises-Fisher) kernel centred on node x_k, of
angular width sigma = PREFILTER_WIDTH * sqrt(4 pi / N), i.e. a fixed fraction of the node spacing.
Its SH spectrum falls like exp(-l(l+1) sigma^2 / 2), ~1e-2 at l = t for an efficient t-design, so
the sum over the nodes of a rotating sun's kernel stays constant to about that much: the light
no longer jumps from node to node. Sharp lights (the sky's sun, `SunLight`) are convolved
analytically (exact); the smooth rest is averaged over a fixed pattern of sub-samples per node.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PREFILTER_WIDTH = 0.6  # kernel sigma as a fraction of the node spacing sqrt(4 pi / N)

# Real spherical harmonics, bands 0..2, in the order (00, 1-1, 10, 11, 2-2, 2-1, 20, 21, 22).
_SH_C = (0.282095, 0.488603, 1.092548, 0.315392, 0.546274)


def sh9_basis(dirs: np.ndarray) -> np.ndarray:
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    c0, c1, c2, c3, c4 = _SH_C
    return np.stack([np.full_like(x, c0), c1 * y, c1 * z, c1 * x, c2 * x * y, c2 * y * z,
                     c3 * (3 * z * z - 1), c2 * x * z, c4 * (x * x - y * y)], axis=1)


def sh9_irradiance(coeffs: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Irradiance E(n) = int L(x) (n.x)_+ dw from 9 RGB coefficients (Ramamoorthi & Hanrahan 2001,
    eq. 13). coeffs (9, 3), normals (M, 3) -> (M, 3)."""
    L = np.asarray(coeffs, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[:, 0:1], n[:, 1:2], n[:, 2:3]
    c1, c2, c3, c4, c5 = 0.429043, 0.511664, 0.743125, 0.886227, 0.247708
    return (c1 * L[8] * (x * x - y * y) + c3 * L[6] * z * z + c4 * L[0] - c5 * L[6]
            + 2 * c1 * (L[4] * x * y + L[7] * x * z + L[5] * y * z)
            + 2 * c2 * (L[3] * x + L[1] * y + L[2] * z))


def rotation_matrix(yaw_deg: float = 0.0, tilt_deg: float = 0.0) -> np.ndarray:
    """The environment's rotation: tilt about +X, then yaw about the up axis +Y."""
    a, b = math.radians(yaw_deg), math.radians(tilt_deg)
    ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    return ry @ rx


def fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * (math.pi * (3.0 - math.sqrt(5.0)))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise ValueError(f"direction {v.tolist()} is not a finite non-zero vector")
    return v / n


@dataclass
class SunLight:
    """A small disk of constant radiance: `irradiance` (RGB) is what it delivers to a surface
    facing it (radiance x solid angle); `angular_radius` in degrees (the sun: 0.27)."""
    direction: np.ndarray
    irradiance: np.ndarray
    angular_radius: float = 0.27

    def __post_init__(self):
        self.direction = _unit(self.direction)
        self.irradiance = np.broadcast_to(np.asarray(self.irradiance, dtype=np.float64), (3,)).copy()
        if not (0 < self.angular_radius < 90):
            raise ValueError(f"sun angular radius must be in (0, 90) degrees, got {self.angular_radius}")

    @property
    def cos_radius(self) -> float:
        return math.cos(math.radians(self.angular_radius))

    @property
    def solid_angle(self) -> float:
        return 2 * math.pi * (1 - self.cos_radius)

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        inside = dirs @ self.direction >= self.cos_radius
        return inside[:, None] * (self.irradiance / self.solid_angle)


@dataclass
class Environment:
    """Distant light L(x). Subclasses give the smooth part; `lights` are sharp disks added on
    top, which SH projection and prefiltering treat analytically."""
    lights: list = field(default_factory=list)
    name: str = "environment"

    def smooth_radiance(self, dirs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def radiance(self, dirs) -> np.ndarray:
        d = _as_dirs(dirs)
        out = self.smooth_radiance(d)
        for s in self.lights:
            out = out + s.radiance(d)
        return out

    def smooth_sh9(self) -> np.ndarray:
        """9 RGB SH coefficients of the smooth part (quadrature on 16384 Fibonacci points)."""
        d = fibonacci_sphere(16384)
        return (4 * math.pi / len(d)) * sh9_basis(d).T @ self.smooth_radiance(d)

    def sh9(self, rotation=None) -> np.ndarray:
        """SH projection (bands 0..2) of the environment rotated by `rotation` (3x3): (9, 3)."""
        R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        c = rotate_sh9(self._cached_sh9(), R)
        for s in self.lights:
            c = c + sh9_basis((R @ s.direction)[None])[0][:, None] * s.irradiance[None]
        return c

    def _cached_sh9(self) -> np.ndarray:
        if getattr(self, "_sh9_cache", None) is None:
            self._sh9_cache = self.smooth_sh9()
        return self._sh9_cache


def rotate_sh9(coeffs: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Coefficients of L(R^-1 x) from those of L(x): bands 0..2 rotate among themselves, so the
    9x9 matrix follows from fitting the basis on a few directions (exact, not approximate)."""
    if np.allclose(R, np.eye(3)):
        return np.array(coeffs, dtype=np.float64)
    d = fibonacci_sphere(64)
    A = sh9_basis(d)
    B = sh9_basis(d @ R.T)  # Y(R d)
    # f(x) = sum c_i Y_i(R^-1 x) = sum c'_i Y_i(x): at x = R d, Y(d) c = Y(R d) c'
    M, *_ = np.linalg.lstsq(B, A, rcond=None)
    return M @ coeffs


def _as_dirs(dirs) -> np.ndarray:
    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions must have shape (M, 3), got {d.shape}")
    return d


@dataclass
class ConstantEnv(Environment):
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    name: str = "constant"

    def __post_init__(self):
        self.color = np.broadcast_to(np.asarray(self.color, dtype=np.float64), (3,)).copy()
        if not np.isfinite(self.color).all() or (self.color < 0).any():
            raise ValueError(f"constant environment color must be finite and >= 0, got {self.color}")

    def smooth_radiance(self, dirs):
        return np.broadcast_to(self.color, (len(dirs), 3)).copy()

    def smooth_sh9(self):
        c = np.zeros((9, 3))
        c[0] = self.color * 4 * math.pi * _SH_C[0]
        return c


@dataclass
class SHEnv(Environment):
    """A spherical-harmonic light probe: 9 RGB coefficients of L (bands 0..2)."""
    coeffs: np.ndarray = field(default_factory=lambda: np.zeros((9, 3)))
    name: str = "sh-probe"

    def __post_init__(self):
        c = np.asarray(self.coeffs, dtype=np.float64)
        if c.shape != (9, 3) or not np.isfinite(c).all():
            raise ValueError(f"an SH probe needs finite (9, 3) coefficients, got shape {c.shape}")
        self.coeffs = c

    def smooth_radiance(self, dirs):
        return np.maximum(sh9_basis(dirs) @ self.coeffs, 0.0)

    def smooth_sh9(self):
        return self.coeffs.copy()


def dir_to_equirect(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) in [0, 1): u = longitude from -Z towards +X, v = 0 at the zenith (+Y)."""
    u = (np.arctan2(d[:, 0], -d[:, 2]) / (2 * math.pi)) % 1.0
    v = np.arccos(np.clip(d[:, 1], -1, 1)) / math.pi
    return u, v


def equirect_dirs(width: int, height: int) -> np.ndarray:
    """Directions of the pixel centres of a width x height equirectangular map, (H, W, 3)."""
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    phi, theta = np.meshgrid(u * 2 * math.pi, v * math.pi)
    st = np.sin(theta)
    return np.stack([st * np.sin(phi), np.cos(theta), -st * np.cos(phi)], axis=-1)


@dataclass
class EquirectEnv(Environment):
    """An equirectangular (latitude-longitude) HDR map, linear RGB, (H, W, 3) float32."""
    image: np.ndarray = None
    name: str = "hdr"

    def __post_init__(self):
        img = np.asarray(self.image, dtype=np.float32)
        if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 2 or img.shape[1] < 2:
            raise ValueError(f"an equirectangular map must be (H, W, 3), got {img.shape}")
        if not np.isfinite(img).all():
            raise ValueError(f"{self.name}: the map holds NaN or infinite pixels")
        self.image = np.maximum(img, 0.0)
        self._levels = {}

    def level(self, max_width: int) -> np.ndarray:
        """The map area-averaged down to at most max_width columns (energy preserving)."""
        h, w, _ = self.image.shape
        if w <= max_width:
            return self.image
        if max_width not in self._levels:
            import cv2

            nw = max(4, int(max_width))
            self._levels[max_width] = cv2.resize(self.image, (nw, max(2, nw // 2)), interpolation=cv2.INTER_AREA)
        return self._levels[max_width]

    def lookup(self, dirs: np.ndarray, img: np.ndarray) -> np.ndarray:
        h, w, _ = img.shape
        u, v = dir_to_equirect(dirs)
        x = u * w - 0.5
        y = np.clip(v * h - 0.5, 0, h - 1)
        x0 = np.floor(x).astype(np.int64)
        y0 = np.floor(y).astype(np.int64)
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        x0 %= w
        x1 = (x0 + 1) % w
        y1 = np.minimum(y0 + 1, h - 1)
        top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
        bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
        return (top * (1 - fy) + bot * fy).astype(np.float64)

    def smooth_radiance(self, dirs):
        return self.lookup(dirs, self.image)

    def smooth_sh9(self):
        img = self.level(128).astype(np.float64)
        h, w, _ = img.shape
        d = equirect_dirs(w, h).reshape(-1, 3)
        theta = (np.arange(h) + 0.5) / h * math.pi
        dw = np.repeat(np.sin(theta) * (math.pi / h) * (2 * math.pi / w), w)
        return (sh9_basis(d) * dw[:, None]).T @ img.reshape(-1, 3)


def load_hdr(path, name: str | None = None) -> EquirectEnv:
    """Read an equirectangular .hdr (Radiance RGBE) or .exr map with OpenCV."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"environment map not found: {p}")
    suffix = p.suffix.lower()
    if suffix not in (".hdr", ".exr", ".pic"):
        raise ValueError(f"environment map {p}: expected a .hdr or .exr file")
    if suffix == ".exr":
        os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
    import cv2

    img = cv2.imread(str(p), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
    if img is None and suffix == ".exr":
        try:
            import imageio.v3 as iio

            img = np.asarray(iio.imread(str(p)))[..., :3][..., ::-1]
        except Exception as e:
            raise ValueError(f"cannot read environment map {p}: {e}") from None
    if img is None:
        raise ValueError(f"cannot read environment map {p} (not a valid {suffix} file?)")
    rgb = np.ascontiguousarray(img[..., ::-1], dtype=np.float32)
    return EquirectEnv(image=rgb, name=name or p.stem)


# --- Preetham, Shirley & Smits 1999: "A practical analytic model for daylight" ---------------

def _perez(theta, gamma, A, B, C, D, E):
    return (1 + A * np.exp(B / np.maximum(np.cos(theta), 1e-3))) * (1 + C * np.exp(D * gamma) + E * np.cos(gamma) ** 2)


_XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])


@dataclass
class SkyEnv(Environment):
    """Preetham's clear sky (turbidity T) for a sun at `elevation`/`azimuth` degrees (azimuth
    from -Z towards +X), with a sun disk; below the horizon a dim ground colour. Scaled so that
    a horizontal white surface receives irradiance `intensity * pi` (sun + sky), i.e. leaves
    radiance `intensity`; the sun delivers `sun_ratio` times the sky's share."""
    elevation: float = 35.0
    azimuth: float = 140.0  # degrees from -Z (the default camera's view direction) towards +X
    turbidity: float = 2.5
    sun_ratio: float = 3.5
    intensity: float = 1.0
    ground: tuple = (0.25, 0.22, 0.2)
    name: str = "sky"

    def __post_init__(self):
        if not (1.5 <= self.turbidity <= 10):
            raise ValueError(f"sky turbidity must be in [1.5, 10], got {self.turbidity}")
        if not (0.5 <= self.elevation <= 90):
            raise ValueError(f"sun elevation must be in [0.5, 90] degrees, got {self.elevation}")
        e, a = math.radians(self.elevation), math.radians(self.azimuth)
        self.sun_dir = np.array([math.cos(e) * math.sin(a), math.sin(e), -math.cos(e) * math.cos(a)])
        self._scale = 1.0
        sky_e = self._horizontal_irradiance()  # the upper hemisphere only: the ground does not enter
        # Sun colour: Rayleigh-like extinction along the air mass reddens a low sun.
        airmass = 1.0 / (math.sin(e) + 0.15 * (e * 180 / math.pi + 3.885) ** -1.253)
        tau = np.array([0.07, 0.12, 0.24]) * (self.turbidity / 2.5) ** 0.5
        color = np.exp(-tau * airmass)
        color /= color.max()
        sun_e_normal = self.sun_ratio * sky_e / (color.mean() * math.sin(e))
        total = sky_e + self.sun_ratio * sky_e
        self._scale = self.intensity * math.pi / total
        self.lights = [SunLight(self.sun_dir, color * sun_e_normal * self._scale, 0.27)]
        self._sh9_cache = None

    def _horizontal_irradiance(self) -> float:
        d = fibonacci_sphere(8192)
        d = d[d[:, 1] > 0]
        return float(self._sky(d).mean(1) @ d[:, 1] * (4 * math.pi / 8192))

    def _sky(self, d: np.ndarray) -> np.ndarray:
        T = self.turbidity
        ts = math.pi / 2 - math.radians(self.elevation)
        up = np.maximum(d[:, 1], 0.0)
        theta = np.arccos(np.clip(up, 0, 1))
        gamma = np.arccos(np.clip(d @ self.sun_dir, -1, 1))
        chi = (4 / 9 - T / 120) * (math.pi - 2 * ts)
        Yz = (4.0453 * T - 4.9710) * math.tan(chi) - 0.2155 * T + 2.4192
        t3 = np.array([ts ** 3, ts ** 2, ts, 1.0])
        tt = np.array([T * T, T, 1.0])
        xz = tt @ np.array([[0.00166, -0.00375, 0.00209, 0], [-0.02903, 0.06377, -0.03202, 0.00394],
                            [0.11693, -0.21196, 0.06052, 0.25886]]) @ t3
        yz = tt @ np.array([[0.00275, -0.00610, 0.00317, 0], [-0.04214, 0.08970, -0.04153, 0.00516],
                            [0.15346, -0.26756, 0.06670, 0.26688]]) @ t3
        cY = (0.1787 * T - 1.4630, -0.3554 * T + 0.4275, -0.0227 * T + 5.3251, 0.1206 * T - 2.5771, -0.0670 * T + 0.3703)
        cx = (-0.0193 * T - 0.2592, -0.0665 * T + 0.0008, -0.0004 * T + 0.2125, -0.0641 * T - 0.8989, -0.0033 * T + 0.0452)
        cy = (-0.0167 * T - 0.2608, -0.0950 * T + 0.0092, -0.0079 * T + 0.2102, -0.0441 * T - 1.6537, -0.0109 * T + 0.0529)

        def rel(c):
            return _perez(theta, gamma, *c) / _perez(0.0, ts, *c)

        Y = Yz * rel(cY) / 10.0  # kcd/m^2 -> ~unit scale; the overall scale is set afterwards
        x = xz * rel(cx)
        y = yz * rel(cy)
        X = x / y * Y
        Z = (1 - x - y) / y * Y
        rgb = np.maximum(np.stack([X, Y, Z], axis=1) @ _XYZ_TO_SRGB.T, 0.0)
        # Below the horizon: a Lambertian ground of albedo `ground` under this sun and sky, which
        # leaves radiance albedo * E / pi = albedo * intensity (before the final scale).
        g = np.asarray(self.ground) * self.intensity / self._scale
        w = np.clip(-d[:, 1] / 0.03, 0, 1)[:, None]
        return rgb * (1 - w) + g[None] * w

    def smooth_radiance(self, dirs):
        return self._sky(_as_dirs(dirs)) * self._scale


def sky_from_direction(sun_direction, **kw) -> SkyEnv:
    d = _unit(sun_direction)
    el = math.degrees(math.asin(np.clip(d[1], -1, 1)))
    az = math.degrees(math.atan2(d[0], -d[2]))
    return SkyEnv(elevation=max(el, 0.5), azimuth=az, **kw)


def parse_env(spec: str | None) -> Environment:
    """An environment from a CLI word: 'sky', 'constant', 'constant:R,G,B', 'white', or a path
    to a .hdr/.exr map."""
    if spec is None or spec == "sky":
        return SkyEnv()
    if spec in ("constant", "white"):
        return ConstantEnv()
    if spec.startswith("constant:"):
        try:
            vals = [float(s) for s in spec.split(":", 1)[1].split(",")]
        except ValueError:
            raise ValueError(f"--env {spec!r}: expected constant:R,G,B with numbers") from None
        if len(vals) not in (1, 3):
            raise ValueError(f"--env {spec!r}: expected one or three numbers")
        return ConstantEnv(color=np.array(vals if len(vals) == 3 else vals * 3))
    if spec.startswith("sky:"):
        try:
            e, a = (float(s) for s in spec.split(":", 1)[1].split(","))
        except ValueError:
            raise ValueError(f"--env {spec!r}: expected sky:ELEVATION,AZIMUTH in degrees") from None
        return SkyEnv(elevation=e, azimuth=a)
    p = Path(spec)
    if p.suffix.lower() in (".hdr", ".exr", ".pic"):
        return load_hdr(p)
    raise ValueError(f"--env {spec!r}: expected sky, sky:ELEV,AZ, constant, constant:R,G,B or a .hdr/.exr file")


# --- sampling at the design nodes -----------------------------------------------------------

def _tangent_frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.where(np.abs(points[:, 1:2]) < 0.9, np.array([[0.0, 1.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]))
    t = np.cross(helper, points)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(points, t)
    return t, b


class NodeSampler:
    """Prefiltered L_k at fixed nodes for any rotation; holds the per-node sub-sample pattern so
    each frame costs N * M smooth lookups plus an analytic term per sharp light."""

    RINGS = ((0.0, 1), (0.6, 6), (1.2, 10), (1.8, 14), (2.4, 18), (3.0, 22))

    def __init__(self, points: np.ndarray, width: float = PREFILTER_WIDTH, sigma: float | None = None):
        self.points = np.asarray(points, dtype=np.float64)
        n = len(self.points)
        # `sigma` overrides the width that N sets: evaluating the same prefiltered L elsewhere
        self.sigma = sigma if sigma is not None else width * math.sqrt(4 * math.pi / n)
        self.kappa = 1.0 / self.sigma ** 2
        t, b = _tangent_frames(self.points)
        offs, wts = [], []
        for j, (r, m) in enumerate(self.RINGS):
            ang = self.sigma * r
            for i in range(m):
                phi = 2 * math.pi * (i + 0.5 * (j % 2)) / m
                offs.append((ang, phi))
                # ring weight: Gaussian value times the ring's share of area (ang * spacing)
                area = math.pi * 0.3 ** 2 if r == 0 else 2 * math.pi * r * 0.6 / m
                wts.append(math.exp(-0.5 * r * r) * area)
        w = np.array(wts)
        self.sub_weights = w / w.sum()
        ang = np.array([o[0] for o in offs])
        phi = np.array([o[1] for o in offs])
        dirs = (np.cos(ang)[None, :, None] * self.points[:, None, :]
                + (np.sin(ang) * np.cos(phi))[None, :, None] * t[:, None, :]
                + (np.sin(ang) * np.sin(phi))[None, :, None] * b[:, None, :])
        self.sub_dirs = dirs  # (N, M, 3)

    def vmf(self, cosines: np.ndarray) -> np.ndarray:
        """von Mises-Fisher density w.r.t. solid angle (integrates to 1 over the sphere)."""
        k = self.kappa
        return k / (2 * math.pi * (1 - math.exp(-2 * k))) * np.exp(k * (cosines - 1))

    def sample(self, env: Environment, rotation=None, prefilter: bool = True) -> np.ndarray:
        R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        if not prefilter:
            return env.radiance(self.points @ R).astype(np.float32)  # rows: R^-1 x_k = R^T x_k
        n, m, _ = self.sub_dirs.shape
        local = self.sub_dirs.reshape(-1, 3) @ R
        if isinstance(env, EquirectEnv):
            # bilinear texels no larger than the sub-sample spacing, area-averaged from the map
            width = int(2 * math.pi / (0.6 * self.sigma))
            vals = env.lookup(local, env.level(max(64, width)))
        else:
            vals = env.smooth_radiance(local)
        out = (vals.reshape(n, m, 3) * self.sub_weights[None, :, None]).sum(1)
        for s in env.lights:
            cos = self.points @ (R @ s.direction)
            out += self.vmf(cos)[:, None] * s.irradiance[None]
        return out.astype(np.float32)


_SAMPLERS: dict = {}


def sample_at_nodes(env: Environment, points: np.ndarray, rotation=None, N: int | None = None,
                    prefilter: bool = True) -> np.ndarray:
    """L_k = (prefiltered L)(R^-1 x_k) at the N nodes `points`: (N, 3) float32. N defaults to
    len(points) and sets the kernel width."""
    pts = np.asarray(points, dtype=np.float64)
    if N is not None and N != len(pts):
        raise ValueError(f"sample_at_nodes: N = {N} but {len(pts)} points were given")
    key = (pts.shape, hash(pts.tobytes()))
    sampler = _SAMPLERS.get(key)
    if sampler is None:
        if len(_SAMPLERS) > 8:
            _SAMPLERS.clear()
        sampler = _SAMPLERS[key] = NodeSampler(pts)
    return sampler.sample(env, rotation, prefilter)
