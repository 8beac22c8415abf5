"""Exactness and accuracy of the CPU visibility backends (issue 3, DESIGN.md invariants 1, 3, 5)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from conftest import closed_meshes_moved, random_rotation, soup
from sdprt import designs
from sdprt import mesh as M
from sdprt import visibility as V


def bake_both(v, f, n, x, receivers=None, **kw):
    a, sa = V.trace_cpu(v, f, n, x, method="grid", receivers=receivers, progress=False, **kw)
    b, sb = V.trace_cpu(v, f, n, x, method="brute", receivers=receivers, progress=False, **kw)
    return a, b, sa, sb


# -- the grid only prunes: cpu == brute, bit for bit ---------------------------------------------

@pytest.mark.parametrize("seed", range(4))
def test_cpu_equals_brute_random_soups(seed, t21):
    rng = np.random.default_rng(seed)
    x, _ = t21
    v, f, n = soup(rng, 300)
    for cell in (0.0, 0.05, 0.4):
        a, b, _, _ = bake_both(v, f, n, x, cell_size=cell)
        assert np.array_equal(a, b), f"cell size {cell}"
        assert 0 < np.unpackbits(a.view(np.uint8)).sum() < a.size * 32  # neither all open nor all shut


@pytest.mark.parametrize("seed", range(3))
def test_cpu_equals_brute_closed_meshes_under_motion(seed, t21):
    x, _ = t21
    v, f, n = closed_meshes_moved(np.random.default_rng(100 + seed))
    for threads in (1, 2):
        a, b, _, _ = bake_both(v, f, n, x, threads=threads)
        assert np.array_equal(a, b), f"threads {threads}"


def test_cpu_equals_brute_on_shared_meshes(shared, t21):
    x, _ = t21
    rng = np.random.default_rng(7)
    for name in ("spot", "stanford-bunny", "buddha-100k"):
        m = M.load_mesh(shared / "reference" / f"{name}.ply")
        idx = rng.choice(m.n_vertices, size=24, replace=False)
        a, b, sa, _ = bake_both(m.vertices, m.faces, m.normals, x, receivers=idx)
        assert np.array_equal(a, b), name
        assert sa["rays_traced"] > 0


def test_deterministic_over_threads_and_cell_sizes(shared, t21):
    x, _ = t21
    m = M.load_mesh(shared / "reference" / "spot.ply")
    ref, _ = V.trace_cpu(m.vertices, m.faces, m.normals, x, threads=1, progress=False)
    for threads, cell in ((2, 0.0), (2, 0.02), (1, 0.2)):
        b, _ = V.trace_cpu(m.vertices, m.faces, m.normals, x, threads=threads, cell_size=cell, progress=False)
        assert np.array_equal(ref, b), (threads, cell)


# -- analytic cases -----------------------------------------------------------------------------

def plane(size=10.0, n=20, y=0.0):
    g = np.linspace(-size / 2, size / 2, n + 1)
    xx, zz = np.meshgrid(g, g)
    v = np.stack([xx.ravel(), np.full(xx.size, y), zz.ravel()], 1)
    i = np.arange(n)
    a = (i[:, None] * (n + 1) + i[None, :]).ravel()
    f = np.concatenate([np.stack([a, a + n + 1, a + 1], 1), np.stack([a + 1, a + n + 1, a + n + 2], 1)])
    return v, f


def test_vertex_on_plane_is_open(t21):
    x, w = t21
    v, f = plane()
    r = V.bake(v, f, None, x, w)
    centre = np.argmin(np.linalg.norm(v, axis=1))
    assert np.all(r.ao_normalized()[centre] == 1.0)
    # the hemisphere rule: exactly the nodes with y > 0 are set
    assert np.array_equal(r.visible()[centre], x[:, 1] > 0)


def numpy_area_weighted_normals(vertices, faces):
    """mesh.area_weighted_normals' definition in numpy (the package's own version before the core
    took it over): power-of-two rescale about the centre, cross products, a scatter-add in face
    order, normalization."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(v):
        c = 0.5 * (v.min(axis=0) + v.max(axis=0))
        m = float(np.abs(v - c).max())
        v = np.ldexp(v - c, -math.frexp(m)[1]) if 0 < m < math.inf else v
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    w = np.repeat(fn, 3, axis=0)
    n = np.stack([np.bincount(f.ravel(), weights=w[:, a], minlength=len(v)) for a in range(3)], axis=1)
    return M.normalize_normals(n)


