"""The CUDA backend: selection and refusal everywhere, identical bits where a GPU is present."""

import subprocess
import sys

import numpy as np
import pytest
import trimesh

import sdprt
from sdprt import mesh as M
from sdprt import visibility as V

CUDA = sdprt.backends()["cuda"]
gpu = pytest.mark.skipif(not CUDA["available"], reason=f"no usable CUDA device: {CUDA['reason']}")
# An SDPRT_CUDA_EMU build (cuda_ext/emu) runs these same tests on an emulated device on the host:
# every kernel and call of the backend, a few million lanes a second, so the largest cases are
# left to a GPU.
EMULATED = bool(CUDA.get("emulated"))


def test_cuda_entry_says_why():
    assert set(CUDA) >= {"compiled", "available", "reason"}
    if not CUDA["available"]:
        assert CUDA["reason"]


def test_cuda_refused_without_device_never_falls_back():
    if CUDA["available"]:
        pytest.skip("a CUDA device is present")
    m = trimesh.creation.icosphere(1)
    x = np.eye(3)
    with pytest.raises(RuntimeError, match="cuda"):
        V.bake(m.vertices, m.faces, None, x, backend="cuda")
    # 'auto' is the explicit choice that picks what can run
    r = V.bake(m.vertices, m.faces, None, x, backend="auto")
    assert r.backend == "sweep"  # the fastest exact CPU backend, same bits as cpu
    assert np.array_equal(r.bits, V.bake(m.vertices, m.faces, None, x, backend="cpu").bits)


def test_cuda_compiled_when_nvcc_was_found():
    # .ci/run sets SDPRT_EXPECT_CUDA=1 when nvcc is on the machine that built the package
    import os

    if os.environ.get("SDPRT_EXPECT_CUDA") != "1":
        pytest.skip("the build was not asked to include CUDA (SDPRT_EXPECT_CUDA unset)")
    assert CUDA["compiled"], "nvcc was found at build time but the CUDA sources were not compiled in"


@gpu
@pytest.mark.gpu
def test_cuda_selftest_runs_shared_code_on_device():
    from sdprt import _core

    assert _core.cuda_selftest() == 1


@gpu
@pytest.mark.gpu
@pytest.mark.parametrize("t", [5, 21])
def test_cuda_equals_cpu_on_random_soups_and_closed_meshes(t):
    from sdprt import designs

    x, w = designs.load(t)
    rng = np.random.default_rng(t)
    c = rng.uniform(-1, 1, size=(400, 1, 3))
    v = (c + rng.normal(scale=0.3, size=(400, 3, 3))).reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    n = rng.normal(size=v.shape)
    for verts, faces, normals in ((v, f, n), (trimesh.creation.icosphere(3).vertices, trimesh.creation.icosphere(3).faces, None)):
        a = V.bake(verts, faces, normals, x, w, backend="cpu", progress=False)
        b = V.bake(verts, faces, normals, x, w, backend="cuda", progress=False)
        assert np.array_equal(a.bits, b.bits)
        assert a.stats["rays_traced"] == b.stats["rays_traced"]


@gpu
@pytest.mark.gpu
@pytest.mark.parametrize("name", ["spot", "stanford-bunny", "buddha-100k"])
@pytest.mark.parametrize("t", [21, 50])
def test_cuda_equals_cpu_on_shared_meshes(shared, name, t):
    from sdprt import cuda_backend, designs

    if EMULATED and t > 21 and name != "spot":
        pytest.skip("on the emulated device, t = 50 on spot only (the larger meshes take minutes on the host)")

    x, w = designs.load(t)
    m = M.load_mesh(shared / "reference" / f"{name}.ply")
    a = V.bake(m.vertices, m.faces, m.normals, x, w, backend="cpu", progress=False)
    b = V.bake(m.vertices, m.faces, m.normals, x, w, backend="cuda", progress=False)
    assert np.array_equal(a.bits, b.bits), f"{np.count_nonzero(a.bits != b.bits)} words differ"
    c, s = cuda_backend.bake(m, x, near_field=True, progress=False)  # the shared-memory kernel
    assert s["near_field"] and np.array_equal(a.bits, c), f"near field: {np.count_nonzero(a.bits != c)} words differ"


