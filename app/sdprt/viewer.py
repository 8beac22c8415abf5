"""`sdprt view [INPUT]`: an interactive window (GLFW + Dear ImGui through imgui-bundle's C++
backends, so no PyOpenGL) around the same Renderer that `sdprt render` uses headless.

Mouse: left drag orbits, right or middle drag pans, wheel zooms, shift + left drag turns the light.
Keys: space starts/stops the light's rotation, F frames the model, S saves a screenshot, R starts
and stops recording a video of the view (H.264/MP4, the panel left out, a red REC mm:ss shown),
H hides the panel, Esc quits. Baking runs on a worker thread (the core releases the GIL), so the window
keeps drawing while it works.

An animated scene plays with live visibility: P plays and pauses, Left/Right step one frame, the
panel's time slider scrubs; each visibility step runs on a worker (render.player) and the panel
shows its rays and milliseconds against a full bake's."""

from __future__ import annotations

import ctypes
import math
import os
import queue
import threading
import time
from pathlib import Path

import numpy as np

from .backend_info import NAMES
from .cli import UserError

NO_DISPLAY = ("no display to open a window on (DISPLAY / WAYLAND_DISPLAY unset or unusable); "
              "use `sdprt render INPUT --out PICTURE.png` for pictures or `sdprt record` for videos, "
              "or run the viewer under xvfb-run")
T_CHOICES = (3, 5, 7, 9, 11, 15, 21, 31, 41, 51)


def add_parser(sub):
    p = sub.add_parser("view", help="open the interactive viewer (default scene when no INPUT)",
                       description="Interactive viewer: AO and SDPRT shading under a rotating environment. "
                                   "Left drag orbits, right/middle drag pans, wheel zooms, shift+drag turns the "
                                   "light; space toggles the light's rotation, F frames, S screenshot, R records "
                                   "a video (press again to stop), H hides the panel, Esc quits. An animated "
                                   "scene plays with live visibility: P plays/pauses, Left/Right step a frame, "
                                   "the panel's slider scrubs.")
    p.add_argument("input", nargs="?", default=None, help="mesh file or scene (file or shipped name); "
                                                          "default: the built-in default scene")
    p.add_argument("--mode", default="diffuse", help="shading mode: ao, diffuse, glossy, visibility, normals, ao-only")
    p.add_argument("--env", default=None, help="sky, sky:ELEV,AZ, constant, constant:R,G,B or an .hdr/.exr map")
    p.add_argument("--t", type=int, default=21, help="spherical design strength t (default 21)")
    p.add_argument("--backend", default="sweep", help="visibility backend (default sweep)")
    p.add_argument("--max-distance", type=float, default=math.inf, help="AO ray length (default unbounded)")
    p.add_argument("--size", default="1280x720", help="window size WxH in screen coordinates")
    p.add_argument("--rotation-speed", type=float, default=20.0, help="light rotation speed, degrees per second")
    p.add_argument("--speed", type=float, default=1.0, help="animation playback speed (default 1 = real time)")
    p.add_argument("--paused", action="store_true", help="start an animated scene paused")
    p.add_argument("--frames", type=int, default=None, help="render this many frames (after the bake) and exit")
    p.add_argument("--screenshot", default=None, help="with --frames: save the last frame, with its UI, as PNG")
    p.add_argument("--record-dir", default=".", metavar="DIR",
                   help="folder for recordings (R key), named sdprt-DATE-TIME.mp4 (default: the current folder)")
    p.add_argument("--record-fps", type=float, default=30.0, help="frame rate of recordings (default 30)")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the bake cache")
    return p


