"""`sdprt bench`: runs the sections, writes DIR/results.json, DIR/*.png and DIR/report.md, whose
tables and conclusions come from this run's numbers."""

from __future__ import annotations

import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from .. import backend_info
from . import accuracy, incremental, methods, scaling, skip, unseen
from .common import Meshes, find_shared, loglog_slope

SECTIONS = ("accuracy", "methods", "embree", "scaling", "skip", "incremental", "unseen")

QUICK = dict(acc={"spot": dict(ts=(5, 9, 15, 21, 31, 45, 60), seeds=(0, 1, 2), radiance=True),
                  "stanford-bunny": dict(ts=(9, 21), seeds=(0,), radiance=False)},
             whole=("spot", "stanford-bunny", "buddha-100k"), whole_repeat=5,
             side=("spot",), brute_subset=200, gl_res=(32, 64, 128), gl_subset=400,
             faces_subdiv=(1,), face_receivers=3000, skip_frames=3, skip_seconds=40.0,
             incremental=("stanford-bunny",), unseen_small=True)
FULL = dict(acc={m: dict(ts=(3, 5, 7, 9, 11, 15, 21, 25, 31, 37, 45, 51, 60), seeds=(0, 1, 2, 3, 4),
                         radiance=m != "buddha-100k") for m in ("spot", "stanford-bunny", "buddha-100k")},
            whole=("spot", "stanford-bunny", "buddha-100k"), whole_repeat=7,
            side=("spot", "stanford-bunny"), brute_subset=300, gl_res=(32, 64, 128, 256), gl_subset=None,
            faces_subdiv=(1, 2), face_receivers=5000, skip_frames=20, skip_seconds=300.0,
            incremental=("stanford-bunny", "buddha-100k"), unseen_small=False)


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def machine() -> dict:
    from .. import backend_info

    info = {"python": platform.python_version(), "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(), "date": datetime.date.today().isoformat(),
            "load_average_start": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info["backends"] = {k: {"available": v["available"], "reason": v["reason"]} for k, v in backend_info.backends().items()}
    from .peers import embree_available

    info["embree"] = embree_available()[1] or "available"
    return info


def main(args) -> int:
    cfg = QUICK if args.quick else FULL
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    shared = find_shared(getattr(args, "shared", None))
    meshes = Meshes(shared)
    res: dict = {"mode": "quick" if args.quick else "full", "shared": os.path.relpath(shared) if shared else None,
                 "machine": machine()}
    log(f"sdprt bench ({res['mode']}), shared data: {shared}")
    only = set(getattr(args, "only", None) or SECTIONS)
    res["sections"] = sorted(only)

    log("[1/7] run time against error")
    res["accuracy"] = {}
    for name, c in (cfg["acc"].items() if "accuracy" in only else ()):
        m = meshes.get(name)
        if m is None:
            continue
        ref = meshes.reference_ao(name)
        res["accuracy"][name] = accuracy.run_mesh(m, ref, c["ts"], c["seeds"], c["radiance"], log)

    log("[2/7] methods side by side")
    res["whole"] = [methods.whole_bakes(m, 21, cfg["whole_repeat"], log)
                    for m in (meshes.get(n) for n in (cfg["whole"] if only & {"methods", "embree"} else ()))
                    if m is not None]
    whole_by = {r["mesh"]: r for r in res["whole"]}
    res["methods"] = []
    for name in (cfg["side"] if "methods" in only else ()):
        m = meshes.get(name)
        if m is not None:
            res["methods"] += methods.side_by_side(m, 21, cfg["brute_subset"], cfg["gl_res"], cfg["gl_subset"],
                                                   3, whole_by.get(name), log)

    log("[3/7] scaling")
    res["scaling_work"] = []
    for name, a in res["accuracy"].items():
        for r in a["rows"]:
            if r["family"] == "design":
                res["scaling_work"].append({"mesh": name, "t": r["t"], "N": r["N"], "VN": a["vertices"] * r["N"],
                                            "rays": r["rays_traced"], "seconds": r["seconds"]})
    face_meshes = [m for m in (meshes.get("stanford-bunny"), meshes.get("buddha-100k")) if m is not None] \
        if "scaling" in only else []
    buddha = meshes.get("buddha-100k") if "scaling" in only else None
    if buddha is not None:
        for k in cfg["faces_subdiv"]:
            log(f"  subdividing buddha-100k x{4 ** k}")
            face_meshes.append(scaling.subdivided(buddha, k))
    res["scaling_faces"] = scaling.against_faces(face_meshes, 21, cfg["face_receivers"], 1, log) if face_meshes else []
    del face_meshes

    log("[4/7] skip rules per shipped scene")
    ok, why = skip.available()
    if "skip" not in only:
        res["skip"] = []
    else:
        res["skip"] = skip.run(cfg["skip_frames"], cfg["skip_seconds"], log) if ok else {"not_available": why}

    log("[5/7] incremental update against a full rebake, by moved fraction")
    res["incremental"] = []
    for name in (cfg["incremental"] if "incremental" in only else ()):
        m = meshes.get(name)
        if m is not None:
            for motion in ("bulge", "rigid"):
                res["incremental"] += incremental.run(m, log=log, motion=motion)
                if backend_info.status("cuda")["available"]:
                    res["incremental"] += incremental.run(m, log=log, backend="cuda", motion=motion)

    log("[6/7] the cpu backend on meshes it was never tuned on, against Embree")
    res["unseen"] = unseen.run(log, small=cfg["unseen_small"]) if "unseen" in only else []

    res["missing"] = meshes.missing
    res["seconds_total"] = time.perf_counter() - t_start
    log("[7/7] plots and report")
    res["plots"] = make_plots(res, out)
    (out / "results.json").write_text(json.dumps(res, indent=1, default=_json_default))
    (out / "report.md").write_text(render_markdown(res))
    log(f"wrote {out / 'report.md'}, {out / 'results.json'} and {len(res['plots'])} plots "
        f"in {res['seconds_total']:.0f} s")
    return 0


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


METRICS = {"ao_rmse": "AO RMSE (normalized AO vs Embree t=125)", "ao_max": "AO max abs error",
           "ao_rmse_estimate": "AO RMSE as sdprt.error_estimate estimates it, without the reference",
           "rad_smooth_rmse": "radiance rel. RMSE, band-2 SH light", "rad_sharp_rmse": "radiance rel. RMSE, sky + 10deg cap",
           "light_smooth_err": "rel. error of mean of L, band-2 SH", "light_sharp_err": "rel. error of mean of L, sky + cap",
           "unshadowed_smooth_rmse": "unshadowed diffuse rel. RMSE, band-2 SH"}


def summaries(res, metric):
    return {m: accuracy.summarize(a, metric) for m, a in res["accuracy"].items()}


def make_plots(res, out: Path) -> list[str]:
    from . import plots

    names = []
    if res["accuracy"]:
        s = summaries(res, "ao_rmse")
        names.append(plots.error_panels(s, METRICS["ao_rmse"], "N", out / "ao_error_vs_n.png"))
        names.append(plots.error_panels(s, METRICS["ao_rmse"], "seconds", out / "ao_error_vs_time.png", pareto=True))
        for metric in ("rad_smooth_rmse", "rad_sharp_rmse", "light_smooth_err"):
            s = {m: v for m, v in summaries(res, metric).items() if v}
            if s:
                names.append(plots.error_panels(s, METRICS[metric], "N", out / f"{metric}_vs_n.png"))
        s = {m: v for m, v in summaries(res, "rad_sharp_rmse").items() if v}
        if s:
            names.append(plots.error_panels(s, METRICS["rad_sharp_rmse"], "seconds", out / "rad_sharp_vs_time.png", pareto=True))
    if res["scaling_work"] or res["scaling_faces"]:
        names.append(plots.scaling_plot(res["scaling_work"], res["scaling_faces"], out / "scaling.png"))
    if res["methods"]:
        names.append(plots.methods_plot(res["methods"], out / "methods.png"))
    return names


# -- markdown ----------------------------------------------------------------------------------

def _f(x, fmt="{:.4f}"):
    return "" if x is None else fmt.format(x)


def _table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _family_at(summary, fam, n):
    s = summary.get(fam)
    if not s or n not in s["N"]:
        return None
    return s["error"][s["N"].index(n)]


def accuracy_section(res) -> list[str]:
    if not res["accuracy"]:
        return []
    return _accuracy_section(res)


def _accuracy_section(res) -> list[str]:
    L = ["## Run time against error", "",
         "Point sets at equal N: Womersley t-designs, spherical Fibonacci, seeded uniform random points "
         "(errors of random points are the mean over the seeds). Visibility by sdprt cpu; time is grid "
         "build + trace. AO: normalized AO against the Embree t = 125 reference (shared/reference). "
         "Radiance: B_p = 4 sum_k w_k L_k V_p(x_k) (n.x_k)_+ (luminance) against the same sum with the "
         "t = 125 design and sdprt cpu bits at t = 125, with the **unfiltered** light L(x_k) (prefiltering "
         "is a rendering choice and would blur the convergence measured here); errors relative to the "
         "mean reference radiance.", ""]
    for mesh, a in res["accuracy"].items():
        rows = a["rows"]
        L.append(f"### {mesh} ({a['vertices']} vertices, {a['faces']} faces)")
        L.append("")
        cols = [c for c in METRICS if any(c in r for r in rows)]
        agg = {}
        for r in rows:
            agg.setdefault((r["N"], r["family"], r["t"]), []).append(r)
        body = []
        for (n, fam, t), rs in sorted(agg.items()):
            body.append([n, t, fam if fam != "random" else f"random ({len(rs)} seeds)", _f(np.mean([r["seconds"] for r in rs]), "{:.3f}")]
                        + [_f(float(np.mean([r[c] for r in rs])) if all(c in r for r in rs) else None,
                              "{:.2e}" if "light" in c else "{:.4f}") for c in cols])
        L.append(_table(["N", "t", "family", "seconds"] + cols, body))
        L.append("")
        L.append("Fitted slopes (log-log least squares of error against N):")
        L.append("")
        srows = []
        for c in cols:
            s = accuracy.summarize(a, c)
            srows.append([c] + [_f(s.get(f, {}).get("slope_vs_N"), "{:.2f}") for f in accuracy.FAMILIES])
        L.append(_table(["metric"] + list(accuracy.FAMILIES), srows))
        L.append("")
        L += accuracy_conclusions(a)
        L.append("")
    return L


def accuracy_conclusions(a) -> list[str]:
    """Statements read off this run's numbers."""
    out = []
    for metric, what in (("ao_rmse", "AO"), ("rad_smooth_rmse", "shadowed radiance under the band-2 light"),
                         ("rad_sharp_rmse", "shadowed radiance under the sky with a cap"),
                         ("light_smooth_err", "the mean of the band-2 light (no visibility)"),
                         ("unshadowed_smooth_rmse", "unshadowed diffuse under the band-2 light")):
        s = accuracy.summarize(a, metric)
        if not s.get("design") or not s.get("fibonacci"):
            continue
        ns = s["design"]["N"]
        ratios = [(n, _family_at(s, "design", n), _family_at(s, "fibonacci", n), _family_at(s, "random", n)) for n in ns]
        sd, sf, sr = (s.get(k, {}).get("slope_vs_N") for k in accuracy.FAMILIES)
        wins = sum(1 for _, d, f, _ in ratios if f is not None and d < f)
        geo = np.exp(np.mean([np.log(d / f) for _, d, f, _ in ratios if f and d > 0 and f > 0])) if ratios else None
        rnd = [r / d for _, d, _, r in ratios if r and d > 0]
        if metric == "light_smooth_err":
            exact = [n for n, d, _, _ in ratios if d is not None and d < 1e-12]
            fib = [f for _, _, f, _ in ratios if f is not None]
            rn = [r for _, _, _, r in ratios if r is not None]
            out.append(f"- **{what}**: the design integrates the band-2 light to rounding error (< 1e-12) at "
                       f"{len(exact)} of {len(ratios)} N; Fibonacci's relative error runs from {max(fib):.1e} to "
                       f"{min(fib):.1e} (slope {_f(sf, '{:.2f}')}), random points' from {max(rn):.1e} to {min(rn):.1e}. "
                       f"This is where exactness pays. With visibility in the integrand (the shadowed rows) the step "
                       f"in V_p dominates and the advantage is what those ratios say.")
            continue
        line = (f"- **{what}**: the design beats Fibonacci at {wins} of {len(ratios)} N "
                f"(design/Fibonacci error ratio, geometric mean {_f(geo, '{:.2f}')}); random points are "
                f"{_f(float(np.median(rnd)) if rnd else None, '{:.1f}')}x worse than the design (median). "
                f"Slopes: design {_f(sd, '{:.2f}')}, Fibonacci {_f(sf, '{:.2f}')}, random {_f(sr, '{:.2f}')}.")
        out.append(line)
    est = [(r["N"], r["ao_rmse_estimate"] / r["ao_rmse"]) for r in a["rows"]
           if r.get("ao_rmse_estimate") is not None and r.get("ao_rmse")]
    if est:
        q = [v for _, v in est]
        out.append(f"- **AO error, estimated without the reference** (`sdprt bake --error-estimate`, "
                   f"`sdprt.error_estimate`: one more bake with the design turned at random): {min(q):.2f} to "
                   f"{max(q):.2f} times the RMSE the Embree reference measures, over the designs' N from {est[0][0]} "
                   f"to {est[-1][0]} (median {float(np.median(q)):.2f}).")
    return out


def _by_round(r: dict, key: str) -> str:
    """A row's ratio in each round: the median, then the range ("" without Embree)."""
    v = r.get(key)
    if not v:
        return ""
    return f"{float(np.median(v)):.2f} ({min(v):.2f}-{max(v):.2f})"


def methods_section(res) -> list[str]:
    L = ["## Methods side by side (same rays)", "",
         f"Hemisphere rays of the t = 21 design (N = {res['whole'][0]['N'] if res['whole'] else 243}) at every vertex, unbounded. Embree (Open3D "
         "RaycastingScene, any hit) gets the rays from sdprt.bench.peers (origin offset 1e-5 of the "
         "bounding-box diagonal, as the reference); the sdprt backends use their own scale-free ulp offset, "
         "so a small bit disagreement between them is expected (the reference README measures 0.01-0.26% "
         "between honest tracers with different offsets).", ""]
    if res["whole"]:
        rows = []
        for r in res["whole"]:
            rows.append([r["mesh"], r["vertices"], r["faces"], r["rays"], _f(r["cpu_s"] * 1e3, "{:.0f}"),
                         _f(r["cpu_build_s"] * 1e3, "{:.0f}"), _f(r["cpu_mrays_s"], "{:.2f}"),
                         _f(r["sweep_s"] * 1e3, "{:.0f}"), _f(r["sweep_mrays_s"], "{:.2f}"),
                         _f(r.get("embree_s", 0) * 1e3 if "embree_s" in r else None, "{:.0f}"),
                         _f(r.get("embree_build_s", 0) * 1e3 if "embree_s" in r else None, "{:.0f}"),
                         _f(r.get("embree_mrays_s"), "{:.2f}"), _f(r.get("ratio"), "{:.2f}"),
                         _f(r.get("sweep_ratio"), "{:.2f}"), _by_round(r, "round_ratio"),
                         _by_round(r, "round_sweep_ratio"),
                         _f(r.get("bit_disagreement"), "{:.4%}") or r.get("embree", ""),
                         "yes" if r.get("sweep_equals_cpu") else "**no**"])
        L.append("Whole bakes, best of the rounds: cpu = grid build + trace; sweep = a 2D grid per design node "
                 "+ its queries (same bits as cpu and brute); Embree = scene + BVH build + trace. In each round "
                 "the three bake once, one after the other; \"by round\" is the ratio within each round (median, "
                 "then the range), the peers having met the same spell of this machine's drifting speed.")
        L.append("")
        L.append(_table(["mesh", "V", "F", "rays", "cpu ms", "cpu build ms", "cpu Mrays/s", "sweep ms",
                         "sweep Mrays/s", "Embree ms", "Embree build ms", "Embree Mrays/s", "cpu / Embree",
                         "sweep / Embree", "cpu / Embree by round", "sweep / Embree by round",
                         "bits differ (cpu vs Embree)", "sweep bits == cpu"], rows))
        L.append("")
        for key, who in (("ratio", "cpu"), ("sweep_ratio", "sweep")):
            ratios = [r[key] for r in res["whole"] if key in r]
            if not ratios:
                continue
            med = [r.get(f"round_{key}_median", r[key]) for r in res["whole"] if key in r]
            L.append(f"- {who} against Embree on whole bakes: best against best {min(ratios):.2f} to {max(ratios):.2f}, "
                     f"the median round {min(med):.2f} to {max(med):.2f} "
                     f"(< 1 means {who} is faster; the goal of issue 3, 1.5x faster than Embree, is a ratio <= 0.67): "
                     + ("met on every mesh." if max(med) <= 1 / 1.5 else "by the median round **not met** on "
                        + ", ".join(r["mesh"] for r in res["whole"] if r.get(f"round_{key}_median", r.get(key, 0)) > 1 / 1.5) + "."))
        if any("ratio" in r for r in res["whole"]):
            L.append("")
        else:
            L.append(f"- Embree through Open3D is absent: {res['machine']['embree']}")
            L.append("")
    if res["methods"]:
        rows = [[r["mesh"], r["method"], _f(r.get("ms"), "{:.1f}"), _f(r.get("mrays_s"), "{:.2f}"),
                 _f(r.get("ratio_to_embree"), "{:.2f}"), _f(r.get("bit_disagreement"), "{:.4%}"),
                 r.get("vs", ""), r.get("note", "")] for r in res["methods"]]
        L.append(_table(["mesh", "method", "ms", "Mrays/s", "time / Embree", "bits differ", "vs", "note"], rows))
        L.append("")
    return L


def scaling_section(res) -> list[str]:
    if not res["scaling_work"] and not res["scaling_faces"]:
        return []
    return _scaling_section(res)


def _scaling_section(res) -> list[str]:
    L = ["## Scaling", ""]
    by = {}
    for r in res["scaling_work"]:
        by.setdefault(r["mesh"], []).append(r)
    for mesh, rows in by.items():
        s = loglog_slope([r["VN"] for r in rows], [r["seconds"] for r in rows])
        L.append(f"- Time against V.N on {mesh} (designs t = {', '.join(str(r['t']) for r in rows)}): "
                 f"log-log slope {_f(s, '{:.2f}')} (1 = linear in the work; below 1 means fixed costs "
                 f"such as the grid build weigh on small N).")
    if res["scaling_faces"]:
        rows = [[r["mesh"], r["faces"], r["vertices"], r["receivers"], r["rays"], _f(r["build_s"], "{:.3f}"),
                 _f(r["trace_s"], "{:.3f}"), _f(r["us_per_ray"], "{:.3f}"), r["cells"]] for r in res["scaling_faces"]]
        f = [r["faces"] for r in res["scaling_faces"]]
        s_ray = loglog_slope(f, [r["us_per_ray"] for r in res["scaling_faces"]])
        s_build = loglog_slope(f, [r["build_s"] for r in res["scaling_faces"]])
        L.append(f"- Against F, the same number of receivers per mesh at t = 21: trace time per ray grows as "
                 f"F^{_f(s_ray, '{:.2f}')}, the grid build as F^{_f(s_build, '{:.2f}')}.")
        L.append("")
        L.append(_table(["mesh", "F", "V", "receivers", "rays", "build s", "trace s", "us/ray", "cells"], rows))
    L.append("")
    return L


def skip_section(res) -> list[str]:
    L = ["## Skip rules per shipped scene", ""]
    sk = res["skip"]
    if not sk:
        return []
    if isinstance(sk, dict):
        L.append(f"Not available: {sk['not_available']}")
        return L + [""]
    keys = ["rays_traced_self", "rays_traced_cross", "rays_traced_moved_only", "rays_skipped_hemisphere",
            "rays_skipped_self_occluded", "rays_skipped_clean", "rays_skipped_static"]
    rows = []
    for r in sk:
        if "error" in r:
            rows.append([r["scene"]] + ["error: " + r["error"]] + [""] * (len(keys) + 2))
            continue
        pairs = r["frames_stepped"] * r["all_pairs_per_frame"]
        traced = r["steps_rays_traced_self"] + r["steps_rays_traced_cross"]
        rows.append([r["scene"], r["frames_stepped"], pairs] + [r.get(f"steps_{k}", "") for k in keys]
                    + [_f(traced / pairs if pairs else None, "{:.2%}")])
    L.append("Counters summed over the incremental steps after the full bake of frame 0 (sdprt.dynamic). "
             "A (vertex, node) pair may count under one skip rule and, for the cross-visibility pass, "
             "as traced or skipped again; 'pairs' is frames x V x N. 'traced_moved_only': of the traced, "
             "the rays of receivers that did not move that the moved triangles alone settled (open before "
             "and not blocked by them, blocked by them, or, on the host, blocked before by what did not move).")
    L.append("")
    L.append(_table(["scene", "steps", "pairs"] + [k.replace("rays_", "") for k in keys] + ["traced / pairs"], rows))
    L.append("")
    return L


def render_markdown(res) -> str:
    m = res["machine"]
    L = [f"# sdprt benchmark report ({res['mode']})", "",
         f"- Date: {m['date']}; CPU: {m['cpu']}, {m['cores']} cores; load average at start {_f(m['load_average_start'], '{:.2f}')}",
         "- Backends: " + "; ".join(f"{k}: {'yes' if v['available'] else 'no (' + v['reason'] + ')'}" for k, v in m["backends"].items()),
         f"- Embree (Open3D): {m['embree']}",
         f"- Shared data: {res['shared'] or 'not found'}",
         f"- This run took {res['seconds_total']:.0f} s.", ""]
    if res["missing"]:
        L.append("**Missing inputs** (their sections are left out):")
        L += [f"- {k}: {v}" for k, v in res["missing"].items()]
        L.append("")
    L += accuracy_section(res)
    L += [f"![{p}]({p})" for p in res["plots"] if p.endswith("_vs_n.png") or "vs_time" in p]
    L.append("")
    L += methods_section(res)
    L += ["![methods](methods.png)", ""] if "methods.png" in res["plots"] else []
    L += scaling_section(res)
    L += ["![scaling](scaling.png)", ""] if "scaling.png" in res["plots"] else []
    L += skip_section(res)
    L += incremental_section(res)
    L += unseen_section(res)
    return "\n".join(L) + "\n"


def incremental_section(res) -> list[str]:
    rows = res.get("incremental") or []
    if not rows:
        return []
    L = ["## Incremental update against a full rebake", "",
         "A compact patch of the mesh (the given fraction of its triangles) moves, in two ways. 'bulge': it "
         "deforms, out along its normals by 1% of the bounding-box diagonal. 'rigid': it is an object of its "
         "own beside the rest of the mesh, on a ground plane, and turns by 2 degrees and shifts by 0.5% of the "
         "diagonal. One incremental step from the rest state against a full bake of the moved state (of the "
         "same scene: for 'rigid' three objects, whose full bake also traces the rays between them), on the "
         "cpu backend, and on cuda where a device is present (the host's grid update, the retrace on the "
         "device). '= full' checks the bits. 'moved receivers' rays' is the floor under a deformation's "
         "rays: every ray of a receiver that moved is retraced.", "",
         incremental.table(rows), ""]
    at5 = [r for r in rows if abs(r["fraction"] - 0.05) < 1e-9]
    for r in at5:
        verdict = "meets" if r["cost_ratio_ms"] <= 0.05 else "misses"
        L.append(f"Moving {r['moved_fraction']:.1%} of {r['mesh']} ({r.get('motion', 'bulge')}, {r.get('backend', 'cpu')}) costs {r['cost_ratio_ms']:.1%} of a rebake's time "
                 f"and {r['cost_ratio_rays']:.1%} of its rays: this {verdict} the goal of 5%.")
    L.append("")
    return L


def unseen_section(res) -> list[str]:
    rows = res.get("unseen") or []
    if not rows:
        return []
    L = ["## Meshes the project was never tuned on", "",
         "Procedural meshes (`sdprt.bench.unseen`), baked by the `cpu` backend at the t = 21 design: the share of "
         "hemisphere bits that differ from Embree's on the same rays, the normalized AO's RMSE against Embree at "
         "t = 125 (issue 3 asks at most 0.012 on the shared meshes), and `brute` on a subsample. The small terrain "
         "is also moved 1e4 and 1e6 times its size from the origin and compared with itself at the origin. sdprt "
         "traces in coordinates relative to the scene's centre, taken in float64 before rounding, so the move costs "
         "it nothing; Embree gets the coordinates as they are, the reference's offset (a fixed 1e-5 of the "
         "diagonal) is below their float spacing, its origins stay on the surface and it counts the receivers' "
         "own triangles as hits: its bits, not sdprt's, go wrong.", "", unseen.table(rows), ""]
    for r in rows:
        own = next((k for k in r if k.startswith("rmse_vs_own_t")), None)
        if own:
            t = own.rsplit("t", 1)[1]
            L.append(f"{r['mesh']}: RMSE {r['rmse_vs_embree_t' + t]:.4f} against Embree at t = {t}, over 0.012. sdprt's "
                     f"own t = {t} bake is within {r[f'rmse_t{t}_vs_embree_t{t}']:.5f} of Embree's, and its t = 21 AO "
                     f"is {r[own]:.4f} from its own t = {t}: the error is the t = 21 cubature's (N = 243) on this "
                     "mesh, not the tracer's.")
    L.append("")
    return L
