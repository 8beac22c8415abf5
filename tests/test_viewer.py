"""A real GLFW window under Xvfb: opens, renders, takes simulated key presses and a mouse drag
through its input callbacks, saves a screenshot with the panel, closes. And the message
without a display."""

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest


SCRIPT = textwrap.dedent(r"""
    import sys, numpy as np
    import glfw
    from PIL import Image
    from sdprt.viewer import Viewer
    from sdprt.render.stage import build_stage

    mesh = sys.argv[1]
    v = Viewer(mesh, size=(640, 480), t=5, use_cache=False, rotation_speed=0.0)
    while v.baking:
        v.draw(0.0); glfw.poll_events()
    v.draw(0.01); glfw.swap_buffers(v.win)
    # the panel's error estimate: on a thread, the same as the library's for the bake shown
    from sdprt.error_estimate import estimate_ao_error
    v.start_error_estimate()
    while v.estimating:
        v.draw(0.0); glfw.poll_events()
    e = v.error_estimate
    assert not isinstance(e, str) and e is not None, e
    st = v.session.stage
    ref = estimate_ao_error(st.vertices, st.faces, v.session.result, progress=False)
    assert e.rmse == ref.rmse and 0 < e.rmse < 0.2, (e.rmse, ref.rmse)
    cam0 = (v.camera.yaw, v.camera.pitch, v.camera.distance)
    # a left-button drag orbits
    glfw.set_cursor_pos(v.win, 500, 300)  # right of the panel
    v.on_mouse_button(v.win, glfw.MOUSE_BUTTON_LEFT, glfw.PRESS, 0)
    v.on_cursor(v.win, 560, 330)
    v.on_mouse_button(v.win, glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE, 0)
    assert v.camera.yaw != cam0[0] and v.camera.pitch != cam0[1], "drag did not orbit"
    v.on_scroll(v.win, 0, 2)
    assert v.camera.distance < cam0[2], "wheel did not zoom"
    rot = v.rotating
    v.on_key(v.win, glfw.KEY_SPACE, 0, glfw.PRESS, 0)
    assert v.rotating != rot, "space did not toggle the rotation"
    v.on_key(v.win, glfw.KEY_F, 0, glfw.PRESS, 0)
    v.screenshot_requests.append(sys.argv[2])
    v.draw(0.01); glfw.swap_buffers(v.win)
    v.on_key(v.win, glfw.KEY_H, 0, glfw.PRESS, 0)
    assert not v.show_ui
    v.screenshot_requests.append(sys.argv[3])
    v.draw(0.01); glfw.swap_buffers(v.win)
    v.on_key(v.win, glfw.KEY_ESCAPE, 0, glfw.PRESS, 0)
    assert v.quit
    v.close()
    print("OK", v.saved)
""")


def _xvfb():
    if not shutil.which("xvfb-run"):
        pytest.skip("xvfb-run is not installed")


def test_window_opens_takes_input_and_screenshots(tmp_path):
    _xvfb()
    import trimesh

    mesh = tmp_path / "blob.obj"
    trimesh.creation.icosphere(2).export(mesh)
    script = tmp_path / "drive.py"
    script.write_text(SCRIPT)
    a, b = tmp_path / "with_ui.png", tmp_path / "no_ui.png"
    env = dict(os.environ, SDPRT_CACHE_DIR=str(tmp_path / "cache"))
    p = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 800x600x24", sys.executable, str(script), str(mesh),
                        str(a), str(b)], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "OK" in p.stdout
    from PIL import Image

    ui = np.asarray(Image.open(a).convert("RGB")).astype(int)
    plain = np.asarray(Image.open(b).convert("RGB")).astype(int)
    assert ui.shape == plain.shape == (480, 640, 3)
    # the panel sits in the top-left corner: there the two pictures differ, the model is in both
    corner = np.abs(ui[10:60, 10:100] - plain[10:60, 10:100]).mean()
    assert corner > 10
    assert plain[120:360, 200:440].std() > 5


