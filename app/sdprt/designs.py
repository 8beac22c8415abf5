"""Point sets on the unit sphere: shipped spherical t-designs, and Fibonacci and random points to
compare them with.

Every point set is returned as (points, weights): float64 unit vectors (N, 3) and float64 weights
(N,) that sum to 1, so that sum_k w_k f(x_k) approximates the mean of f over the sphere (the
normalized measure of DESIGN.md).

The designs are R. S. Womersley's efficient spherical designs (see designs/README.md), packed by
tools/pack_designs.py into designs/womersley.npz."""

from __future__ import annotations

import io
import math
import threading
from functools import lru_cache
from pathlib import Path

import numpy as np

from .resources import resource_path

DATA_FILE = "womersley.npz"
KINDS = ("design", "fibonacci", "random")

# Tolerance for "unit vector" in files given by the user: the shared tables are exact to ~1e-16, but
# files written with fewer digits (e.g. %.8f) must still load.
UNIT_TOL = 1e-6

_lock = threading.Lock()
_archive = None


def _npz():
    """The packed designs, read once; each array is decompressed only when first asked for.
    The archive is read from bytes in memory, not from an open file, so that forked worker
    processes do not share (and race on) one file offset."""
    global _archive
    with _lock:
        if _archive is None:
            _archive = np.load(io.BytesIO(resource_path("designs", DATA_FILE).read_bytes()))
        return _archive


@lru_cache(maxsize=1)
def _index() -> dict[int, int]:
    return {int(t): int(n) for t, n in _npz()["index"]}


@lru_cache(maxsize=None)
def _design(t: int) -> np.ndarray:
    pts = np.ascontiguousarray(_npz()[f"t{t}"], dtype=np.float64)
    pts.setflags(write=False)
    return pts


def available() -> list[tuple[int, int]]:
    """The shipped designs as (t, N), by increasing t."""
    return sorted(_index().items())


def _check_t(t) -> int:
    if isinstance(t, bool) or not isinstance(t, (int, np.integer)):
        raise ValueError(f"design strength t must be an integer, got {t!r}")
    t = int(t)
    idx = _index()
    if t not in idx:
        raise ValueError(f"no shipped spherical design for t = {t}; shipped: t = {min(idx)}..{max(idx)}")
    return t


def load(t: int) -> tuple[np.ndarray, np.ndarray]:
    """Womersley's efficient spherical t-design: (points (N, 3), equal weights 1/N)."""
    pts = _design(_check_t(t)).copy()
    return pts, _equal(len(pts))


def design_for_n(n: int) -> int:
    """The smallest shipped t whose design has at least n points."""
    n = _check_n(n)
    for t, size in available():
        if size >= n:
            return t
    t_max, n_max = available()[-1]
    raise ValueError(f"no shipped design has {n} points or more (the largest, t = {t_max}, has {n_max})")


def _equal(n: int) -> np.ndarray:
    return np.full(n, 1.0 / n)


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"number of points must be a positive integer, got {n!r}")
    return int(n)


def fibonacci(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Spherical Fibonacci points: n equal-area latitude bands, longitudes advancing by the golden
    angle (the midpoint rule in z, so no point sits on a pole)."""
    n = _check_n(n)
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * (math.pi * (3.0 - math.sqrt(5.0)))
    pts = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    return pts, _equal(n)


def random(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n independent uniform points on the sphere (normalized Gaussians), reproducible by seed."""
    n = _check_n(n)
    g = np.random.default_rng(seed).standard_normal((n, 3))
    nrm = np.linalg.norm(g, axis=1)
    # A Gaussian vector of norm 0 has probability zero, but a seed must never give a NaN point.
    while np.any(nrm < 1e-12):
        bad = nrm < 1e-12
        g[bad] = np.random.default_rng([seed, int(bad.sum())]).standard_normal((int(bad.sum()), 3))
        nrm = np.linalg.norm(g, axis=1)
    return g / nrm[:, None], _equal(n)


def point_set(kind: str, t: int | None = None, n: int | None = None, seed: int = 0):
    """A point set by name. kind "design" takes t (or the smallest design with >= n points);
    "fibonacci" and "random" take n, which defaults to the N of the t-design so that the kinds
    compare at equal N."""
    if kind == "design":
        if t is None:
            if n is None:
                raise ValueError("point_set('design') needs t or n")
            t = design_for_n(n)
        return load(t)
    if kind in ("fibonacci", "random"):
        if n is None:
            if t is None:
                raise ValueError(f"point_set({kind!r}) needs n, or t to match the t-design's N")
            n = _index()[_check_t(t)]
        return fibonacci(n) if kind == "fibonacci" else random(n, seed)
    raise ValueError(f"unknown point-set kind {kind!r}; expected one of {KINDS}")


def from_file(path) -> tuple[np.ndarray, np.ndarray]:
    """Points from a text file of "x y z" rows (the format of the shared tables), equal weights.
    Blank lines and lines starting with '#' are skipped."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"point file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"point file {path} is unreadable: {e}") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        fields = s.replace(",", " ").split()
        if len(fields) != 3:
            raise ValueError(f"{path}, line {lineno}: expected 3 columns (x y z), found {len(fields)}")
        try:
            v = [float(f) for f in fields]
        except ValueError:
            raise ValueError(f"{path}, line {lineno}: not a number in {s!r}") from None
        if not all(math.isfinite(c) for c in v):
            raise ValueError(f"{path}, line {lineno}: NaN or infinite coordinate in {s!r}")
        norm = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        if abs(norm - 1.0) > UNIT_TOL:
            raise ValueError(f"{path}, line {lineno}: not a unit vector (norm {norm:.9g})")
        rows.append(v)
    if not rows:
        raise ValueError(f"point file {path} is empty: no x y z rows")
    pts = np.asarray(rows, dtype=np.float64)
    return pts, _equal(len(pts))


def random_rotation(seed: int = 0) -> np.ndarray:
    """A uniformly distributed (Haar) rotation matrix, reproducible by seed."""
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))  # makes the QR factor unique, hence Haar-distributed
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def rotate(points, R) -> np.ndarray:
    """Points rotated by the 3x3 rotation matrix R (x -> R x)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"rotation must be a finite 3x3 matrix, got shape {R.shape}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise ValueError("rotation matrix is not a proper rotation (R R^T != I or det R < 0)")
    return _as_points(points) @ R.T


def _as_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"points must be a non-empty (N, 3) array, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points contain NaN or infinite coordinates")
    return pts