def numpy_morton_order(p, bits):
    # the definition in numpy (the core's radix sort must give this permutation)
    p = np.asarray(p, np.float64)
    lo, hi = p.min(0), p.max(0)
    q = ((p - lo) / np.maximum(hi - lo, 1e-300) * (2 ** bits - 1)).astype(np.uint64)
    code = np.zeros(len(p), np.uint64)
    for b in range(bits):
        for a in range(3):
            code |= ((q[:, a] >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + a)
    return np.argsort(code, kind="stable")


@pytest.mark.parametrize("bits", [1, 4, 10, 21])
def test_z_order_of_the_core_is_the_numpy_definition(bits):
    rng = np.random.default_rng(bits)
    p = rng.normal(size=(5000, 3)) * 1e3
    p[:500] = p[500:1000]           # repeated points: equal codes keep their index order
    p[1000:1200, 1] = 7.0           # ties along an axis
    assert np.array_equal(V.morton_order(p, bits), numpy_morton_order(p, bits))
    flat = p.copy()
    flat[:, 2] = -3.0               # a degenerate axis
    assert np.array_equal(V.morton_order(flat, bits), numpy_morton_order(flat, bits))
    assert len(V.morton_order(np.zeros((0, 3)), bits)) == 0
    with pytest.raises(ValueError, match="non-finite"):
        V.morton_order(np.array([[0.0, np.nan, 1.0]]), bits)
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        V.morton_order(np.zeros((6, 2)), bits)


@pytest.mark.parametrize("scale", [1.0, 1e-150, 1e150, 1e-305, 1e302])  # the last two: 2^-e past 2^±1000
def test_area_weighted_normals_of_the_core_are_the_numpy_definition(scale):
    # the same floats, bit for bit: soups with zero-area and repeated faces, isolated vertices,
    # meshes far from the origin and at extreme scales
    rng = np.random.default_rng(3)
    for trial in range(6):
        v = rng.normal(size=(200, 3)) * scale + (1e3 * scale if trial % 2 else 0.0)
        f = rng.integers(0, 180, size=(300, 3)).astype(np.int32)   # vertices 180..199 isolated
        f[:20, 2] = f[:20, 1]                                       # zero-area faces
        f[20:30] = f[30:40]                                         # repeated faces
        ref = numpy_area_weighted_normals(v, f)
        got = M.area_weighted_normals(v, f)
        assert np.array_equal(got, ref), trial
        assert not got[180:].any()
    ico = trimesh.creation.icosphere(3)
    assert np.array_equal(M.area_weighted_normals(ico.vertices * scale, ico.faces),
                          numpy_area_weighted_normals(ico.vertices * scale, ico.faces))
    with pytest.raises(ValueError, match="out of range"):
        M.area_weighted_normals(v, np.array([[0, 1, 200]], np.int32))


def test_ao_of_the_core_is_the_papers_cubature():
    # BakeResult.ao and ao_normalized (the core's ao_sums) against the formula in numpy:
    # A_p = 4 sum_k w_k V_p(x_k) (n_p . x_k)_+, with random bits (set on back nodes too, which
    # weigh nothing), uneven weights, zero normals and normals along and across nodes
    from sdprt import _core

    rng = np.random.default_rng(11)
    x, _ = designs.load(9)
    w = rng.uniform(0.5, 1.5, len(x))
    w /= w.sum()
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n[:5] = 0.0
    n[5:10] = x[:5]
    n[10:15] = np.cross(x[:5], [1.0, 2.0, 3.0])
    n[10:15] /= np.linalg.norm(n[10:15], axis=1, keepdims=True)
    W = V.words_per_vertex(len(x))
    bits = rng.integers(0, 2 ** 32, (len(n), W), dtype=np.uint32)
    bits[-20:] = 0xFFFFFFFF
    r = V.BakeResult(bits=bits, points=x, weights=w, normals=n, backend="test")
    vis = V.unpack_bits(bits, len(x))
    cos = np.maximum((n[:, 0:1] * x[:, 0] + n[:, 1:2] * x[:, 1]) + n[:, 2:3] * x[:, 2], 0.0) * w
    want = 4.0 * np.where(vis, cos, 0.0).sum(1)
    full = 4.0 * cos.sum(1)
    np.testing.assert_allclose(r.ao(), want, rtol=1e-13, atol=1e-15)
    norm = r.ao_normalized()
    np.testing.assert_allclose(norm[full > 0], want[full > 0] / full[full > 0], rtol=1e-13)
    assert not r.ao()[:5].any() and not norm[:5].any()             # no hemisphere: 0, not NaN
    assert (norm[-20:] == 1.0).all()                               # every node open: exactly 1
    both = r.ao_both()                                             # the CLIs' one pass
    assert np.array_equal(both[0], r.ao()) and np.array_equal(both[1], norm)
    one, two = _core.ao_sums(bits, n, x, w, 1), _core.ao_sums(bits, n, x, w, 2)
    assert all(np.array_equal(a, b) for a, b in zip(one, two))     # whatever the threads
    with pytest.raises(ValueError, match="bits: expected shape"):
        _core.ao_sums(bits[:, :1].copy(), n, x, w, 0)
    with pytest.raises(ValueError, match="weights"):
        _core.ao_sums(bits, n, x, w[:-1].copy(), 0)


def test_inside_closed_box_and_sphere_all_shut(t21):
    x, w = t21
    for m in (trimesh.creation.box((2, 2, 2)), trimesh.creation.icosphere(3)):
        inner = m.copy()
        inner.vertices *= 0.5
        both = trimesh.util.concatenate([m, inner])
        n = M.area_weighted_normals(both.vertices, both.faces)
        r = V.bake(both.vertices, both.faces, n, x, w)
        nin = len(m.vertices)
        assert not r.bits[nin:].any()          # every ray of the inner surface hits the outer one
        assert r.ao_normalized()[:nin].min() == 1.0  # the outer surface is open (convex)


def test_foot_of_wall_is_half_open(t21):
    x, w = t21
    pv, pf = plane(size=200.0, n=2)
    # wall: the plane z = 0, x in [-100, 100], y in [0, 100], facing +z
    wv = np.array([[-100, 0, 0], [100, 0, 0], [100, 100, 0], [-100, 100, 0]], float)
    wf = np.array([[0, 1, 2], [0, 2, 3]]) + len(pv)
    rv = np.array([[0.0, 0.0, 1e-3]])  # receiver at the foot of the wall, on the floor
    v = np.concatenate([pv, wv, rv])
    f = np.concatenate([pf, wf])
    n = np.zeros_like(v)
    n[-1] = (0, 1, 0)
    bits, _ = V.trace_cpu(v, f, n, x, receivers=[len(v) - 1], progress=False)
    r = V.BakeResult(bits, x, w, n[-1:], "cpu")
    # exactly the nodes with y > 0 and z > 0 remain: half of the hemisphere by symmetry of the design
    vis = r.visible()[0]
    assert np.array_equal(vis, (x[:, 1] > 0) & (x[:, 2] > 0))
    assert abs(r.ao_normalized()[0] - 0.5) < 0.02


def test_max_distance_cuts_rays(t21):
    x, w = t21
    pv, pf = plane(size=4.0, n=2)
    cv, cf = plane(size=4.0, n=2, y=1.0)  # a ceiling 1 above
    v = np.concatenate([pv, cv])
    f = np.concatenate([pf, cf + len(pv)])
    n = np.tile([0.0, 1.0, 0.0], (len(v), 1))
    centre = [int(np.argmin(np.linalg.norm(pv, axis=1)))]
    far, _ = V.trace_cpu(v, f, n, x, receivers=centre, progress=False)
    near, _ = V.trace_cpu(v, f, n, x, receivers=centre, max_distance=0.5, progress=False)
    vis_far = V.unpack_bits(far, len(x))[0]
    vis_near = V.unpack_bits(near, len(x))[0]
    # the ceiling (distance 1/y along the ray) counts only where it is nearer than max_distance
    d = 1.0 / np.where(x[:, 1] > 0, x[:, 1], np.nan)
    horizontal_escape = (np.abs(x[:, 0]) * d > 2) | (np.abs(x[:, 2]) * d > 2)
    up = x[:, 1] > 0
    assert np.array_equal(vis_near, up)                # 0.5 < 1 <= every hit distance
    assert np.array_equal(vis_far, up & horizontal_escape)


def test_zero_area_triangles_never_hit(t21):
    x, w = t21
    v, f = plane(size=2.0, n=2)
    p = np.array([0.0, 0.5, 0.0])
    degenerate = np.array([p - [1, 0, 0], p, p + [1, 0, 0], p, p, p])  # collinear, and a point
    v2 = np.concatenate([v, degenerate])
    f2 = np.concatenate([f, np.arange(6).reshape(2, 3) + len(v)])
    n = np.tile([0.0, 1.0, 0.0], (len(v2), 1))
    centre = [int(np.argmin(np.linalg.norm(v, axis=1)))]
    a, _ = V.trace_cpu(v2, f2, n, x, receivers=centre, progress=False)
    assert np.array_equal(V.unpack_bits(a, len(x))[0], x[:, 1] > 0)


# -- watertightness -----------------------------------------------------------------------------

def test_watertight_million_rays_from_inside():
    rng = np.random.default_rng(3)
    ico = trimesh.creation.icosphere(4)
    R = random_rotation(rng)
    v = (ico.vertices @ R.T).astype(np.float32).astype(np.float64)
    f = ico.faces
    c = np.zeros(3)
    edges = ico.edges_unique
    targets = [v, 0.5 * (v[edges[:, 0]] + v[edges[:, 1]]), rng.normal(size=(330000, 3))]
    d = np.concatenate(targets)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    # six receivers at the centre facing the six axes: every direction lies in front of one
    normals = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    verts = np.concatenate([v, np.tile(c, (6, 1))])
    nrm = np.concatenate([M.area_weighted_normals(v, f), normals])
    recv = np.arange(len(v), len(v) + 6)
    bits, s = V.trace_cpu(verts, f, nrm, d, receivers=recv, progress=False)
    assert s["rays_traced"] >= 1_000_000
    assert not bits.any(), f"{int(np.unpackbits(bits.view(np.uint8)).sum())} rays escaped"


# -- scale and position ------------------------------------------------------------------------

def test_power_of_two_scaling_is_exact_and_far_translation_is_bounded(shared, t21):
    x, _ = t21
    m = M.load_mesh(shared / "reference" / "spot.ply")
    rng = np.random.default_rng(5)
    idx = rng.choice(m.n_vertices, 400, replace=False)
    v32 = m.vertices.astype(np.float32).astype(np.float64)
    ref, s = V.trace_cpu(v32, m.faces, m.normals, x, receivers=idx, progress=False)
    hemi = s["rays_traced"]
    for k in (-13, 13):
        b, _ = V.trace_cpu(v32 * 2.0 ** k, m.faces, m.normals, x, receivers=idx, progress=False)
        assert np.array_equal(ref, b), f"scale 2^{k}"
    size = np.ptp(m.vertices, axis=0).max()
    for scale, shift in ((1e-4, 0.0), (1e4, 0.0), (1.0, 1e4 * size), (1e-4, 1e4 * size * 1e-4)):
        b, _ = V.trace_cpu(m.vertices * scale + shift, m.faces, m.normals, x, receivers=idx, progress=False)
        flips = int(np.unpackbits((ref ^ b).view(np.uint8)).sum())
        # Geometry reaches float32 relative to the scene's centre, so a far translation costs
        # no precision; what flips comes from rounding the shape itself to float32.
        bound = 0.0005
        assert flips <= bound * hemi, f"scale {scale} shift {shift}: {flips} of {hemi}"


# -- accuracy against the independent Embree reference ------------------------------------------

@pytest.mark.parametrize("name", ["spot", "stanford-bunny", "buddha-100k"])
def test_ao_accuracy_against_embree_t125(shared, t21, name):
    x, w = t21
    m = M.load_mesh(shared / "reference" / f"{name}.ply")
    ref = np.load(shared / "reference" / f"{name}.ao-t125.npz")
    r = V.bake(m.vertices, m.faces, m.normals, x, w, backend="cpu", progress=False)
    rmse = float(np.sqrt(np.mean((r.ao_normalized() - ref["ao_normalized"]) ** 2)))
    assert rmse <= 0.012, rmse


def test_same_rays_as_embree_t125_on_spot(shared):
    from sdprt import designs

    x, w = designs.load(125)
    m = M.load_mesh(shared / "reference" / "spot.ply")
    ref = np.load(shared / "reference" / "spot.ao-t125.npz")
    r = V.bake(m.vertices, m.faces, m.normals, x, w, progress=False)
    d = r.ao_normalized() - ref["ao_normalized"]
    # same directions, two honest tracers: the AO differs only by the few bits the origin offset flips
    assert np.sqrt(np.mean(d ** 2)) < 5e-4 and np.abs(d).max() < 0.01


# -- bad input -----------------------------------------------------------------------------------

@pytest.mark.parametrize("make,msg", [
    (lambda v, f: (np.where(np.arange(v.size).reshape(v.shape) == 4, np.nan, v), f), "non-finite"),
    (lambda v, f: (np.where(np.arange(v.size).reshape(v.shape) == 4, np.inf, v), f), "non-finite"),
    (lambda v, f: (v, np.where(np.arange(f.size).reshape(f.shape) == 2, len(v) + 3, f)), "refers to vertex"),
    (lambda v, f: (v, np.where(np.arange(f.size).reshape(f.shape) == 2, -1, f)), "negative"),
    (lambda v, f: (v[:0], f[:0]), "no vertices"),
    (lambda v, f: (v, f[:0]), "no faces"),
    (lambda v, f: (v, f[:, :2]), "triangles"),
    (lambda v, f: (v[:, :2], f), "shape (V, 3)"),
])
def test_bad_geometry_is_refused(make, msg, t21):
    x, w = t21
    m = trimesh.creation.icosphere(1)
    v, f = make(np.array(m.vertices), np.array(m.faces))
    with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        V.bake(v, f, None, x, w)


def test_core_boundary_validates_without_python_front_end():
    from sdprt import _core

    v = np.zeros((3, 3), np.float32)
    with pytest.raises(ValueError, match="out of range"):
        _core.Grid(v, np.array([[0, 1, 5]], np.int32))
    v[1, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        _core.Grid(v, np.array([[0, 1, 2]], np.int32))


def test_core_refuses_thread_counts_it_cannot_run_and_directions_that_are_not_unit(t21):
    # libgomp aborts the whole process when it cannot make a team (threads = 10^6 asked it for
    # ~480 GB), and a ray along a zero direction never leaves its cell (retrace_rule hung): every
    # binding refuses both with an error that names them, as the Python front end refuses a
    # negative cell size
    from sdprt import _core

    x, w = t21
    m = trimesh.creation.icosphere(1)
    v = np.asarray(m.vertices, np.float32)
    f = np.asarray(m.faces, np.int32)
    n = np.asarray(m.vertex_normals, np.float64)
    R, W = len(v), V.words_per_vertex(len(x))
    g = _core.Grid(v, f, None, 0.0, 1)
    s = _core.Sweep(v, f, v, n, x, np.inf, 1e-4)
    bits = np.zeros((R, W), np.uint32)
    moved = np.zeros(R, np.uint8)
    calls = {
        "Grid": lambda t: _core.Grid(v, f, None, 0.0, t),
        "Grid.update": lambda t: g.update(v, t),
        "trace": lambda t: _core.trace(g, v, n, x, bits, 0, R, np.inf, 1e-4, None, None, "grid", t, None),
        "retrace": lambda t: _core.retrace(g, v, n, x, bits, moved, 0, R, np.inf, 1e-4, None, None, t, None, None),
        "retrace_rule": lambda t: _core.retrace_rule(g, v, n, x, bits, moved, 0, R, np.inf, 1e-4, None, None, None, t),
        "front_words": lambda t: _core.front_words(n, x, t),
        "Sweep": lambda t: _core.Sweep(v, f, v, n, x, np.inf, 1e-4, 0.0, None, t),
        "Sweep.run": lambda t: s.run(0, len(x), t),
        "Sweep.bits": lambda t: s.bits(bits, t),
    }
    for name, call in calls.items():
        for bad in (-1, 10 ** 6):
            with pytest.raises(ValueError, match=f"threads must be 0 \\(all cores\\) or 1..4096, got {bad}"):
                call(bad)
        call(2)  # and a sound count runs
    zero = x.copy()
    zero[5] = 0.0
    for name, call in {
        "trace": lambda d: _core.trace(g, v, n, d, bits, 0, R, np.inf, 1e-4, None, None, "grid", 1, None),
        "retrace_rule": lambda d: _core.retrace_rule(g, v, n, d, bits, None, 0, R, np.inf, 1e-4, None, None, None, 1),
        "Sweep": lambda d: _core.Sweep(v, f, v, n, d, np.inf, 1e-4),
        "front_words": lambda d: _core.front_words(n, d, 1),
    }.items():
        with pytest.raises(ValueError, match=r"directions: row 5 is not a unit vector \(\|x\| = 0"):
            call(zero)
    for backend in ("cpu", "brute", "sweep"):
        with pytest.raises(ValueError, match="cell_size must be finite and >= 0"):
            V.bake(m.vertices, m.faces, None, x, w, backend=backend, cell_size=-1.0)
    with pytest.raises(ValueError, match="cell_size must be finite and >= 0"):
        _core.Grid(v, f, None, -1.0, 1)
    with pytest.raises(ValueError, match="threads must be"):
        V.bake(m.vertices, m.faces, None, x, w, threads=10 ** 6)


@pytest.mark.parametrize("seed", [20, 21])
def test_core_traces_origins_far_from_a_grid_of_tiny_cells(seed):
    # Through the core, which takes coordinates and the offset scale as given: a mesh 1e-21 across
    # whose rays start ~1e-5 away (offset scale 1), 2^50 cells of the grid from it. The near box
    # around such an origin had wrapped to ~2^32 cells and was swept cell by cell (a hang); the
    # cell coordinates now saturate far outside the grid. Every tracer gives brute force's bits.
    from sdprt import _core

    rng = np.random.default_rng(seed)
    v = (rng.normal(size=(18, 3)) * 2.2e-22).astype(np.float32)
    f = rng.integers(0, 18, size=(21, 3)).astype(np.int32)
    n = rng.normal(size=(18, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    x, _ = designs.load(5)
    order = np.arange(18, dtype=np.int64)
    g = _core.Grid(v, f, None, 2.2e-22, 2)
    out = {}
    for method in ("grid", "beam", "brute"):
        out[method] = np.zeros((18, 1), np.uint32)
        _core.trace(g, v, n, x, out[method], 0, 18, 2.2e-25, 1.0, None, None, method, 2, order)
    assert np.array_equal(out["grid"], out["brute"]) and np.array_equal(out["beam"], out["brute"])


@pytest.mark.parametrize("backend", ["cpu", "sweep"])
def test_a_grid_past_the_memory_available_is_refused(backend, monkeypatch):
    # Two triangles over the unit square at a 1/800 cell: ~1.3M (cell, triangle) entries in the
    # hash grid, ~1.3M a node in the sweep's 2D grids. Past the memory available (here a limit
    # of 1 MB) the core refuses before it allocates, naming the grid and the remedy: Linux would
    # grant the allocation and kill the process when its pages are touched. Under the limit the
    # same bake runs, and its bits are brute force's.
    x, w = designs.load(5)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    monkeypatch.setenv("SDPRT_MEMORY_LIMIT", "1M")
    what = "a grid of" if backend == "cpu" else "the sweep's 2D grids"
    with pytest.raises(ValueError, match=f"{what} .* would need about .* more than the 1.0 MB of memory available "
                                         r"\(SDPRT_MEMORY_LIMIT\); .*larger cell"):
        V.bake(v, f, n, x, w, backend=backend, cell_size=1 / 800, threads=2)
    monkeypatch.setenv("SDPRT_MEMORY_LIMIT", "1G")
    r = V.bake(v, f, n, x, w, backend=backend, cell_size=1 / 800, threads=2)
    assert r.stats["grid_entries"] > 1_000_000
    assert np.array_equal(r.bits, V.bake(v, f, n, x, w, backend="brute").bits)
    monkeypatch.setenv("SDPRT_MEMORY_LIMIT", "lots")
    with pytest.raises(ValueError, match="SDPRT_MEMORY_LIMIT=lots is not a size"):
        V.bake(v, f, n, x, w, backend=backend, cell_size=1 / 800)


def test_a_cell_far_too_fine_is_refused_before_the_count():
    # At a 1/100,000 cell the unit square's two triangles cover 1e10 cells: counting them one by
    # one takes minutes; a lower bound from their areas refuses the grid before the count.
    x, w = designs.load(5)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    with pytest.raises(ValueError, match=r"more than 2\^32 entries \(at least 1e\+10\); choose a larger cell size"):
        V.bake(v, f, n, x, w, backend="cpu", cell_size=1e-5)


def test_a_grid_update_past_the_memory_available_is_refused(monkeypatch):
    # A dynamic scene's grid keeps its cell: two triangles 1/100 across grow to the unit square
    # at a 1/800 cell, ~1.3M entries for the cells they enter. Under a 1 MB limit the update is
    # refused before the grid changes, and the same update runs once the memory is there.
    from sdprt import _core

    small = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0.01, 0.01, 0]], np.float32)
    big = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    f = np.array([[0, 1, 2], [1, 3, 2]], np.int32)
    g = _core.Grid(small, f, None, 1 / 800, 2)
    before = g.entries
    monkeypatch.setenv("SDPRT_MEMORY_LIMIT", "1M")
    with pytest.raises(ValueError, match=r"the cells of 2 moved triangles \((at least )?\d+ \(cell, triangle\) entries\) would "
                                         r"need about .* more than the 1.0 MB .*larger cell size"):
        g.update(big, 2)
    assert g.entries == before
    monkeypatch.delenv("SDPRT_MEMORY_LIMIT")
    assert g.update(big, 2) == 2 and g.entries > 1_000_000


def test_a_grid_update_whose_lists_outgrow_the_memory_is_refused_before_it_changes(monkeypatch):
    # One small triangle moves into a cell that holds 100,000 others: what it enters is a few
    # entries, but the cell's list outgrows its room and moves, ~800 KB. Under a 200 KB limit the
    # update is refused before anything changes (it had been checked only after the grid had begun
    # to change); the same update runs once the memory is there, and again back, to the same grid.
    from sdprt import _core

    rng = np.random.default_rng(0)
    c = rng.uniform(0.2, 0.8, size=(100_000, 1, 3))
    cluster = (c + rng.uniform(-0.01, 0.01, size=(100_000, 3, 3))).reshape(-1, 3)
    mover = np.array([[5.4, 0.4, 0.4], [5.5, 0.4, 0.4], [5.4, 0.5, 0.4]])
    v = np.vstack([cluster, mover]).astype(np.float32)
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)
    g = _core.Grid(v, f, None, 1.0, 2)
    before = g.entries
    moved = v.copy()
    moved[-3:, 0] -= 5.0  # into the cluster's cell
    monkeypatch.setenv("SDPRT_MEMORY_LIMIT", "200K")
    with pytest.raises(ValueError, match=r"the lists of \d+ dirty cells \(up to \d+ entries\) would need about "
                                         r".*larger cell size"):
        g.update(moved, 2)
    assert g.entries == before
    monkeypatch.delenv("SDPRT_MEMORY_LIMIT")
    assert g.update(moved, 2) == 1 and g.entries == before
    assert g.update(v, 2) == 1 and g.entries == before


