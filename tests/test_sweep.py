"""The sweep backend (cuda_ext/include/sdprt/sweep.h): a 2D grid across each design node only
prunes, so its bits equal brute force's, bit for bit, whatever the cell size and thread count."""

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from conftest import closed_meshes_moved, soup
from sdprt import designs
from sdprt import mesh as M
from sdprt import visibility as V


def sweep(v, f, n, x, **kw):
    return V.trace_sweep(v, f, n, x, progress=False, **kw)


def brute(v, f, n, x, **kw):
    return V.trace_cpu(v, f, n, x, method="brute", progress=False, **kw)


def n_set(bits):
    return int(np.unpackbits(bits.view(np.uint8)).sum())


@pytest.mark.parametrize("seed", range(4))
def test_sweep_equals_brute_random_soups(seed, t21):
    rng = np.random.default_rng(seed)
    x, _ = t21
    v, f, n = soup(rng, 300)
    ref, sb = brute(v, f, n, x)
    assert 0 < n_set(ref) < ref.size * 32
    for cell in (0.0, 0.02, 0.3, 5.0):
        for threads in (1, 2):
            b, s = sweep(v, f, n, x, cell_size=cell, threads=threads)
            assert np.array_equal(b, ref), f"cell {cell} threads {threads}"
            assert s["rays_traced"] == sb["rays_traced"]
            assert s["rays_skipped_hemisphere"] == sb["rays_skipped_hemisphere"]


@pytest.mark.parametrize("seed", range(3))
def test_sweep_equals_brute_closed_meshes_under_motion(seed, t21):
    x, _ = t21
    v, f, n = closed_meshes_moved(np.random.default_rng(200 + seed))
    ref, _ = brute(v, f, n, x)
    b, _ = sweep(v, f, n, x)
    assert np.array_equal(b, ref)


def test_sweep_equals_cpu_and_brute_on_shared_meshes(shared, t21):
    x, _ = t21
    rng = np.random.default_rng(11)
    for name in ("spot", "stanford-bunny", "buddha-100k"):
        m = M.load_mesh(shared / "reference" / f"{name}.ply")
        b, s = sweep(m.vertices, m.faces, m.normals, x)
        c, _ = V.trace_cpu(m.vertices, m.faces, m.normals, x, progress=False)
        assert np.array_equal(b, c), name
        idx = rng.choice(m.n_vertices, size=24, replace=False)
        r, _ = brute(m.vertices, m.faces, m.normals, x, receivers=idx)
        assert np.array_equal(b[idx], r), name
        # the depth order and the 2D boxes prune: far fewer tests than triangles per ray
        assert s["triangle_tests"] < 20 * s["rays_traced"]


def test_sweep_max_distance_and_degenerate_triangles(t21):
    x, _ = t21
    rng = np.random.default_rng(4)
    v, f, n = soup(rng, 200)
    p = v[0]
    deg = np.array([p - [1, 0, 0], p, p + [1, 0, 0], p, p, p])  # collinear, and a point
    v2 = np.concatenate([v, deg])
    f2 = np.concatenate([f, np.arange(6).reshape(2, 3) + len(v)])
    n2 = np.concatenate([n, np.tile([0.0, 1.0, 0.0], (6, 1))])
    for d in (np.inf, 0.05, 0.4, 1.5):
        ref, _ = brute(v2, f2, n2, x, max_distance=d)
        b, _ = sweep(v2, f2, n2, x, max_distance=d)
        assert np.array_equal(b, ref), f"max_distance {d}"


def test_sweep_large_plane_caps_its_cells(t21):
    """A plane a million times wider than the model's triangles would ask for ~10^12 cells at the
    mesh's mean edge; the grid grows its cells instead, and the bits stay exact."""
    x, _ = t21
    s = trimesh.creation.icosphere(2, radius=0.01)
    big = np.array([[-1e4, -0.02, -1e4], [1e4, -0.02, -1e4], [1e4, -0.02, 1e4], [-1e4, -0.02, 1e4]])
    v = np.concatenate([s.vertices, big])
    f = np.concatenate([s.faces, np.array([[0, 2, 1], [0, 3, 2]]) + len(s.vertices)])
    n = M.area_weighted_normals(v, f)
    ref, _ = brute(v, f, n, x)
    b, _ = sweep(v, f, n, x)
    assert np.array_equal(b, ref)


def test_sweep_power_of_two_scaling_is_exact(shared, t21):
    x, _ = t21
    m = M.load_mesh(shared / "reference" / "spot.ply")
    v32 = m.vertices.astype(np.float32).astype(np.float64)
    ref, _ = sweep(v32, m.faces, m.normals, x)
    for k in (-100, 100):
        b, _ = sweep(v32 * 2.0 ** k, m.faces, m.normals, x)
        assert np.array_equal(ref, b), f"scale 2^{k}"


