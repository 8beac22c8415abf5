"""The `cuda` backend: the same rays as `cpu`, traced on an NVIDIA GPU (cuda_ext/cuda)."""

from __future__ import annotations

import math
import time

import numpy as np

from .visibility import offset_scale, tracer_inputs, words_per_vertex


def bake(mesh, points, max_distance=math.inf, cell_size=0.0, progress=None, receivers=None,
         launch_receivers: int = 0, near_field: bool = False):
    """(bits, stats) of the mesh's vertices (or of `receivers`), as sdprt.visibility.bake.
    near_field: the kernel that stages each vertex's near triangles in shared memory (the same
    bits; which is faster is for the GPU benchmark to say)."""
    from . import _core
    from .progress import progress_bar

    v32, cell_size, tmax, e2 = tracer_inputs(mesh.vertices, cell_size, max_distance)
    f32 = np.ascontiguousarray(mesh.faces, dtype=np.int32)
    if receivers is None:
        pos, nrm = v32, np.ascontiguousarray(mesh.normals, dtype=np.float64)
    else:
        idx = np.asarray(receivers, dtype=np.int64)
        pos, nrm = np.ascontiguousarray(v32[idx]), np.ascontiguousarray(mesh.normals[idx], dtype=np.float64)
    x = np.ascontiguousarray(points, dtype=np.float64)
    bits = np.zeros((len(pos), words_per_vertex(len(x))), dtype=np.uint32)
    t0 = time.perf_counter()
    with progress_bar("tracing (cuda)", len(pos), enabled=progress is not False) as update:
        stats = _core.cuda_bake(v32, f32, pos, nrm, x, bits, tmax, offset_scale(v32),
                                float(cell_size), int(launch_receivers), lambda done, total: update(done),
                                bool(near_field))
    stats["seconds_wall"] = time.perf_counter() - t0
    stats["cell_size"] = math.ldexp(stats["cell_size"], e2)
    return bits, stats
