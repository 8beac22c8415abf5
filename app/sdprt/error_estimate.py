"""How far a bake's AO is from the integral it stands for, estimated from the bake and one more.

A bake's AO is a cubature: A_p = 4 sum_k w_k V_p(x_k) (n_p . x_k)_+ over the N nodes. Its error
against the integral, e_p, comes from the parts of the integrand (visibility times the clamped
cosine) that the point set does not integrate exactly. Bake again with the same point set turned by
a random rotation R: the nodes fall elsewhere on those parts, and the two errors are nearly
independent with the same spread, so that

    A_p - A_p(R) = e_p - e_p(R),    mean_p (A_p - A_p(R))^2 ~ 2 mean_p e_p^2.

The RMSE over vertices is then estimated by RMS(A - A(R)) / sqrt(2), for any point set and without
a reference, at the price of one more bake of the same size. Checked against independent Embree
t = 125 references (tests/test_error_estimate.py, BENCHMARKS): 0.94-1.11 times the measured RMSE on
spot (N = 18 to 1862) and stanford-bunny (t = 9, 21), and within 5% at t = 21 on buddha-100k and on
procedural meshes the project was never tuned on.

For an exact backend (sweep, cpu, brute, cuda) this is the cubature's error alone. For gl-depth the
rasterization's own error is in both bakes and only the part that changes with the rotation shows.

AO only. The same estimate of SDPRT radiance holds under a smooth light, but under a sharp one (a
sun) the error is mostly the light's own cubature, one term shared by every vertex, and a single
rotation is a single sample of it (BENCHMARKS: spot, a 10-degree cap, 0.36 estimated against 0.086).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from . import designs

ROTATION_SEED = 1  # the second bake's rotation: fixed, so that the same bake gives the same estimate


@dataclass(frozen=True)
class AOErrorEstimate:
    """The estimate for one bake. `rmse`: of the normalized AO (an open vertex is exactly 1), the
    quantity the accuracy goals are stated in; `rmse_ao`: of the paper's unnormalized A_p.
    `per_vertex`: |A - A(R)| / sqrt(2) of the normalized AO, a one-sample measure of each vertex's
    error (its mean square is the estimate's; a single vertex's value is noisy)."""

    rmse: float
    rmse_ao: float
    per_vertex: np.ndarray
    rotation: np.ndarray
    rays_traced: int
    seconds: float

    def info(self) -> dict:
        """The facts for a JSON line."""
        return {"ao_normalized_rmse_estimate": self.rmse, "ao_rmse_estimate": self.rmse_ao,
                "error_estimate": "the same points under a random rotation (sdprt.error_estimate)",
                "rays_traced_error_estimate": self.rays_traced, "seconds_error_estimate": self.seconds}


def rotation(seed: int = ROTATION_SEED) -> np.ndarray:
    return designs.random_rotation(seed)


def from_pair(ao, ao_normalized, ao_rotated, ao_normalized_rotated, R, rays_traced: int = 0,
              seconds: float = 0.0) -> AOErrorEstimate:
    """The estimate from the AO of the two bakes (per vertex, in the same vertex order)."""
    a, b = np.asarray(ao_normalized, np.float64), np.asarray(ao_normalized_rotated, np.float64)
    u, v = np.asarray(ao, np.float64), np.asarray(ao_rotated, np.float64)
    if a.shape != b.shape or u.shape != v.shape or a.shape != u.shape or a.ndim != 1:
        raise ValueError(f"the two bakes' AO must be per-vertex arrays of one shape, got {a.shape}, {b.shape}, "
                         f"{u.shape}, {v.shape}")
    if len(a) == 0:
        raise ValueError("no vertices: an error estimate needs at least one")
    d = np.abs(a - b) / np.sqrt(2.0)
    rmse = float(np.sqrt(np.mean(d * d)))
    rmse_ao = float(np.sqrt(np.mean((u - v) ** 2) / 2.0))
    return AOErrorEstimate(rmse, rmse_ao, d, np.asarray(R, np.float64), int(rays_traced), float(seconds))


def estimate_ao_error(vertices, faces, result, seed: int = ROTATION_SEED, **bake_kwargs) -> AOErrorEstimate:
    """The AO error of `result` (a visibility.BakeResult of this mesh) from one more bake of the
    mesh with the result's points turned by a random rotation (`seed`), on the result's backend and
    max_distance (whatever bake_kwargs say of them). The other bake_kwargs go to visibility.bake
    (cell_size, threads, progress, gl_resolution)."""
    from . import visibility

    R = rotation(seed)
    opts = {**bake_kwargs, "backend": result.backend, "max_distance": result.max_distance}
    t0 = time.perf_counter()
    other = visibility.bake(vertices, faces, result.normals, designs.rotate(result.points, R), result.weights, **opts)
    seconds = time.perf_counter() - t0
    ao, aon = result.ao_both()
    ao_r, aon_r = other.ao_both()
    return from_pair(ao, aon, ao_r, aon_r, R, int(other.stats.get("rays_traced", 0)), seconds)


# The measured decay of the AO's error with the number of nodes of Womersley's designs: RMSE ~ N^-SLOPE
# (BENCHMARKS, "Run time against error": fitted slopes 0.75-0.77 on spot and the bunny, N = 18-1862).
SLOPE = 0.75


@dataclass(frozen=True)
class TargetBake:
    """What bake_to_target settled on: the bake, its estimate, the design's t, and each try's
    (t, N, estimated RMSE) in order."""

    result: object  # visibility.BakeResult
    estimate: AOErrorEstimate
    t: int
    tries: list
    met: bool  # the last estimate is at most the target (else the largest design was not enough)


def bake_to_target(vertices, faces, normals, target: float, t_start: int = 21, max_tries: int = 4,
                   **bake_kwargs) -> TargetBake:
    """Bake at the design whose estimated normalized-AO RMSE is at most `target`: bake at t_start,
    estimate, and while the estimate is over the target move to the design of
    N (estimate / target)^(1 / SLOPE) nodes and 10% more (at least one design up), at most
    max_tries bakes. The estimates decide, not the prediction: a try stops only where its own
    estimate meets the target. bake_kwargs go to visibility.bake (backend, max_distance, ...)."""
    from . import visibility

    target = float(target)
    if not (math.isfinite(target) and target > 0.0):
        raise ValueError(f"the target error must be a positive finite number, got {target!r}")
    if max_tries < 1:
        raise ValueError(f"max_tries must be at least 1, got {max_tries!r}")
    sizes = dict(designs.available())
    t_max = max(sizes)
    t = designs._check_t(t_start)
    if t not in sizes:
        raise ValueError(f"no shipped design has t = {t} (they run from {min(sizes)} to {t_max})")
    tries = []
    while True:
        x, w = designs.load(t)
        res = visibility.bake(vertices, faces, normals, x, w, **bake_kwargs)
        est = estimate_ao_error(vertices, faces, res, **bake_kwargs)
        tries.append((t, len(x), est.rmse))
        if est.rmse <= target:
            return TargetBake(res, est, t, tries, True)
        if t == t_max or len(tries) == max_tries:
            return TargetBake(res, est, t, tries, False)
        n_next = len(x) * (est.rmse / target) ** (1.0 / SLOPE) * 1.1
        t = max(t + 1, designs.design_for_n(int(n_next) + 1) if n_next < sizes[t_max] else t_max)
