"""Backends side by side on the same rays (the hemisphere rays of the t = 21 design at every
vertex): brute, cpu grid, cpu beams, gl-depth by resolution, cuda where present, Embree through Open3D."""

from __future__ import annotations

import numpy as np

from .. import backend_info, designs
from ..visibility import trace_cpu, trace_sweep, unpack_bits
from . import peers
from .common import best_of


def whole_bakes(mesh, t: int, repeat: int, log=print) -> dict:
    """cpu (grid build + trace), sweep (one 2D grid per node + its queries) and Embree (BVH build +
    trace) on one mesh, in `repeat` rounds of one bake each, the peers taking turns within a round:
    this machine's speed drifts from minute to minute, so a ratio is read within a round, where
    the peers met the same spell, not between the bests of runs minutes apart. Returns the bests
    (as the table shows them), the ratio in each round, and the fraction of hemisphere bits on which
    sdprt and Embree disagree."""
    x, _ = designs.load(t)
    ok, why = peers.embree_available()
    if ok:
        rays, vi, ki = peers.hemisphere_rays(mesh.vertices, mesh.normals, x)
    cpu_t, sweep_t, emb_t, emb_trace = [], [], [], []
    for _ in range(max(1, repeat)):
        (bits, st), s = best_of(lambda: trace_cpu(mesh.vertices, mesh.faces, mesh.normals, x, progress=False), 1)
        cpu_t.append(s)
        (sbits, sst), s = best_of(lambda: trace_sweep(mesh.vertices, mesh.faces, mesh.normals, x, progress=False), 1)
        sweep_t.append(s)
        if ok:
            occ, tr, first = peers.embree_occlusion(mesh.vertices, mesh.faces, rays, repeat=1)
            emb_t.append(first)  # first = scene + BVH build + one trace
            emb_trace.append(tr)
    cpu_s, sweep_s = min(cpu_t), min(sweep_t)
    row = {"mesh": mesh.name, "vertices": mesh.n_vertices, "faces": mesh.n_faces, "t": t, "N": len(x),
           "rays": int(st["rays_traced"]), "cpu_s": cpu_s, "cpu_build_s": st["seconds_build"],
           "cpu_mrays_s": st["rays_traced"] / cpu_s / 1e6, "sweep_s": sweep_s,
           "sweep_mrays_s": sst["rays_traced"] / sweep_s / 1e6, "sweep_equals_cpu": bool(np.array_equal(sbits, bits)),
           "rounds": len(cpu_t), "cpu_round_s": cpu_t, "sweep_round_s": sweep_t}
    if ok:
        whole, trace = min(emb_t), min(emb_trace)
        vis = unpack_bits(bits, len(x))[vi, ki]
        round_ratio = [c / e for c, e in zip(cpu_t, emb_t)]
        round_sweep = [s / e for s, e in zip(sweep_t, emb_t)]
        row.update(embree_s=whole, embree_trace_s=trace, embree_build_s=max(0.0, whole - trace),
                   embree_mrays_s=len(rays) / whole / 1e6, ratio=cpu_s / whole, sweep_ratio=sweep_s / whole,
                   embree_round_s=emb_t, round_ratio=round_ratio, round_sweep_ratio=round_sweep,
                   round_ratio_median=float(np.median(round_ratio)),
                   round_sweep_ratio_median=float(np.median(round_sweep)),
                   bit_disagreement=float(np.mean(vis == occ)), embree_rays=len(rays))
    else:
        row["embree"] = why
    log(f"  whole bake {mesh.name}: cpu {cpu_s * 1e3:.0f} ms, sweep {sweep_s * 1e3:.0f} ms" +
        (f", Embree {row['embree_s'] * 1e3:.0f} ms, sweep / Embree by round "
         + ", ".join(f"{r:.2f}" for r in row["round_sweep_ratio"])
         + f", disagreement {row['bit_disagreement']:.4%}" if ok else f" ({why})"))
    return row


