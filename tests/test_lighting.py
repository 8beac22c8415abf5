"""Environments: SH projection and irradiance, the sky's scale, HDR maps, prefiltered node samples
that keep a sun's energy under rotation."""

import math

import numpy as np
import pytest

from sdprt import designs, lighting


def test_constant_irradiance_is_pi_times_radiance():
    env = lighting.ConstantEnv(color=[0.5, 1.0, 2.0])
    n = lighting.fibonacci_sphere(20)
    E = lighting.sh9_irradiance(env.sh9(), n)
    assert np.allclose(E, math.pi * np.array([0.5, 1.0, 2.0]), rtol=1e-4)


def test_sh_irradiance_matches_numerical_integral_for_a_smooth_env():
    coeffs = np.zeros((9, 3))
    coeffs[0] = 2.0
    coeffs[2] = [0.5, 0.2, -0.3]
    coeffs[7] = [0.1, 0.3, 0.2]
    env = lighting.SHEnv(coeffs=coeffs)  # nonnegative everywhere for these coefficients
    d = lighting.fibonacci_sphere(100000)
    assert (lighting.sh9_basis(d) @ coeffs).min() > 0
    n = np.array([[0, 1, 0], [0.6, 0, 0.8], [0, 0, -1.0]])
    brute = (np.maximum(n @ d.T, 0) @ env.radiance(d)) * 4 * math.pi / len(d)
    assert np.allclose(lighting.sh9_irradiance(env.sh9(), n), brute, rtol=2e-3)


def test_sh_rotation_matches_rotating_the_environment():
    env = lighting.SkyEnv(elevation=30, azimuth=10)
    R = lighting.rotation_matrix(50, 20)
    d = lighting.fibonacci_sphere(30000)
    brute = (4 * math.pi / len(d)) * lighting.sh9_basis(d).T @ env.smooth_radiance(d @ R)  # L(R^-1 x)
    brute += lighting.sh9_basis((R @ env.lights[0].direction)[None])[0][:, None] * env.lights[0].irradiance
    assert np.allclose(env.sh9(R), brute, atol=2e-3 * np.abs(brute).max())


def test_sky_is_scaled_to_its_intensity_and_the_sun_is_brightest():
    env = lighting.SkyEnv(elevation=40, intensity=2.0)
    d = lighting.fibonacci_sphere(100000)
    up = d[:, 1] > 0
    sky = (env.smooth_radiance(d[up]) * d[up, 1:2]).sum(0) * 4 * math.pi / len(d)
    sun = env.lights[0].irradiance * env.sun_dir[1]
    assert abs((sky + sun).mean() - 2.0 * math.pi) < 0.05 * 2.0 * math.pi
    L = env.radiance(np.vstack([env.sun_dir, d]))
    assert L[0].sum() > 100 * L[1:].sum(1).max()
    assert (env.smooth_radiance(d) >= 0).all()


def test_vmf_kernel_integrates_to_one():
    s = lighting.NodeSampler(designs.load(21)[0])
    d = lighting.fibonacci_sphere(200000)
    assert abs(s.vmf(d[:, 1]).sum() * 4 * math.pi / len(d) - 1.0) < 1e-3


@pytest.mark.parametrize("t", [9, 21])
def test_prefiltered_sun_keeps_its_energy_at_every_rotation(t):
    pts, w = designs.load(t)
    sun = lighting.SunLight([0.2, 0.9, 0.1], [3.0, 3.0, 3.0])
    env = lighting.ConstantEnv(color=np.zeros(3), lights=[sun])
    totals, raw = [], []
    for deg in range(0, 180, 1):
        R = lighting.rotation_matrix(deg, 0.7 * deg)
        totals.append((lighting.sample_at_nodes(env, pts, R)[:, 0] * w).sum() * 4 * math.pi)
        raw.append((lighting.sample_at_nodes(env, pts, R, prefilter=False)[:, 0] * w).sum() * 4 * math.pi)
    totals = np.array(totals)
    assert np.abs(totals - 3.0).max() < 0.03 * 3.0  # the sum over the nodes sees the whole sun, always
    # point samples miss a 0.5-degree sun between the nodes, or catch it with huge weight
    assert np.abs(np.array(raw) - 3.0).max() > 0.5 * 3.0


def test_constant_env_samples_are_constant():
    pts, _ = designs.load(7)
    lk = lighting.sample_at_nodes(lighting.ConstantEnv(color=[1, 2, 3]), pts, lighting.rotation_matrix(33, 12))
    assert lk.dtype == np.float32 and lk.shape == (len(pts), 3)
    assert np.allclose(lk, [1, 2, 3], rtol=1e-5)


def test_hdr_file_round_trip_and_orientation(tmp_path):
    import cv2

    h, w = 64, 128
    img = np.full((h, w, 3), 0.1, dtype=np.float32)
    img[: h // 4] = [4.0, 2.0, 1.0]  # bright band around the zenith (+Y), in RGB
    path = tmp_path / "env.hdr"
    assert cv2.imwrite(str(path), img[..., ::-1].copy())
    env = lighting.load_hdr(path)
    up, down = env.radiance(np.array([[0, 1.0, 0], [0, -1.0, 0]]))
    assert np.allclose(up, [4, 2, 1], rtol=0.05) and np.allclose(down, 0.1, rtol=0.05)
    E = lighting.sh9_irradiance(env.sh9(), np.array([[0, 1.0, 0], [0, -1.0, 0]]))
    assert E[0, 0] > 3 * E[1, 0]


def test_bad_environment_inputs_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        lighting.load_hdr(tmp_path / "missing.hdr")
    bad = tmp_path / "bad.hdr"
    bad.write_bytes(b"not an image")
    with pytest.raises(ValueError, match="cannot read"):
        lighting.load_hdr(bad)
    with pytest.raises(ValueError, match="--env"):
        lighting.parse_env("moonlight")
    with pytest.raises(ValueError, match="turbidity"):
        lighting.SkyEnv(turbidity=50)
