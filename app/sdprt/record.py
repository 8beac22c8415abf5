"""`sdprt record [INPUT] --out FILE.mp4`: a video of a mesh or scene, headless (EGL) and
deterministic: frame i shows time start + i/fps (light rotation, camera path, and scene
animation through the `update_scene(t)` hook) whatever the wall clock does, so two runs of the
same command decode to the same frames.

Rendering, readback and encoding overlap: each frame is copied into a ring of pixel buffer
objects and mapped a couple of frames later, and an encoder thread behind a bounded queue
compresses while the next frames render. Ctrl-C or an error keeps a playable file of the frames
so far (the container is always flushed and closed before it takes the final name)."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from .cli import UserError

CAMERAS = ("auto", "orbit", "fixed", "scene")


def add_parser(sub):
    p = sub.add_parser("record", help="record a video of a mesh or scene, headless and deterministic",
                       description="Record an H.264/MP4 video (or numbered PNG frames) of a mesh or scene, "
                                   "headless through EGL. Frame i shows time START + i/FPS, so the same "
                                   "command always gives the same frames. Ctrl-C keeps a playable file of "
                                   "the frames so far.")
    p.add_argument("input", nargs="?", default=None,
                   help="mesh file (any format trimesh reads) or scene (file or shipped name); "
                        "default: the built-in default scene")
    p.add_argument("--out", default=None, help="MP4 file to write (H.264, yuv420p)")
    p.add_argument("--frames-dir", default=None, metavar="DIR",
                   help="write PNG frames DIR/frame_00000.png ... instead of a video")
    p.add_argument("--seconds", type=float, default=4.0, help="length in seconds (default 4)")
    p.add_argument("--fps", type=float, default=24.0, help="frames per second (default 24)")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="time of the first frame (default 0)")
    p.add_argument("--size", default="960x540", help="frame size WxH, both even (default 960x540)")
    p.add_argument("--mode", default="diffuse", help="shading mode: ao, diffuse, glossy, visibility, normals, ao-only")
    p.add_argument("--env", default=None,
                   help="environment: sky, sky:ELEV,AZ, constant, constant:R,G,B or an .hdr/.exr map "
                        "(default: the scene's, or sky)")
    p.add_argument("--light-rotation", type=float, default=0.0, metavar="DEG_PER_S",
                   help="turn the environment about +Y at this speed, on top of the scene's own rotation "
                        "(default 0)")
    p.add_argument("--light-tilt", type=float, default=0.0, metavar="DEG", help="tilt the environment about +X")
    p.add_argument("--camera", default="auto", help="camera path: orbit (turntable around the model), fixed, "
                                                    "scene (the scene's own path); auto = scene when the scene "
                                                    "has a moving camera, else orbit")
    p.add_argument("--orbit-speed", type=float, default=30.0, metavar="DEG_PER_S",
                   help="turntable speed for --camera orbit (default 30)")
    p.add_argument("--t", type=int, default=21, help="spherical design strength t (default 21, N = 243)")
    p.add_argument("--backend", default="sweep", help="visibility backend: sweep (default), cpu, brute, cuda, gl-depth, auto")
    p.add_argument("--max-distance", type=float, default=math.inf, help="AO ray length (default unbounded)")
    p.add_argument("--exposure", type=float, default=0.85, help="exposure multiplier (default 0.85)")
    p.add_argument("--crf", type=int, default=18, help="H.264 quality, 0 (lossless) to 51 (default 18)")
    p.add_argument("--no-plane", action="store_true", help="no ground plane under a mesh")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the bake cache")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _camera_from_pose(eye, target, fov: float, scene_radius: float):
    from .render.camera import OrbitCamera

    d = np.asarray(eye, float) - np.asarray(target, float)
    dist = float(np.linalg.norm(d))
    cam = OrbitCamera(target=np.asarray(target, float), distance=dist, fov_y=float(fov),
                      yaw=math.degrees(math.atan2(d[0], d[2])),
                      pitch=math.degrees(math.asin(np.clip(d[1] / max(dist, 1e-300), -1, 1))))
    cam.scene_radius = scene_radius
    return cam


class Recorder:
    """The frame loop of a RenderSession. `frame_state(i)` sets everything that depends on time
    (scene hook, light, camera) from the frame number alone; `record(sink)` renders frames in
    order into `sink.put(rgb)`.

    `update_scene(t)` is called before each frame with that frame's time, for scene animation
    (moving objects and their visibility updates) to plug in; without it the objects stay as
    baked (t = 0)."""

    def __init__(self, session, size, fps: float, n_frames: int, start: float = 0.0,
                 light_rotation: float = 0.0, light_tilt: float = 0.0, camera: str = "auto",
                 orbit_speed: float = 30.0, update_scene=None):
        self.session = session
        self.size = (int(size[0]), int(size[1]))
        self.fps = float(fps)
        self.n_frames = int(n_frames)
        self.start = float(start)
        self.light_rotation = float(light_rotation)
        self.light_tilt = float(light_tilt)
        self.orbit_speed = float(orbit_speed)
        self.update_scene = update_scene
        if camera not in CAMERAS:
            raise ValueError(f"--camera {camera!r}: expected one of {', '.join(CAMERAS)}")
        sc = session.scene_camera
        if camera == "scene" and sc is None:
            raise ValueError("--camera scene: the input is a mesh, which has no camera path; use orbit or fixed")
        if camera == "auto":
            camera = "scene" if sc is not None and sc.kind != "fixed" else "orbit"
        self.camera_kind = camera
        self._base = session.default_camera(self.size[0] / self.size[1])

    def frame_time(self, i: int) -> float:
        return self.start + i / self.fps

    def before_frame(self, i: int, t: float) -> None:
        if self.update_scene is not None:
            self.update_scene(t)

    def environment_rotation(self, t: float) -> np.ndarray:
        from .lighting import rotation_matrix

        R = rotation_matrix(self.light_rotation * t, self.light_tilt)
        sc = self.session.scene
        if sc is not None and self.session.env_rotation is not None:
            R = R @ sc.environment.rotation_matrix(t)
        return R

    def camera_at(self, t: float):
        b = self._base
        if self.camera_kind == "scene":
            eye, target, _up = self.session.scene_camera.pose(t)
            return _camera_from_pose(eye, target, self.session.scene_camera.fov, b.scene_radius)
        cam = _camera_from_pose(b.eye, b.target, b.fov_y, b.scene_radius)
        cam.yaw, cam.pitch, cam.distance = b.yaw, b.pitch, b.distance
        if self.camera_kind == "orbit":
            cam.yaw = (b.yaw + self.orbit_speed * t) % 360.0
        return cam

    def frame_state(self, i: int):
        t = self.frame_time(i)
        self.before_frame(i, t)
        self.session.renderer.set_rotation_matrix(self.environment_rotation(t))
        return self.camera_at(t)

    def record(self, sink, progress=None, pbo_depth: int = 3) -> int:
        """Render every frame into `sink.put(rgb)`, in order; returns the frames handed over.
        On an exception the frames already rendered are still handed over (they are complete)
        before it propagates."""
        from .video import ReadbackRing

        s = self.session
        target = s.offscreen(self.size)
        ring = ReadbackRing(s.ctx, self.size, depth=pbo_depth)
        handed = 0

        def hand(ready):
            nonlocal handed
            for _i, rgb in ready:
                sink.put(rgb)
                handed += 1
                if progress is not None:
                    progress(handed)

        try:
            for i in range(self.n_frames):
                cam = self.frame_state(i)
                s.renderer.render(cam, target)
                hand(ring.push(target.fbo, i))
        except BaseException:
            try:
                hand(ring.drain())
            except Exception:
                pass  # keep the original error; what reached the sink stays valid
            raise
        else:
            hand(ring.drain())
        finally:
            ring.release()
            target.release()
        return handed


def _check_args(args) -> tuple[tuple[int, int], int]:
    from .render.renderer import MODES
    from .video import parse_even_size

    if args.mode not in MODES:
        raise UserError(f"--mode {args.mode!r}: expected one of {', '.join(MODES)}")
    if args.camera not in CAMERAS:
        raise UserError(f"--camera {args.camera!r}: expected one of {', '.join(CAMERAS)}")
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise UserError(f"--fps {args.fps}: must be a positive number")
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise UserError(f"--seconds {args.seconds}: must be a positive number")
    if not math.isfinite(args.start):
        raise UserError(f"--start {args.start}: must be a finite number")
    if not 0 <= args.crf <= 51:
        raise UserError(f"--crf {args.crf}: must be between 0 and 51")
    if (args.out is None) == (args.frames_dir is None):
        raise UserError("give either --out FILE.mp4 or --frames-dir DIR")
    if args.out is not None:
        out = Path(args.out)
        if out.suffix.lower() != ".mp4":
            raise UserError(f"--out {out}: expected an .mp4 file name")
        if not out.parent.is_dir():
            raise UserError(f"--out {out}: folder {out.parent} does not exist")
    try:
        size = parse_even_size(args.size)
    except ValueError as e:
        raise UserError(str(e)) from None
    n = int(round(args.seconds * args.fps))
    if n < 1:
        raise UserError(f"--seconds {args.seconds} at --fps {args.fps} is less than one frame")
    return size, n


def run(args) -> int:
    from .progress import progress_bar
    from .render.session import RenderSession
    from .video import AsyncEncoder, PngFramesWriter, VideoWriter

    size, n = _check_args(args)
    t0 = time.perf_counter()
    s = RenderSession.headless(args.input, t=args.t, backend=args.backend, max_distance=args.max_distance,
                               env=args.env, plane=not args.no_plane, use_cache=not args.no_cache)
    s.bake(progress=None if not args.quiet else False)
    r = s.renderer
    r.mode, r.exposure = args.mode, args.exposure
    if hasattr(s, "shininess"):
        r.shininess = s.shininess
    rec = Recorder(s, size, args.fps, n, start=args.start, light_rotation=args.light_rotation,
                   light_tilt=args.light_tilt, camera=args.camera, orbit_speed=args.orbit_speed,
                   update_scene=_dynamic_hook(s))
    writer = (VideoWriter(args.out, size, args.fps, crf=args.crf) if args.out is not None
              else PngFramesWriter(args.frames_dir, size))
    where = args.out if args.out is not None else args.frames_dir
    enc = AsyncEncoder(writer)
    t1 = time.perf_counter()
    finished = False
    try:
        try:
            with progress_bar(f"recording {where}", n, enabled=not args.quiet) as update:
                rec.record(enc, progress=update)
        except KeyboardInterrupt:
            path = enc.close()
            finished = True
            print(_partial_line("interrupted", enc.frames, n, path), file=sys.stderr)
            return 130
        except BaseException as e:
            try:
                path = enc.close()
            except BaseException:
                finished = True  # close() removed the unfinished file
                raise RuntimeError(f"{e} (at frame {enc.frames} of {n}; removed the unfinished {where})") from e
            finished = True
            raise RuntimeError(f"{e} ({_partial_line('stopped', enc.frames, n, path)})") from e
        path = enc.close()
        finished = True
    finally:
        if not finished:  # a second Ctrl-C while closing: leave nothing half-written
            enc.abort()
    t2 = time.perf_counter()
    how = "from cache" if s.bake_from_cache else f"{s.bake_seconds:.2f} s"
    kind = "h264 yuv420p MP4" if args.out is not None else "PNG frames"
    print(f"wrote {path} ({n} frames, {size[0]}x{size[1]} at {args.fps:g} fps, {kind}, {args.mode}, "
          f"camera {rec.camera_kind}; bake {how}, frames {t2 - t1:.2f} s = {n / max(t2 - t1, 1e-9):.1f} fps, "
          f"total {t2 - t0:.2f} s)")
    if s.playback is not None:
        print(s.playback.summary())
    return 0


def _partial_line(what: str, frames: int, total: int, path) -> str:
    if path is None:
        return f"{what}: no frame was finished, nothing written"
    return f"{what}: wrote {frames} of {total} frames to {path}"


def _dynamic_hook(session):
    """The per-frame scene update of an animated scene: a synchronous, exact visibility step to
    the frame's time (never a background thread, so frames do not depend on timing); None for an
    input that does not move."""
    return session.update_scene if session.animated else None
