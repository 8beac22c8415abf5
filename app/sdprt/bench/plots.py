"""The report's figures (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLORS = {"design": "C0", "fibonacci": "C1", "random": "C2"}


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path.name


def error_panels(summaries: dict, metric_label: str, x: str, path: Path, pareto: bool = False) -> str:
    """One panel per mesh: error against N (x="N") or against seconds (x="seconds"), per family,
    with the fitted log-log slope in the legend. `summaries`: {mesh: {family: summary}}."""
    meshes = [m for m in summaries if summaries[m]]
    fig, axes = plt.subplots(1, max(1, len(meshes)), figsize=(4.6 * max(1, len(meshes)), 3.8), squeeze=False)
    for ax, mesh in zip(axes[0], meshes):
        for fam, s in summaries[mesh].items():
            slope = s["slope_vs_N" if x == "N" else "slope_vs_time"]
            lab = f"{fam} (slope {slope:.2f})" if slope is not None else fam
            ax.loglog(s[x], s["error"], "o-", color=COLORS.get(fam), label=lab, ms=4)
        if pareto:
            pts = sorted((sec, e) for s in summaries[mesh].values() for sec, e in zip(s["seconds"], s["error"]))
            front, best = [], float("inf")
            for sec, e in pts:
                if e < best:
                    front.append((sec, e))
                    best = e
            if front:
                ax.step(*zip(*front), where="post", color="k", lw=0.8, alpha=0.6, label="Pareto front")
        ax.set_xlabel("N (nodes)" if x == "N" else "bake time (s, grid build + trace)")
        ax.set_ylabel(metric_label)
        ax.set_title(mesh)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    return _save(fig, path)


def scaling_plot(work_rows, face_rows, path: Path) -> str:
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    by = {}
    for r in work_rows:
        by.setdefault(r["mesh"], []).append(r)
    for mesh, rows in by.items():
        rows = sorted(rows, key=lambda r: r["VN"])
        a.loglog([r["VN"] for r in rows], [r["seconds"] for r in rows], "o-", label=mesh, ms=4)
    a.set_xlabel("V x N (vertex-node pairs)")
    a.set_ylabel("bake time (s)")
    a.set_title("cpu: time against V.N")
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=7)
    if face_rows:
        f = [r["faces"] for r in face_rows]
        b.loglog(f, [r["us_per_ray"] for r in face_rows], "o-", label="trace, us per ray")
        b.loglog(f, [r["build_s"] for r in face_rows], "s--", label="grid build, s")
        for r in face_rows:
            b.annotate(r["mesh"], (r["faces"], r["us_per_ray"]), fontsize=6)
    b.set_xlabel("F (triangles)")
    b.set_title(f"cpu: time against F ({face_rows[0]['receivers'] if face_rows else 0} receivers each)")
    b.grid(True, which="both", alpha=0.3)
    b.legend(fontsize=7)
    return _save(fig, path)


def methods_plot(rows, path: Path) -> str:
    rows = [r for r in rows if r.get("ms")]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    labels = [f"{r['mesh']}\n{r['method']}" for r in rows]
    ax.barh(range(len(rows)), [r["ms"] for r in rows], color=["C3" if "embree" in r["method"] else "C0" for r in rows])
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels(labels, fontsize=6)
    ax.set_xscale("log")
    ax.set_xlabel("ms for all hemisphere rays (t = 21); subset timings scaled")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    return _save(fig, path)
