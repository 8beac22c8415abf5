"""Beams (cuda_ext/include/sdprt/beam.h): a cluster of receivers' rays along one node traced
together through a hierarchy of the triangles. The hierarchy only chooses which ray/triangle tests
run, so the bits equal brute force's and the grid's, bit for bit: for whole traces (method "beam")
and for the receivers that moved in an incremental trace, which always go by beams."""


import numpy as np
import pytest
import trimesh

from conftest import ball_over_slab, closed_meshes_moved, soup
from sdprt import _core, designs
from sdprt import visibility as V


def popcount(a) -> int:
    return int(np.unpackbits(np.ascontiguousarray(a).view(np.uint8)).sum())


def trace(v, f, n, x, method, tmax=np.inf, objects=None, exclude=None, mask=None, threads=1, order=None):
    """_core.trace on float32 inputs as given (no rescaling): the backends' own arithmetic."""
    v = np.ascontiguousarray(v, np.float32)
    g = _core.Grid(v, np.ascontiguousarray(f, np.int32), objects, 0.0, threads)
    bits = np.zeros((len(v), V.words_per_vertex(len(x))), np.uint32)
    s = _core.trace(g, v, np.ascontiguousarray(n, np.float64), x, bits, 0, len(v), tmax, V.offset_scale(v),
                    exclude, mask, method, threads, order)
    return bits, s


@pytest.mark.parametrize("seed", range(4))
def test_beam_equals_brute_on_random_soups(seed, t21):
    x, _ = t21
    rng = np.random.default_rng(seed)
    v, f, n = soup(rng, 300)
    for tmax in (np.inf, 0.4):
        ref, sr = trace(v, f, n, x, "brute", tmax)
        assert 0 < popcount(ref) < ref.size * 32
        for threads in (1, 2):
            b, s = trace(v, f, n, x, "beam", tmax, threads=threads)
            assert np.array_equal(b, ref), f"tmax {tmax} threads {threads}: {popcount(b ^ ref)} bits differ"
            assert s["rays_traced"] == sr["rays_traced"] and s["beam_nodes_visited"] > 0
            assert s["cells_visited"] == 0
            # fewer ray/triangle tests than brute force: the hierarchy prunes
            assert s["triangle_tests"] < sr["triangle_tests"] / 4


@pytest.mark.parametrize("seed", range(3))
def test_beam_equals_brute_on_closed_meshes_under_motion(seed, t21):
    x, _ = t21
    v, f, n = closed_meshes_moved(np.random.default_rng(300 + seed))
    ref, _ = trace(v, f, n, x, "brute")
    b, _ = trace(v, f, n, x, "beam")
    assert np.array_equal(b, ref)


@pytest.mark.parametrize("scale", [1e-30, 1e-4, 1e4, 1e30])
def test_beam_equals_brute_at_extreme_scales_and_offsets(scale):
    # float32 coordinates as they are (no unit rescaling): the padding follows the magnitudes
    x, _ = designs.load(9)
    v, f, n = closed_meshes_moved(np.random.default_rng(5))
    for off in (0.0, 1e3):
        vv = (v - v.mean(0) + off) * scale
        ref, _ = trace(vv, f, n, x, "brute")
        assert 0 < popcount(ref)
        b, _ = trace(vv, f, n, x, "beam", order=np.random.default_rng(1).permutation(len(v)).astype(np.int64))
        assert np.array_equal(b, ref), f"scale {scale} offset {off}: {popcount(b ^ ref)} bits differ"


