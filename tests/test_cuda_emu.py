"""The emulated device (cuda_ext/emu, an SDPRT_CUDA_EMU build): that it refuses what a GPU would
fault or hang on, so that tests/test_cuda.py passing on it says something about the kernels.
Skipped in the other builds."""

import subprocess
import sys

import numpy as np
import pytest

import sdprt

CUDA = sdprt.backends()["cuda"]
emulated = pytest.mark.skipif(not CUDA.get("emulated"), reason="not an SDPRT_CUDA_EMU build")

# what each scenario of _core.cuda_emu_checks() must be told (a phrase of the error, or "ok")
EXPECTED = {
    "lane leaves before a full-mask ballot": "left its kernel while the rest of its warp waited",
    "lanes of a warp at different kinds of sync": "deadlock",
    "launch of no blocks": "invalid configuration",
    "block of 2048 threads": "invalid configuration",
    "kernel given a host pointer": "parameter 0 is not device memory",
    "kernel given a view of host memory": "parameter 0 (its field tri) is not device memory",
    "host-to-device copy into host memory": "destination of 4 bytes is not inside one device allocation",
    "copy past the end of an allocation": "destination of 260 bytes is not inside one device allocation",
    "host-to-device copy from device memory": "source of 4 bytes is device memory",
    "scan of host memory": "illegal address",
    "scan past the end of an allocation": "260 bytes that are not inside one device allocation",
    "well-formed ballot, __syncwarp, __syncthreads and shared memory": "ok",
    "32-bit scan wraps": "ok",
    "a block reads shared memory before writing it": "ok",
}


@emulated
def test_emulated_device_refuses_each_misuse_and_runs_a_well_formed_kernel():
    from sdprt import _core

    got = dict(_core.cuda_emu_checks())
    assert set(got) == set(EXPECTED)
    for scenario, phrase in EXPECTED.items():
        assert phrase in got[scenario], (scenario, got[scenario])
    # the checks leave no sticky error behind: the device still bakes
    assert _core.cuda_selftest() == 1


@emulated
@pytest.mark.parametrize("kind, phrase", [(0, "the host touched device allocation"),
                                          (1, "touched memory past the end of device allocation")])
def test_emulated_device_faults_name_the_allocation(kind, phrase):
    # the process dies (a host read of device memory, a kernel's read one element past the end):
    # in a child, whose stderr names the allocation
    p = subprocess.run([sys.executable, "-c", f"import sdprt._core as c; c.cuda_emu_fault({kind})"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0
    assert phrase in p.stderr and "(400 bytes)" in p.stderr, p.stderr


def test_emulated_device_is_never_chosen_by_auto(monkeypatch):
    """'auto' picks what runs fastest here: an emulated device runs its kernels on the host."""
    from sdprt import backend_info

    real = backend_info.status
    monkeypatch.setattr(backend_info, "status", lambda n: {"compiled": True, "available": True, "reason": "",
                                                           "device": "x", "emulated": True} if n == "cuda" else real(n))
    assert backend_info.best_available() == "sweep"
    # and a dynamic scene's 'auto' by the same rule
    from test_dynamic import make_scene

    from sdprt import designs
    from sdprt.dynamic import DynamicScene

    x, w = designs.load(3)
    assert DynamicScene(make_scene(0), x, w, backend="auto").backend == "cpu"


@emulated
def test_the_schedule_changes_the_order_lanes_run_in(monkeypatch):
    # SDPRT_EMU_SCHEDULE: blocks and a block's lanes forward (the default), reversed, or shuffled
    # from a seed; each block's lanes still run together (one block at a time)
    from sdprt import _core

    def order(value):
        if value is None:
            monkeypatch.delenv("SDPRT_EMU_SCHEDULE", raising=False)
        else:
            monkeypatch.setenv("SDPRT_EMU_SCHEDULE", value)
        return list(_core.cuda_emu_arrival(4, 64))

    n = list(range(256))
    assert order(None) == n and order("forward") == n
    assert order("reverse") == n[::-1]
    a, b, c = order("shuffle:1"), order("shuffle:1"), order("shuffle:2")
    assert a == b and a != c
    for s in (a, c):
        assert sorted(s) == n and s != n and s != n[::-1]
        blocks = [s[64 * i] // 64 for i in range(4)]
        assert sorted(blocks) == [0, 1, 2, 3]
        assert all(v // 64 == blocks[i // 64] for i, v in enumerate(s))
    with pytest.raises(RuntimeError, match="SDPRT_EMU_SCHEDULE must be forward, reverse or shuffle:SEED, not 'sideways'"):
        order("sideways")
    assert order(None) == n  # the refusal leaves no sticky error


@emulated
def test_the_cuda_backend_gives_the_same_results_in_any_schedule(monkeypatch):
    # A GPU runs blocks, and a warp's lanes between syncs, in no promised order: the bits, the
    # changed words and the ray counters of a bake and of incremental steps must not depend on the
    # order the emulated device picks (a missing sync, a last writer that wins, or a list placed by
    # an atomic counter and read as if sorted would show here); each equals the cpu backend's.
    import trimesh
    from test_dynamic import make_scene

    from sdprt import designs
    from sdprt import mesh as M
    from sdprt import visibility as V
    from sdprt.dynamic import DynamicScene

    x, w = designs.load(7)
    ball = trimesh.creation.icosphere(3)
    slab = trimesh.creation.box((3, 0.1, 3)).subdivide().apply_translation((0, -1.1, 0))
    m = trimesh.util.concatenate([ball, slab])
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    n = M.area_weighted_normals(v, f)
    ref, _ = V.trace_cpu(v, f, n, x, progress=False)
    scene = make_scene(3, n_objects=3, max_distance=1.5)
    cpu = DynamicScene(scene, x, w, backend="cpu")
    cpu.bake_full(0)
    want = [(cpu.bits().copy(), None)]
    for t in (1, 2, 3):
        r = cpu.step(t)
        want.append((cpu.bits().copy(), np.sort(r.changed_words)))
    runs = {}
    for sched in ("forward", "reverse", "shuffle:11", "shuffle:12"):
        monkeypatch.setenv("SDPRT_EMU_SCHEDULE", sched)
        baked = V.bake(v, f, n, x, w, backend="cuda")
        assert np.array_equal(baked.bits, ref), sched
        dev = DynamicScene(scene, x, w, backend="cuda")
        dev.bake_full(0)
        got = [(dev.bits().copy(), None)]
        counters = []
        for t in (1, 2, 3):
            r = dev.step(t)
            got.append((dev.bits().copy(), np.sort(r.changed_words)))
            counters.append({k: c for k, c in r.counters.items() if k.startswith("rays_") or k == "words_changed"})
        for i, ((gb, gc), (wb, wc)) in enumerate(zip(got, want)):
            assert np.array_equal(gb, wb), (sched, i)
            if gc is not None:
                assert np.array_equal(gc, wc), (sched, i)
        runs[sched] = (baked.stats["rays_traced"], baked.stats["rays_skipped_hemisphere"], counters)
    assert len({repr(r) for r in runs.values()}) == 1, runs
