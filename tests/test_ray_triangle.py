"""The sweep's four- and eight-at-a-time ray/triangle tests (cuda_ext/cpu/hit4_cpu.h; eight where
the processor has AVX2) against the scalar
watertight test every backend shares (include/sdprt/ray_triangle.h): the same answer for every
ray and triangle, on the cases where float rounding decides (rays through vertices and edges,
where the edge functions are zero and hit_any decides in double)."""
import numpy as np
import pytest

from sdprt import _core


WIDTHS = [4, 8] if _core.has_hit8() else [4]


def both(o, d, tris, tmax=np.inf):
    """The scalar test's hits, and the wide tests' (the same, or the first that differs)."""
    o = np.ascontiguousarray(o, np.float32)
    d = np.ascontiguousarray(d, np.float32)
    tris = np.ascontiguousarray(tris, np.float32).reshape(-1, 9)
    one = _core.ray_triangle_hits(o, d, tris, tmax, 1)
    for w in WIDTHS:
        wide = _core.ray_triangle_hits(o, d, tris, tmax, w)
        if not np.array_equal(one, wide):
            return one, wide
    return one, wide


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def icosphere(level):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=level)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_four_at_a_time_equals_one_at_a_time_on_random_rays():
    rng = np.random.default_rng(1)
    tris = rng.normal(size=(203, 9))  # not a multiple of four or eight: the last group repeats one
    o = rng.normal(size=(300, 3)) * 2
    d = rng.normal(size=(300, 3))
    one, four = both(o, d, tris)
    assert one.sum() > 500  # enough hits and misses to compare
    assert np.array_equal(one, four)
    for tmax in (0.5, 2.0):  # bounded rays: the far test
        one, four = both(o, d, tris, tmax)
        assert np.array_equal(one, four)


def test_four_at_a_time_equals_one_at_a_time_through_vertices_and_edges():
    # rays from inside a rotated icosphere aimed exactly at its vertices and edge midpoints, and
    # from outside along the six axis directions (all six axis permutations of the test)
    rng = np.random.default_rng(2)
    v, f = icosphere(2)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    v = v @ q.T
    tris = v[f].reshape(-1, 9)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    targets = np.concatenate([v, 0.5 * (v[e[:, 0]] + v[e[:, 1]])])
    o = np.repeat(rng.normal(size=(1, 3)) * 0.1, len(targets), axis=0)
    one, four = both(o, targets - o, tris)
    assert np.array_equal(one, four)
    assert (one.sum(axis=1) >= 1).all()  # watertight: none escapes through a vertex or an edge
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    d = np.repeat(axes, 40, axis=0) + rng.normal(size=(240, 3)) * 0.2
    o2 = -2.0 * unit(d) + rng.normal(size=(240, 3)) * 0.3
    one, four = both(o2, d, tris)
    assert np.array_equal(one, four)
    assert one.any(axis=1).mean() > 0.5


def test_four_at_a_time_on_grid_aligned_triangles_and_degenerate_ones():
    # axis-aligned rays through the corners and edges of a regular grid of triangles, where the
    # edge functions are exactly zero in float; and zero-area triangles, never hit
    xs = np.arange(5, dtype=np.float64)
    X, Y = np.meshgrid(xs, xs)
    p = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    idx = np.arange(25).reshape(5, 5)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.c_[a, b, d], np.c_[a, d, c]])
    tris = p[f].reshape(-1, 9)
    g = np.arange(0, 4.01, 0.5)
    GX, GY = np.meshgrid(g, g)
    o = np.c_[GX.ravel(), GY.ravel(), np.full(GX.size, 1.0)]
    for dz in (-1.0, 1.0):
        dirs = np.tile([0.0, 0.0, dz], (len(o), 1))
        one, four = both(o, dirs, tris)
        assert np.array_equal(one, four)
    one, _ = both(o, np.tile([0.0, 0.0, -1.0], (len(o), 1)), tris)
    inside = (o[:, 0] <= 4) & (o[:, 1] <= 4)
    assert (one.sum(axis=1)[inside] >= 1).all()  # every point of the grid is covered
    flat = np.array([[0, 0, 0, 1, 1, 0, 2, 2, 0], [0, 0, 0, 0, 0, 0, 1, 0, 0], [1, 1, 1, 1, 1, 1, 1, 1, 1]], float)
    one, four = both(o, np.tile([0.1, 0.05, -1.0], (len(o), 1)), flat)
    assert not one.any() and not four.any()


def test_ray_triangle_hits_refuses_bad_input():
    t = np.zeros((1, 9), np.float32)
    o = np.zeros((1, 3), np.float32)
    with pytest.raises(ValueError, match="zero"):
        _core.ray_triangle_hits(o, o, t, np.inf, 4)
    with pytest.raises(ValueError, match="finite|NaN"):
        _core.ray_triangle_hits(np.full((1, 3), np.nan, np.float32), o + 1, t, np.inf, 4)
    with pytest.raises(ValueError, match="rows"):
        _core.ray_triangle_hits(np.zeros((2, 3), np.float32), o + 1, t, np.inf, 4)
    with pytest.raises(ValueError, match="width"):
        _core.ray_triangle_hits(o, o + 1, t, np.inf, 3)
