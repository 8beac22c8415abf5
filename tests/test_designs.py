"""sdprt.designs: the shipped spherical designs are designs, the comparison point sets are what
they claim, and malformed point files are refused with a message that names the problem."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.polynomial import legendre

from sdprt import designs

SHIPPED = designs.available()
# The source tables, beside the checkout (../shared); only some optional checks use them.
SHARED_TABLES = Path(__file__).resolve().parents[2] / "shared" / "designs" / "womersley"
PACKER = Path(__file__).resolve().parents[1] / "tools" / "pack_designs.py"


def _expected_n(t: int) -> int:
    # Womersley's sizes: (t+1)^2/2 for odd t = 3..15, ceil((t+1)^2/2) + 1 otherwise.
    if t % 2 == 1 and 3 <= t <= 15:
        return (t + 1) ** 2 // 2
    return math.ceil((t + 1) ** 2 / 2) + 1


def test_shipped_designs_are_t_1_to_125_with_womersley_sizes():
    assert [t for t, _ in SHIPPED] == list(range(1, 126))
    for t, n in SHIPPED:
        assert n == _expected_n(t), t


def test_load_21_has_243_unit_points_and_equal_weights():
    pts, w = designs.load(21)
    assert pts.shape == (243, 3) and pts.dtype == np.float64
    assert w.shape == (243,) and w.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 1.0, atol=1e-14)
    assert math.isclose(w.sum(), 1.0, abs_tol=1e-14)
    assert np.all(w == w[0])


def test_load_returns_a_private_copy():
    pts, _ = designs.load(4)
    pts[:] = 0.0
    again, _ = designs.load(4)
    np.testing.assert_allclose(np.linalg.norm(again, axis=1), 1.0, atol=1e-14)


@pytest.mark.parametrize("bad", [0, 126, -1, 2.5, "3", None, True])
def test_load_refuses_unshipped_t(bad):
    with pytest.raises(ValueError, match="t"):
        designs.load(bad)


def _design_params() -> list:
    # t > 60 costs ~15 s of CPU in all (N t^2 grows like t^4), t <= 60 about a second.
    return [pytest.param(t, marks=[pytest.mark.slow] if t > 60 else [], id=f"t{t}") for t, _ in SHIPPED]


@pytest.mark.parametrize("t", _design_params())
def test_every_shipped_design_is_a_t_design_and_no_better(t):
    pts, w = designs.load(t)
    a = designs.residuals(pts, t + 1, w)
    assert abs(a[t]) < 1e-12
    # Not a (t+1)-design: clearly positive. Where it is one (the octahedron, t = 2, is a
    # 3-design) the residual vanishes as well; nothing may sit in between.
    assert a[t + 1] > 1e-4 or abs(a[t + 1]) < 1e-12
    if t != 2:
        assert a[t + 1] > 1e-4


def test_octahedron_is_a_3_design_but_not_a_4_design():
    pts, _ = designs.load(2)
    assert abs(designs.residual(pts, 3)) < 1e-12
    assert designs.residual(pts, 4) > 0.1


def test_random_points_are_not_a_design():
    pts, w = designs.random(243, seed=1)
    a = designs.residual(pts, 2, w)
    # For independent uniform points E[A_t] = ((t+1)^2 - 1) / N = 8/243 here.
    assert a > 1e-3


@pytest.mark.parametrize("t", [3, 10, 21, 40])
def test_a_rotated_design_is_still_a_design(t):
    pts, w = designs.load(t)
    for seed in (0, 1, 2):
        R = designs.random_rotation(seed)
        moved = designs.rotate(pts, R)
        assert not np.allclose(moved, pts)
        assert abs(designs.residual(moved, t, w)) < 1e-12


def test_random_rotation_is_a_reproducible_proper_rotation():
    R = designs.random_rotation(7)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert math.isclose(np.linalg.det(R), 1.0, abs_tol=1e-14)
    np.testing.assert_array_equal(R, designs.random_rotation(7))
    assert not np.allclose(R, designs.random_rotation(8))


def test_rotate_refuses_a_non_rotation():
    pts, _ = designs.load(3)
    with pytest.raises(ValueError, match="rotation"):
        designs.rotate(pts, np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="rotation"):
        designs.rotate(pts, 2.0 * np.eye(3))
    with pytest.raises(ValueError, match="3x3"):
        designs.rotate(pts, np.eye(2))


def _double_factorial(n: int) -> int:
    return 1 if n <= 0 else n * _double_factorial(n - 2)


def _sphere_mean(a: int, b: int, c: int) -> float:
    """Exact mean of x^a y^b z^c over the unit sphere."""
    if a % 2 or b % 2 or c % 2:
        return 0.0
    num = _double_factorial(a - 1) * _double_factorial(b - 1) * _double_factorial(c - 1)
    return num / _double_factorial(a + b + c + 1)


def test_sphere_mean_formula_matches_known_values():
    assert _sphere_mean(2, 0, 0) == pytest.approx(1 / 3)
    assert _sphere_mean(4, 0, 0) == pytest.approx(1 / 5)
    assert _sphere_mean(2, 2, 0) == pytest.approx(1 / 15)
    assert _sphere_mean(2, 2, 2) == pytest.approx(1 / 105)
    assert _sphere_mean(1, 2, 0) == 0.0


@pytest.mark.parametrize("t", [1, 2, 3, 5, 8, 13, 21, 30])
def test_random_polynomials_of_degree_t_integrate_exactly(t):
    pts, w = designs.load(t)
    rng = np.random.default_rng(t)
    exps = [(a, b, d - a - b) for d in range(t + 1) for a in range(d + 1) for b in range(d - a + 1)]
    for _ in range(3):
        coef = rng.standard_normal(len(exps))
        values = sum(c * pts[:, 0] ** a * pts[:, 1] ** b * pts[:, 2] ** e for c, (a, b, e) in zip(coef, exps))
        exact = math.fsum(c * _sphere_mean(*e) for c, e in zip(coef, exps))
        assert abs(w @ values - exact) < 1e-12


def test_a_degree_t_plus_1_polynomial_is_not_integrated_exactly():
    # The 21-design is exact to degree 21 (above); the zonal P_22(x . c), of mean 0, is not.
    pts, w = designs.load(21)
    axes = designs.random(5, seed=0)[0]
    p22 = np.zeros(23)
    p22[22] = 1.0
    errors = [abs(w @ legendre.legval(pts @ c, p22)) for c in axes]
    assert max(errors) > 1e-3


def _near_the_poles():
    # the poles themselves and points within 1e-9 .. 1e-2 of them (where the harmonics' start,
    # (x + i y)^m, is nearly 0), with a ring of others
    r = np.concatenate([[0.0], 10.0 ** -np.arange(9.0, 1.0, -1.0)])
    phi = np.linspace(0.0, 2 * np.pi, len(r), endpoint=False)
    cap = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - r * r)], axis=1)
    ring, _ = designs.fibonacci(150)
    return np.concatenate([cap, cap * [1, -1, -1], ring])


def _residual_by_numpy(points, t, weights):
    """A_{N,t} from numpy's Legendre series on the full Gram matrix (small N only)."""
    g = np.clip(points @ points.T, -1.0, 1.0)
    c = np.array([0.0] + [2 * l + 1.0 for l in range(1, t + 1)])
    return float(weights @ legendre.legval(g, c) @ weights)