@gpu
@pytest.mark.gpu
def test_cuda_bounded_launches_give_the_same_bits():
    from sdprt import cuda_backend, designs

    x, _ = designs.load(21)
    m = M.from_arrays(trimesh.creation.icosphere(3).vertices, trimesh.creation.icosphere(3).faces)
    a, s1 = cuda_backend.bake(m, x, launch_receivers=7, progress=False)
    b, s2 = cuda_backend.bake(m, x, progress=False)
    assert s1["launches"] > s2["launches"] and np.array_equal(a, b)


def test_bake_cli_cuda_exit_code_without_device(tmp_path):
    if CUDA["available"]:
        pytest.skip("a CUDA device is present")
    m = trimesh.creation.icosphere(1)
    p = tmp_path / "m.obj"
    m.export(p)
    r = subprocess.run([sys.executable, "-m", "sdprt", "bake", str(p), "--backend", "cuda"], capture_output=True, text=True)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "cannot run" in r.stderr


@gpu
@pytest.mark.gpu
@pytest.mark.parametrize("seed", range(3))
def test_cuda_retrace_equals_the_rule_run_on_the_host(seed):
    """One update of a two-object grid, traced by the device and by the same rule on the host
    (include/sdprt/retrace.h): the same words, the same changed indices and every counter equal,
    for receivers that moved, that stayed, and a full trace (moved=None)."""
    from conftest import ball_on_floor

    from sdprt import _core, designs
    from sdprt.visibility import offset_scale

    rng = np.random.default_rng(seed)
    x, _ = designs.load(9)
    W = (len(x) + 31) // 32
    v, f, obj, ex, nrm, n_floor = ball_on_floor()
    pos = np.ascontiguousarray(v)
    scale = offset_scale(v)
    g = _core.Grid(v, f, obj, 0.0, 1)
    bits = np.zeros((len(pos), W), np.uint32)
    s_dev, _ = _core.cuda_retrace(g, pos, nrm, x, bits, None, 0, len(pos), np.inf, scale, ex)
    ref = np.zeros_like(bits)
    s_rule, _ = _core.retrace_rule(g, pos, nrm, x, ref, None, 0, len(pos), np.inf, scale, ex)
    assert np.array_equal(bits, ref) and s_dev == s_rule
    v2 = v.copy()
    v2[n_floor:] += rng.uniform(-0.3, 0.3, 3).astype(np.float32)
    g.update(v2, 1)
    pos2 = np.ascontiguousarray(v2)
    moved = np.zeros(len(pos), np.uint8)
    moved[n_floor:] = 1
    a, b = bits.copy(), bits.copy()
    s_dev, ch_dev = _core.cuda_retrace(g, pos2, nrm, x, a, moved, 0, len(pos), np.inf, scale, ex)
    s_rule, ch_rule = _core.retrace_rule(g, pos2, nrm, x, b, moved, 0, len(pos), np.inf, scale, ex)
    assert np.array_equal(a, b) and list(ch_dev) == list(ch_rule) and s_dev == s_rule
    assert s_rule["rays_skipped_clean"] > 0 and len(ch_rule) > 0


class _RuleOnHost:
    """sdprt._core with cuda_retrace replaced by the same rule run on the host (retrace_rule)."""

    def __init__(self, core):
        self._c = core
        self.cuda_retrace = core.retrace_rule

    def __getattr__(self, name):
        return getattr(self._c, name)


