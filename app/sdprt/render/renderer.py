"""The renderer: per-vertex radiance by a compute pass over the visibility bits, then the sky, the
mesh and a tone-mapping pass. Works on any moderngl context (EGL headless or a GLFW window).

Per-vertex radiance is recomputed only when something it depends on changed (the lighting, the
visibility, the geometry, the mode, the material or, for glossy, the eye); `radiance_updates` counts
the recomputations so that tests can check that a still frame costs none.

Moving scenes (sdprt.dynamic): the stage is split into objects (vertex ranges). Bit k of object o
refers to the world direction R_o x_k (its nodes ride with it), so each object gets its own node
directions R_o x_k and its own light L_k^(o) = L(R_env^-1 R_o x_k). Geometry is rewritten in place
each frame (`set_geometry`) and only the changed visibility words are uploaded (`update_bits`);
`words_uploaded` counts every visibility word sent to the GPU."""

from __future__ import annotations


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
        self._versions = {"stage": 0, "geom": 0, "vis": 0, "env": 0, "objects": 0}
        self._offsets = np.zeros(2, np.int64)
        self._obj_rot = np.eye(3)[None].copy()
        self._obj_light: list = [None]  # per object: (key, (N, 3) light)
        self.words_uploaded = 0  # visibility words sent to the GPU, all uploads together
        self.bit_writes = 0  # buffer writes those took (one per contiguous run)
        self.geometry_uploads = 0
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

    def _put_buffer(self, name: str, data: bytes) -> None:
        """The buffer `name` holds `data`: written in place when the size is unchanged, else
        replaced (the old one released)."""
        buf = self._bufs.get(name)
        if buf is not None and buf.size == len(data):
            buf.write(data)
            return
        if buf is not None:
            self._bufs.pop(name).release()
        self._bufs[name] = self.ctx.buffer(data)

    def set_stage(self, stage):
        """Geometry and materials (a render.stage.Stage). Clears the visibility until set again."""
        for name in ("pos", "nrm", "mat", "out", "index", "obj"):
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
        self.set_objects(getattr(stage, "object_offsets", None))

    def set_objects(self, offsets=None):
        """Split the stage into objects: vertex ranges [offsets[o], offsets[o+1]) (None: one
        object). Each object's node rotation starts at the identity. Clears the visibility."""
        V = self.stage.n_vertices
        off = np.array([0, V] if offsets is None else offsets, dtype=np.int64)
        if off.ndim != 1 or len(off) < 2 or off[0] != 0 or off[-1] != V or np.any(np.diff(off) < 0):
            raise ValueError(f"object offsets must rise from 0 to the stage's {V} vertices, got {off.tolist()}")
        self._offsets = off
        n_obj = len(off) - 1
        ids = np.repeat(np.arange(n_obj, dtype=np.uint32), np.diff(off))
        self._put_buffer("obj", ids.tobytes())
        self._obj_rot = np.repeat(np.eye(3)[None], n_obj, axis=0)
        self._obj_light = [None] * n_obj
        self._upload_nodes()
        self.clear_visibility()

    @property
    def n_objects(self) -> int:
        return len(self._offsets) - 1

    @property
    def object_offsets(self) -> np.ndarray:
        return self._offsets.copy()

    def object_rotations(self) -> np.ndarray:
        return self._obj_rot.copy()

    def set_object_rotations(self, rotations) -> bool:
        """R_o of every object (n_objects, 3, 3): bit k of object o is the world direction R_o x_k.
        True if any changed."""
        R = np.asarray(rotations, dtype=np.float64)
        if R.shape != (self.n_objects, 3, 3):
            raise ValueError(f"object rotations must have shape ({self.n_objects}, 3, 3), got {R.shape}")
        if np.array_equal(R, self._obj_rot):
            return False
        err = np.abs(np.einsum("oij,okj->oik", R, R) - np.eye(3)).max()
        if not np.isfinite(err) or err > 1e-6:
            raise ValueError("object rotations must be 3x3 rotation matrices")
        self._obj_rot = R.copy()
        self._upload_nodes()
        self._versions["objects"] += 1
        return True

    def world_directions(self) -> np.ndarray:
        """(n_objects, N, 3): the world direction R_o x_k of each object's bit k."""
        return np.einsum("oij,kj->oki", self._obj_rot, self.points)

    def _upload_nodes(self):
        if self.points is None or self.stage is None:
            return
        dirs = self.world_directions().reshape(-1, 3)
        self._put_buffer("nodes", _vec4(dirs, np.tile(self.weights, self.n_objects)).tobytes())

    def set_geometry(self, vertices, normals) -> bool:
        """Rewrite the stage's vertex positions and normals in place (moving or deforming objects);
        True if they changed."""
        st = self.stage
        v = np.asarray(vertices, dtype=np.float64)
        n = np.asarray(normals, dtype=np.float64)
        if v.shape != st.vertices.shape or n.shape != st.normals.shape:
            raise ValueError(f"geometry must be ({st.n_vertices}, 3) positions and normals, got {v.shape} and {n.shape}")
        if not (np.isfinite(v).all() and np.isfinite(n).all()):
            raise ValueError("geometry has NaN or infinite coordinates")
        if np.array_equal(v, st.vertices) and np.array_equal(n, st.normals):
            return False
        self._bufs["pos"].write(_vec4(v, 1.0).tobytes())
        self._bufs["nrm"].write(_vec4(n).tobytes())
        st.vertices, st.normals = v.copy(), n.copy()
        self._versions["geom"] += 1
        self.geometry_uploads += 1
        return True

    def clear_visibility(self):
        """Show the model unoccluded (every bit with n.x > 0 set) until real bits arrive."""
        if self.stage is None or self.points is None:
            self._has_bits = False
            return
        from .. import _core

        # object by object, packed as they are made: a (vertices, nodes, 3) array of directions
        # took 7.6 GB and 18 s for 40k vertices at t = 125
        dirs = self.world_directions()
        nrm = np.asarray(self.stage.normals, dtype=np.float64)
        words = [_core.front_words(np.ascontiguousarray(nrm[a:b]), np.ascontiguousarray(dirs[o]))
                 for o, (a, b) in enumerate(zip(self._offsets[:-1], self._offsets[1:]))]
        self._upload_bits(np.concatenate(words))
        self._has_bits = False

    def set_points(self, points, weights=None):
        pts = np.asarray(points, dtype=np.float64)
        w = np.full(len(pts), 1.0 / len(pts)) if weights is None else np.asarray(weights, dtype=np.float64)
        self.points, self.weights = pts, w
        self._upload_nodes()
        self._lk = None
        self._obj_light = [None] * self.n_objects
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

    def set_bits(self, bits):
        """All visibility words at once, for the current stage and point set."""
        bits = np.ascontiguousarray(bits, dtype=np.uint32)
        if bits.ndim != 2 or bits.shape[0] != self.stage.n_vertices:
            raise ValueError(f"visibility has shape {bits.shape}, the stage {self.stage.n_vertices} vertices")
        self._upload_bits(bits)
        self._has_bits = True

    def _upload_bits(self, bits: np.ndarray):
        words = (len(self.points) + 31) // 32
        if bits.shape[1] != words:
            raise ValueError(f"visibility has {bits.shape[1]} words per vertex, {len(self.points)} nodes need {words}")
        self._put_buffer("bits", np.ascontiguousarray(bits, dtype=np.uint32).tobytes())
        self.words_uploaded += bits.size
        self.bit_writes += 1
        self._versions["vis"] += 1

    def update_bits(self, words_flat_index, values) -> int:
        """Overwrite some visibility words in place (incremental updates): word i of the flat
        (V * words) array gets values[j] for i = words_flat_index[j]. Contiguous runs go up in
        one write each. Returns the number of words uploaded (nothing happens for none)."""
        idx = np.asarray(words_flat_index, dtype=np.int64).ravel()
        vals = np.asarray(values, dtype=np.uint32).ravel()
        if len(idx) != len(vals):
            raise ValueError(f"update_bits: {len(idx)} word indices but {len(vals)} values")
        if len(idx) == 0:
            return 0
        total = self.stage.n_vertices * ((len(self.points) + 31) // 32)
        if idx.min() < 0 or idx.max() >= total:
            raise ValueError(f"update_bits: word index out of range 0..{total - 1}")
        order = np.argsort(idx, kind="stable")
        idx, vals = idx[order], vals[order]
        if np.any(np.diff(idx) == 0):
            raise ValueError("update_bits: a word index appears twice")
        starts = np.r_[0, np.flatnonzero(np.diff(idx) != 1) + 1]
        ends = np.r_[starts[1:], len(idx)]
        buf = self._bufs["bits"]
        for a, b in zip(starts, ends):
            buf.write(vals[a:b].tobytes(), offset=4 * int(idx[a]))
        self.words_uploaded += len(idx)
        self.bit_writes += len(starts)
        self._versions["vis"] += 1
        return len(idx)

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
        """L(R_env^-1 x_k) at the design itself (an object whose nodes are not rotated): (N, 3)."""
        if self._lk is None:
            self._lk = lighting.sample_at_nodes(self.env, self.points, self.rotation)
        return self._lk

    def object_lights(self) -> np.ndarray:
        """(n_objects, N, 3): L_k^(o) = L(R_env^-1 R_o x_k). sample_at_nodes(env, x, R) gives
        L(R^-1 x_k), so object o samples with R = R_o^T R_env; an object's light is cached until
        its rotation or the environment's changes."""
        out = []
        for o in range(self.n_objects):
            Ro = self._obj_rot[o]
            key = (self._rotation.tobytes(), Ro.tobytes())
            cached = self._obj_light[o]
            if cached is None or cached[0] != key:
                lk = (self.light_at_nodes() if np.array_equal(Ro, np.eye(3))
                      else lighting.sample_at_nodes(self.env, self.points, Ro.T @ self._rotation))
                cached = self._obj_light[o] = (key, lk)
            out.append(cached[1])
        return np.stack(out)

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
        lk = self.object_lights().reshape(-1, 3)
        self._put_buffer("light", _vec4(lk).tobytes())
        if self._sh is None:
            self._sh = self.env.sh9(self.rotation)
        cs = self._compute
        for i, name in enumerate(("pos", "nrm", "mat", "bits", "nodes", "light", "out", "obj")):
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