def side_by_side(mesh, t: int, brute_subset: int, gl_resolutions, gl_subset: int | None, repeat: int,
                 whole: dict | None, log=print) -> list[dict]:
    """One row per method on `mesh`; times for a vertex subset are scaled to the whole mesh and
    marked as such. Bit disagreement is against Embree's occlusion on the same rays when present,
    else against the cpu bits."""
    x, w = designs.load(t)
    V = mesh.n_vertices
    cpu_bits, cpu_st = trace_cpu(mesh.vertices, mesh.faces, mesh.normals, x, progress=False)
    front = (mesh.normals @ x.T) > 0
    ok, why = peers.embree_available()
    ref_name = "cpu"
    ref = unpack_bits(cpu_bits, len(x))
    embree_ms = None
    if ok:
        rays, vi, ki = peers.hemisphere_rays(mesh.vertices, mesh.normals, x)
        occ, tr, first = peers.embree_occlusion(mesh.vertices, mesh.faces, rays, repeat=repeat)
        ref = np.zeros((V, len(x)), bool)
        ref[vi, ki] = ~occ
        ref_name = "Embree"
        embree_ms = 1e3 * (whole["embree_s"] if whole and "embree_s" in whole else first)
    rows = []

    def add(method, seconds, bits_vis, idx, note=""):
        sub = ref[idx] if idx is not None else ref
        fr = front[idx] if idx is not None else front
        scale = V / len(idx) if idx is not None else 1.0
        ms = 1e3 * seconds * scale
        rays = int(fr.sum() * scale)
        r = {"method": method, "ms": ms, "mrays_s": rays / (ms / 1e3) / 1e6 if ms > 0 else None,
             "ratio_to_embree": (ms / embree_ms) if embree_ms else None,
             "bit_disagreement": float((bits_vis != sub)[fr].mean()) if bits_vis is not None else None,
             "vs": ref_name, "note": note}
        rows.append(r)
        log(f"  {mesh.name} {method:14s} {ms:10.1f} ms  {note}")

    if ok:
        add("embree (open3d)", embree_ms / 1e3, ref, None, "scene + BVH build + trace")
    (_, _), cpu_s = best_of(lambda: trace_cpu(mesh.vertices, mesh.faces, mesh.normals, x, progress=False), repeat)
    add("cpu grid", cpu_s, ref if ref_name == "cpu" else unpack_bits(cpu_bits, len(x)), None, "grid build + trace")
    (sb, _), sw_s = best_of(lambda: trace_sweep(mesh.vertices, mesh.faces, mesh.normals, x, progress=False), repeat)
    add("sweep", sw_s, unpack_bits(sb, len(x)), None, f"2D grid per node + queries; bits == cpu: {np.array_equal(sb, cpu_bits)}")
    (bm, _), bm_s = best_of(lambda: trace_cpu(mesh.vertices, mesh.faces, mesh.normals, x, method="beam",
                                              progress=False), repeat)
    add("cpu beams", bm_s, unpack_bits(bm, len(x)), None,
        f"grid build + hierarchy + 32 receivers' rays a node at a time; bits == cpu: {np.array_equal(bm, cpu_bits)}")
    rng = np.random.default_rng(0)
    idx = np.sort(rng.choice(V, min(V, brute_subset), replace=False))
    (bb, _), bs = best_of(lambda: trace_cpu(mesh.vertices, mesh.faces, mesh.normals, x, method="brute",
                                            receivers=idx, progress=False), 1)
    same = np.array_equal(bb, cpu_bits[idx])
    add("brute", bs, unpack_bits(bb, len(x)), idx,
        f"{len(idx)} of {V} vertices, time scaled x{V / len(idx):.1f}; bits == cpu: {same}")
    cuda = backend_info.status("cuda")
    if cuda["available"]:
        from ..visibility import bake

        r, cs = best_of(lambda: bake(mesh.vertices, mesh.faces, mesh.normals, x, w, backend="cuda", progress=False), repeat)
        add("cuda", cs, r.visible(), None, f"bits == cpu: {np.array_equal(r.bits, cpu_bits)}")
    else:
        rows.append({"method": "cuda", "ms": None, "note": f"not available: {cuda['reason']}"})
    gl = backend_info.status("gl-depth")
    if gl["available"] and gl_resolutions:
        from .. import gl_depth

        ctx = gl_depth.create_context()
        try:
            gidx = None if gl_subset is None or gl_subset >= V else np.sort(rng.choice(V, gl_subset, replace=False))
            gl_depth.bake_depth(mesh.vertices, mesh.faces, mesh.normals, x, np.inf, gl_resolutions[0], False,
                                ctx=ctx, receivers=np.arange(min(V, 8)))  # compile the shaders first
            renderer = ctx.info.get("GL_RENDERER", "?")
            for res in gl_resolutions:
                (gb, _), gs = best_of(lambda: gl_depth.bake_depth(mesh.vertices, mesh.faces, mesh.normals, x, np.inf,
                                                                  res, False, ctx=ctx, receivers=gidx), 1)
                note = f"{renderer}" + ("" if gidx is None else f"; {len(gidx)} vertices, time scaled x{V / len(gidx):.1f}")
                add(f"gl-depth {res}", gs, unpack_bits(gb, len(x)), gidx, note)
        finally:
            ctx.release()
    else:
        rows.append({"method": "gl-depth", "ms": None, "note": f"not available: {gl['reason']}"})
    for r in rows:
        r.update(mesh=mesh.name, t=t, N=len(x))
    return rows