@pytest.mark.parametrize(
    "points,t",
    [
        (designs.load(7)[0], 7),
        (designs.load(7)[0], 9),
        (designs.random(300, seed=3)[0], 12),
        (designs.fibonacci(500)[0], 25),
        (designs.random(400, seed=4)[0], 126),  # the highest degree a shipped design is checked at
        (_near_the_poles(), 60),
    ],
)
def test_residual_agrees_with_numpy_legendre(points, t):
    n = len(points)
    equal = np.full(n, 1.0 / n)
    rng = np.random.default_rng(n)
    unequal = rng.uniform(0.5, 1.5, n)
    unequal /= unequal.sum()
    for w in (equal, unequal):
        ours = designs.residual(points, t, w)
        ref = _residual_by_numpy(points, t, w)
        assert ours == pytest.approx(ref, rel=1e-10, abs=1e-14)
    assert designs.residual(points, t) == pytest.approx(_residual_by_numpy(points, t, equal), rel=1e-10, abs=1e-14)


def test_residuals_are_the_running_values_of_residual_and_never_decrease():
    pts, w = designs.random(700, seed=5)
    a = designs.residuals(pts, 15, w)
    assert a.shape == (16,) and a[0] == 0.0
    for t in (1, 6, 15):
        assert a[t] == pytest.approx(designs.residual(pts, t, w), rel=1e-12)
    # Each added degree contributes (2l+1) w^T P_l(G) w >= 0 (P_l(x.y) is a positive-definite kernel).
    assert np.all(np.diff(a) > 0)