def test_beam_equals_grid_with_objects_exclude_and_mask(t21):
    x, _ = t21
    rng = np.random.default_rng(9)
    v, f, n = soup(rng, 400)
    obj = (np.arange(len(f)) // 50 % 3).astype(np.int32)  # runs of faces: some tree nodes mixed
    W = V.words_per_vertex(len(x))
    mask = rng.integers(0, 2**32, size=(len(v), W), dtype=np.uint64).astype(np.uint32)
    ex = rng.integers(-1, 3, size=len(v)).astype(np.int32)
    ref, sr = trace(v, f, n, x, "brute", objects=obj, exclude=ex, mask=mask)
    g, sg = trace(v, f, n, x, "grid", objects=obj, exclude=ex, mask=mask)
    b, sb = trace(v, f, n, x, "beam", objects=obj, exclude=ex, mask=mask, threads=2)
    assert np.array_equal(g, ref) and np.array_equal(b, ref)
    assert not np.any(b & ~mask)
    for k in ("rays_traced", "rays_skipped_mask", "rays_skipped_hemisphere"):
        assert sb[k] == sr[k] > 0, k


def test_beam_on_watertight_closed_cube_lets_no_ray_escape():
    cube = trimesh.creation.box(extents=(2, 2, 2)).subdivide().subdivide()
    rng = np.random.default_rng(2)
    inside = rng.uniform(-0.9, 0.9, size=(64, 3))
    d = rng.normal(size=(2000, 3))
    d = np.concatenate([d, cube.vertices[:200]])  # also straight at vertices (from the centre side)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    v = np.concatenate([cube.vertices, inside])
    n = np.concatenate([np.asarray(cube.vertex_normals), rng.normal(size=(64, 3))])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    f = np.asarray(cube.faces, np.int32)
    b, s = trace(v, f, n, d, "beam")
    assert s["rays_traced"] > 50_000
    assert popcount(b[len(cube.vertices):]) == 0


def test_zero_area_triangles_are_never_hit_by_beams():
    x, _ = designs.load(5)
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], np.float64)
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    # zero-area triangles only: never hit, every ray in front open
    b, s = trace(v, np.array([[0, 1, 2], [0, 0, 0]]), n, x, "beam")
    assert popcount(b) == 4 * int((x[:, 2] > 0).sum())
    assert s["rays_traced"] == 4 * int((x[:, 2] > 0).sum())


def test_retrace_of_moved_receivers_by_beams_equals_a_fresh_trace():
    # after an update the hierarchy is rebuilt: the moved receivers' bits (all their rays, by
    # beams) and the still ones' equal a trace of the new state from scratch
    x, _ = designs.load(21)
    rng = np.random.default_rng(4)
    v0, f, n, _ = ball_over_slab(3.0, 1.2)
    g = _core.Grid(v0, f, None, 0.0, 1)
    W = V.words_per_vertex(len(x))
    bits = np.zeros((len(v0), W), np.uint32)
    scale = V.offset_scale(v0)
    _core.trace(g, v0, n, x, bits, 0, len(v0), np.inf, scale, None, None, "grid", 1, None)
    v = v0.copy()
    for step in range(3):
        moved = np.linalg.norm(v - v[rng.integers(len(v))], axis=1) < 0.6
        v[moved] += rng.normal(scale=0.05, size=3).astype(np.float32)
        g.update(v, 1)
        s, _ = _core.retrace(g, v, n, x, bits, moved.astype(np.uint8), 0, len(v), np.inf, scale, None, None, 2, None)
        assert s["beam_nodes_visited"] > 0
        fresh = np.zeros_like(bits)
        _core.trace(_core.Grid(v, f, None, 0.0, 1), v, n, x, fresh, 0, len(v), np.inf, scale, None, None, "grid", 1,
                    None)
        assert np.array_equal(bits, fresh), f"step {step}: {popcount(bits ^ fresh)} bits differ"


def test_trace_refuses_an_unknown_method():
    v, f, n = soup(np.random.default_rng(0), 4)
    with pytest.raises(ValueError, match="'grid', 'beam' or 'brute'"):
        trace(v, f, n, designs.load(3)[0], "bvh")


def test_beam_equals_cpu_on_a_shared_mesh(shared, t21):
    from sdprt import mesh as M

    x, _ = t21
    m = M.load_mesh(shared / "reference" / "spot.ply")
    b, sb = V.trace_cpu(m.vertices, m.faces, m.normals, x, method="beam", progress=False)
    c, sc = V.trace_cpu(m.vertices, m.faces, m.normals, x, progress=False)
    assert np.array_equal(b, c) and sb["rays_traced"] == sc["rays_traced"]


