"""Skip rules per shipped scene: rays traced and rays skipped by each rule while a scene plays,
counted by sdprt.dynamic (DESIGN.md invariant 4)."""

from __future__ import annotations

import time


def available() -> tuple[bool, str]:
    try:
        from .. import dynamic  # noqa: F401
        from ..scene import load_scene  # noqa: F401
    except Exception as e:  # not written yet, or broken
        return False, f"sdprt.dynamic is not available: {type(e).__name__}: {e}"
    return True, ""


def shipped_scenes() -> list[str]:
    from ..resources import resource_dir

    return sorted(p.stem for p in resource_dir("scenes").glob("*.toml"))


def run(frames: int, seconds_per_scene: float, log=print) -> list[dict]:
    """For each shipped scene: the full bake of frame 0, then up to `frames` incremental steps
    (fewer when the scene's time budget runs out), with the counters summed over the steps."""
    from ..dynamic import COUNTERS, DynamicScene
    from ..scene import load_scene

    rows = []
    for name in shipped_scenes():
        try:
            scene = load_scene(name)
            dyn = DynamicScene(scene)
            t0 = time.perf_counter()
            first = dyn.bake_full(scene.frame_time(0))
            full_s = time.perf_counter() - t0
            total = dict.fromkeys(COUNTERS, 0)
            steps = 0
            step_s = 0.0
            n_frames = scene.n_frames
            for f in range(1, min(frames, n_frames - 1) + 1):
                if time.perf_counter() - t0 > seconds_per_scene:
                    break
                rep = dyn.step(scene.frame_time(f))
                for k in COUNTERS:
                    total[k] += int(rep.counters.get(k, 0))
                steps += 1
                step_s += rep.seconds
            n_rays = sum(o.n_vertices for o in dyn.objects) * len(dyn.points)
            row = {"scene": name, "objects": len(dyn.objects), "vertices": sum(o.n_vertices for o in dyn.objects),
                   "N": len(dyn.points), "frames_stepped": steps, "full_bake_s": full_s,
                   "full_rays_traced": int(first.rays_traced), "all_pairs_per_frame": n_rays,
                   "step_s_mean": step_s / steps if steps else None, **{f"steps_{k}": v for k, v in total.items()}}
            rows.append(row)
            log(f"  scene {name}: {steps} steps, traced {total['rays_traced_self'] + total['rays_traced_cross']} "
                f"of {steps * n_rays} pairs")
        except Exception as e:  # a scene that fails is reported, the others still run
            rows.append({"scene": name, "error": f"{type(e).__name__}: {e}"})
            log(f"  scene {name}: {type(e).__name__}: {e}")
    return rows