def run(args) -> int:
    from .render.cli import parse_size
    from .render.renderer import MODES

    if args.mode not in MODES:
        raise UserError(f"--mode {args.mode!r}: expected one of {', '.join(MODES)}")
    if args.screenshot and args.frames is None:
        raise UserError("--screenshot needs --frames N")
    if args.frames is not None and args.frames < 1:
        raise UserError("--frames must be at least 1")
    size = parse_size(args.size)
    if not Path(args.record_dir).is_dir():
        raise UserError(f"--record-dir {args.record_dir}: not a folder")
    if not (math.isfinite(args.record_fps) and args.record_fps > 0):
        raise UserError(f"--record-fps {args.record_fps}: must be a positive number")
    if not math.isfinite(args.speed):
        raise UserError(f"--speed {args.speed}: must be a finite number")
    from .render.session import check_input

    check_input(args.input)  # a missing file named before a missing display
    v = Viewer(args.input, size=size, mode=args.mode, env=args.env, t=args.t, backend=args.backend,
               max_distance=args.max_distance, rotation_speed=args.rotation_speed, use_cache=not args.no_cache,
               record_dir=args.record_dir, record_fps=args.record_fps, speed=args.speed, playing=not args.paused)
    try:
        v.loop(frames=args.frames, screenshot=args.screenshot)
    finally:
        v.close()
    return 0


def update_time(rep) -> str:
    """A step's time as the panel shows it: its thread's work, and the wall time where that is
    much longer (the step waited for the GIL while the main thread rendered: on a software
    renderer the draw calls hold it for most of a frame)."""
    work, wall = 1000 * rep.seconds_thread, 1000 * rep.seconds
    if wall > 2 * work + 5:
        return f"{work:.1f} ms of work ({wall:.0f} ms wall, waiting for the renderer)"
    return f"{wall:.1f} ms"


def _open_window(size, title):
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UserError(NO_DISPLAY)
    import glfw

    if not glfw.init():
        raise UserError(NO_DISPLAY)
    glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 4)
    glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
    glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
    glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
    glfw.window_hint(glfw.SCALE_TO_MONITOR, True)  # high-DPI: logical size, framebuffer in pixels
    win = glfw.create_window(size[0], size[1], title, None, None)
    if not win:
        glfw.terminate()
        raise UserError("cannot open an OpenGL 4.3 window here; " + NO_DISPLAY.split("; ", 1)[1])
    glfw.make_context_current(win)
    glfw.swap_interval(1)
    return win


# the default first, then the others of backend_info
BACKEND_CHOICES = ("sweep", *(n for n in NAMES if n != "sweep"), "auto")