def test_bad_points_are_refused(tmp_path):
    m = trimesh.creation.icosphere(1)
    with pytest.raises(ValueError, match="unit vector"):
        V.bake(m.vertices, m.faces, None, np.array([[1.0, 1.0, 0.0]]))
    with pytest.raises(ValueError, match="empty"):
        V.bake(m.vertices, m.faces, None, np.zeros((0, 3)))
    with pytest.raises(ValueError, match="unknown backend"):
        V.bake(m.vertices, m.faces, None, np.array([[1.0, 0, 0]]), backend="optix")


def test_unreadable_mesh_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        M.load_mesh(tmp_path / "missing.obj")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n")
    with pytest.raises(ValueError, match="bad.ply"):
        M.load_mesh(bad)
    # a file trimesh reads but that holds no triangles says what it does hold
    cloud = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(cloud)
    with pytest.raises(ValueError, match=r"cloud.ply holds no triangles: a point cloud of 10 points"):
        M.load_mesh(cloud)


# -- the command ---------------------------------------------------------------------------------

def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "sdprt", *args], capture_output=True, text=True)


def test_bake_command_writes_npz_and_json(tmp_path, t21):
    m = trimesh.creation.icosphere(2)
    path = tmp_path / "ball.ply"
    m.export(path)
    out = tmp_path / "ball.npz"
    p = run_cli("bake", str(path), "--t", "9", "--out", str(out))
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout.strip().splitlines()[-1])
    for k in ("vertices", "faces", "directions", "backend", "rays_traced", "rays_skipped_hemisphere",
              "seconds_build", "seconds_trace", "seconds_total", "mrays_per_s"):
        assert k in info
    z = np.load(out)
    assert z["bits"].shape == (len(m.vertices), 2) and z["directions"].shape == (50, 3)
    assert z["ao"].dtype == np.float32 and np.allclose(z["ao_normalized"], 1.0)  # convex
    again = V.BakeResult(z["bits"], z["directions"], z["weights"], z["normals"], "cpu")  # the file's own
    assert np.array_equal(z["ao"], again.ao().astype(np.float32))
    assert np.array_equal(z["ao_normalized"], again.ao_normalized().astype(np.float32))
    assert info["rays_traced"] + info["rays_skipped_hemisphere"] == len(m.vertices) * 50


