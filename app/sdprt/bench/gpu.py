"""GPU benchmark: grid build and trace on the device, separately, in ms and Mrays/s, against the
cpu backend on the same rays (and bit-identity checked). Run by tools/gpu-check.sh."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def subdivided(mesh, target_faces: int):
    import trimesh

    t = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    while len(t.faces) * 4 <= target_faces * 1.2:
        t = t.subdivide()
    from ..mesh import from_arrays

    return from_arrays(t.vertices, t.faces, name=f"{mesh.name}-{len(t.faces) // 1000}k")


def run(shared: Path, ts=(21, 50), repeat: int = 3, cpu_check: bool = True) -> list[dict]:
    from .. import cuda_backend, designs
    from .. import visibility as V
    from ..mesh import load_mesh

    meshes = [load_mesh(shared / "reference" / f"{n}.ply") for n in ("spot", "stanford-bunny", "buddha-100k")]
    meshes.append(subdivided(meshes[-1], 1_600_000))
    rows = []
    cpu_bits: dict = {}
    for m in meshes:
        for t, near in ((t, near) for t in ts for near in (False, True)):
            x, w = designs.load(t)
            best = None
            for _ in range(repeat):
                bits, s = cuda_backend.bake(m, x, progress=False, near_field=near)
                if best is None or s["seconds_build"] + s["seconds_trace"] < best[1]["seconds_build"] + best[1]["seconds_trace"]:
                    best = (bits, s)
            bits, s = best
            row = {"mesh": m.name, "vertices": m.n_vertices, "faces": m.n_faces, "t": t, "N": len(x),
                   "rays": int(s["rays_traced"]), "ms_build": 1e3 * s["seconds_build"],
                   "ms_trace": 1e3 * s["seconds_trace"],
                   "mrays_per_s": s["rays_traced"] / max(s["seconds_trace"], 1e-12) / 1e6,
                   "device": s["device"], "launches": s["launches"],
                   "kernel": "near field in shared memory" if near else "warp per word"}
            if cpu_check and m.n_faces <= 200_000:
                if (m.name, t) not in cpu_bits:
                    t0 = time.perf_counter()
                    c = V.bake(m.vertices, m.faces, m.normals, x, w, backend="cpu", progress=False)
                    cpu_bits[m.name, t] = (c.bits, 1e3 * (time.perf_counter() - t0))
                ref, ms = cpu_bits[m.name, t]
                row["ms_cpu_total"] = ms
                row["bits_equal_cpu"] = bool(np.array_equal(ref, bits))
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def table(rows) -> str:
    out = ["| mesh | F | t | kernel | rays | build ms | trace ms | Mrays/s | = cpu |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['mesh']} | {r['faces']} | {r['t']} | {r['kernel']} | {r['rays']} | {r['ms_build']:.2f} | {r['ms_trace']:.2f} | "
                   f"{r['mrays_per_s']:.0f} | {r.get('bits_equal_cpu', '-')} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--shared", type=Path, required=True)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--no-cpu", action="store_true")
    ap.add_argument("--no-incremental", action="store_true", help="skip the incremental-update rows")
    a = ap.parse_args(argv)
    from ..backend_info import status

    st = status("cuda")
    if not st["available"]:
        print(f"GPU benchmark not run: {st['reason']}")
        return 2
    rows = run(a.shared, cpu_check=not a.no_cpu)
    if rows:
        print(f"\nGPU: {rows[0]['device']}\n" + table(rows))
    inc = []
    if not a.no_incremental:
        # issue 7 on the device: one incremental step against a full rebake, cpu and cuda side by side
        from ..mesh import load_mesh
        from . import incremental

        bunny = load_mesh(a.shared / "reference" / "stanford-bunny.ply")
        for motion in ("bulge", "rigid"):
            for backend in ("cpu", "cuda"):
                inc += incremental.run(bunny, fractions=(0.01, 0.05, 0.2), backend=backend, motion=motion)
        print("\nIncremental update (stanford-bunny, t = 21)\n" + incremental.table(inc))
    if a.json:
        a.json.write_text(json.dumps({"bake": rows, "incremental": inc}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
