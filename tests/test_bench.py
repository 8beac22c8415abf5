"""The benchmark's bookkeeping (sdprt.bench): what it reports must be what it measured."""

import numpy as np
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