@gpu
@pytest.mark.gpu
@pytest.mark.parametrize("seed", range(3))
def test_cuda_dynamic_scene_equals_cpu_under_random_motion(seed):
    """Issue 7 on the device: after random rigid motions and deformations, the cuda backend's
    incremental bits equal the cpu backend's and a full bake's, and the changed words agree; every
    counter equals that of the same rule run on the host (include/sdprt/retrace.h), ray for ray."""
    from test_dynamic import make_scene

    from sdprt import _core, designs
    from sdprt.dynamic import DynamicScene

    x, w = designs.load(7)
    scene = make_scene(seed, n_objects=4, max_distance=None if seed % 2 else 1.5, still_objects=(0,) if seed else ())
    dev = DynamicScene(scene, x, w, backend="cuda")
    rule = DynamicScene(scene, x, w, backend="cuda")
    rule._core = _RuleOnHost(_core)
    cpu = DynamicScene(scene, x, w, backend="cpu")
    for d in (dev, rule, cpu):
        d.bake_full(0)
    assert np.array_equal(dev.bits(), cpu.bits())
    for t in range(1, 6):
        ra, rr, rb = dev.step(t), rule.step(t), cpu.step(t)
        assert np.array_equal(dev.bits(), cpu.bits()), f"seed {seed} step {t}"
        assert np.array_equal(np.sort(ra.changed_words), np.sort(rb.changed_words))
        assert ra.counters == rr.counters, (seed, t)
        full = DynamicScene(scene, x, w, backend="cuda")
        full.bake_full(t)
        assert np.array_equal(dev.bits(), full.bits())


@gpu
@pytest.mark.gpu
def test_cuda_shipped_scene_incremental_equals_full(tmp_path):
    for name in ("default", "flag"):
        out = {}
        for inc in (False, True):
            o = tmp_path / f"{name}-{inc}.npz"
            cmd = [sys.executable, "-m", "sdprt", "bake", name, "--t", "21", "--frame", "6", "--backend", "cuda",
                   "--out", str(o)] + (["--incremental"] if inc else [])
            p = subprocess.run(cmd, capture_output=True, text=True)
            assert p.returncode == 0, p.stderr
            out[inc] = np.load(o)["bits"]
        assert np.array_equal(out[False], out[True]), name