def test_bake_command_points_file_and_refusals(tmp_path):
    m = trimesh.creation.icosphere(1)
    path = tmp_path / "ball.obj"
    m.export(path)
    pts = tmp_path / "p.txt"
    pts.write_text("1 0 0\n0 1 0\n0 0 1\n")
    p = run_cli("bake", str(path), "--points", str(pts), "--out", str(tmp_path / "o.npz"))
    assert p.returncode == 0, p.stderr
    pts.write_text("1 0 0\n0 2 0\n")
    p = run_cli("bake", str(path), "--points", str(pts), "--out", str(tmp_path / "o2.npz"))
    assert p.returncode != 0 and "unit" in p.stderr and not (tmp_path / "o2.npz").exists()
    p = run_cli("bake", str(tmp_path / "nope.obj"))
    assert p.returncode != 0 and "not found" in p.stderr


def test_cuda_backend_refused_clearly_without_device(tmp_path):
    import sdprt

    info = sdprt.backends()["cuda"]
    if info["available"]:
        pytest.skip("a CUDA device is present")
    m = trimesh.creation.icosphere(1)
    path = tmp_path / "ball.obj"
    m.export(path)
    p = run_cli("bake", str(path), "--backend", "cuda", "--out", str(tmp_path / "c.npz"))
    assert p.returncode == 1
    assert "cuda" in p.stderr and "cannot run" in p.stderr and "Traceback" not in p.stderr