def test_residual_refuses_bad_input():
    pts, w = designs.load(4)
    with pytest.raises(ValueError, match="unit"):
        designs.residual(2.0 * pts, 4)
    with pytest.raises(ValueError, match="sum to 1"):
        designs.residual(pts, 4, 2.0 * w)
    with pytest.raises(ValueError, match="shape"):
        designs.residual(pts, 4, w[:-1])
    with pytest.raises(ValueError, match="NaN"):
        designs.residual(np.full((3, 3), np.nan), 4)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        designs.residual(pts[:, :2], 4)
    with pytest.raises(ValueError, match="non-negative"):
        designs.residual(pts, -1)


@pytest.mark.parametrize("n", [1, 2, 243, 1000])
def test_fibonacci_points(n):
    pts, w = designs.fibonacci(n)
    assert pts.shape == (n, 3) and w.shape == (n,)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 1.0, atol=1e-14)
    assert math.isclose(w.sum(), 1.0, abs_tol=1e-13)
    assert len(np.unique(np.round(pts, 12), axis=0)) == n
    if n >= 243:
        # Well spread: the z-coordinates are the midpoint rule, so the mean of z^2 is close to 1/3.
        assert abs(w @ pts[:, 2] ** 2 - 1 / 3) < 1e-4


def test_random_points_are_unit_uniformish_and_reproducible():
    pts, w = designs.random(5000, seed=11)
    assert pts.shape == (5000, 3)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 1.0, atol=1e-14)
    assert math.isclose(w.sum(), 1.0, abs_tol=1e-12)
    np.testing.assert_array_equal(pts, designs.random(5000, seed=11)[0])
    assert not np.allclose(pts, designs.random(5000, seed=12)[0])
    assert np.all(np.abs(pts.mean(axis=0)) < 0.05)


@pytest.mark.parametrize("bad", [0, -3, 2.0, None])
def test_point_counts_must_be_positive_integers(bad):
    with pytest.raises(ValueError, match="positive integer"):
        designs.fibonacci(bad)
    with pytest.raises(ValueError, match="positive integer"):
        designs.random(bad, 0)


def test_point_set_compares_kinds_at_equal_n():
    d, _ = designs.point_set("design", t=21)
    f, _ = designs.point_set("fibonacci", t=21)
    r, _ = designs.point_set("random", t=21, seed=4)
    assert len(d) == len(f) == len(r) == 243
    np.testing.assert_array_equal(r, designs.random(243, 4)[0])
    assert len(designs.point_set("fibonacci", n=100)[0]) == 100
    assert len(designs.point_set("design", n=200)[0]) == dict(SHIPPED)[designs.design_for_n(200)]
    with pytest.raises(ValueError, match="kind"):
        designs.point_set("grid", t=3)
    with pytest.raises(ValueError, match="needs"):
        designs.point_set("random")


def test_design_for_n_is_the_smallest_big_enough_design():
    sizes = dict(SHIPPED)
    for n in (1, 3, 4, 9, 200, 243, 244, 7939):
        t = designs.design_for_n(n)
        assert sizes[t] >= n
        assert all(sizes[s] < n for s in sizes if s < t)
    assert designs.design_for_n(243) == 21
    with pytest.raises(ValueError, match="7939"):
        designs.design_for_n(7940)


# --- point files -----------------------------------------------------------------------------


def _write(tmp_path, text, name="pts.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_from_file_reads_the_table_format_exactly(tmp_path):
    pts, _ = designs.load(5)
    p = tmp_path / "sf005.00018"
    np.savetxt(p, pts, fmt="%24.16e")
    got, w = designs.from_file(p)
    np.testing.assert_array_equal(got, pts)
    assert math.isclose(w.sum(), 1.0, abs_tol=1e-15) and len(w) == 18


def test_from_file_accepts_blank_lines_comments_and_few_digits(tmp_path):
    p = _write(tmp_path, "# a comment\n1 0 0\n\n0 0.70710678 0.70710678\n")
    pts, w = designs.from_file(p)
    assert pts.shape == (2, 3) and len(w) == 2


@pytest.mark.parametrize(
    "text,words",
    [
        ("1 0 0\n0 1\n", ["line 2", "3 columns", "found 2"]),
        ("1 0 0 0\n", ["line 1", "3 columns", "found 4"]),
        ("1 0 0\nnan 0 1\n", ["line 2", "NaN"]),
        ("inf 0 0\n", ["line 1", "infinite"]),
        ("1 0 0\n0 1 0\n1 1 0\n", ["line 3", "not a unit vector", "1.41421356"]),
        ("0 0 0.999\n", ["line 1", "not a unit vector"]),
        ("1 zero 0\n", ["line 1", "not a number"]),
        ("", ["empty"]),
        ("\n# only a comment\n  \n", ["empty"]),
    ],
    ids=["too-few-columns", "too-many-columns", "nan", "inf", "non-unit", "short-vector",
         "not-a-number", "empty", "blank"],
)
def test_from_file_refuses_malformed_files(tmp_path, text, words):
    p = _write(tmp_path, text)
    with pytest.raises(ValueError) as e:
        designs.from_file(p)
    msg = str(e.value)
    assert str(p) in msg
    for word in words:
        assert word in msg


def test_from_file_refuses_missing_and_unreadable_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        designs.from_file(tmp_path / "nope.txt")
    with pytest.raises(ValueError, match="unreadable"):
        designs.from_file(tmp_path)  # a folder
    binary = tmp_path / "bin.dat"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 8)
    with pytest.raises(ValueError, match="unreadable"):
        designs.from_file(binary)