def test_front_words_are_the_hemisphere_rule_and_a_retrace_may_reuse_them():
    # _core.front_words: bit k of a receiver is ((n0 x0 + n1 x1) + n2 x2) > 0 in double, as every
    # trace decides it; a retrace given them (a still object's, kept across steps) gives the same
    # bits and counters as one that computes them, and a wrong shape is refused
    rng = np.random.default_rng(12)
    x, _ = designs.load(21)
    v, f, n = soup(rng, 200)
    n[:7] = [1.0, 0.0, 0.0]  # rays exactly in the tangent plane for some nodes
    fw = _core.front_words(n, x, 2)
    dots = (n[:, None, 0] * x[None, :, 0] + n[:, None, 1] * x[None, :, 1]) + n[:, None, 2] * x[None, :, 2]
    assert np.array_equal(V.unpack_bits(fw, len(x)), dots > 0)
    v32 = np.ascontiguousarray(v, np.float32)
    g = _core.Grid(v32, np.ascontiguousarray(f, np.int32), None, 0.0, 1)
    W = V.words_per_vertex(len(x))
    base = np.zeros((len(v32), W), np.uint32)
    _core.trace(g, v32, n, x, base, 0, len(v32), np.inf, V.offset_scale(v32), None, None, "grid", 1, None)
    moved_v = v32.copy()
    moved_v[:30] += np.float32(0.05)
    g.update(moved_v, 1)
    still = np.zeros(len(v32), np.uint8)  # the receivers stay where they were; triangles moved
    a, b = base.copy(), base.copy()
    sa, _ = _core.retrace(g, v32, n, x, a, still, 0, len(v32), np.inf, V.offset_scale(v32), None, None, 2, None)
    sb, _ = _core.retrace(g, v32, n, x, b, still, 0, len(v32), np.inf, V.offset_scale(v32), None, None, 2, None, fw)
    assert np.array_equal(a, b) and sa == sb and sa["rays_traced"] > 0
    with pytest.raises(ValueError, match="front: expected shape"):
        _core.retrace(g, v32, n, x, b, still, 0, len(v32), np.inf, 1.0, None, None, 1, None, fw[:, :1])


def test_hierarchy_is_refitted_after_small_moves_and_rebuilt_after_large_ones(t21):
    # the beams' hierarchy (beam_cpu.h) after grid updates: a small move refits the same tree (no
    # new build), a move that scatters the triangles' grouping (one sphere's half flung far away)
    # makes the refitted tree's cost grow past half and rebuilds it; the bits equal a fresh grid's
    # either way, and the tree is built only when beams ask for it
    x, _ = t21
    a = trimesh.creation.icosphere(2, radius=0.5)
    b = trimesh.creation.icosphere(2, radius=0.5)
    b.apply_translation([1.2, 0.0, 0.0])
    v = np.concatenate([a.vertices, b.vertices]).astype(np.float32)
    f = np.concatenate([a.faces, b.faces + len(a.vertices)]).astype(np.int32)
    n = np.concatenate([a.vertex_normals, b.vertex_normals])
    g = _core.Grid(v, f, None, 0.0, 1)
    assert g.bvh_builds == 0

    def beams(g, v):
        bits = np.zeros((len(v), V.words_per_vertex(len(x))), np.uint32)
        _core.trace(g, v, n, x, bits, 0, len(v), np.inf, V.offset_scale(v), None, None, "beam", 1, None)
        ref, _ = trace(v, f, n, x, "grid")
        assert np.array_equal(bits, ref) and 0 < popcount(ref) < ref.size * 32

    beams(g, v)
    assert g.bvh_builds == 1
    small = v.copy()
    small[len(a.vertices):] += np.float32(0.05)
    g.update(small, 1)
    beams(g, small)
    assert g.bvh_builds == 1  # refitted
    far = small.copy()
    half = np.flatnonzero(small[:, 1] > 0)
    far[half] += np.float32(40.0)  # every upper half flung away: boxes across the gap
    g.update(far, 1)
    beams(g, far)
    assert g.bvh_builds == 2  # the refit's cost grew: rebuilt
