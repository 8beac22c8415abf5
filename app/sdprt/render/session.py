"""What `render`, `view` (and a recorder) share: the input (a mesh file, or a scene by file or name)
turned into a stage, a point set, an environment and a camera, the (cached) bake, and a Renderer
on a given context. A scene with animation is baked by sdprt.dynamic (render.playback) instead of
the cache, so that `update_scene(t)` can move it with exact, incrementally updated visibility."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .. import lighting
from .camera import OrbitCamera
from .stage import Stage, build_stage

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf", ".3mf", ".dae")


def _scene_module():
    try:
        from .. import scene
    except ImportError:
        return None
    return scene if hasattr(scene, "load_scene") else None


def default_input() -> str:
    """The built-in default scene, or the bunny mesh it uses if scenes are not available."""
    from ..resources import resource_path

    if _scene_module() is not None:
        try:
            resource_path("scenes", "default.toml")
            return "default"
        except FileNotFoundError:
            pass
    return str(resource_path("scenes", "meshes/bunny-lowres.obj"))


def _is_mesh(spec: str) -> bool:
    return Path(spec).suffix.lower() in MESH_SUFFIXES


def check_input(spec: str | None) -> None:
    """Raise the error loading `spec` would give for a missing file or an unknown scene name,
    without loading it: the viewer asks before it opens a window (or finds it has no display)."""
    if spec is None:
        return
    scene_mod = _scene_module()
    if _is_mesh(spec) or scene_mod is None:
        from ..mesh import mesh_path

        mesh_path(spec)
    else:
        scene_mod.resolve(spec)


def env_from_scene(e) -> lighting.Environment:
    if e.kind == "sky":
        return lighting.sky_from_direction(e.sun_direction, turbidity=float(np.clip(e.turbidity, 1.5, 10)),
                                           intensity=e.intensity)
    if e.kind == "constant":
        return lighting.ConstantEnv(color=np.asarray(e.color) * e.intensity)
    env = lighting.load_hdr(e.image)
    env.image *= e.intensity
    return env


class RenderSession:
    """Loaded input plus a Renderer. Make one with `headless(...)` or `on_context(ctx, ...)`."""

    def __init__(self, ctx, spec: str | None = None, t: int = 21, backend: str = "sweep",
                 max_distance: float = math.inf, env: str | None = None, plane: bool = True, use_cache: bool = True):
        from .renderer import Renderer

        self.ctx = ctx
        self.spec = spec or default_input()
        self.t = int(t)
        self.backend = backend
        self.max_distance = float(max_distance)
        self.use_cache = use_cache
        self.scene = None
        self.playback = None  # render.playback.Playback of an animated scene, once baked
        self.anim_t = 0.0  # the time an animated scene is baked at
        self.scene_camera = None
        self.env_rotation = None
        self.stage, env_obj = self._load(self.spec, plane)
        self.environment = lighting.parse_env(env) if env is not None else (env_obj or lighting.SkyEnv())
        from .. import designs

        self.points, self.weights = designs.load(self.t)
        self.renderer = Renderer(ctx)
        self.renderer.set_stage(self.stage)
        self.renderer.set_points(self.points, self.weights)
        self.renderer.clear_visibility()
        self.renderer.set_environment(self.environment)
        if self.env_rotation is not None:
            self.renderer.set_rotation_matrix(self.env_rotation)
        self.bake_seconds = 0.0
        self.bake_from_cache = False
        self.bake_stats: dict = {}
        self.result = None

    @classmethod
    def headless(cls, spec=None, **kw) -> "RenderSession":
        from .engine import headless_context

        return cls(headless_context(), spec, **kw)

    def _load(self, spec: str, plane: bool) -> tuple[Stage, lighting.Environment | None]:
        scene_mod = _scene_module()
        if _is_mesh(spec) or scene_mod is None:
            from ..mesh import load_mesh

            m = load_mesh(spec)
            return build_stage(m.vertices, m.faces, m.normals, plane=plane, name=m.name), None
        sc = scene_mod.load_scene(spec)
        self.scene = sc
        verts, faces, normals, mats = [], [], [], []
        offset = 0
        for ob in sc.objects:
            v = ob.world_vertices(0.0)
            verts.append(v)
            faces.append(np.asarray(ob.faces, dtype=np.int64) + offset)
            normals.append(ob.world_normals(0.0))
            m = ob.material
            mats.append(np.tile(np.array([*m.albedo, m.specular], dtype=np.float32), (len(v), 1)))
            offset += len(v)
        v = np.concatenate(verts)
        st = build_stage(v, np.concatenate(faces), np.concatenate(normals), plane=False, name=sc.name)
        st.material = np.concatenate(mats)
        st.object_offsets = np.cumsum([0] + [ob.n_vertices for ob in sc.objects])
        # frame what is not a ground plane: the objects smaller than the largest
        sizes = [np.ptp(x, axis=0).max() for x in verts]
        keep = [x for x, s in zip(verts, sizes) if s < max(sizes)] or verts
        core = np.concatenate(keep)
        lo, hi = core.min(0), core.max(0)
        st.center = 0.5 * (lo + hi)
        st.radius = float(np.linalg.norm(core - st.center, axis=1).max())
        spec_exp = [ob.material.exponent for ob in sc.objects if ob.material.specular > 0]
        self.shininess = float(spec_exp[0]) if spec_exp else 24.0
        self.scene_camera = sc.camera
        self.env_rotation = sc.environment.rotation_matrix(0.0)
        return st, env_from_scene(sc.environment)

    # --- baking ----------------------------------------------------------------------------

    @property
    def animated(self) -> bool:
        """A scene whose objects move or deform (its visibility changes over time)."""
        return self.scene is not None and not self.scene.is_static

    @property
    def duration(self) -> float:
        return float(self.scene.duration) if self.scene is not None else 0.0

    def expected_rays(self) -> int:
        return int(self.stage.n_vertices * len(self.points) / 2)

    def bake(self, progress=None):
        """Bake (or load from the cache) and hand the bits to the renderer."""
        res = self.compute_bake(progress)
        self.apply_bake(res)
        return res

    def compute_bake(self, progress=None):
        """The bake alone, without touching OpenGL (safe on a worker thread)."""
        if self.animated:
            return self._compute_dynamic()
        from ..cache import cached_bake

        t0 = time.perf_counter()
        st = self.stage
        res, hit = cached_bake(st.vertices, st.faces, st.normals, self.points, self.weights, backend=self.backend,
                               max_distance=self.max_distance, progress=progress, use_cache=self.use_cache)
        self.bake_seconds = time.perf_counter() - t0
        self.bake_from_cache = hit
        self.bake_stats = dict(res.stats)
        return res

    def _compute_dynamic(self):
        from .playback import Playback

        t0 = time.perf_counter()
        md = None if math.isinf(self.max_distance) else self.max_distance
        pb = Playback(self.scene, self.points, self.weights, md)
        snap = pb.compute(self.anim_t)
        self.bake_seconds = time.perf_counter() - t0
        self.bake_from_cache = False
        c = snap.report.counters
        self.bake_stats = {"rays_traced": snap.report.rays_traced, "seconds_trace": snap.report.seconds,
                           "rays_skipped_hemisphere": int(c["rays_skipped_hemisphere"])}
        return snap

    def apply_bake(self, res):
        from .playback import Snapshot

        if isinstance(res, Snapshot):
            self.playback = res.owner
            self.result = None
            self.playback.apply(res, self.renderer)
            return
        self.result = res
        self.renderer.set_visibility(res)

    def update_scene(self, t: float):
        """Move an animated scene to time t, synchronously (deterministic: a recorder's hook).
        Returns the Snapshot applied, or None for an input that does not move."""
        if self.playback is None:
            return None
        return self.playback.update(t, self.renderer)

    @property
    def mrays_per_second(self) -> float | None:
        rays = self.bake_stats.get("rays_traced")
        secs = self.bake_stats.get("seconds_trace", 0.0) + self.bake_stats.get("seconds_build", 0.0)
        if self.bake_from_cache or not rays or secs <= 0:
            return None
        return rays / secs / 1e6

    # --- views -----------------------------------------------------------------------------

    def default_camera(self, aspect: float) -> OrbitCamera:
        st = self.stage
        cam = OrbitCamera(yaw=25.0, pitch=12.0, fov_y=35.0)
        if self.scene_camera is not None:
            sc = self.scene_camera
            eye, target, _ = sc.pose(0.0)
            d = np.asarray(eye, float) - np.asarray(target, float)
            cam.target = np.asarray(target, float)
            cam.distance = float(np.linalg.norm(d))
            cam.yaw = math.degrees(math.atan2(d[0], d[2]))
            cam.pitch = math.degrees(math.asin(np.clip(d[1] / cam.distance, -1, 1)))
            cam.fov_y = float(sc.fov)
            cam.scene_radius = max(st.radius, float(np.linalg.norm(st.vertices - cam.target, axis=1).max()))
            return cam
        cam.frame(st.center, st.radius, aspect)
        # aim a little low so the ground and the contact shadow show
        cam.target = cam.target - np.array([0.0, 0.1 * st.radius, 0.0])
        cam.scene_radius = 4 * st.radius
        return cam

    def offscreen(self, size):
        from .engine import OffscreenTarget

        return OffscreenTarget(self.ctx, size)