def residual(points, t: int, weights=None) -> float:
    """Sloan-Womersley residual A_{N,t} = sum_ij w_i w_j sum_{l=1..t} (2l+1) P_l(x_i . x_j).

    It is >= 0 and is 0 exactly when the cubature integrates every spherical polynomial of degree
    <= t exactly (for equal weights 1/N: when the points are a spherical t-design). Weights
    default to 1/N and must sum to 1. See residuals() for how it is computed."""
    return float(residuals(points, t, weights)[t])


def residuals(points, t_max: int, weights=None) -> np.ndarray:
    """A_{N,t} for every t = 0..t_max at the cost of one: element t of the returned array.

    By the addition theorem, (2l+1) P_l(x . y) = 4 pi sum_m Y_lm(x) conj(Y_lm(y)) for the
    orthonormal spherical harmonics, so the degree-l term of the double sum over the Gram matrix is
    4 pi sum_m |S_lm|^2 with the cubature's moments S_lm = sum_i w_i Y_lm(x_i): O(N t^2) work and
    O(N) memory, where the Gram matrix takes O(N^2 t) (t = 125: 0.6 s against ~9 s here). Each
    degree's term is a sum of squares, so the running values never decrease and a design's
    residual is its moments' rounding (~1e-28), not the Gram sum's cancellation (~1e-13). The
    harmonics come from the normalized associated Legendre recurrence in l for each order m,
    started from c_m (x + i y)^m (the sin^m of the pole's term times e^{i m phi}, with no division
    by the distance to the axis); tests/test_designs.py checks them against numpy's Legendre series
    over the whole Gram matrix."""
    pts = _as_points(points)
    if isinstance(t_max, bool) or not isinstance(t_max, (int, np.integer)) or t_max < 0:
        raise ValueError(f"t must be a non-negative integer, got {t_max!r}")
    t_max = int(t_max)
    n = len(pts)
    w = _check_weights(weights, n)
    if t_max == 0:
        return np.zeros(1)
    norms = np.linalg.norm(pts, axis=1)
    off = np.abs(norms - 1.0) > UNIT_TOL
    if np.any(off):
        k = int(np.argmax(off))
        raise ValueError(f"points must be unit vectors: point {k} has norm {norms[k]:.9g}")
    # the harmonics are the unit sphere's: points within UNIT_TOL of it are put on it to rounding
    pts = pts / norms[:, None]
    z = pts[:, 2].copy()
    # the real and imaginary parts as two rows: the recurrence's coefficients are real
    xy = np.stack([pts[:, 0], pts[:, 1]])
    # power[l] = sum_m |S_lm|^2 over m = -l..l (the orders -m and m have the same modulus)
    power = np.zeros(t_max + 1)
    pole = np.zeros((2, n))
    pole[0] = 1.0 / math.sqrt(4.0 * math.pi)  # Y_mm e^{i m phi} at m = 0
    prev, cur = np.empty_like(pole), np.empty_like(pole)
    for m in range(t_max + 1):
        if m > 0:  # pole *= (x + i y) sqrt((2m + 1) / 2m)
            c = math.sqrt((2.0 * m + 1.0) / (2.0 * m))
            re = (pole[0] * xy[0] - pole[1] * xy[1]) * c
            pole[1] = (pole[0] * xy[1] + pole[1] * xy[0]) * c
            pole[0] = re
        twice = 1.0 if m == 0 else 2.0
        s_m = pole @ w
        power[m] += twice * (s_m @ s_m)
        if m == t_max:
            break
        prev[:] = pole
        np.multiply(pole, z, out=cur)
        cur *= math.sqrt(2.0 * m + 3.0)  # degree m + 1
        s_m = cur @ w
        power[m + 1] += twice * (s_m @ s_m)
        for l in range(m + 2, t_max + 1):
            a = math.sqrt((4.0 * l * l - 1.0) / (l * l - m * m))
            b = math.sqrt(((l - 1.0) ** 2 - m * m) / (4.0 * (l - 1.0) ** 2 - 1.0))
            # prev <- a (z cur - b prev), the degree l; then the two swap names
            prev *= -b
            prev += z * cur
            prev *= a
            prev, cur = cur, prev
            s_m = cur @ w
            power[l] += twice * (s_m @ s_m)
    terms = 4.0 * math.pi * power
    terms[0] = 0.0
    return np.cumsum(terms)


def _check_weights(weights, n: int) -> np.ndarray:
    if weights is None:
        return _equal(n)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,):
        raise ValueError(f"weights must have shape ({n},), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("weights contain NaN or infinite values")
    if abs(w.sum() - 1.0) > 1e-9:
        raise ValueError(f"weights must sum to 1 (they sum to {w.sum():.12g})")
    return w