@pytest.mark.skipif(not SHARED_TABLES.is_dir(), reason="source tables (../shared) not beside the checkout")
@pytest.mark.parametrize("t", [1, 2, 21, 60, 125])
def test_packed_designs_are_bit_identical_to_the_source_tables(t):
    n = dict(SHIPPED)[t]
    src, _ = designs.from_file(SHARED_TABLES / f"sf{t:03d}.{n:05d}")
    np.testing.assert_array_equal(designs.load(t)[0], src)


@pytest.mark.skipif(not PACKER.is_file(), reason="tools/ is not part of an installed package")
def test_pack_designs_round_trips_and_refuses_a_miscounted_table(tmp_path):
    spec = importlib.util.spec_from_file_location("pack_designs", PACKER)
    pack = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pack)
    tables = tmp_path / "tables"
    tables.mkdir()
    for t in (3, 4):
        pts, _ = designs.load(t)
        np.savetxt(tables / f"sf{t:03d}.{len(pts):05d}", pts, fmt="%24.16e")
    (tables / "README").write_text("not a table")
    out = tmp_path / "out.npz"
    assert pack.pack(tables, out) == [(3, 8), (4, 14)]
    with np.load(out) as z:
        np.testing.assert_array_equal(z["index"], [[3, 8], [4, 14]])
        np.testing.assert_array_equal(z["t4"], designs.load(4)[0])
    np.savetxt(tables / "sf005.00019", designs.load(5)[0], fmt="%24.16e")  # 18 rows, name says 19
    with pytest.raises(SystemExit, match="sf005.00019"):
        pack.pack(tables, out)


def test_a_slightly_perturbed_design_is_not_a_design():
    pts, w = designs.load(21)
    pts = pts.copy()
    pts[7] = _small_rotation(1e-4) @ pts[7]
    assert designs.residual(pts, 21, w) > 1e-12


def _small_rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --- the command line ------------------------------------------------------------------------


def main(argv) -> int:
    """`sdprt designs ...` through this subcommand's own parser, independent of the others."""
    import argparse

    from sdprt import designs_cli

    parser = argparse.ArgumentParser(prog="sdprt")
    designs_cli.add_parser(parser.add_subparsers(dest="command"))
    return designs_cli.run(parser.parse_args(argv))


def test_cli_designs_list(capsys):
    assert main(["designs", "list"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    assert [(k, int(t), int(n)) for k, t, n in rows] == [("design", t, n) for t, n in SHIPPED]


def test_cli_designs_verify_passes_and_reports_residuals(capsys):
    assert main(["designs", "verify", "--t", "21"]) == 0
    out = capsys.readouterr().out
    row = next(line.split() for line in out.splitlines() if line.startswith("design"))
    assert row[:3] == ["design", "21", "243"]
    assert abs(float(row[3])) < 1e-12 and float(row[4]) > 1e-4 and row[5] == "ok"
    assert "1/1 designs pass" in out


def test_cli_designs_verify_default_checks_up_to_60(capsys):
    assert main(["designs", "verify", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    checked = [int(line.split()[1]) for line in out.splitlines() if line.startswith("design")]
    assert checked == list(range(1, 61))
    assert "use --all" in out


def test_cli_designs_verify_fails_on_a_corrupted_table(capsys, monkeypatch):
    real_load = designs.load

    def corrupted(t):
        pts, w = real_load(t)
        pts[5] = _small_rotation(1e-3) @ pts[5]  # (not point 0: the north pole, fixed by it)
        return pts, w

    monkeypatch.setattr(designs, "load", corrupted)
    assert main(["designs", "verify", "--t", "10"]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "failed: t = 10" in out


def test_cli_designs_verify_refuses_an_unshipped_t():
    with pytest.raises(ValueError, match="no shipped design for t = 200"):
        main(["designs", "verify", "--t", "200"])
