"""Peers the benchmarks compare against, on the same rays: Embree through Open3D (optional)."""

from __future__ import annotations

import time

import numpy as np


def embree_available() -> tuple[bool, str]:
    try:
        import open3d  # noqa: F401
    except Exception as e:  # not installed, or no wheel for this Python
        return False, f"Open3D (Embree) is not installed: {type(e).__name__}: {e}; pip install 'sdprt[embree]'"
    return True, ""


def hemisphere_rays(vertices, normals, points, offset=None):
    """The rays a bake traces: one per (vertex, node) with n.x > 0, from the vertex moved along its
    normal (by 1e-5 of the bounding-box diagonal unless `offset` is given, as the reference did).
    Returns (rays (R, 6) float32, vertex index per ray, node index per ray)."""
    v = np.asarray(vertices, np.float64)
    n = np.asarray(normals, np.float64)
    x = np.asarray(points, np.float64)
    if offset is None:
        offset = 1e-5 * float(np.linalg.norm(np.ptp(v, axis=0)))
    front = (n @ x.T) > 0
    vi, ki = np.nonzero(front)
    o = v[vi] + offset * n[vi]
    rays = np.concatenate([o, x[ki]], axis=1).astype(np.float32)
    return rays, vi, ki


def embree_occlusion(vertices, faces, rays, tfar=np.inf, threads=None, repeat=3):
    """Any-hit occlusion of each ray with Embree (Open3D RaycastingScene.test_occlusions).
    Returns (occluded bool (R,), seconds of the best of `repeat` runs, seconds of the build)."""
    import open3d as o3d

    t0 = time.perf_counter()
    scene = o3d.t.geometry.RaycastingScene(nthreads=threads or 0)
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(faces, np.uint32)))
    r = o3d.core.Tensor(rays)
    occ = scene.test_occlusions(r, tnear=0.0, tfar=float(tfar)).numpy()  # builds the BVH lazily
    build = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        occ = scene.test_occlusions(r, tnear=0.0, tfar=float(tfar)).numpy()
        best = min(best, time.perf_counter() - t)
    return occ.astype(bool), best, build
