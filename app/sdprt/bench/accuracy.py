"""Run time against error for the point-set families: AO against the Embree t = 125 reference,
and SDPRT diffuse radiance under a band-limited and a sharp environment against the same formula
at t = 125 (visibility by sdprt cpu at t = 125).

The radiance study uses the unfiltered light L(x_k): prefiltering is a rendering choice (it trades
bias for stability), and would blur the very convergence this measures."""

from __future__ import annotations

import math

import numpy as np

from .. import designs, lighting
from ..error_estimate import estimate_ao_error
from ..visibility import BakeResult, trace_cpu, unpack_bits

FAMILIES = ("design", "fibonacci", "random")


def smooth_environment(seed: int = 1) -> lighting.SHEnv:
    """A positive light of spherical-harmonic bands 0..2 (band-limited: no clamping anywhere)."""
    rng = np.random.default_rng(seed)
    c = np.zeros((9, 3))
    c[0] = 3.0
    c[1:] = rng.uniform(-0.08, 0.08, size=(8, 3))
    env = lighting.SHEnv(coeffs=c, name="sh-band2")
    probe = lighting.fibonacci_sphere(20000)
    assert (lighting.sh9_basis(probe) @ c).min() > 0  # so SHEnv's max(., 0) never acts
    return env


def sharp_environment() -> lighting.Environment:
    """Preetham's sky whose sun is widened to a 10-degree cap of the same irradiance: a
    discontinuous light that the t = 125 reference (node spacing ~2.3 degrees) still resolves."""
    sky = lighting.SkyEnv(elevation=35.0, azimuth=140.0)
    sun = sky.lights[0]
    sky.lights = [lighting.SunLight(sun.direction, sun.irradiance, 10.0)]
    sky.name = "sky+10deg-cap"
    return sky


def luminance_at(env, points) -> np.ndarray:
    return env.radiance(points).mean(axis=1)


def light_mean_exact(env) -> float:
    """The mean of L over the sphere (normalized measure): closed form for the SH light, a
    2^20-point Fibonacci sum for the smooth sky plus the cap in closed form."""
    if isinstance(env, lighting.SHEnv):
        return float(env.coeffs[0].mean() * 0.282095)
    d = lighting.fibonacci_sphere(1 << 20)
    smooth = float(env.smooth_radiance(d).mean())
    return smooth + sum(float(s.irradiance.mean()) / (4 * math.pi) for s in env.lights)


def radiance(normals, bits, points, weights, L, chunk: int = 4096) -> np.ndarray:
    """B_p = 4 sum_k w_k L_k V_p(x_k) (n_p . x_k)_+ (luminance, per vertex, float64)."""
    out = np.empty(len(normals))
    wl = weights * L
    for a in range(0, len(normals), chunk):
        b = min(a + chunk, len(normals))
        cos = np.maximum(normals[a:b] @ points.T, 0.0)
        vis = unpack_bits(bits[a:b], len(points))
        out[a:b] = 4.0 * (np.where(vis, cos, 0.0) @ wl)
    return out


def point_sets(ts, seeds):
    """(family, t or None, seed or None, points, weights), the three families at each design's N."""
    for t in ts:
        x, w = designs.load(t)
        n = len(x)
        yield "design", t, None, x, w
        fx, fw = designs.fibonacci(n)
        yield "fibonacci", t, None, fx, fw
        for s in seeds:
            rx, rw = designs.random(n, seed=s)
            yield "random", t, s, rx, rw


def run_mesh(mesh, ref_ao, ts, seeds, with_radiance: bool, log=print) -> dict:
    """Rows for one mesh: one per point set, with time, AO error and (optionally) radiance error."""
    envs = {"smooth": smooth_environment(), "sharp": sharp_environment()}
    out = {"mesh": mesh.name, "vertices": mesh.n_vertices, "faces": mesh.n_faces, "rows": []}
    ref_rad = {}
    if with_radiance:
        x, w = designs.load(125)
        log(f"  {mesh.name}: reference visibility at t = 125 (N = {len(x)}) by sdprt cpu")
        bits, st = trace_cpu(mesh.vertices, mesh.faces, mesh.normals, x, progress=False)
        out["reference_seconds"] = st["seconds_build"] + st["seconds_trace"]
        for key, env in envs.items():
            ref_rad[key] = radiance(mesh.normals, bits, x, w, luminance_at(env, x))
        del bits
        exact_mean = {k: light_mean_exact(e) for k, e in envs.items()}
        exact_irr = lighting.sh9_irradiance(envs["smooth"].coeffs, mesh.normals).mean(1) / math.pi
    for family, t, seed, x, w in point_sets(ts, seeds):
        bits, st = trace_cpu(mesh.vertices, mesh.faces, mesh.normals, x, progress=False)
        res = BakeResult(bits, x, w, mesh.normals, "cpu")
        row = {"family": family, "t": t, "seed": seed, "N": len(x),
               "seconds": st["seconds_build"] + st["seconds_trace"], "rays_traced": st["rays_traced"]}
        if ref_ao is not None:
            err = res.ao_normalized() - ref_ao["ao_normalized"]
            row.update(ao_rmse=float(np.sqrt(np.mean(err ** 2))), ao_max=float(np.abs(err).max()))
            if family == "design":  # what a user gets without a reference: the same design turned
                row["ao_rmse_estimate"] = estimate_ao_error(mesh.vertices, mesh.faces, res, progress=False).rmse
        if with_radiance:
            for key, env in envs.items():
                L = luminance_at(env, x)
                b = radiance(mesh.normals, bits, x, w, L)
                e = b - ref_rad[key]
                scale = float(ref_rad[key].mean())
                row[f"rad_{key}_rmse"] = float(np.sqrt(np.mean(e ** 2)) / scale)
                row[f"rad_{key}_max"] = float(np.abs(e).max() / scale)
                row[f"light_{key}_err"] = float(abs(w @ L - exact_mean[key]) / exact_mean[key])
            # unshadowed diffuse under the band-2 light against its closed form (Ramamoorthi-Hanrahan):
            # the clamped cosine is not band-limited, so no family is exact here
            Ls = luminance_at(envs["smooth"], x)
            unsh = 4.0 * (np.maximum(mesh.normals @ x.T, 0.0) @ (w * Ls))
            row["unshadowed_smooth_rmse"] = float(np.sqrt(np.mean((unsh - exact_irr) ** 2)) / exact_irr.mean())
        out["rows"].append(row)
        log(f"  {mesh.name} {family:9s} t={t:<3} N={len(x):<5} seed={'' if seed is None else seed!s:2} "
            f"{row['seconds']:.2f}s" + (f" ao_rmse={row['ao_rmse']:.4f}" if "ao_rmse" in row else ""))
    return out


def summarize(mesh_result: dict, metric: str) -> dict:
    """Per family: mean over seeds at each N, and the fitted log-log slope against N."""
    by = {}
    for r in mesh_result["rows"]:
        if metric not in r:
            continue
        by.setdefault(r["family"], {}).setdefault(r["N"], []).append((r[metric], r["seconds"]))
    out = {}
    from .common import loglog_slope

    for fam, d in by.items():
        ns = sorted(d)
        err = [float(np.mean([e for e, _ in d[n]])) for n in ns]
        sec = [float(np.mean([s for _, s in d[n]])) for n in ns]
        out[fam] = {"N": ns, "error": err, "seconds": sec, "slope_vs_N": loglog_slope(ns, err),
                    "slope_vs_time": loglog_slope(sec, err)}
    return out
