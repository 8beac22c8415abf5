"""The paper's depth-buffer visibility (§2.1) in OpenGL 4.3: backend `gl-depth`.

Each receiver (vertex) gets six 90° cameras along ±X, ±Y, ±Z at its offset ray origin. One
instanced draw per batch renders the model into a layered R32F texture array (layer 6 b + f for
receiver b, face f; a geometry shader routes triangles to the faces they touch), keeping the
smallest distance from the origin per texel by MIN blending. A compute shader then looks up each
front-hemisphere node's texel and packs the bits (bit k of vertex v in word k // 32 at bit k % 32).

Unlike the ray tracers this is approximate: a node is answered by the texel its direction falls in,
i.e. by the ray through that texel's centre, so the bits can differ near silhouettes by up to half a
texel (45° / resolution). The hemisphere test is the tracers' own float64 test, done on the host.
Measured against the cpu bits (t = 21, spot and teapot; sdprt.bench.gl_depth): normalized-AO RMSE
0.006 / 0.0046 / 0.003 / 0.0023 at 32 / 64 / 128 / 256 texels per face. The default, 128, is well
inside the goal (0.02) and costs little more than 64 on llvmpipe, where drawing the model once per
receiver (O(V F)) dominates, not the texels.

Ray origin: the vertex moved along its normal by OFFSET_REL × the bounding-box diagonal (about the
tracers' 256-ulp offset for a model near the origin); the near plane sits NEAR_REL × the diagonal
ahead of it along each face's axis. A larger near plane would clip coincident or touching surfaces
(e.g. the teapot's handle where it meets the body) that the tracers see. Both are relative to the
model's size, and geometry is centred on the bounding-box centre before it becomes float32, so
the bits do not change when the model is scaled or moved far from the origin. Triangles wholly on
or below the receiver's tangent plane through the origin are culled: no front-hemisphere ray can
meet them, so this is exact; it made spot 5x faster on llvmpipe.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .progress import progress_bar
from .resources import resource_path

DEFAULT_RESOLUTION = 128
MIN_RESOLUTION, MAX_RESOLUTION = 8, 2048
OFFSET_REL = 1e-5
NEAR_REL = 1e-6
# The atlas of a batch is kept under this many bytes (R32F, 6 layers per receiver).
ATLAS_BYTES = 256 << 20


def _check_resolution(resolution) -> int:
    if resolution is None:
        return DEFAULT_RESOLUTION
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)):
        raise ValueError(f"resolution must be an integer cube-face size in texels, got {resolution!r}")
    r = int(resolution)
    if not MIN_RESOLUTION <= r <= MAX_RESOLUTION:
        raise ValueError(f"resolution must be between {MIN_RESOLUTION} and {MAX_RESOLUTION} texels, got {r}")
    return r


def hemisphere_mask(normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """n.x > 0 as the tracers compute it ((n0 x0 + n1 x1) + n2 x2 in float64, no fma), (V, N) bool."""
    n = np.asarray(normals, dtype=np.float64)
    x = np.asarray(points, dtype=np.float64)
    return (n[:, None, 0] * x[None, :, 0] + n[:, None, 1] * x[None, :, 1]) + n[:, None, 2] * x[None, :, 2] > 0.0


def node_texels(points: np.ndarray, resolution: int) -> np.ndarray:
    """Per node: (texel x, texel y, cube face, 0) int32, in the geometry shader's face mapping.

    Face f looks along axis a = f // 2, positive for even f; window coordinates are
    (x[(a+1)%3], x[(a+2)%3]) / |x[a]| mapped from [-1, 1] to [0, resolution)."""
    x = np.asarray(points, dtype=np.float64)
    a = np.argmax(np.abs(x), axis=1)
    idx = np.arange(len(x))
    major = x[idx, a]
    face = 2 * a + (major < 0)
    u = x[idx, (a + 1) % 3] / np.abs(major)
    v = x[idx, (a + 2) % 3] / np.abs(major)
    tx = np.clip(np.floor((u + 1.0) * 0.5 * resolution), 0, resolution - 1)
    ty = np.clip(np.floor((v + 1.0) * 0.5 * resolution), 0, resolution - 1)
    out = np.zeros((len(x), 4), dtype=np.int32)
    out[:, 0], out[:, 1], out[:, 2] = tx, ty, face
    return out


def _shader(name: str) -> str:
    return resource_path("shaders", name).read_text()


def create_context():
    """A headless GL 4.3 context: EGL first (servers, llvmpipe), then the platform default."""
    import moderngl

    try:
        return moderngl.create_standalone_context(backend="egl", require=430)
    except Exception as egl_error:  # no EGL here: try the default platform before giving up
        try:
            return moderngl.create_standalone_context(require=430)
        except Exception:
            raise RuntimeError(f"gl-depth needs an OpenGL 4.3 context and none could be created: {egl_error}")


def batch_size(ctx, resolution: int) -> int:
    max_layers = min(int(ctx.info["GL_MAX_ARRAY_TEXTURE_LAYERS"]), int(ctx.info["GL_MAX_FRAMEBUFFER_LAYERS"]))
    by_memory = ATLAS_BYTES // (6 * 4 * resolution * resolution)
    return max(1, min(max_layers // 6, by_memory))


def bake_depth(vertices, faces, normals, points, max_distance=math.inf, resolution=None, progress=None,
               ctx=None, batch=None, receivers=None):
    """Visibility bits by depth cube maps. Returns (bits (V, ceil(N/32)) uint32, stats).

    Inputs are expected to be validated (sdprt.visibility.bake does that). `ctx`: an existing
    moderngl context with GL 4.3 (one is created and released otherwise); `batch`: receivers per
    draw call (default: as many as the layer limit and ATLAS_BYTES allow); `receivers`: indices of
    the vertices to bake (default all), the rows of the returned bits in that order."""
    import moderngl

    t_start = time.perf_counter()
    res = _check_resolution(resolution)
    v64 = np.asarray(vertices, dtype=np.float64)
    f32 = np.ascontiguousarray(faces, dtype=np.int32)
    n64 = np.asarray(normals, dtype=np.float64)
    x64 = np.asarray(points, dtype=np.float64)
    n_nodes = len(x64)
    recv = np.arange(len(v64)) if receivers is None else np.asarray(receivers, dtype=np.int64).reshape(-1)
    if len(recv) and (recv.min() < 0 or recv.max() >= len(v64)):
        raise ValueError(f"receivers must be vertex indices in [0, {len(v64)}), got one out of range")
    n_vert = len(recv)
    words = (n_nodes + 31) // 32
    bits = np.zeros((n_vert, words), dtype=np.uint32)

    lo, hi = v64.min(0), v64.max(0)
    centre = 0.5 * (lo + hi)
    diag = float(np.linalg.norm(hi - lo)) or 1.0
    offset, near = OFFSET_REL * diag, NEAR_REL * diag
    # Every point of the model is within diag + offset of any origin, so that is far enough when
    # the distance is unbounded.
    bounded = math.isfinite(max_distance) and max_distance < 2.0 * diag
    far = float(max_distance) if bounded else 2.0 * diag
    n64 = n64[recv]
    origins = ((v64[recv] - centre) + offset * n64).astype(np.float32)
    per_instance = np.concatenate([origins, n64.astype(np.float32)], axis=1)
    positions = (v64 - centre).astype(np.float32)

    own_ctx = ctx is None
    if own_ctx:
        ctx = create_context()
    b_max = int(batch) if batch is not None else batch_size(ctx, res)
    if b_max < 1:
        raise ValueError(f"batch must be a positive number of receivers, got {batch}")
    b_max = min(b_max, max(1, n_vert))

    released = []

    def keep(obj):
        released.append(obj)
        return obj

    stats = {"rays_traced": 0, "rays_skipped_hemisphere": 0, "seconds_render": 0.0, "seconds_lookup": 0.0,
             "resolution": res, "batch_size": b_max, "offset": offset, "near": near, "far": far}
    try:
        prog = keep(ctx.program(vertex_shader=_shader("gl_depth_vertex.glsl"),
                                geometry_shader=_shader("gl_depth_geometry.glsl"),
                                fragment_shader=_shader("gl_depth_fragment.glsl")))
        prog["u_near"].value = near
        prog["u_far"].value = far
        lookup = keep(ctx.compute_shader(_shader("gl_depth_lookup.glsl")))
        vbo = keep(ctx.buffer(positions.tobytes()))
        ibo = keep(ctx.buffer(f32.tobytes()))
        inst = keep(ctx.buffer(reserve=24 * b_max))
        vao = keep(ctx.vertex_array(prog, [(vbo, "3f", "in_pos"), (inst, "3f 3f/i", "in_origin", "in_normal")], ibo))
        atlas = keep(ctx.texture_array((res, res, 6 * b_max), 1, dtype="f4"))
        atlas.filter = (moderngl.NEAREST, moderngl.NEAREST)
        fbo = keep(ctx.framebuffer(color_attachments=[atlas]))
        texel_buf = keep(ctx.buffer(node_texels(x64, res).tobytes()))
        mask_buf = keep(ctx.buffer(reserve=4 * words * b_max))
        bits_buf = keep(ctx.buffer(reserve=4 * words * b_max))
        lookup["u_words"].value = words
        lookup["u_depth"].value = 0

        from .visibility import pack_bits

        with progress_bar(f"gl-depth bake ({res}² per face)", n_vert, enabled=progress is not False,
                          delay=0.0 if progress is True else 1.0) as update:
            for r0 in range(0, n_vert, b_max):
                r1 = min(n_vert, r0 + b_max)
                nb = r1 - r0
                mask = hemisphere_mask(n64[r0:r1], x64)
                n_front = int(mask.sum())
                stats["rays_traced"] += n_front
                stats["rays_skipped_hemisphere"] += nb * n_nodes - n_front

                t0 = time.perf_counter()
                inst.write(per_instance[r0:r1].tobytes())
                fbo.use()
                fbo.viewport = (0, 0, res, res)
                fbo.clear(red=2.0)
                ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
                ctx.enable(moderngl.BLEND)
                ctx.blend_equation = moderngl.MIN
                vao.render(moderngl.TRIANGLES, instances=nb)
                ctx.finish()
                t1 = time.perf_counter()

                mask_buf.write(pack_bits(mask).tobytes())
                texel_buf.bind_to_storage_buffer(0)
                mask_buf.bind_to_storage_buffer(1)
                bits_buf.bind_to_storage_buffer(2)
                atlas.use(0)
                lookup["u_receivers"].value = nb
                lookup.run(group_x=(nb * words + 63) // 64)
                ctx.memory_barrier()
                bits[r0:r1] = np.frombuffer(bits_buf.read(size=4 * words * nb), dtype=np.uint32).reshape(nb, words)
                t2 = time.perf_counter()
                stats["seconds_render"] += t1 - t0
                stats["seconds_lookup"] += t2 - t1
                update(r1)
    finally:  # leave a caller's context with the default blending it most likely expects
        ctx.blend_equation = moderngl.FUNC_ADD
        ctx.disable(moderngl.BLEND)
        for obj in reversed(released):
            obj.release()
        if own_ctx:
            ctx.release()
    stats["seconds_total"] = time.perf_counter() - t_start
    return bits, stats