def test_view_frames_screenshot_cli(tmp_path):
    _xvfb()
    out = tmp_path / "x.png"
    env = dict(os.environ, SDPRT_CACHE_DIR=str(tmp_path / "cache"))
    p = subprocess.run(["xvfb-run", "-a", sys.executable, "-m", "sdprt", "view", "--frames", "3", "--t", "5",
                        "--size", "320x240", "--screenshot", str(out)], env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    from PIL import Image

    assert Image.open(out).size == (320, 240)


def test_without_display_points_to_render_and_record():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    p = subprocess.run([sys.executable, "-m", "sdprt", "view", "--frames", "1"], env=env, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 1
    assert "sdprt render" in p.stderr and "sdprt record" in p.stderr
    # a missing input is named first, before the missing display, as is an unknown scene or a folder
    for arg, want in ((str(Path(__file__).parent / "no-such-mesh.ply"), "mesh file not found: "),
                      ("no-such-scene", "no shipped scene of that name"),
                      (str(Path(__file__).parent), "is a folder")):
        p = subprocess.run([sys.executable, "-m", "sdprt", "view", arg], env=env, capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 1 and want in p.stderr and "no display" not in p.stderr, p.stderr


PLAY_SCRIPT = textwrap.dedent(r"""
    import sys, time, numpy as np
    import glfw
    from PIL import Image
    from sdprt.viewer import Viewer

    v = Viewer("default", size=(320, 240), t=5, use_cache=False, rotation_speed=0.0)
    p = v.player
    assert p is not None and p.playing, "an animated scene starts playing"
    while v.baking:
        v.draw(0.0); glfw.poll_events()
    pb = v.session.playback

    def frames(n, dt):
        for _ in range(n):
            v.draw(dt); glfw.swap_buffers(v.win); glfw.poll_events()
            p.wait()

    v.show_ui = False
    frames(1, 0.0)
    v.screenshot_requests.append(sys.argv[1]); frames(1, 0.0)
    frames(4, 0.2)  # the clock runs at 1x: about 0.8 s of scene time
    assert pb.steps >= 2 and p.shown_t > 0.3, (pb.steps, p.shown_t)
    v.on_key(v.win, glfw.KEY_P, 0, glfw.PRESS, 0)
    assert not p.playing, "P did not pause"
    frames(2, 0.2)
    held, steps = p.time, pb.steps
    frames(3, 0.2)
    assert p.time == held and pb.steps == steps, "paused, yet the clock or the visibility moved"
    p.seek(4.0)  # the panel's slider: half an orbit on
    frames(3, 0.2)
    assert p.shown_t == 4.0, p.shown_t
    rep = p.last.report
    assert rep.rays_traced > 0 and p.last_words_uploaded > 0 and rep.counters["rays_skipped_clean"] > 0
    assert pb.full_bake_rays > rep.rays_traced
    v.screenshot_requests.append(sys.argv[2]); frames(1, 0.0)
    v.on_key(v.win, glfw.KEY_P, 0, glfw.PRESS, 0)
    assert p.playing
    v.show_ui = True
    v.screenshot_requests.append(sys.argv[3]); frames(1, 0.05)
    v.close()
    print("OK", pb.steps, rep.rays_traced, p.last_words_uploaded)
""")


def test_viewer_plays_pauses_and_scrubs_an_animated_scene(tmp_path):
    _xvfb()
    script = tmp_path / "play.py"
    script.write_text(PLAY_SCRIPT)
    shots = [tmp_path / f"{n}.png" for n in ("t0", "t4", "panel")]
    env = dict(os.environ, SDPRT_CACHE_DIR=str(tmp_path / "cache"))
    p = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 800x600x24", sys.executable, str(script),
                        *map(str, shots)], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "OK" in p.stdout
    from PIL import Image

    a, b = (np.asarray(Image.open(s).convert("RGB")).astype(int) for s in shots[:2])
    # the same camera and light: half an orbit later the moon (and its shadow) is elsewhere
    assert (np.abs(a - b).max(2) > 40).mean() > 0.002
    assert Image.open(shots[2]).size == (320, 240)


CLOSE_SCRIPT = textwrap.dedent(r"""
    import sys, time
    from sdprt.viewer import Viewer

    v = Viewer(sys.argv[1], size=(320, 240), t=125, use_cache=False, rotation_speed=0.0)
    assert v.baking
    t0 = time.perf_counter()
    v.close()
    closed = time.perf_counter() - t0
    assert not v._bake_thread.is_alive(), "the bake still runs"
    assert v._bake_cancel.stopped, "no sweep was cancelled"
    print("OK", round(closed, 2), v._bake_cancel.stopped[0].entries)
""")


def test_closing_the_window_mid_bake_stops_the_bake(tmp_path):
    # A bake of several seconds (40k triangles, t = 125) is still running when the window closes:
    # close() cancels it at its sweep's next node instead of waiting up to a minute, and the
    # process exits cleanly (exiting with the worker inside OpenMP code would abort it).
    _xvfb()
    import trimesh

    mesh = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=6).export(mesh)
    script = tmp_path / "close.py"
    script.write_text(CLOSE_SCRIPT)
    p = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 640x480x24", sys.executable, str(script), str(mesh)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "OK" in p.stdout, p.stdout + p.stderr
    assert "terminate called" not in p.stderr


def test_update_time_shows_the_steps_work_apart_from_its_wait():
    """The panel's "last update": a step on the viewer's worker thread waits for the GIL while the
    main thread renders (a software renderer draws inside calls that hold it), so its wall time is
    mostly waiting (86 ms against 7.6 of work, measured on the default scene under llvmpipe);
    the panel shows the work, and the wall beside it when that is much longer."""
    from sdprt.dynamic import StepReport
    from sdprt.viewer import update_time

    assert update_time(StepReport(0.0, {}, 0.0855, seconds_thread=0.0076)) == \
        "7.6 ms of work (86 ms wall, waiting for the renderer)"
    assert update_time(StepReport(0.0, {}, 0.0062, seconds_thread=0.0060)) == "6.2 ms"


def test_a_step_reports_its_threads_time_within_its_wall_time():
    from sdprt import designs
    from sdprt.dynamic import DynamicScene
    from sdprt.scene import load_scene

    x, w = designs.load(7)
    d = DynamicScene(load_scene("default"), x, w)
    d.bake_full(0.0)
    for t in (0.1, 0.2, 0.3):
        rep = d.step(t)
        assert 0 < rep.seconds_thread <= rep.seconds + 1e-3