def test_sweep_through_bake_and_the_command(tmp_path, t21):
    x, w = t21
    m = trimesh.creation.icosphere(2)
    r = V.bake(m.vertices, m.faces, None, x, w, backend="sweep", progress=False)
    c = V.bake(m.vertices, m.faces, None, x, w, backend="cpu", progress=False)
    assert r.backend == "sweep" and np.array_equal(r.bits, c.bits)
    path = tmp_path / "ico.ply"
    m.export(path)
    out = tmp_path / "o.npz"
    p = subprocess.run([sys.executable, "-m", "sdprt", "bake", str(path), "--backend", "sweep", "--out", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout.strip().splitlines()[-1])
    lm = M.load_mesh(path)  # the file's own (float32, with normals) copy of the mesh
    c = V.bake(lm.vertices, lm.faces, lm.normals, x, w, backend="cpu", progress=False)
    assert info["backend"] == "sweep" and info["rays_traced"] == c.stats["rays_traced"]
    assert np.array_equal(np.load(out)["bits"], c.bits)


def test_sweep_core_boundary_refuses_bad_input(t21):
    from sdprt import _core

    x, _ = t21
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    n = np.tile([0.0, 0.0, 1.0], (3, 1))
    with pytest.raises(ValueError, match="out of range"):
        _core.Sweep(v, np.array([[0, 1, 7]], np.int32), v, n, x, np.inf, 1.0)
    bad = v.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        _core.Sweep(bad, np.array([[0, 1, 2]], np.int32), v, n, x, np.inf, 1.0)
    with pytest.raises(ValueError, match="max_distance"):
        _core.Sweep(v, np.array([[0, 1, 2]], np.int32), v, n, x, -1.0, 1.0)
    s = _core.Sweep(v, np.array([[0, 1, 2]], np.int32), v, n, x, np.inf, 1.0)
    with pytest.raises(ValueError, match="node range"):
        s.run(0, len(x) + 1)
    with pytest.raises(ValueError, match="bits: expected shape"):
        s.bits(np.zeros((2, 8), np.uint32))
    # finite coordinates near FLT_MAX, whose sheared projection overflows float: refused (a
    # grid of non-finite boxes would name cells outside the grid), for any cell size
    huge = np.array([[-3e38, -3e38, -3e38], [3e38, -3e38, 3e38], [3e38, 3e38, -3e38], [0, 0, 3e38]], np.float32)
    hf = np.array([[0, 1, 2], [0, 2, 3], [1, 2, 3]], np.int32)
    hn = np.tile([0.0, 0.0, 1.0], (4, 1))
    for cell in (0.0, 1.0):
        h = _core.Sweep(huge, hf, huge, hn, x, np.inf, 1.0, cell, np.arange(4, dtype=np.int64), 2)
        with pytest.raises(ValueError, match="too large"):
            h.run(0, len(x), 2)
    # no triangles at all: every ray in front of its receiver is open
    e = _core.Sweep(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), v, n, x, np.inf, 1.0)
    st = e.run(0, len(x))
    out = np.zeros((3, (len(x) + 31) // 32), np.uint32)
    e.bits(out)
    assert np.array_equal(V.unpack_bits(out, len(x)), np.tile(x[:, 2] > 0, (3, 1)))
    assert st["rays_traced"] == 3 * int((x[:, 2] > 0).sum()) and st["triangle_tests"] == 0


def test_the_front_list_is_in_fronts_rule_on_exact_zeros():
    # The sweep lists each node's receivers in front four at a time (AVX2) and the rest one by
    # one; both must keep in_front's rule, (n0 x0 + n1 x1) + n2 x2 > 0 in double, where the sum is
    # exactly 0 or -0 (normals and nodes along the axes) as well as near it. With no triangles
    # every ray in front is open, so the bits are that rule.
    from sdprt import _core

    rng = np.random.default_rng(11)
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    x = np.concatenate([axes, designs.load(10)[0], rng.normal(size=(5, 3))])
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    tilt = np.array([[1.0, 1e-300, 0.0], [0.0, -1e-300, 1.0]])  # products that underflow to +-0
    n = np.concatenate([axes, tilt, rng.normal(size=(13, 3))])  # 21: four at a time and one left
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = rng.normal(size=(len(n), 3)).astype(np.float32)
    e = _core.Sweep(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), v, n, x, np.inf, 1.0)
    st = e.run(0, len(x))
    out = np.zeros((len(n), (len(x) + 31) // 32), np.uint32)
    e.bits(out)
    rule = ((n[:, None, 0] * x[None, :, 0] + n[:, None, 1] * x[None, :, 1]) + n[:, None, 2] * x[None, :, 2]) > 0
    assert np.array_equal(V.unpack_bits(out, len(x)), rule)
    assert st["rays_traced"] == int(rule.sum()) and st["rays_skipped_hemisphere"] == rule.size - int(rule.sum())



@pytest.mark.parametrize("threads", [1, 2])
def test_sweep_with_a_mask_equals_the_grid_with_exclude_and_mask(threads):
    # dynamic scenes' rays between objects: the grid excludes the receiver's own object and traces
    # only the rays the mask lets through; the sweep gets the other objects' faces and the mask
    from sdprt import _core, designs

    rng = np.random.default_rng(7)
    v, f, n = soup(rng, 300)
    v, f = v.astype(np.float32), f.astype(np.int32)
    obj = (np.arange(len(f)) % 3).astype(np.int32)
    x, _ = designs.load(9)
    W = (len(x) + 31) // 32
    mask = rng.integers(0, 2**32, size=(len(v), W), dtype=np.uint64).astype(np.uint32)
    scale = V.offset_scale(v)
    grid = np.zeros((len(v), W), np.uint32)
    sg = _core.trace(_core.Grid(v, f, obj, 0.0, 1), v, n, x, grid, 0, len(v), np.inf, scale,
                     np.full(len(v), 1, np.int32), mask, "grid", threads, None)
    order = rng.permutation(len(v)).astype(np.int64)
    sw = _core.Sweep(v, f[obj != 1], v, n, x, np.inf, scale, 0.0, order, threads, mask=mask)
    ss = sw.run(0, len(x), threads)
    out = np.zeros_like(grid)
    sw.bits(out, threads)
    assert np.array_equal(out, grid)
    assert not np.any(out & ~mask)  # a ray the mask stops has bit 0
    for k in ("rays_traced", "rays_skipped_mask", "rays_skipped_hemisphere"):
        assert ss[k] == sg[k] > 0, k
    with pytest.raises(ValueError, match="mask: expected shape"):
        _core.Sweep(v, f, v, n, x, np.inf, scale, 0.0, None, 1, mask=mask[:, :1])


def _sphere_sweep(t=21, subdivisions=4):
    from sdprt import _core, designs

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.ascontiguousarray(s.vertices, np.float32)
    f = np.ascontiguousarray(s.faces, np.int32)
    n = np.ascontiguousarray(s.vertex_normals, np.float64)
    x, _ = designs.load(t)
    return lambda: _core.Sweep(v, f, v, n, x, np.inf, V.offset_scale(v), 0.0, None, 2), x, len(v)


def test_one_polled_call_gives_the_chunked_calls_bits_and_a_rising_count():
    # trace_sweep runs all nodes in one call on a worker thread and polls nodes_done for its bar
    from sdprt.progress import run_polled

    make, x, nv = _sphere_sweep()
    a = make()
    seen = []
    st = run_polled(lambda: a.run(0, len(x), 2), lambda: a.nodes_done, seen.append, a.cancel, interval=0.001)
    b = make()
    chunked = [b.run(k, min(k + 50, len(x)), 1) for k in range(0, len(x), 50)]
    assert seen == sorted(seen) and seen[-1] == len(x) == a.nodes_done
    for k in ("rays_traced", "rays_skipped_hemisphere", "triangle_tests"):
        assert st[k] == sum(c[k] for c in chunked) > 0, k
    ba, bb = (np.zeros((nv, (len(x) + 31) // 32), np.uint32) for _ in range(2))
    a.bits(ba, 1)
    b.bits(bb, 1)
    assert np.array_equal(ba, bb)


def test_a_cancelled_sweep_stops_and_says_so():
    from sdprt.progress import run_polled

    make, x, _ = _sphere_sweep(t=125, subdivisions=5)  # seconds of work: the interrupt comes first
    sw = make()
    sw.cancel()
    with pytest.raises(RuntimeError, match="cancelled"):
        sw.run(0, len(x), 1)
    assert sw.entries == 0  # no node was binned
    # Ctrl-C while polling: the worker is told to stop, waited for, and the interrupt goes on
    part = make()
    part.run(0, 50, 2)
    whole = part.entries * len(x) / 50  # about what a whole run bins
    sw = make()

    def interrupt(done):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_polled(lambda: sw.run(0, len(x), 2), lambda: sw.nodes_done, interrupt, sw.cancel, interval=0.001)
    assert sw.nodes_done == len(x)  # run() has returned
    assert sw.entries < whole / 4


def test_a_real_ctrl_c_during_a_polled_sweep_waits_for_the_worker():
    # A real SIGINT interrupts this thread's wait; a Thread.join so interrupted can report the worker
    # as stopped while it still runs (CPython 3.11), and a process that then exits with the worker
    # inside OpenMP code aborts. run_polled must re-raise only once the sweep has returned.
    import signal
    import threading

    from sdprt.progress import run_polled

    make, x, _ = _sphere_sweep(t=125, subdivisions=5)  # seconds of work: the signal comes first
    sw = make()
    fired = threading.Event()

    def interrupt():
        fired.set()
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    timer = threading.Timer(0.3, interrupt)
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            run_polled(lambda: sw.run(0, len(x), 2), lambda: sw.nodes_done, lambda done: None, sw.cancel)
    finally:
        timer.cancel()
        timer.join()
        signal.signal(signal.SIGINT, old)
    assert fired.is_set()
    assert sw.nodes_done == len(x)  # every node swept or skipped: run() has returned


def test_a_cancel_token_stops_a_bake_running_on_another_thread():
    # the viewer bakes on a thread of its own and, when its window closes, cancels the bake
    # through a Cancel token instead of waiting for it
    import threading

    from sdprt.progress import Cancel, cancellable

    s = trimesh.creation.icosphere(subdivisions=5)
    x, _ = designs.load(125)  # seconds of work: the cancel comes first
    make, _, _ = _sphere_sweep(t=125, subdivisions=5)
    part = make()
    part.run(0, 50, 2)
    whole = part.entries * len(x) / 50  # about what a whole bake bins
    token = Cancel()
    out = {}

    def work():
        try:
            with cancellable(token):
                V.trace_sweep(s.vertices, s.faces, s.vertex_normals, x, threads=2, progress=False)
        except RuntimeError as e:
            out["error"] = e

    th = threading.Thread(target=work)
    th.start()
    while not token.running_sweeps and th.is_alive():  # until the sweep is under way
        threading.Event().wait(0.001)
    token.cancel()
    th.join(60)
    assert not th.is_alive()
    assert "cancelled" in str(out.get("error"))
    (sw,) = token.stopped
    assert sw.nodes_done == len(x)  # run() has returned
    assert sw.entries < whole / 4
    # a sweep begun under a token already cancelled never bins a node; without a token, nothing
    # changes
    with cancellable(token), pytest.raises(RuntimeError, match="cancelled"):
        V.trace_sweep(s.vertices, s.faces, s.vertex_normals, x[:64], progress=False)
    assert token.stopped[-1].entries == 0
    bits, _ = V.trace_sweep(s.vertices, s.faces, s.vertex_normals, x[:64], progress=False)
    assert bits.any()


def test_a_cell_far_below_the_extent_grows_to_a_grid_that_fits():
    # A cell size 1e-30 against an extent of 1e23 (through the core, which takes coordinates as
    # given): the cell grows until the node's grid fits. Its counts once overflowed int64 and
    # wrapped into a one-cell grid that the boxes wrote outside of (a crash). The bits are brute
    # force's.
    from sdprt import _core

    rng = np.random.default_rng(7)
    v = (rng.normal(size=(38, 3)) * 1.36e23).astype(np.float32)
    f = rng.integers(0, 38, size=(55, 3)).astype(np.int32)
    n = rng.normal(size=(38, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    x = designs.load(9)[0][:4]  # four nodes: each grows to the largest grid, 2^22 cells
    order = np.arange(38, dtype=np.int64)
    for cell in (1e-30, 0.0):
        s = _core.Sweep(v, f, v, n, x, np.inf, 1.0, cell, order, 2)
        s.run(0, len(x), 2)
        bits = np.zeros((38, (len(x) + 31) // 32), np.uint32)
        s.bits(bits)
        g = _core.Grid(v, f, None, 0.0, 2)
        ref = np.zeros_like(bits)
        _core.trace(g, v, n, x, ref, 0, 38, np.inf, 1.0, None, None, "brute", 2, order)
        assert np.array_equal(bits, ref)


def test_the_wide_box_passes_write_the_scalar_records(tmp_path):
    # The box pass places eight triangles at a time with AVX2, four in SSE2 (SDPRT_NO_AVX2): the
    # cells, spans, lanes and depth key of each record. SDPRT_SCALAR_BOXES makes every record come
    # from the scalar place_box, as in a build without SSE2. The same records give the same
    # entries, the same candidates and the same bits; a lane or a cell placed differently changes
    # the counts or the bits. Triangles of every size: the 2 x 2 fast path and the general one,
    # boxes reaching the grid's last row and column.
    rng = np.random.default_rng(11)
    m = trimesh.creation.icosphere(subdivisions=3)
    sv, sf, _ = soup(rng, 301)
    big = rng.normal(size=(9, 3)) * 1.5
    v = np.concatenate([m.vertices, sv, big])
    f = np.concatenate([m.faces, sf + len(m.vertices), np.arange(9).reshape(3, 3) + len(m.vertices) + len(sv)])
    v = v.astype(np.float32).astype(np.float64)
    n = M.area_weighted_normals(v, f)
    x, _ = designs.load(9)
    np.savez(tmp_path / "in.npz", v=v, f=f, n=n, x=x)
    code = ("import sys, numpy as np; from sdprt import visibility as V; d = np.load(sys.argv[1]); "
            "b, st = V.trace_sweep(d['v'], d['f'], d['n'], d['x'], cell_size=0.05, progress=False); "
            "np.save(sys.argv[2], b); print(st['grid_entries'], st['triangle_tests'])")
    out = {}
    runs = {"avx2": ("0", "0"), "scalar": ("1", "0"), "sse2": ("0", "1"), "scalar, four-wide tests": ("1", "1")}
    for name, flags in runs.items():
        env = dict(__import__("os").environ, SDPRT_SCALAR_BOXES=flags[0], SDPRT_NO_AVX2=flags[1])
        p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "in.npz"), str(tmp_path / f"{len(out)}.npy")],
                           env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        out[name] = (p.stdout.strip().split(), np.load(tmp_path / f"{len(out)}.npy"))
    # the same entries and triangle tests (the rays tested four at a time count their tests apart)
    assert out["avx2"][0] == out["scalar"][0]
    assert out["sse2"][0] == out["scalar, four-wide tests"][0]
    ref, _ = brute(v, f, n, x)
    for name in out:
        assert np.array_equal(out[name][1], ref), name


def test_the_four_wide_path_gives_the_eight_wide_paths_bits(tmp_path):
    # With AVX2 the sweep scans lists and tests triangles eight at a time; SDPRT_NO_AVX2 makes it
    # take the four-wide SSE2 path a processor without AVX2 takes. Both must give brute's bits.
    rng = np.random.default_rng(5)
    m = trimesh.creation.icosphere(subdivisions=3)
    sv, sf, _ = soup(rng, 300)
    v = np.concatenate([m.vertices, sv])
    f = np.concatenate([m.faces, sf + len(m.vertices)])
    v = v.astype(np.float32).astype(np.float64)
    n = M.area_weighted_normals(v, f)
    x, _ = designs.load(21)
    np.savez(tmp_path / "in.npz", v=v, f=f, n=n, x=x)
    # And on one grid (a given cell size) both paths gather the same candidates: scan_list_avx2,
    # its masked last block included, lists exactly what the scalar loop would. On the convex
    # sphere alone every ray is open, so both test every candidate and count the same tests (a
    # blocked ray stops at its first hit group, of four or eight).
    nv = len(m.vertices)
    code = ("import sys, numpy as np; from sdprt import visibility as V, _core; d = np.load(sys.argv[1]); "
            "b, _ = V.trace_sweep(d['v'], d['f'], d['n'], d['x'], progress=False); "
            f"sv, sf = d['v'][:{nv}], d['f'][:{len(m.faces)}]; "
            "sb, st = V.trace_sweep(sv, sf, d['n'][:len(sv)], d['x'], cell_size=0.15, progress=False); "
            "open_ = int(np.unpackbits(sb.view(np.uint8)).sum()); "
            "np.save(sys.argv[2], b); print(_core.has_hit8(), st['triangle_tests'], open_ == st['rays_traced'])")
    out = {}
    for flag in ("0", "1"):
        env = dict(__import__("os").environ, SDPRT_NO_AVX2=flag)
        p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "in.npz"), str(tmp_path / f"b{flag}.npy")],
                           env=env, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        out[flag] = (p.stdout.strip(), np.load(tmp_path / f"b{flag}.npy"))
    assert out["1"][0].split()[0] == "False"  # the four-wide path ran
    assert out["0"][0].split()[2] == out["1"][0].split()[2] == "True"  # every sphere ray open
    assert out["0"][0].split()[1] == out["1"][0].split()[1]  # the same candidates on the same grid
    ref, _ = brute(v, f, n, x)
    assert np.array_equal(out["0"][1], ref) and np.array_equal(out["1"][1], ref)