def _sat_cells(a, b, c, cell, candidates=None, cells=False):
    """The cells a triangle alone bins into, by the grid's own rule (grid.h: its box grown by
    kCellPad, then tri_box_overlap on every cell of it), in float32 as the core computes it, cell by
    cell over the whole box, or over `candidates` (integer cells, a superset of those it overlaps):
    the count an independent walk gives (cells: the cells themselves, (n, 3) x y z)."""
    f = np.float32
    a, b, c = (np.asarray(p, f) for p in (a, b, c))
    cell = f(cell)
    origin = np.minimum(np.minimum(a, b), c)
    inv = f(1.0) / cell
    pad = cell * f(1.0 / 64.0)
    lo = np.floor((np.minimum(np.minimum(a, b), c) - pad - origin) * inv).astype(int)
    hi = np.floor((np.maximum(np.maximum(a, b), c) + pad - origin) * inv).astype(int)
    if (lo == hi).all():
        return lo[None] if cells else 1
    if candidates is None:
        grids = [g.ravel() for g in np.meshgrid(*[np.arange(lo[i], hi[i] + 1) for i in range(3)], indexing="ij")]
    else:
        inside = ((candidates >= lo) & (candidates <= hi)).all(1)
        grids = list(candidates[inside].T)
    centre = np.stack([origin[i] + (g.astype(f) + f(0.5)) * cell for i, g in enumerate(grids)], axis=1)
    h = cell * f(0.5 + 1.0 / 64.0)
    v0, v1, v2 = a - centre, b - centre, c - centre
    ok = np.ones(len(centre), bool)
    for ax in range(3):
        mn = np.minimum(np.minimum(v0[:, ax], v1[:, ax]), v2[:, ax])
        mx = np.maximum(np.maximum(v0[:, ax], v1[:, ax]), v2[:, ax])
        ok &= ~((mn > h) | (mx < -h))
    v = (v0, v1, v2)
    for E in (v1 - v0, v2 - v1, v0 - v2):
        for i, j, k in ((1, 2, 0), (2, 0, 1), (0, 1, 2)):  # axes x, y, z cross E: (y, z), (z, x), (x, y)
            p = [E[:, i] * w[:, j] - E[:, j] * w[:, i] for w in v]
            r = h * (np.abs(E[:, i]) + np.abs(E[:, j]))
            ok &= ~((np.minimum(np.minimum(p[0], p[1]), p[2]) > r) | (np.maximum(np.maximum(p[0], p[1]), p[2]) < -r))
    e0, e1 = v1 - v0, v2 - v1
    n = np.stack([e0[:, 1] * e1[:, 2] - e0[:, 2] * e1[:, 1], e0[:, 2] * e1[:, 0] - e0[:, 0] * e1[:, 2],
                  e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]], axis=1)
    d = -(n[:, 0] * v0[:, 0] + n[:, 1] * v0[:, 1] + n[:, 2] * v0[:, 2])
    r = h * (np.abs(n[:, 0]) + np.abs(n[:, 1]) + np.abs(n[:, 2]))
    ok &= ~((d > r) | (d < -r))
    return np.stack(grids, axis=1)[ok] if cells else int(ok.sum())


