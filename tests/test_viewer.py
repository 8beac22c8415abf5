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

APP = str(Path(__file__).resolve().parents[1] / "app")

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
    env = dict(os.environ, PYTHONPATH=APP, SDPRT_CACHE_DIR=str(tmp_path / "cache"))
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
    env = dict(os.environ, PYTHONPATH=APP, SDPRT_CACHE_DIR=str(tmp_path / "cache"))
    p = subprocess.run(["xvfb-run", "-a", sys.executable, "-m", "sdprt", "view", "--frames", "3", "--t", "5",
                        "--size", "320x240", "--screenshot", str(out)], env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    from PIL import Image

    assert Image.open(out).size == (320, 240)


def test_without_display_points_to_render_and_record():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = APP
    p = subprocess.run([sys.executable, "-m", "sdprt", "view", "--frames", "1"], env=env, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 1
    assert "sdprt render" in p.stderr and "sdprt record" in p.stderr
