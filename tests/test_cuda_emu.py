"""The emulated device (cuda_ext/emu, an SDPRT_CUDA_EMU build): that it refuses what a GPU would
fault or hang on, so that tests/test_cuda.py passing on it says something about the kernels.
Skipped in the other builds."""

import subprocess
import sys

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