@pytest.mark.parametrize("seed", range(4))
def test_long_slanted_triangles_bin_into_every_cell_they_overlap(seed):
    # a triangle tens of cells long along all three axes is binned row by row (grid.h,
    # for_each_cell) instead of over its whole box: the same cells as the box walk, counted here
    # independently; and the rays see it as brute force does
    from sdprt import _core

    rng = np.random.default_rng(seed)
    for _ in range(5):
        tri = rng.uniform(-1.0, 1.0, (3, 3)).astype(np.float32)
        tri[1] += np.float32(6.0) * rng.choice([-1.0, 1.0], 3).astype(np.float32)  # one corner far off
        cell = float(rng.uniform(0.1, 0.3))
        g = _core.Grid(tri, np.array([[0, 1, 2]], np.int32), None, cell, 1)
        assert g.entries == g.occupied_cells == _sat_cells(tri[0], tri[1], tri[2], g.cell_size) > 64
    ball = trimesh.creation.icosphere(2, radius=1.2)
    tri = rng.uniform(-1.0, 1.0, (3, 3)) + [[0, 0, 0], [7, 7, 7], [0, 3, -5]]
    v = np.concatenate([tri, ball.vertices])
    f = np.concatenate([[[0, 1, 2]], ball.faces + 3])
    n = np.concatenate([np.tile(np.cross(tri[1] - tri[0], tri[2] - tri[0]), (3, 1)), ball.vertex_normals])
    x, _ = designs.load(9)
    a, b, _, _ = bake_both(v, f, n, x, cell_size=0.1)
    assert np.array_equal(a, b) and 0 < np.unpackbits(a.view(np.uint8)).sum() < a.size * 32