@gpu
@pytest.mark.gpu
@pytest.mark.parametrize("seed", range(3))
def test_cuda_grid_mirror_copies_only_what_an_update_changed(seed):
    """The device keeps its mirror of a host grid between retraces and brings it up to date from
    the update's record of what it changed (cuda_mirror_stats counts the copies and bytes): after
    each small move the same bits and changed words as the host-run rule over the host grid, and
    a fraction of the whole grid's bytes; two updates without a retrace between them, or a move
    large enough to re-lay the table, copy it whole, with the same bits. Once a step's buffers are
    made, the same step again allocates nothing on the device."""
    from sdprt import _core, designs
    from sdprt.mesh import area_weighted_normals
    from sdprt.visibility import offset_scale

    rng = np.random.default_rng(seed)
    x, _ = designs.load(9)
    W = (len(x) + 31) // 32
    # a small ball (80 triangles) over a finely cut floor (3,072): an update touches a few cells
    floor = trimesh.creation.box((4, 0.1, 4)).subdivide().subdivide().subdivide().subdivide()
    ball = trimesh.creation.icosphere(1, radius=0.2)
    ball.apply_translation([0, 0.4, 0])
    n_floor = len(floor.vertices)
    v = np.concatenate([floor.vertices, ball.vertices]).astype(np.float32)
    f = np.concatenate([floor.faces, ball.faces + n_floor]).astype(np.int32)
    obj = np.concatenate([np.zeros(len(floor.faces)), np.ones(len(ball.faces))]).astype(np.int32)
    ex = np.concatenate([np.zeros(n_floor), np.ones(len(ball.vertices))]).astype(np.int32)
    nrm = np.ascontiguousarray(np.concatenate([area_weighted_normals(floor.vertices, floor.faces),
                                               area_weighted_normals(ball.vertices, ball.faces)]))
    scale = offset_scale(v)
    g = _core.Grid(v, f, obj, 0.0, 1)
    dev = np.zeros((len(v), W), np.uint32)
    _core.cuda_retrace(g, np.ascontiguousarray(v), nrm, x, dev, None, 0, len(v), np.inf, scale, ex)
    ref = dev.copy()
    s0 = _core.cuda_mirror_stats(g)
    assert s0["full_copies"] == 1 and s0["incremental"] == 0 and s0["bytes_last"] > 0
    whole = s0["bytes_last"]
    moved = np.zeros(len(v), np.uint8)
    moved[n_floor:] = 1
    cur = v.copy()

    def step(shift, retrace=True):
        nonlocal cur
        cur = cur.copy()
        cur[n_floor:] += shift.astype(np.float32)
        g.update(cur, 1)
        if not retrace:
            return
        pos = np.ascontiguousarray(cur)
        s_dev, ch_dev = _core.cuda_retrace(g, pos, nrm, x, dev, moved, 0, len(v), np.inf, scale, ex)
        s_rule, ch_rule = _core.retrace_rule(g, pos, nrm, x, ref, moved, 0, len(v), np.inf, scale, ex)
        assert np.array_equal(dev, ref) and list(ch_dev) == list(ch_rule) and s_dev == s_rule

    for k in range(4):
        step(rng.uniform(-0.05, 0.05, 3))
        s = _core.cuda_mirror_stats(g)
        assert s["full_copies"] == 1 and s["incremental"] == k + 1
        assert 0 < s["bytes_last"] < whole / 4, (s["bytes_last"], whole)
    step(rng.uniform(-0.05, 0.05, 3), retrace=False)
    step(rng.uniform(-0.05, 0.05, 3))  # two updates since the mirror's generation: copied whole
    s = _core.cuda_mirror_stats(g)
    assert s["full_copies"] == 2 and s["incremental"] == 4
    # a walk along the floor and past it, into cells no list held: fresh lists at the pool's end,
    # until the device's pool outgrows its buffer (its old entries moved on the device; 22 steps)
    grown = s["pool_grown"]
    for _ in range(40):
        step(np.array([0.5, 0.0, 0.0]))
        if _core.cuda_mirror_stats(g)["pool_grown"] > grown:
            break
    s = _core.cuda_mirror_stats(g)
    assert s["pool_grown"] > grown and s["full_copies"] == 2
    step(v[n_floor:].mean(0) - cur[n_floor:].mean(0))  # back over the floor: its old lists read
    assert _core.cuda_mirror_stats(g)["full_copies"] == 2
    step(np.array([40.0, 0.0, 0.0]))  # far away: new cells past the table's room, re-laid
    s = _core.cuda_mirror_stats(g)
    assert s["generation"] == s["full_copies"] + s["incremental"] + 1  # + the update it missed
    # back over the floor, then one small move back and forth: once the buffers of such a step
    # are made (the mirror's uploads of its changes, the receivers' rows), it allocates nothing
    step(v[n_floor:].mean(0) - cur[n_floor:].mean(0))
    d = np.array([0.03, 0.0, 0.01])
    allocations = []
    for k in range(6):
        step(d if k % 2 == 0 else -d)
        allocations.append(_core.cuda_mirror_stats(g)["allocations_last"])
    assert allocations[-3:] == [0, 0, 0], allocations
    assert _core.cuda_mirror_stats(g)["allocations_total"] > 0


