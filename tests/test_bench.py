"""The benchmark's bookkeeping (sdprt.bench): what it reports must be what it measured."""

import numpy as np
import pytest
import trimesh

from sdprt import designs
from sdprt import mesh as M
from sdprt.bench import methods, peers, report
from sdprt.visibility import trace_cpu, unpack_bits


def test_whole_bakes_pair_the_peers_round_by_round(monkeypatch):
    # Each round bakes cpu, sweep and Embree once, one after the other; the ratio of a round is
    # that round's own pair, the table's best is the best round of each, and the verdict reads the
    # median round. Embree is replaced by a peer that answers with the cpu backend's occlusion (so
    # the disagreement is 0) and reports a known time per round.
    t = trimesh.creation.icosphere(subdivisions=2)
    box = trimesh.creation.box(extents=(3, 3, 0.2))
    box.apply_translation((0, 0, -1.2))
    v = np.concatenate([t.vertices, box.vertices])
    f = np.concatenate([t.faces, box.faces + len(t.vertices)])
    m = M.from_arrays(v, f, name="sphere-on-slab")
    times = iter([0.010, 0.020, 0.040])  # Embree's whole time in rounds 1, 2, 3
    calls = []
    xs, _ = designs.load(5)
    bits, _ = trace_cpu(m.vertices, m.faces, m.normals, xs, progress=False)
    front = (m.normals @ xs.T) > 0
    vi, ki = np.nonzero(front)
    occluded = ~unpack_bits(bits, len(xs)).astype(bool)[vi, ki]

    def fake_occlusion(vertices, faces, rays, tfar=np.inf, threads=None, repeat=3):
        # the rays come in (vertex, node) order of the front hemisphere: answer with cpu's bits
        calls.append(len(rays))
        assert np.allclose(rays[:, 3:], xs[ki], atol=1e-6)
        w = next(times)
        return occluded, w / 2, w

    monkeypatch.setattr(peers, "embree_available", lambda: (True, ""))
    monkeypatch.setattr(peers, "embree_occlusion", fake_occlusion)
    row = methods.whole_bakes(m, 5, 3, log=lambda *_: None)
    assert len(calls) == 3 and row["rounds"] == 3
    assert len(row["cpu_round_s"]) == len(row["sweep_round_s"]) == 3
    assert row["embree_round_s"] == [0.010, 0.020, 0.040]
    assert row["embree_s"] == 0.010 and row["embree_trace_s"] == 0.005
    for i, e in enumerate((0.010, 0.020, 0.040)):
        assert row["round_sweep_ratio"][i] == row["sweep_round_s"][i] / e
        assert row["round_ratio"][i] == row["cpu_round_s"][i] / e
    assert row["sweep_s"] == min(row["sweep_round_s"]) and row["cpu_s"] == min(row["cpu_round_s"])
    assert row["round_sweep_ratio_median"] == float(np.median(row["round_sweep_ratio"]))
    assert row["bit_disagreement"] == 0.0 and row["sweep_equals_cpu"]
    text = "\n".join(report.methods_section({"whole": [row], "methods": [], "machine": {}}))
    med = row["round_sweep_ratio_median"]
    assert f"{med:.2f} ({min(row['round_sweep_ratio']):.2f}-{max(row['round_sweep_ratio']):.2f})" in text
    verdict = [line for line in text.splitlines() if line.startswith("- sweep against Embree")][0]
    assert f"the median round {med:.2f} to {med:.2f}" in verdict
    assert ("not met" in verdict) == (med > 1 / 1.5)


def test_whole_bakes_without_embree_say_why(monkeypatch):
    t = trimesh.creation.icosphere(subdivisions=1)
    m = M.from_arrays(t.vertices, t.faces, name="ico")
    monkeypatch.setattr(peers, "embree_available", lambda: (False, "Open3D (Embree) is not installed: test"))
    row = methods.whole_bakes(m, 5, 2, log=lambda *_: None)
    assert row["embree"].startswith("Open3D (Embree) is not installed")
    assert "round_sweep_ratio" not in row and row["rounds"] == 2
    text = "\n".join(report.methods_section({"whole": [row], "methods": [], "machine": {"embree": row["embree"]}}))
    assert "Embree through Open3D is absent: Open3D (Embree) is not installed: test" in text