@pytest.mark.parametrize("seed", [0, 1])
def test_small_triangles_bin_into_the_cells_their_box_walk_finds(seed):
    # a triangle whose box holds 2..64 cells keeps the cells the count found as a mask of its box,
    # which the write pass reads, and the count tests them four at a time (grid_cpu.cpp, BoxCells):
    # the same cells as the grid's rule, found independently, at box shapes up to 4 x 4 x 4
    from sdprt import _core

    rng = np.random.default_rng(seed)
    sizes = set()
    for _ in range(200):
        cell = 0.25
        ext = rng.uniform(0.0, 0.45, 3)  # per axis, so that boxes take many shapes
        tri = rng.uniform(0.0, 1.0, 3) + rng.uniform(-1.0, 1.0, (3, 3)) * ext
        if rng.random() < 0.4:  # corners on cell faces, edges and corners, where only the padding decides
            tri = np.round(tri / (cell / 4)) * (cell / 4)
        tri = tri.astype(np.float32)
        g = _core.Grid(tri, np.array([[0, 1, 2]], np.int32), None, cell, int(rng.integers(1, 3)))
        box = np.array(g.box[3:]) - np.array(g.box[:3]) + 1
        if not 1 < box.prod() <= 64:
            continue
        sizes.add(int(box.prod()))
        want = _sat_cells(tri[0], tri[1], tri[2], g.cell_size, cells=True)
        assert g.entries == g.occupied_cells == len(want)
        lo, field = g._distance_field()  # 0 exactly at the occupied cells
        got = np.argwhere(field == 0)[:, ::-1] + lo
        assert np.array_equal(got[np.lexsort(got.T)], want[np.lexsort(want.T)])
    assert len(sizes) >= 8 and max(sizes) > 27  # many box shapes, some of more than 3 x 3 x 3


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_the_grids_sort_of_cell_pairs_is_a_stable_sort_by_cell(threads):
    # sort_by_cell (grid_cpu.cpp), an LSD radix sort over the bits the cells span: pairs that come
    # in triangle order must leave sorted by (cell, triangle), as std::sort left them, for spans of
    # one cell, a few bits and the whole 21 bits an axis
    from sdprt import _core

    rng = np.random.default_rng(threads)
    for span in ((0, 0, 0), (3, 0, 1), (255, 255, 127), (2 ** 21 - 1, 5, 2 ** 21 - 1), (1000, 1000, 1000)):
        n = int(rng.integers(1, 50000))
        tris = np.sort(rng.integers(0, 2 ** 32, n, dtype=np.uint64)).astype(np.uint32)  # triangle order
        lo = [int(rng.integers(0, 2 ** 21 - s)) if s < 2 ** 21 - 1 else 0 for s in span]
        xyz = [lo[a] + rng.integers(0, span[a] + 1, n, dtype=np.uint64) for a in range(3)]
        keys = xyz[0] | (xyz[1] << np.uint64(21)) | (xyz[2] << np.uint64(42))
        order = np.lexsort((tris, keys))
        want_k, want_t = keys[order], tris[order]
        _core._sort_cell_pairs(keys, tris, threads)
        assert np.array_equal(keys, want_k) and np.array_equal(tris, want_t), span


