"""sdprt.error_estimate: a bake's AO error from a second bake under a random rotation, checked
against independent references (Embree at t = 125, ../shared) and against cases with a known answer."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sdprt import designs, error_estimate, visibility
from sdprt.mesh import load_mesh


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


@pytest.mark.parametrize("t", [9, 15, 21])
def test_the_estimate_is_the_error_against_embrees_t125_reference(shared, t):
    """The estimate, made without a reference, against the RMSE the reference measures: within 15%
    for the normalized AO and for the paper's A_p. (Measured: within 1-8% at t = 9, 15, 21.)"""
    m = load_mesh(shared / "reference" / "spot.ply")
    ref = np.load(shared / "reference" / "spot.ao-t125.npz")
    x, w = designs.load(t)
    res = visibility.bake(m.vertices, m.faces, m.normals, x, w, progress=False)
    est = error_estimate.estimate_ao_error(m.vertices, m.faces, res, progress=False)
    ao, aon = res.ao_both()
    actual, actual_ao = _rms(aon - ref["ao_normalized"]), _rms(ao - ref["ao"])
    assert abs(est.rmse / actual - 1.0) < 0.15, (t, est.rmse, actual)
    assert abs(est.rmse_ao / actual_ao - 1.0) < 0.15, (t, est.rmse_ao, actual_ao)
    # the second bake is one of the same size, on the same backend
    assert abs(est.rays_traced / res.stats["rays_traced"] - 1.0) < 0.01
    assert est.per_vertex.shape == (len(m.vertices),) and (est.per_vertex >= 0).all()


def test_an_open_plane_has_no_normalized_error_but_its_cosine_cubature_has_a_little(t21):
    """On a plane every ray is open: the normalized AO is 1 exactly for any point set, so both bakes
    agree and the estimate is 0; the paper's A_p is the cubature of the clamped cosine alone, which
    no design integrates exactly: small and not zero."""
    g = np.linspace(-1.0, 1.0, 12)
    X, Y = np.meshgrid(g, g)
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    f = []
    for i in range(11):
        for j in range(11):
            a = i * 12 + j
            f += [[a, a + 1, a + 13], [a, a + 13, a + 12]]
    f = np.array(f, np.int32)
    n = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    x, w = t21
    res = visibility.bake(v, f, n, x, w, progress=False)
    est = error_estimate.estimate_ao_error(v, f, res, progress=False)
    assert est.rmse == 0.0 and not est.per_vertex.any()
    assert 0.0 < est.rmse_ao < 0.005


def test_the_estimate_is_reproducible_and_its_rotation_proper(t21):
    from sdprt.bench.unseen import torus_knot
    from sdprt.mesh import area_weighted_normals

    v, f = torus_knot(nu=90, nv=10)
    n = area_weighted_normals(v, f)
    x, w = t21
    res = visibility.bake(v, f, n, x, w, progress=False)
    a = error_estimate.estimate_ao_error(v, f, res, progress=False)
    b = error_estimate.estimate_ao_error(v, f, res, progress=False)
    c = error_estimate.estimate_ao_error(v, f, res, seed=7, progress=False)
    assert np.array_equal(a.per_vertex, b.per_vertex) and a.rmse == b.rmse
    R = a.rotation
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
    assert not np.allclose(R, np.eye(3))
    # another rotation: another sample of the same spread
    assert c.rmse != a.rmse and abs(c.rmse / a.rmse - 1.0) < 0.25


def test_mismatched_or_empty_inputs_are_refused():
    R = np.eye(3)
    with pytest.raises(ValueError, match="one shape"):
        error_estimate.from_pair(np.ones(3), np.ones(3), np.ones(4), np.ones(4), R)
    with pytest.raises(ValueError, match="no vertices"):
        error_estimate.from_pair(np.ones(0), np.ones(0), np.ones(0), np.ones(0), R)