def test_unseen_meshes_keep_brutes_bits_and_their_bits_far_from_the_origin(monkeypatch):
    # The cpu backend on the benchmark's procedural meshes (their small forms): brute's bits on a
    # subsample, and the terrain moved 1e4 and 1e6 times its size from the origin gives the bits it
    # gives at the origin. Without Embree each row says why, and the report's table still renders.
    from sdprt.bench import unseen

    monkeypatch.setattr(peers, "embree_available", lambda: (False, "Open3D (Embree) is not installed: test"))
    rows = unseen.run(log=lambda *_: None, small=True, brute_subset=100)
    assert [r["mesh"] for r in rows] == ["torus-knot", "small-terrain", "small-terrain at 1e+04 sizes",
                                         "small-terrain at 1e+06 sizes"]
    assert all(r["brute_equal"] for r in rows)
    assert [r["bits_differing_from_origin"] for r in rows[2:]] == [0, 0]
    assert all(0.5 < r["ao_normalized_mean"] < 1 for r in rows)  # neither all open nor all shut
    # the error estimate of each (a second bake, the design turned): of the size the full run measures
    # against Embree (0.009-0.016), and the far terrains', made of the same bits, the one at the origin's
    # (to the rounding of their normals, which come from the far coordinates)
    assert all(0.005 < r["ao_rmse_estimate"] < 0.03 for r in rows)
    for r in rows[2:]:
        assert r["ao_rmse_estimate"] == pytest.approx(rows[1]["ao_rmse_estimate"], rel=1e-8)
    assert all(r["embree"].startswith("Open3D (Embree) is not installed") for r in rows)
    text = "\n".join(report.unseen_section({"unseen": rows}))
    assert "| small-terrain at 1e+06 sizes | 1600 | 3042 |" in text and "| 0 |" in text


def test_cuda_benchmark_keeps_each_row_and_says_why_a_row_failed(tmp_path, monkeypatch):
    """The GPU benchmark (tools/gpu-check.sh runs it on a lent machine with minutes to spare) hands
    every row over as it is measured, so that a run cut short keeps what it measured, and a row that
    fails is kept with its error while the rest go on: without a device every row says why; on a
    device (or the emulated one) the bits equal the cpu backend's."""
    import sdprt
    from sdprt import cuda_backend
    from sdprt.bench import gpu

    ref = tmp_path / "reference"
    ref.mkdir()
    ball = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    ball.apply_translation([0, 0.4, 0])
    trimesh.util.concatenate([ball, trimesh.creation.box((2, 0.1, 2))]).export(ref / "tiny.ply")
    rows_so_far, seen = [], []
    rows = gpu.run(tmp_path, ts=(5,), repeat=1, names=("tiny",), subdivide_to=0, rows=rows_so_far,
                   on_row=lambda: seen.append(len(rows_so_far)))
    assert rows is rows_so_far and seen == [1, 2]
    assert [r["kernel"] for r in rows] == ["warp per word", "near field in shared memory"]
    if sdprt.backends()["cuda"]["available"]:
        assert all(r["bits_equal_cpu"] and "error" not in r for r in rows), rows
    else:
        assert all(r["error"].startswith("RuntimeError: CUDA backend cannot run") for r in rows), rows
    # a failure in one row leaves the next one measured
    real = cuda_backend.bake
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("CUDA error in trace launch: test")
        return real(*a, **k)

    monkeypatch.setattr(cuda_backend, "bake", flaky)
    rows = gpu.run(tmp_path, ts=(5,), repeat=1, names=("tiny",), subdivide_to=0, cpu_check=False)
    assert rows[0]["error"] == "RuntimeError: CUDA error in trace launch: test" and len(rows) == 2
    assert "failed: RuntimeError: CUDA error in trace launch: test" in gpu.table(rows)
