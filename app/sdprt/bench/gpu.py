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


MESHES = ("spot", "stanford-bunny", "buddha-100k")


def run(shared: Path, ts=(21, 50), repeat: int = 3, cpu_check: bool = True, rows: list | None = None,
        on_row=None, names=MESHES, subdivide_to: int = 1_600_000) -> list[dict]:
    """The bake rows, appended to `rows`; on_row() after each, so that a run cut short (the device
    machine's time limit) leaves what it measured. A row that fails is kept with its error, and
    the run goes on. names: meshes of shared/reference."""
    from .. import designs
    from ..mesh import load_mesh

    meshes = [load_mesh(shared / "reference" / f"{n}.ply") for n in names]
    if subdivide_to:  # the last mesh cut to about this many faces, past what the cpu is run on
        meshes.append(subdivided(meshes[-1], subdivide_to))
    rows = [] if rows is None else rows
    cpu_bits: dict = {}
    for m in meshes:
        for t, near in ((t, near) for t in ts for near in (False, True)):
            x, w = designs.load(t)
            try:
                row = _bake_row(m, x, w, t, near, repeat, cpu_check, cpu_bits)
            except Exception as e:  # noqa: BLE001 - reported in the row, the rest still measured
                row = {"mesh": m.name, "vertices": m.n_vertices, "faces": m.n_faces, "t": t, "N": len(x),
                       "kernel": _kernel(near), "error": f"{type(e).__name__}: {e}"}
            rows.append(row)
            print(json.dumps(row), flush=True)
            if on_row:
                on_row()
    return rows


def _kernel(near: bool) -> str:
    return "near field in shared memory" if near else "warp per word"


def _bake_row(m, x, w, t: int, near: bool, repeat: int, cpu_check: bool, cpu_bits: dict) -> dict:
    """One mesh, design and kernel: the best of `repeat` device bakes, and the cpu's bits beside it."""
    from .. import cuda_backend
    from .. import visibility as V

    best = None
    for _ in range(repeat):
        bits, s = cuda_backend.bake(m, x, progress=False, near_field=near)
        if best is None or s["seconds_build"] + s["seconds_trace"] < best[1]["seconds_build"] + best[1]["seconds_trace"]:
            best = (bits, s)
    bits, s = best
    # ms_build is the build's wall time on the device's stream, its uploads and read-backs included
    row = {"mesh": m.name, "vertices": m.n_vertices, "faces": m.n_faces, "t": t, "N": len(x),
           "rays": int(s["rays_traced"]), "ms_build": 1e3 * s["seconds_build"],
           "ms_trace": 1e3 * s["seconds_trace"],
           "mrays_per_s": s["rays_traced"] / max(s["seconds_trace"], 1e-12) / 1e6,
           "device": s["device"], "launches": s["launches"], "kernel": _kernel(near)}
    if cpu_check and m.n_faces <= 200_000:
        if (m.name, t) not in cpu_bits:
            t0 = time.perf_counter()
            c = V.bake(m.vertices, m.faces, m.normals, x, w, backend="cpu", progress=False)
            cpu_bits[m.name, t] = (c.bits, 1e3 * (time.perf_counter() - t0))
        ref, ms = cpu_bits[m.name, t]
        row["ms_cpu_total"] = ms
        row["bits_equal_cpu"] = bool(np.array_equal(ref, bits))
    return row


def table(rows) -> str:
    out = ["| mesh | F | t | kernel | rays | build ms (wall, with uploads) | trace ms | Mrays/s | = cpu |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['mesh']} | {r['faces']} | {r['t']} | {r['kernel']} | failed: {r['error']} | | | | |")
            continue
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
    from ..atomic import atomic_file
    from ..backend_info import status

    st = status("cuda")
    if not st["available"]:
        print(f"GPU benchmark not run: {st['reason']}")
        return 2
    rows: list = []
    inc: list = []

    def save():
        # after every row: a run cut short keeps what it measured, in a file never half written
        if a.json:
            with atomic_file(a.json) as f:
                f.write(json.dumps({"bake": rows, "incremental": inc}, indent=1).encode())

    run(a.shared, cpu_check=not a.no_cpu, rows=rows, on_row=save)
    ok = [r for r in rows if "error" not in r]
    if rows:
        print(f"\nGPU: {ok[0]['device'] if ok else '?'}\n" + table(rows))
    if not a.no_incremental:
        # issue 7 on the device: one incremental step against a full rebake, cpu and cuda side by side
        from ..mesh import load_mesh
        from . import incremental

        bunny = load_mesh(a.shared / "reference" / "stanford-bunny.ply")
        for motion in ("bulge", "rigid"):
            for backend in ("cpu", "cuda"):
                try:
                    inc += incremental.run(bunny, fractions=(0.01, 0.05, 0.2), backend=backend, motion=motion)
                except Exception as e:  # noqa: BLE001 - said, and the other rows still measured
                    print(f"incremental {motion} on {backend} failed: {type(e).__name__}: {e}", flush=True)
                save()
        print("\nIncremental update (stanford-bunny, t = 21)\n" + incremental.table(inc))
    save()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
