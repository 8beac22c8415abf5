"""Frames per second of the renderer with a rotating light (every frame recomputes the per-vertex
radiance), headless, for the meshes given on the command line. Not a test: a measurement.

    python -m sdprt.bench.render MESH [MESH ...] [--t 21] [--size 1280x720] [--frames 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def bench_one(path, t: int, size, frames: int, mode: str, backend: str) -> dict:
    from ..render.session import RenderSession

    s = RenderSession.headless(str(path), t=t, backend=backend)
    s.bake()
    r = s.renderer
    r.mode = mode
    cam = s.default_camera(size[0] / size[1])
    target = s.offscreen(size)
    gpu_q = s.ctx.query(time=True)
    r.render(cam, target)
    target.read()
    times, gpu = [], []
    for i in range(frames):
        r.set_light_rotation(i * 1.0)  # one degree per frame
        t0 = time.perf_counter()
        with gpu_q:
            r.render(cam, target)
        target.read()  # waits for the frame
        times.append(time.perf_counter() - t0)
        gpu.append(gpu_q.elapsed / 1e6)
    ms = 1000 * np.median(times)
    return {"mesh": s.stage.name, "vertices": s.stage.n_vertices, "N": len(s.points), "ms": ms, "fps": 1000 / ms,
            "gpu_ms": float(np.median(gpu)), "updates": r.radiance_updates,
            "renderer": s.ctx.info.get("GL_RENDERER", "?")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("meshes", nargs="+")
    ap.add_argument("--t", type=int, default=21)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--mode", default="diffuse")
    ap.add_argument("--backend", default="cpu")
    a = ap.parse_args(argv)
    from ..render.cli import parse_size

    size = parse_size(a.size)
    rows = [bench_one(m, a.t, size, a.frames, a.mode, a.backend) for m in a.meshes]
    print(f"renderer: {rows[0]['renderer']}; {size[0]}x{size[1]}, mode {a.mode}, t = {a.t}, light turning 1 deg/frame")
    print(f"{'mesh':<18}{'vertices':>10}{'N':>6}{'ms/frame':>10}{'fps':>8}{'GPU ms':>9}")
    for r in rows:
        print(f"{r['mesh']:<18}{r['vertices']:>10}{r['N']:>6}{r['ms']:>10.1f}{r['fps']:>8.1f}{r['gpu_ms']:>9.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