def _bake(*args):
    p = subprocess.run([sys.executable, "-m", "sdprt", "bake", *args, "--no-progress"], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("what", ["mesh", "scene"])
def test_bake_cli_writes_the_estimate_and_its_per_vertex_measure(shared, tmp_path, what):
    inp = str(shared / "reference" / "spot.ply") if what == "mesh" else "default"
    out = tmp_path / "b.npz"
    info = _bake(inp, "--error-estimate", "--out", str(out))
    d = np.load(out)
    e = d["ao_normalized_error"]
    assert e.shape == d["ao_normalized"].shape == (info["vertices"],)
    assert info["ao_normalized_rmse_estimate"] == pytest.approx(_rms(e.astype(np.float64)), rel=1e-5)
    assert 0.001 < info["ao_normalized_rmse_estimate"] < 0.05
    assert info["rays_traced_error_estimate"] == pytest.approx(info["rays_traced"], rel=0.02)
    assert info["seconds_error_estimate"] > 0
    # without the flag: neither the array nor the fields
    plain = _bake(inp, "--out", str(tmp_path / "p.npz"))
    assert "ao_normalized_rmse_estimate" not in plain
    assert "ao_normalized_error" not in np.load(tmp_path / "p.npz").files
    assert np.array_equal(np.load(tmp_path / "p.npz")["bits"], d["bits"])


def test_bake_to_target_reaches_the_target_by_its_estimates_and_the_reference_agrees(shared):
    m = load_mesh(shared / "reference" / "spot.ply")
    ref = np.load(shared / "reference" / "spot.ao-t125.npz")
    tb = error_estimate.bake_to_target(m.vertices, m.faces, m.normals, 0.005, progress=False)
    assert tb.met and tb.t > 21 and tb.estimate.rmse <= 0.005
    assert [t for t, _, _ in tb.tries][0] == 21 and tb.tries[-1][0] == tb.t
    assert all(e > 0.005 for _, _, e in tb.tries[:-1])  # every earlier try missed it
    assert len(tb.result.points) == dict(designs.available())[tb.t]
    # the independent check: Embree's t = 125 says the AO is as close as the estimate said
    actual = _rms(tb.result.ao_normalized() - ref["ao_normalized"])
    assert actual <= 0.005 * 1.15, actual


def test_bake_to_target_stops_at_once_when_met_and_says_when_it_is_not(t21):
    from sdprt.bench.unseen import torus_knot
    from sdprt.mesh import area_weighted_normals

    v, f = torus_knot(nu=90, nv=10)
    n = area_weighted_normals(v, f)
    easy = error_estimate.bake_to_target(v, f, n, 0.5, progress=False)
    assert easy.met and easy.t == 21 and len(easy.tries) == 1
    hard = error_estimate.bake_to_target(v, f, n, 1e-6, max_tries=2, progress=False)
    assert not hard.met and len(hard.tries) == 2 and hard.tries[1][0] > hard.tries[0][0]
    assert hard.estimate.rmse == hard.tries[-1][2] > 1e-6
    for bad in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="target error"):
            error_estimate.bake_to_target(v, f, n, bad)
    with pytest.raises(ValueError, match="t = 200"):
        error_estimate.bake_to_target(v, f, n, 0.01, t_start=200)


def test_bake_cli_target_error(shared, tmp_path):
    spot = str(shared / "reference" / "spot.ply")
    info = _bake(spot, "--target-error", "0.006", "--out", str(tmp_path / "t.npz"))
    assert info["target_met"] and info["ao_normalized_rmse_estimate"] <= 0.006
    assert info["directions"] == dict(designs.available())[info["t"]] == len(np.load(tmp_path / "t.npz")["directions"])
    assert [r["t"] for r in info["target_tries"]][0] == 21
    for args in (("default", "--target-error", "0.01"), (spot, "--target-error", "0.01", "--points", spot)):
        p = subprocess.run([sys.executable, "-m", "sdprt", "bake", *args], capture_output=True, text=True, timeout=120)
        assert p.returncode != 0 and "--target-error" in p.stderr and "Traceback" not in p.stderr, p.stderr