def test_a_sliver_across_a_vast_box_bins_layer_by_layer():
    # a thin triangle from one corner of a box of 2^14 cells a side to the other: its box holds 2^42
    # cells in 2^28 rows, which for_each_cell walked row by row (41 s for this one triangle on the
    # development VM); it now walks each layer only over the rows the triangle reaches there (0.09 s).
    # The cells must still be those of the grid's rule, counted independently over the cells
    # within two of the sliver's points
    from sdprt import _core

    cell = 1.0 / 4096
    L = 4.0  # 2^14 cells
    a = np.zeros(3, np.float32)
    b = np.array([L, 0.9 * L, 0.8 * L], np.float32)
    c = b + np.float32(cell) * np.array([0.2, -0.3, 0.1], np.float32)
    tri = np.stack([a, b, c]).astype(np.float32)
    g = _core.Grid(tri, np.array([[0, 1, 2]], np.int32), None, cell, 1)
    assert g.cell_size == np.float32(cell)
    t = np.linspace(0.0, 1.0, 4 * 2 ** 14)[:, None]
    pts = np.concatenate([a + t * (b - a), a + t * (c - a)])
    # the cells as one integer each (21 bits an axis, offset by 2 to stay non-negative): a 1D unique
    # takes a second where the rows' own took 18
    key = np.array([1 << 42, 1 << 21, 1], np.int64)
    base = np.unique((np.floor(pts / cell).astype(np.int64) + 2) @ key)
    offsets = np.stack(np.meshgrid(*[np.arange(-2, 3)] * 3, indexing="ij"), -1).reshape(-1, 3) @ key
    near = np.unique((base[:, None] + offsets[None, :]).ravel())
    near = np.stack([near >> 42, (near >> 21) & ((1 << 21) - 1), near & ((1 << 21) - 1)], axis=1) - 2
    expect = _sat_cells(a, b, c, g.cell_size, near)
    assert g.entries == g.occupied_cells == expect > 3 * 2 ** 14


def test_tracer_inputs_are_unit_exponent_and_device_coordinates():
    # tracer_inputs' centre comes from box_center (per column); its numbers must be those of the
    # axis-0 definition of the centre through unit_exponent and device_coordinates, bit for bit
    rng = np.random.default_rng(4)
    base = rng.normal(size=(2000, 3))
    cases = [base, base * 1e-4 + 1e4, base * 1e4, base * 1e-30, np.zeros((5, 3)), np.array([[1.0, 2.0, 3.0]]),
             np.asfortranarray(base), base.astype(np.float32)]
    for v in cases:
        v64 = np.asarray(v, dtype=np.float64)
        center = 0.5 * (v64.min(axis=0) + v64.max(axis=0))
        e2 = V.unit_exponent(v64, center)
        ref, _ = V.device_coordinates(np.ldexp(v64 - center, -e2), np.zeros(3))
        v32, cell, tmax, e = V.tracer_inputs(v, 0.5, 2.0)
        assert e == e2 and v32.dtype == np.float32 and v32.flags["C_CONTIGUOUS"]
        assert np.array_equal(v32, ref)
        assert cell == math.ldexp(0.5, -e2) and tmax == math.ldexp(2.0, -e2)


def test_unit_float32_rounds_as_ldexp_does_at_every_exponent():
    # the product by 2^-e must give ldexp's floats bit for bit, also where the results are subnormal
    # and where 2^-e itself would overflow or underflow float64 (there it falls back to ldexp)
    rng = np.random.default_rng(11)
    base = rng.normal(size=(300, 3))
    for e in (-1074, -1060, -1000, -999, -126, -40, -1, 0, 1, 40, 149, 999, 1000, 1023):
        v = np.ldexp(base / 8, e)  # |base| < 8: finite at e = 1023
        center = np.ldexp(rng.normal(size=3) / 8, e)
        ref = np.ascontiguousarray(np.ldexp(np.asarray(v) - center, -e), dtype=np.float32)
        out = V.unit_float32(v, center, e)
        assert out.dtype == np.float32 and out.flags["C_CONTIGUOUS"]
        assert np.array_equal(out.view(np.uint32), ref.view(np.uint32)), e
    out = V.unit_float32(np.asfortranarray(base), np.zeros(3), 0)
    assert out.flags["C_CONTIGUOUS"] and np.array_equal(out, base.astype(np.float32))


def test_a_fine_cell_size_is_announced_before_a_slow_grid_build(monkeypatch, capsys):
    # a cell far below the mesh's own makes a grid build that runs for minutes in one call, with no
    # bar: the bake says so first, from the core's lower bound on the entries (the bound the build
    # itself checks against memory), which never exceeds the entries a build makes
    import trimesh

    from sdprt import _core

    m = trimesh.creation.icosphere(3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    x, _ = designs.load(3)
    v32, f32 = v.astype(np.float32), f.astype(np.int32)
    for cell in (0.3, 0.05, 0.01):
        g = _core.Grid(v32, f32, None, cell, 1)
        assert 0 < _core.grid_entries_lower_bound(v32, f32, cell) <= g.entries
    monkeypatch.setattr(V, "SLOW_GRID_ENTRIES", 20_000)  # what a cell of 0.01 makes here
    V.bake(v, f, points=x, backend="cpu", cell_size=0.01)
    note = capsys.readouterr().err
    assert "cell size 0.01 makes a grid of at least" in note and "may take minutes" in note
    for quiet in (dict(), dict(cell_size=0.3), dict(cell_size=0.01, progress=False)):
        V.bake(v, f, points=x, backend="cpu", **quiet)
        assert "makes a grid" not in capsys.readouterr().err
    with pytest.raises(ValueError, match="cell_size must be positive"):
        _core.grid_entries_lower_bound(v32, f32, 0.0)
