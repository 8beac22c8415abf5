"""The renderer: per-vertex radiance by a compute pass over the visibility bits, then the sky, the
mesh and a tone-mapping pass. Works on any moderngl context (EGL headless or a GLFW window).

Per-vertex radiance is recomputed only when something it depends on changed (the lighting, the
visibility, the mode, the material or, for glossy, the eye); `radiance_updates` counts the
recomputations so that tests can check that a still frame costs none."""

from __future__ import annotations

import math

import numpy as np

from .. import lighting
from ..resources import resource_path

MODES = ("ao", "diffuse", "glossy", "visibility", "normals", "ao-only")
_MODE_ID = {m: i for i, m in enumerate(MODES)}
_RAW_MODES = ("visibility", "normals", "ao-only")  # shown without exposure and tone curve
ENV_TEXTURE_SIZE = (1024, 512)


def _shader(name: str) -> str:
    return resource_path("shaders", name).read_text(encoding="utf-8")


def _vec4(a: np.ndarray, w: float | np.ndarray = 0.0) -> np.ndarray:
    out = np.empty((len(a), 4), dtype=np.float32)
    out[:, :3] = a
    out[:, 3] = w
    return out


class Renderer:
    def __init__(self, ctx, samples: int = 4):
        self.ctx = ctx
        self.samples = int(samples)
        self.mode = "diffuse"
        self.exposure = 0.85
        self.shininess = 24.0
        self.debug_node = 0
        self.background = True
        self.radiance_updates = 0
        self.frames = 0
        self.stage = None
        self.points = None
        self.weights = None
        self.env = None
        self.yaw = 0.0
        self.tilt = 0.0
        self._rotation = np.eye(3)
        self._versions = {"stage": 0, "vis": 0, "env": 0}
        self._computed_key = None
        self._size = None
        self._lk = None
        self._sh = None
        self._bufs = {}
        self._compute = ctx.compute_shader(_shader("radiance.comp"))
        self._mesh_prog = ctx.program(vertex_shader=_shader("mesh.vert"), fragment_shader=_shader("mesh.frag"))
        self._sky_prog = ctx.program(vertex_shader=_shader("fullscreen.vert"), fragment_shader=_shader("sky.frag"))
        self._tone_prog = ctx.program(vertex_shader=_shader("fullscreen.vert"), fragment_shader=_shader("tonemap.frag"))
        self._sky_vao = ctx.vertex_array(self._sky_prog, [])
        self._tone_vao = ctx.vertex_array(self._tone_prog, [])
        self._mesh_vao = None
        self._env_tex = None

    # --- inputs --------------------------------------------------------------------------

    def set_stage(self, stage):
        """Geometry and materials (a render.stage.Stage). Clears the visibility until set again."""
        for name in ("pos", "nrm", "mat", "out", "index"):
            if name in self._bufs:
                self._bufs.pop(name).release()
        self.stage = stage
        ctx = self.ctx
        self._bufs["pos"] = ctx.buffer(_vec4(stage.vertices, 1.0).tobytes())
        self._bufs["nrm"] = ctx.buffer(_vec4(stage.normals).tobytes())
        self._bufs["mat"] = ctx.buffer(np.ascontiguousarray(stage.material, dtype=np.float32).tobytes())
        self._bufs["out"] = ctx.buffer(reserve=16 * stage.n_vertices)
        self._bufs["index"] = ctx.buffer(np.ascontiguousarray(stage.faces, dtype=np.uint32).tobytes())
        if self._mesh_vao is not None:
            self._mesh_vao.release()
        self._mesh_vao = ctx.vertex_array(self._mesh_prog, [], index_buffer=self._bufs["index"], index_element_size=4)
        self._versions["stage"] += 1
        self.clear_visibility()

    def clear_visibility(self):
        """Show the model unoccluded (every bit with n.x > 0 set) until real bits arrive."""
        if self.stage is None or self.points is None:
            self._has_bits = False
            return
        cos = self.stage.normals @ self.points.T > 0
        from ..visibility import pack_bits

        self._upload_bits(pack_bits(cos))
        self._has_bits = False

    def set_points(self, points, weights=None):
        pts = np.asarray(points, dtype=np.float64)
        w = np.full(len(pts), 1.0 / len(pts)) if weights is None else np.asarray(weights, dtype=np.float64)
        self.points, self.weights = pts, w
        if "nodes" in self._bufs:
            self._bufs.pop("nodes").release()
        self._bufs["nodes"] = self.ctx.buffer(_vec4(pts, w).tobytes())
        self._lk = None
        self._versions["env"] += 1

    def set_visibility(self, result):
        """Bits from sdprt.visibility.bake (a BakeResult) for the current stage."""
        if self.stage is None:
            raise RuntimeError("set_stage before set_visibility")
        bits = np.ascontiguousarray(result.bits, dtype=np.uint32)
        if bits.shape[0] != self.stage.n_vertices:
            raise ValueError(f"visibility has {bits.shape[0]} vertices, the stage {self.stage.n_vertices}")
        if self.points is None or len(self.points) != len(result.points) or not np.array_equal(self.points, result.points):
            self.set_points(result.points, result.weights)
        self._upload_bits(bits)
        self._has_bits = True

    def _upload_bits(self, bits: np.ndarray):
        words = (len(self.points) + 31) // 32
        if bits.shape[1] != words:
            raise ValueError(f"visibility has {bits.shape[1]} words per vertex, {len(self.points)} nodes need {words}")
        if "bits" in self._bufs:
            self._bufs.pop("bits").release()
        self._bufs["bits"] = self.ctx.buffer(np.ascontiguousarray(bits, dtype=np.uint32).tobytes())
        self._versions["vis"] += 1

    def update_bits(self, words_flat_index: np.ndarray, values: np.ndarray):
        """Overwrite some visibility words in place (incremental updates)."""
        buf = self._bufs["bits"]
        for i, val in zip(np.asarray(words_flat_index), np.asarray(values, dtype=np.uint32)):
            buf.write(np.uint32(val).tobytes(), offset=4 * int(i))
        self._versions["vis"] += 1

    def set_environment(self, env):
        self.env = env
        self._lk = None
        self._sh = None
        tex = env.smooth_radiance(lighting.equirect_dirs(*ENV_TEXTURE_SIZE).reshape(-1, 3))
        tex = tex.reshape(ENV_TEXTURE_SIZE[1], ENV_TEXTURE_SIZE[0], 3).astype(np.float32)
        if self._env_tex is not None:
            self._env_tex.release()
        self._env_tex = self.ctx.texture(ENV_TEXTURE_SIZE, 3, tex.tobytes(), dtype="f4")
        self._env_tex.repeat_y = False
        self._env_tex.filter = (self.ctx.LINEAR, self.ctx.LINEAR)
        self._versions["env"] += 1

    def set_light_rotation(self, yaw_deg: float, tilt_deg: float | None = None):
        """Rotate the environment: tilt about +X, then yaw about +Y (degrees)."""
        tilt = self.tilt if tilt_deg is None else float(tilt_deg)
        self.yaw, self.tilt = float(yaw_deg) % 360.0, tilt
        self.set_rotation_matrix(lighting.rotation_matrix(self.yaw, self.tilt))

    def set_rotation_matrix(self, R):
        """Any environment rotation R: world direction x sees L(R^-1 x)."""
        R = np.asarray(R, dtype=np.float64)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise ValueError("the environment rotation must be a 3x3 rotation matrix")
        if not np.array_equal(R, self._rotation):
            self._rotation = R.copy()
            self._lk = None
            self._sh = None

    @property
    def rotation(self) -> np.ndarray:
        return self._rotation

    # --- radiance ------------------------------------------------------------------------

    def light_at_nodes(self) -> np.ndarray:
        if self._lk is None:
            self._lk = lighting.sample_at_nodes(self.env, self.points, self.rotation)
        return self._lk

    def _key(self, eye):
        return (self.mode, self.debug_node if self.mode == "visibility" else None,
                tuple(self._versions.values()), self._rotation.tobytes(),
                self.shininess if self.mode == "glossy" else None,
                tuple(np.round(eye, 9)) if self.mode == "glossy" else None)

    def update_radiance(self, eye, force: bool = False) -> bool:
        """Run the compute pass if its inputs changed since the last run; True if it ran."""
        if self.stage is None or self.points is None or self.env is None:
            raise RuntimeError("the renderer needs a stage, a point set and an environment")
        eye = np.asarray(eye, dtype=np.float64)
        key = self._key(eye)
        if key == self._computed_key and not force:
            return False
        if self.mode not in _MODE_ID:
            raise ValueError(f"unknown shading mode {self.mode!r}; expected one of {', '.join(MODES)}")
        lk = self.light_at_nodes()
        if "light" in self._bufs and self._bufs["light"].size == 16 * len(lk):
            self._bufs["light"].write(_vec4(lk).tobytes())
        else:
            self._bufs.pop("light", None)
            self._bufs["light"] = self.ctx.buffer(_vec4(lk).tobytes())
        if self._sh is None:
            self._sh = self.env.sh9(self.rotation)
        cs = self._compute
        for i, name in enumerate(("pos", "nrm", "mat", "bits", "nodes", "light", "out")):
            self._bufs[name].bind_to_storage_buffer(i)
        cs["n_vertices"] = self.stage.n_vertices
        cs["n_nodes"] = len(self.points)
        cs["words"] = (len(self.points) + 31) // 32
        cs["mode"] = _MODE_ID[self.mode]
        self._set(cs, "debug_node", int(self.debug_node))
        self._set(cs, "sh", [tuple(map(float, c)) for c in self._sh])
        self._set(cs, "eye", tuple(map(float, eye)))
        self._set(cs, "shininess", float(self.shininess))
        cs.run(group_x=(self.stage.n_vertices + 63) // 64)
        self.ctx.memory_barrier()
        self._computed_key = key
        self.radiance_updates += 1
        return True

    @staticmethod
    def _set(prog, name, value):
        if name in prog:  # the GLSL compiler drops uniforms a mode does not use
            prog[name] = value

    def vertex_radiance(self) -> np.ndarray:
        """The compute pass's output: (V, 4) float32, rgb radiance and A_p."""
        data = self._bufs["out"].read()
        return np.frombuffer(data, dtype=np.float32).reshape(-1, 4).copy()

    # --- drawing -------------------------------------------------------------------------

    def _ensure_buffers(self, size):
        if self._size == size:
            return
        for name in ("msaa", "resolved"):
            for obj in self._bufs.pop(name, ()):
                obj.release()
        ctx = self.ctx
        color = ctx.renderbuffer(size, 4, samples=self.samples, dtype="f2")
        depth = ctx.depth_renderbuffer(size, samples=self.samples)
        self._bufs["msaa"] = (ctx.framebuffer([color], depth), color, depth)
        tex = ctx.texture(size, 4, dtype="f2")
        tex.filter = (ctx.NEAREST, ctx.NEAREST)
        self._bufs["resolved"] = (ctx.framebuffer([tex]), tex)
        self._size = size

    def render(self, camera, target):
        """Draw one frame of `camera` into `target` (anything with .fbo and .size)."""
        import moderngl

        ctx = self.ctx
        size = tuple(target.size)
        aspect = size[0] / size[1]
        self.update_radiance(camera.eye)
        self._ensure_buffers(size)
        vp = camera.view_projection(aspect)
        msaa = self._bufs["msaa"][0]
        msaa.use()
        ctx.viewport = (0, 0, *size)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND | moderngl.CULL_FACE)
        msaa.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
        self._draw_sky(vp)
        ctx.enable(moderngl.DEPTH_TEST | moderngl.BLEND)
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        self._bufs["pos"].bind_to_storage_buffer(0)
        self._bufs["out"].bind_to_storage_buffer(6)
        mp = self._mesh_prog
        mp["view_projection"].write(vp.T.astype("f4").tobytes())
        st = self.stage
        self._set(mp, "first_plane_vertex", st.n_model_vertices if st.plane_center is not None else st.n_vertices)
        if st.plane_center is not None:
            self._set(mp, "plane_center", tuple(map(float, st.plane_center)))
            self._set(mp, "plane_half_size", float(st.plane_half_size))
        self._mesh_vao.render(moderngl.TRIANGLES)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND)
        resolved_fbo, resolved_tex = self._bufs["resolved"]
        ctx.copy_framebuffer(resolved_fbo, msaa)
        target.fbo.use()
        ctx.viewport = (0, 0, *size)
        resolved_tex.use(0)
        self._tone_prog["hdr"] = 0
        self._tone_prog["exposure"] = float(self.exposure)
        self._tone_prog["raw"] = int(self.mode in _RAW_MODES)
        self._tone_vao.render(moderngl.TRIANGLES, vertices=3)
        self.frames += 1

    def _draw_sky(self, vp):
        import moderngl

        sp = self._sky_prog
        sp["inv_view_projection"].write(np.linalg.inv(vp).T.astype("f4").tobytes())
        flat = self.mode in _RAW_MODES or not self.background
        sp["use_flat"] = int(flat)
        self._set(sp, "flat_color", (0.03, 0.03, 0.035) if self.mode in _RAW_MODES else (0.0, 0.0, 0.0))
        if not flat:
            R = self.rotation
            self._set(sp, "env_to_world", tuple(R.T.ravel()))  # column-major: transpose
            self._env_tex.use(1)
            self._set(sp, "equirect", 1)
            suns = self.env.lights
            self._set(sp, "has_sun", int(bool(suns)))
            if suns:
                s = suns[0]
                self._set(sp, "sun_dir", tuple(map(float, R @ s.direction)))
                self._set(sp, "sun_radiance", tuple(map(float, s.irradiance / s.solid_angle)))
                self._set(sp, "sun_cos_radius", float(s.cos_radius))
        self._sky_vao.render(moderngl.TRIANGLES, vertices=3)

    def release(self):
        for v in self._bufs.values():
            for obj in (v if isinstance(v, tuple) else (v,)):
                obj.release()
        self._bufs.clear()