@gpu
@pytest.mark.gpu
def test_cuda_receivers_stay_on_the_device_between_retraces():
    """A call site's inputs and bits stay on the device (cuda_mirror_stats counts what each call
    sends): a call sends only the rows and words that differ from what the device holds, nothing
    when nothing changed, not the words the last retrace itself wrote, and exactly the words the
    host changed behind its back; the bits equal the host-run rule's throughout. Call sites past
    the eight it keeps push out the least recently used."""
    from sdprt import _core, designs
    from sdprt.mesh import area_weighted_normals
    from sdprt.visibility import offset_scale

    x, _ = designs.load(9)
    W = (len(x) + 31) // 32
    floor = trimesh.creation.box((4, 0.1, 4)).subdivide().subdivide().subdivide()
    ball = trimesh.creation.icosphere(1, radius=0.3)
    ball.apply_translation([0, 0.5, 0])
    n_floor, n_ball = len(floor.vertices), len(ball.vertices)
    v = np.concatenate([floor.vertices, ball.vertices]).astype(np.float32)
    f = np.concatenate([floor.faces, ball.faces + n_floor]).astype(np.int32)
    obj = np.concatenate([np.zeros(len(floor.faces)), np.ones(len(ball.faces))]).astype(np.int32)
    ex = np.concatenate([np.zeros(n_floor), np.ones(n_ball)]).astype(np.int32)
    nrm = np.ascontiguousarray(np.concatenate([area_weighted_normals(floor.vertices, floor.faces),
                                               area_weighted_normals(ball.vertices, ball.faces)]))
    R = len(v)
    assert n_ball < R // 4  # so that the ball's rows go as rows, not as the whole array
    scale = offset_scale(v)
    g = _core.Grid(v, f, obj, 0.0, 1)
    dev = np.zeros((R, W), np.uint32)
    ref = dev.copy()

    def call(pos, moved, bits=None, refbits=None):
        bits = dev if bits is None else bits
        refbits = ref if refbits is None else refbits
        s_dev, ch_dev = _core.cuda_retrace(g, pos, nrm, x, bits, moved, 0, R, np.inf, scale, ex)
        s_rule, ch_rule = _core.retrace_rule(g, pos, nrm, x, refbits, moved, 0, R, np.inf, scale, ex)
        assert np.array_equal(bits, refbits) and list(ch_dev) == list(ch_rule) and s_dev == s_rule
        return _core.cuda_mirror_stats(g)

    pos = np.ascontiguousarray(v)
    s = call(pos, None)
    whole_inputs = 12 * R + 24 * R + 24 * len(x) + 4 * R
    assert s["receiver_sets"] == 1 and s["inputs_bytes_last"] == whole_inputs and s["bits_bytes_last"] == 4 * R * W
    assert dev.any()
    s = call(pos, None)  # the same call again: nothing to send
    assert s["inputs_bytes_last"] == 0 and s["bits_bytes_last"] == 0
    moved = np.zeros(R, np.uint8)
    moved[n_floor:] = 1
    for k in range(3):  # the ball moves: its rows of positions; the bits the device wrote stay there
        pos = np.ascontiguousarray(pos.copy())
        pos[n_floor:] += np.float32(0.05)
        g.update(pos, 1)
        s = call(pos, moved)
        rows = n_ball * (8 + 12)
        assert s["inputs_bytes_last"] == rows + (R if k == 0 else 0), (k, s)  # moved: sent once
        assert s["bits_bytes_last"] == 0
    # the host changes words behind the device's back: exactly those go, with their indices
    at = [(3, 0), (n_floor + 2, W - 1), (R - 1, 0)]
    for r, w in at:
        dev[r, w] ^= 0x5
        ref[r, w] ^= 0x5
    s = call(pos, moved)
    assert s["bits_bytes_last"] == len(at) * (8 + 4) and s["inputs_bytes_last"] == 0
    # another call site (another bits array): a set of its own, sent whole
    other, other_ref = np.zeros_like(dev), np.zeros_like(dev)
    s = call(pos, None, other, other_ref)
    assert s["receiver_sets"] == 2 and s["bits_bytes_last"] == 4 * R * W
    s = call(pos, moved)  # the first site is still held
    assert s["bits_bytes_last"] == 0 and s["inputs_bytes_last"] == 0
    sites = [(np.zeros_like(dev), np.zeros_like(dev)) for _ in range(8)]
    for b, rb in sites:
        s = call(pos, None, b, rb)
    assert s["receiver_sets"] == 8
    s = call(pos, moved)  # pushed out by the eight since: sent whole again, the same bits
    assert s["bits_bytes_last"] == 4 * R * W and s["inputs_bytes_last"] == whole_inputs + R