class Viewer:
    def _backend_ok(self, name: str) -> bool:
        if not hasattr(self, "_backend_status"):
            from .backend_info import status

            self._backend_status = {n: (n == "auto" or status(n)["available"]) for n in BACKEND_CHOICES}
        return self._backend_status[name]

    def __init__(self, spec=None, size=(1280, 720), mode="diffuse", env=None, t=21, backend="sweep",
                 max_distance=math.inf, rotation_speed=20.0, use_cache=True, record_dir=".", record_fps=30.0,
                 speed=1.0, playing=True):
        import glfw

        from .render.engine import WindowTarget, window_context
        from .render.session import RenderSession

        self.glfw = glfw
        self._imgui = None
        self.win = _open_window(size, "sdprt")
        self.ctx = window_context()
        self.session = RenderSession(self.ctx, spec, t=t, backend=backend, max_distance=max_distance, env=env,
                                     use_cache=use_cache)
        self.renderer = self.session.renderer
        self.renderer.mode = mode
        if hasattr(self.session, "shininess"):
            self.renderer.shininess = self.session.shininess
        self.target = WindowTarget(self.ctx, glfw.get_framebuffer_size(self.win))
        self.camera = self.session.default_camera(self.aspect)
        self.env_spec = env or "sky"
        self.rotating = True
        self.rotation_speed = float(rotation_speed)
        self.show_ui = True
        self.quit = False
        self.screenshot_requests: list[str] = []
        self.saved: list[str] = []
        self._drag = None  # (button, x, y, shift)
        self._last = time.perf_counter()
        self.frame_ms = 0.0
        self.fps = 0.0
        self._bake_q: queue.Queue = queue.Queue()
        # the AO's error against the integral (error_estimate), on request: one more bake, on a thread
        self._estimate_q: queue.Queue = queue.Queue()
        self.estimating = False
        self.error_estimate = None  # an AOErrorEstimate of the current bake, or an error's text
        self._estimate_for = None
        self._bake_thread = None
        self._bake_cancel = None
        self.bake_started = 0.0
        self.bake_error = None
        self.baking = False
        self._rate_mrays = 3.0
        self.record_dir = Path(record_dir)
        self.record_fps = float(record_fps)
        self.recording = None  # a video.LiveRecording while R is on
        self.recorded: list[str] = []
        self.record_message = ""
        self._rec_target = None
        self.player = None
        if self.session.animated:
            from .render.player import AnimationPlayer

            self.player = AnimationPlayer(self.session, playing=playing, speed=speed)
        self._install_input()
        self._init_imgui()
        self.start_bake()

    # --- input -----------------------------------------------------------------------------

    @property
    def aspect(self) -> float:
        w, h = self.glfw.get_framebuffer_size(self.win)
        return w / max(h, 1)

    def _install_input(self):
        g = self.glfw
        # installed before imgui's backend, which chains to them
        g.set_key_callback(self.win, self.on_key)
        g.set_mouse_button_callback(self.win, self.on_mouse_button)
        g.set_cursor_pos_callback(self.win, self.on_cursor)
        g.set_scroll_callback(self.win, self.on_scroll)
        g.set_framebuffer_size_callback(self.win, lambda w, width, height: self.target.resize((width, height)))

    def _ui_wants(self, what: str) -> bool:
        if not self.show_ui or self._imgui is None:
            return False
        io = self._imgui.get_io()
        return bool(io.want_capture_mouse if what == "mouse" else io.want_capture_keyboard)

    def on_key(self, win, key, scancode, action, mods):
        g = self.glfw
        if action != g.PRESS or self._ui_wants("keyboard"):
            return
        if key == g.KEY_ESCAPE:
            self.quit = True
        elif key == g.KEY_SPACE:
            self.rotating = not self.rotating
        elif key == g.KEY_H:
            self.show_ui = not self.show_ui
        elif key == g.KEY_F:
            self.frame_model()
        elif key == g.KEY_S:
            self.screenshot_requests.append(self._screenshot_name())
        elif key == g.KEY_R:
            self.toggle_recording()
        elif self.player is not None and key == g.KEY_P:
            self.player.toggle()
        elif self.player is not None and key in (g.KEY_LEFT, g.KEY_RIGHT):
            self.player.step_frames(1 if key == g.KEY_RIGHT else -1)

    def on_mouse_button(self, win, button, action, mods):
        g = self.glfw
        if action == g.PRESS:
            if self._ui_wants("mouse"):
                return
            x, y = g.get_cursor_pos(self.win)
            self._drag = (button, x, y, bool(mods & g.MOD_SHIFT))
        elif action == g.RELEASE:
            self._drag = None

    def on_cursor(self, win, x, y):
        if self._drag is None:
            return
        g = self.glfw
        button, x0, y0, shift = self._drag
        _, h = g.get_window_size(self.win)  # cursor positions are in screen coordinates
        dx, dy = (x - x0) / max(h, 1), (y - y0) / max(h, 1)
        if button == g.MOUSE_BUTTON_LEFT and shift:
            r = self.renderer
            r.set_light_rotation(r.yaw + 180 * dx, float(np.clip(r.tilt + 180 * dy, -90, 90)))
        elif button == g.MOUSE_BUTTON_LEFT:
            self.camera.orbit(-180 * dx, 180 * dy)
        else:
            self.camera.pan(dx, dy)
        self._drag = (button, x, y, shift)

    def on_scroll(self, win, dx, dy):
        if not self._ui_wants("mouse"):
            self.camera.zoom(dy)

    def frame_model(self):
        st = self.session.stage
        cam = self.session.default_camera(self.aspect)
        self.camera.target, self.camera.distance = cam.target, cam.distance
        self.camera.scene_radius = cam.scene_radius
        del st

    def _screenshot_name(self) -> str:
        return time.strftime("sdprt-%Y%m%d-%H%M%S.png")

    # --- recording -------------------------------------------------------------------------

    def _recording_name(self) -> Path:
        stem = time.strftime("sdprt-%Y%m%d-%H%M%S")
        path, k = self.record_dir / f"{stem}.mp4", 2
        while path.exists():
            path, k = self.record_dir / f"{stem}-{k}.mp4", k + 1
        return path

    def toggle_recording(self):
        if self.recording is None:
            self.start_recording()
        else:
            self.stop_recording()

    def start_recording(self, path=None):
        from .video import LiveRecording

        if self.recording is not None:
            return
        w, h = self.target.size
        if w < 2 or h < 2:
            self.record_message = "cannot record a minimized window"
            return
        try:
            self.recording = LiveRecording(self.ctx, path or self._recording_name(), (w, h), fps=self.record_fps)
        except (OSError, ValueError) as e:
            self.record_message = f"cannot record: {e}"
            return
        self.record_message = f"recording {self.recording.path}"

    def stop_recording(self):
        rec, self.recording = self.recording, None
        if rec is None:
            return None
        try:
            path = rec.stop()
        except Exception as e:
            self.record_message = f"recording failed: {e}; removed {rec.path}"
            return None
        if path is None:
            self.record_message = "recording stopped before its first frame: nothing written"
            return None
        self.recorded.append(str(path))
        self.record_message = f"saved {path} ({rec.writer.frames} frames, {rec.size[0]}x{rec.size[1]})"
        return path

    def _capture(self):
        """Hand the frame just drawn (without the panel) to the recording. The video keeps the
        size the window had when it started: a larger window is cropped to its lower-left part,
        a smaller one gets the view drawn again off screen at the recorded size."""
        rec = self.recording
        w, h = rec.size
        fbo = self.target.fbo
        if self.target.size[0] < w or self.target.size[1] < h:
            if self._rec_target is None or self._rec_target.size != (w, h):
                if self._rec_target is not None:
                    self._rec_target.release()
                self._rec_target = self.session.offscreen((w, h))
            self.renderer.render(self.camera, self._rec_target)
            fbo = self._rec_target.fbo
            self.target.fbo.use()
        try:
            rec.capture(fbo, time.perf_counter())
        except Exception as e:  # e.g. the disk is full: stop, keep the window running
            self.recording = None
            rec.abort()
            self.record_message = f"recording failed: {e}; removed {rec.path}"

    def _rec_indicator(self):
        imgui = self._imgui
        rec = self.recording
        secs = int(rec.elapsed(time.perf_counter()))
        text = f"REC {secs // 60:02d}:{secs % 60:02d}"
        dl = imgui.get_foreground_draw_list()
        w = imgui.get_io().display_size.x
        red = imgui.IM_COL32(235, 30, 30, 255)
        x = w - 120
        dl.add_rect_filled(imgui.ImVec2(x - 14, 8), imgui.ImVec2(w - 8, 38), imgui.IM_COL32(0, 0, 0, 160), 6.0)
        dl.add_circle_filled(imgui.ImVec2(x, 23), 7.0, red)
        dl.add_text(imgui.ImVec2(x + 14, 15), red, text)

    # --- baking ----------------------------------------------------------------------------

    def start_bake(self):
        if self.baking:
            return
        self.baking = True
        self.bake_error = None
        self.bake_started = time.perf_counter()
        s = self.session
        if self.player is not None:
            s.anim_t = self.player.time
            self.player.error = None

        from .progress import Cancel, cancellable

        token = self._bake_cancel = Cancel()

        def work():
            try:
                with cancellable(token):
                    self._bake_q.put(("ok", s.compute_bake(progress=False)))
            except Exception as e:  # shown in the panel; the window stays usable
                self._bake_q.put(("error", e))

        self._bake_thread = threading.Thread(target=work, name="sdprt-bake", daemon=True)
        self._bake_thread.start()

    def _poll_bake(self):
        try:
            kind, val = self._bake_q.get_nowait()
        except queue.Empty:
            return
        self.baking = False
        if kind == "error":
            self.bake_error = f"{type(val).__name__}: {val}"
            return
        self.session.apply_bake(val)
        self.error_estimate = None  # of the bake before
        rate = self.session.mrays_per_second
        if rate:
            self._rate_mrays = rate

    def start_error_estimate(self):
        """Estimate the current bake's AO error (a static input's: an animated scene's bits change
        with its time, and `sdprt bake SCENE --frame F --error-estimate` estimates a frame's)."""
        s = self.session
        if self.estimating or self.baking or s.result is None:
            return
        self.estimating = True
        self.error_estimate = None
        res, st = s.result, s.stage
        self._estimate_for = res  # a rebake while it runs makes it another bake's: not shown

        def work():
            from .error_estimate import estimate_ao_error

            try:
                self._estimate_q.put(estimate_ao_error(st.vertices, st.faces, res, progress=False))
            except Exception as e:  # shown in the panel
                self._estimate_q.put(f"{type(e).__name__}: {e}")

        threading.Thread(target=work, name="sdprt-error-estimate", daemon=True).start()

    def _poll_estimate(self):
        try:
            val = self._estimate_q.get_nowait()
        except queue.Empty:
            return
        self.estimating = False
        self.error_estimate = val if self._estimate_for is self.session.result else None

    def bake_progress(self) -> float:
        """Estimated from the rays to trace and the last measured rate (the core reports no
        progress across the thread boundary); capped below 1 until the bake is done."""
        if not self.baking:
            return 1.0
        expected = self.session.expected_rays() / (self._rate_mrays * 1e6)
        return min(0.99, (time.perf_counter() - self.bake_started) / max(expected, 1e-3))

    def set_points_t(self, t: int):
        from . import designs

        if self.baking or t == self.session.t:
            return
        self.session.t = t
        self.session.points, self.session.weights = designs.load(t)
        self.start_bake()

    # --- imgui -----------------------------------------------------------------------------

    def _init_imgui(self):
        from imgui_bundle import imgui

        self._imgui = imgui
        imgui.create_context()
        imgui.get_io().set_ini_filename("")
        addr = ctypes.cast(self.win, ctypes.c_void_p).value
        imgui.backends.glfw_init_for_opengl(addr, True)
        imgui.backends.opengl3_init("#version 430")

    def _panel(self):
        imgui = self._imgui
        from .render.renderer import MODES

        s, r = self.session, self.renderer
        st = s.stage
        imgui.set_next_window_pos(imgui.ImVec2(10, 10), imgui.Cond_.once)
        imgui.set_next_window_size(imgui.ImVec2(380, 0), imgui.Cond_.once)
        imgui.begin("sdprt")
        imgui.text(f"{st.name}: {st.n_model_vertices} V, {st.n_model_faces} F")
        imgui.text(f"baked: {st.n_vertices} V, {st.n_faces} F (with the ground)")
        imgui.text(f"points: design t = {s.t}, N = {len(s.points)}")
        i = T_CHOICES.index(s.t) if s.t in T_CHOICES else 0
        changed, i = imgui.combo("order t", i, [str(t) for t in T_CHOICES])
        if changed:
            self.set_points_t(T_CHOICES[i])
        names = list(BACKEND_CHOICES)
        bi = names.index(s.backend) if s.backend in names else 0
        labels = [n if self._backend_ok(n) else f"{n} (unavailable)" for n in names]
        changed, bi = imgui.combo("backend", bi, labels)
        if changed and self._backend_ok(names[bi]):
            s.backend = names[bi]  # used by the next bake ('rebake')
        mi = MODES.index(r.mode)
        changed, mi = imgui.combo("mode", mi, list(MODES))
        if changed:
            r.mode = MODES[mi]
        if r.mode == "visibility":
            _, r.debug_node = imgui.slider_int("node", r.debug_node, 0, len(s.points) - 1)
        if r.mode == "glossy":
            _, r.shininess = imgui.slider_float("exponent s", r.shininess, 1.0, 128.0)
        imgui.separator()
        imgui.text(f"environment: {s.environment.name} ({self.env_spec})")
        _, self.rotating = imgui.checkbox("rotate light (space)", self.rotating)
        _, self.rotation_speed = imgui.slider_float("speed deg/s", self.rotation_speed, -90.0, 90.0)
        yaw, tilt = r.yaw, r.tilt
        c1, yaw = imgui.slider_float("yaw", yaw, 0.0, 360.0)
        c2, tilt = imgui.slider_float("tilt", tilt, -90.0, 90.0)
        if c1 or c2:
            r.set_light_rotation(yaw, tilt)
        _, r.exposure = imgui.slider_float("exposure", r.exposure, 0.05, 8.0, flags=imgui.SliderFlags_.logarithmic)
        md = s.max_distance if math.isfinite(s.max_distance) else 0.0
        changed, md = imgui.slider_float("AO max distance", md, 0.0, 4 * st.radius, "%.3f (0 = inf)")
        if changed:
            self._pending_md = md
        if imgui.button("rebake") and not self.baking:
            md = getattr(self, "_pending_md", md)
            s.max_distance = md if md > 0 else math.inf
            self.start_bake()
        if self.player is not None:
            self._animation_panel()
        imgui.separator()
        imgui.text(f"{self.fps:6.1f} fps   {self.frame_ms:6.2f} ms/frame")
        imgui.text(f"radiance updates: {r.radiance_updates}")
        if self.baking:
            imgui.progress_bar(self.bake_progress(), imgui.ImVec2(-1, 0), "baking (estimated)")
        elif self.bake_error:
            imgui.text_colored(imgui.ImVec4(1, 0.4, 0.3, 1), f"bake failed: {self.bake_error}")
        else:
            rate = s.mrays_per_second
            how = "from cache" if s.bake_from_cache else (f"{rate:.1f} Mrays/s" if rate else "")
            imgui.text(f"last bake: {1000 * s.bake_seconds:.0f} ms {how}")
            self._estimate_panel()
        imgui.separator()
        if self.recording is not None:
            secs = int(self.recording.elapsed(time.perf_counter()))
            imgui.text_colored(imgui.ImVec4(1, 0.15, 0.15, 1), f"REC {secs // 60:02d}:{secs % 60:02d}")
            imgui.same_line()
            if imgui.button("stop recording (R)"):
                self.stop_recording()
        elif imgui.button("record video (R)"):
            self.start_recording()
        if self.record_message:
            imgui.text_wrapped(self.record_message)
        imgui.text_disabled("drag: orbit  right: pan  wheel: zoom  shift-drag: light")
        imgui.text_disabled("space: rotate  F: frame  S: shot  R: record  H: hide  Esc: quit")
        if self.player is not None:
            imgui.text_disabled("P: play/pause  Left/Right: one frame")
        imgui.end()

    def _estimate_panel(self):
        imgui, e = self._imgui, self.error_estimate
        if self.session.result is None:
            return  # an animated scene's visibility changes with its time
        if self.estimating:
            imgui.text("estimating the AO's error ...")
        elif isinstance(e, str):
            imgui.text_colored(imgui.ImVec4(1, 0.4, 0.3, 1), f"error estimate failed: {e}")
        elif e is not None:
            model = e.per_vertex[:self.session.stage.n_model_vertices]  # the model's, without the ground's
            imgui.text(f"AO error, estimated: {float(np.sqrt(np.mean(model ** 2))):.4f} RMSE")
            imgui.text(f"  (per vertex up to ~{float(model.max()):.3f}; a larger t lowers it)")
        elif imgui.button("estimate AO error"):
            self.start_error_estimate()

    def _animation_panel(self):
        imgui = self._imgui
        p = self.player
        imgui.separator()
        if imgui.button("pause (P)" if p.playing else "play (P)"):
            p.toggle()
        imgui.same_line()
        _, p.loop = imgui.checkbox("loop", p.loop)
        changed, t = imgui.slider_float("time s", p.time, 0.0, p.duration, "%.2f")
        if changed:
            p.seek(t)
        _, p.speed = imgui.slider_float("speed x", p.speed, -2.0, 4.0, "%.2f")
        shown = "-" if p.shown_t is None else f"{p.shown_t:.2f} s"
        imgui.text(f"shown: {shown}{'  (stepping)' if p.busy else ''}")
        pb = self.session.playback
        if p.error:
            imgui.text_colored(imgui.ImVec4(1, 0.4, 0.3, 1), f"step failed: {p.error}")
        if pb is None:
            return
        rep = p.last.report if p.last is not None else None
        if rep is not None:
            c = rep.counters
            # the rays first and the time wrapped: with the wait beside it the line was wider
            # than the panel, which cut off the rays
            imgui.text(f"last update: {rep.rays_traced:,} rays traced")
            imgui.text_wrapped(f"  {update_time(rep)}")
            imgui.text(f"  self {c['rays_traced_self']:,}  cross {c['rays_traced_cross']:,}")
            imgui.text(f"  settled by the moved triangles alone: {c.get('rays_traced_moved_only', 0):,}")
            imgui.text(f"  skipped: clean {c['rays_skipped_clean']:,}  static {c['rays_skipped_static']:,}")
            imgui.text(f"  words uploaded: {p.last_words_uploaded:,}")
        imgui.text(f"full bake: {pb.full_bake_rays:,} rays")
        if pb.full_report is not None:  # the same split as a step's: here the bake shares the processors with the renderer
            imgui.text_wrapped(f"  {update_time(pb.full_report)}")
        imgui.text(f"steps: {pb.steps}, {pb.rays_traced_steps:,} rays, {pb.words_uploaded:,} words up")

    # --- loop ------------------------------------------------------------------------------

    def draw(self, dt: float):
        g = self.glfw
        self._poll_bake()
        self._poll_estimate()
        if self.rotating and dt > 0 and not self.baking:  # turn the light once it can be seen
            self.renderer.set_light_rotation(self.renderer.yaw + self.rotation_speed * dt)
        if self.player is not None and not self.baking:
            self.player.advance(dt)
            self.player.poll(self.renderer)
        self.target.resize(g.get_framebuffer_size(self.win))
        if min(self.target.size) < 1:
            return  # minimized
        self.target.fbo = self.ctx.detect_framebuffer()
        self.renderer.render(self.camera, self.target)
        if self.recording is not None:
            self._capture()
        if self.show_ui or self.recording is not None:
            imgui = self._imgui
            imgui.backends.opengl3_new_frame()
            imgui.backends.glfw_new_frame()
            imgui.new_frame()
            if self.show_ui:
                self._panel()
            if self.recording is not None:
                self._rec_indicator()
            imgui.render()
            imgui.backends.opengl3_render_draw_data(imgui.get_draw_data())
        for path in self.screenshot_requests:
            self.save_screenshot(path)
        self.screenshot_requests.clear()

    def save_screenshot(self, path):
        from PIL import Image

        self.ctx.finish()
        Image.fromarray(self.target.read()).save(path)
        self.saved.append(str(path))

    def loop(self, frames: int | None = None, screenshot: str | None = None):
        g = self.glfw
        counted = 0
        while not (self.quit or g.window_should_close(self.win)):
            g.poll_events()
            now = time.perf_counter()
            dt, self._last = now - self._last, now
            last = frames is not None and not self.baking and counted + 1 >= frames
            if last and screenshot:
                self.screenshot_requests.append(screenshot)
            self.draw(dt)
            g.swap_buffers(self.win)
            spent = time.perf_counter() - now
            self.frame_ms = 0.9 * self.frame_ms + 100 * spent if self.frame_ms else 1000 * spent
            self.fps = 0.9 * self.fps + 0.1 / max(dt, 1e-6) if self.fps else 1 / max(dt, 1e-6)
            if frames is not None and not self.baking:
                counted += 1
                if counted >= frames:
                    break

    def close(self):
        g = self.glfw
        if self.recording is not None:
            self.stop_recording()
            print(self.record_message)
        if self._rec_target is not None:
            self._rec_target.release()
            self._rec_target = None
        if self._bake_thread is not None and self._bake_thread.is_alive():
            # a bake still running stops at its sweep's next node: the process must not exit with
            # the worker inside OpenMP code
            self._bake_cancel.cancel()
            self._bake_thread.join(timeout=60)
        if self.player is not None:
            self.player.close()
        if self._imgui is not None:
            self._imgui.backends.opengl3_shutdown()
            self._imgui.backends.glfw_shutdown()
            self._imgui.destroy_context()
            self._imgui = None
        if self.win is not None:
            g.destroy_window(self.win)
            self.win = None
        g.terminate()
