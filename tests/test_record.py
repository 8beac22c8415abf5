"""`sdprt record`: decode what it writes (frame count, size, codec, pixel format, motion),
determinism across runs and against the start time, PNG frames, the PBO readback ring against
plain reads, interruption (playable file of the frames so far, no temp files) and bad arguments."""

import numpy as np
import pytest

from sdprt import cli
from sdprt import record as record_mod

SMALL = ["--size", "160x96", "--t", "5", "--quiet"]


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    # one bake cache for the whole module: the default scene is baked once
    monkeypatch.setenv("SDPRT_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "record-cache"))


@pytest.fixture(scope="module", autouse=True)
def _gl():
    from sdprt.render.engine import headless_context

    try:
        headless_context().release()
    except RuntimeError as e:
        pytest.skip(f"no headless OpenGL 4.3: {e}")


def decode(path):
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        info = (s.codec_context.name, s.codec_context.pix_fmt, s.width, s.height)
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(s)]
    return info, np.stack(frames)


def motion(frames) -> float:
    return float(np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean())


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_acceptance_shape_small_twice_same_frames(tmp_path):
    """The acceptance command at a small size: 48 H.264 frames whose picture moves, twice the same."""
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    for out in (a, b):
        assert cli.main(["record", "--out", str(out), "--seconds", "2", "--fps", "24", *SMALL]) == 0
    info, fa = decode(a)
    _, fb = decode(b)
    assert info == ("h264", "yuv420p", 160, 96)
    assert fa.shape == (48, 96, 160, 3)
    assert motion(fa) > 3.0
    # neighbouring frames differ too (the picture moves throughout, not only once)
    steps = np.abs(np.diff(fa.astype(int), axis=0)).mean(axis=(1, 2, 3))
    assert (steps > 0.05).all()
    assert np.array_equal(fa, fb)
    assert leftovers(tmp_path) == []


def test_mesh_turntable_and_light_rotation(tmp_path):
    import trimesh

    mesh = tmp_path / "box.obj"
    trimesh.creation.box(extents=(1.0, 0.6, 0.3)).subdivide().export(mesh)
    outs = {}
    for name, extra in {"orbit": ["--camera", "orbit", "--orbit-speed", "60"],
                        "light": ["--camera", "fixed", "--light-rotation", "120"],
                        "still": ["--camera", "fixed"]}.items():
        out = tmp_path / f"{name}.mp4"
        assert cli.main(["record", str(mesh), "--out", str(out), "--seconds", "1", "--fps", "12", *SMALL, *extra]) == 0
        info, frames = decode(out)
        assert info == ("h264", "yuv420p", 160, 96) and len(frames) == 12
        outs[name] = frames
    assert motion(outs["orbit"]) > 3.0
    assert motion(outs["light"]) > 1.0
    assert motion(outs["still"]) < 0.5  # nothing moves: only coding noise
    with pytest.raises(ValueError, match="camera path"):
        from sdprt.render.session import RenderSession

        record_mod.Recorder(RenderSession.headless(str(mesh), t=5), (160, 96), 12, 4, camera="scene")


def test_frames_dir_pngs_and_start_time(tmp_path):
    from PIL import Image

    full, tail = tmp_path / "full", tmp_path / "tail"
    assert cli.main(["record", "--frames-dir", str(full), "--seconds", "1", "--fps", "12", *SMALL]) == 0
    names = sorted(p.name for p in full.iterdir())
    assert names == [f"frame_{i:05d}.png" for i in range(12)]
    frames = np.stack([np.asarray(Image.open(full / n).convert("RGB")) for n in names])
    assert frames.shape == (12, 96, 160, 3)
    assert motion(frames) > 3.0
    # frame i shows time start + i/fps, whatever ran before it: starting half way gives the same pictures
    assert cli.main(["record", "--frames-dir", str(tail), "--seconds", "0.5", "--start", "0.5", "--fps", "12",
                     *SMALL]) == 0
    tail_frames = np.stack([np.asarray(Image.open(p).convert("RGB")) for p in sorted(tail.iterdir())])
    assert len(tail_frames) == 6
    assert np.array_equal(tail_frames, frames[6:])


def test_pbo_ring_gives_the_frames_in_order():
    from sdprt.render.session import RenderSession
    from sdprt.video import ReadbackRing

    s = RenderSession.headless(None, t=5)
    s.bake(progress=False)
    target = s.offscreen((64, 48))
    cam = s.default_camera(64 / 48)
    ring = ReadbackRing(s.ctx, (64, 48), depth=3)
    direct, ringed = [], []
    for i in range(7):
        s.renderer.set_light_rotation(40.0 * i)
        s.renderer.render(cam, target)
        direct.append(target.read())
        ringed += ring.push(target.fbo, i)
        assert len(ringed) == max(0, i - 2)  # two frames stay in flight
    ringed += ring.drain()
    assert [tag for tag, _ in ringed] == list(range(7))
    for d, (_, r) in zip(direct, ringed):
        assert np.array_equal(d, r)
    assert len({d.tobytes() for d in direct}) == 7


def _raise_at(monkeypatch, k, exc):
    orig = record_mod.Recorder.before_frame

    def before_frame(self, i, t):
        if i == k:
            raise exc
        orig(self, i, t)

    monkeypatch.setattr(record_mod.Recorder, "before_frame", before_frame)


def test_ctrl_c_keeps_a_playable_file_of_the_frames_so_far(tmp_path, monkeypatch, capsys):
    _raise_at(monkeypatch, 7, KeyboardInterrupt())
    out = tmp_path / "cut.mp4"
    assert cli.main(["record", "--out", str(out), "--seconds", "1", "--fps", "12", *SMALL]) == 130
    err = capsys.readouterr().err
    assert f"interrupted: wrote 7 of 12 frames to {out}" in err
    info, frames = decode(out)
    assert info == ("h264", "yuv420p", 160, 96) and len(frames) == 7
    assert leftovers(tmp_path) == []


def test_ctrl_c_before_any_frame_leaves_nothing(tmp_path, monkeypatch, capsys):
    _raise_at(monkeypatch, 0, KeyboardInterrupt())
    out = tmp_path / "none.mp4"
    assert cli.main(["record", "--out", str(out), "--seconds", "1", "--fps", "12", *SMALL]) == 130
    assert "nothing written" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_error_mid_way_keeps_frames_and_says_so(tmp_path, monkeypatch, capsys):
    _raise_at(monkeypatch, 4, RuntimeError("scene update failed"))
    out = tmp_path / "err.mp4"
    assert cli.main(["record", "--out", str(out), "--seconds", "1", "--fps", "12", *SMALL]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scene update failed" in err[0] and "wrote 4 of 12 frames" in err[0]
    _, frames = decode(out)
    assert len(frames) == 4
    assert leftovers(tmp_path) == []


def test_encoder_failure_removes_the_file(tmp_path, monkeypatch, capsys):
    from sdprt import video

    orig = video.VideoWriter.write

    def write(self, rgb, pts=None):
        if self.frames == 3:
            raise OSError("disk full")
        orig(self, rgb, pts)

    monkeypatch.setattr(video.VideoWriter, "write", write)
    out = tmp_path / "broken.mp4"
    assert cli.main(["record", "--out", str(out), "--seconds", "1", "--fps", "12", *SMALL]) == 1
    err = capsys.readouterr().err
    assert "disk full" in err and "removed" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, message", [
    (["--size", "161x96"], "even width and height"),
    (["--size", "160x95"], "even width and height"),
    (["--size", "big"], "expected WxH"),
    (["--seconds", "-1"], "--seconds"),
    (["--fps", "0"], "--fps"),
    (["--mode", "sparkle"], "--mode 'sparkle'"),
    (["--camera", "drone"], "--camera 'drone'"),
    (["--crf", "99"], "--crf"),
])
def test_bad_arguments_are_named(tmp_path, capsys, args, message):
    out = tmp_path / "x.mp4"
    assert cli.main(["record", "--out", str(out), "--quiet", *args]) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_output_choice_is_checked(tmp_path, capsys):
    assert cli.main(["record", "--quiet"]) == 1
    assert "--out FILE.mp4 or --frames-dir" in capsys.readouterr().err
    assert cli.main(["record", "--out", str(tmp_path / "x.avi"), "--quiet"]) == 1
    assert ".mp4" in capsys.readouterr().err
    assert cli.main(["record", "--out", str(tmp_path / "missing" / "x.mp4"), "--quiet"]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_video_writer_rejects_wrong_frames(tmp_path):
    from sdprt.video import VideoWriter

    w = VideoWriter(tmp_path / "w.mp4", (32, 16), fps=10)
    with pytest.raises(ValueError, match="32x16"):
        w.write(np.zeros((32, 16, 3), np.uint8))
    w.write(np.zeros((16, 32, 3), np.uint8), pts=5)
    with pytest.raises(ValueError, match="pts"):
        w.write(np.zeros((16, 32, 3), np.uint8), pts=5)
    assert w.close() == tmp_path / "w.mp4"
    info, frames = decode(tmp_path / "w.mp4")
    assert info == ("h264", "yuv420p", 32, 16) and len(frames) == 1
    with pytest.raises(ValueError, match="even"):
        VideoWriter(tmp_path / "odd.mp4", (33, 16))
    assert leftovers(tmp_path) == []


VIEWER_SCRIPT = r"""
import sys, time
import glfw
from pathlib import Path
from sdprt.viewer import Viewer

mesh, out_dir, shot = sys.argv[1], Path(sys.argv[2]), sys.argv[3]
v = Viewer(mesh, size=(321, 241), t=5, use_cache=False, rotation_speed=120.0, record_dir=out_dir, record_fps=30)
while v.baking:
    v.draw(0.0); glfw.poll_events()
v.on_key(v.win, glfw.KEY_R, 0, glfw.PRESS, 0)
assert v.recording is not None, v.record_message
for i in range(14):
    if i == 10:
        v.screenshot_requests.append(shot)
    v.draw(1 / 30); glfw.swap_buffers(v.win)
    time.sleep(1 / 25)
v.on_key(v.win, glfw.KEY_R, 0, glfw.PRESS, 0)
assert v.recording is None
v.close()
print("OK", v.recorded)
"""


def test_viewer_records_the_live_view(tmp_path):
    import os
    import shutil
    import subprocess
    import sys
    import trimesh
    from PIL import Image

    if not shutil.which("xvfb-run"):
        pytest.skip("xvfb-run is not installed")
    mesh = tmp_path / "box.obj"
    trimesh.creation.box(extents=(1.0, 0.6, 0.3)).subdivide().export(mesh)
    script = tmp_path / "drive.py"
    script.write_text(VIEWER_SCRIPT)
    rec_dir = tmp_path / "videos"
    rec_dir.mkdir()
    shot = tmp_path / "shot.png"
    env = dict(os.environ, SDPRT_CACHE_DIR=str(tmp_path / "cache"))
    p = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 800x600x24", sys.executable, str(script), str(mesh),
                        str(rec_dir), str(shot)], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    videos = list(rec_dir.iterdir())
    assert len(videos) == 1 and videos[0].name.startswith("sdprt-") and videos[0].suffix == ".mp4"
    info, frames = decode(videos[0])
    assert info == ("h264", "yuv420p", 320, 240)  # the odd window size rounded down to even
    assert 8 <= len(frames) <= 14  # one per drawn frame, less any drawn faster than 30 fps
    assert motion(frames) > 1.0  # the light turned while recording

    def red(img):
        img = img.astype(int)
        return ((img[..., 0] > 180) & (img[..., 1] < 80) & (img[..., 2] < 80)).sum()

    # the window showed the red REC indicator in its top-right corner; the video leaves it out
    ui = np.asarray(Image.open(shot).convert("RGB"))
    assert red(ui[:45, -135:]) > 20
    assert all(red(f[:45, -135:]) == 0 for f in frames)


def test_real_sigint_exits_130_with_a_playable_file(tmp_path):
    """A real Ctrl-C (SIGINT) to a running `sdprt record`: exit 130, one line saying how many
    frames were kept, and those frames decode."""
    import os
    import re
    import signal
    import subprocess
    import sys
    import time
    env = dict(os.environ)
    out = tmp_path / "long.mp4"
    p = subprocess.Popen([sys.executable, "-m", "sdprt", "record", "--out", str(out), "--seconds", "600", *SMALL],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not any(f.name.endswith(".partial") for f in tmp_path.iterdir()) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # let some frames through
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    m = re.search(r"interrupted: wrote (\d+) of 14400 frames to", err)
    assert m, err
    _, frames = decode(out)
    assert len(frames) == int(m.group(1)) > 0
    assert leftovers(tmp_path) == []


def test_animated_scene_moves_with_a_fixed_camera_and_light_and_is_deterministic(tmp_path):
    """`default` with the camera and the light held still: only the orbiting moon (and its
    shadow) can change the picture; frame i is time i/fps, so two runs of the command give the
    same frames, and each reports the incremental rays against a full bake per frame. (Two
    processes, as a user runs it: in one process that has already run Mesa, libx264's AVX-512 code
    has been seen to encode the same input frames into different bytes.)"""
    import os
    import subprocess
    import sys
    env = dict(os.environ)
    args = ["record", "default", "--seconds", "1", "--fps", "6", "--camera", "fixed", "--light-rotation", "0",
            "--size", "96x64", "--t", "5", "--quiet", "--crf", "0"]
    runs = []
    for name in ("a.mp4", "b.mp4"):
        p = subprocess.run([sys.executable, "-m", "sdprt", *args, "--out", str(tmp_path / name)], env=env,
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        assert "6 incremental steps" in p.stdout and "a full bake per frame would trace" in p.stdout
        runs.append(decode(tmp_path / name)[1])
    fa, fb = runs
    assert len(fa) == 6
    np.testing.assert_array_equal(fa, fb)
    diffs = [np.abs(fa[i].astype(int) - fa[i + 1].astype(int)).max() for i in range(5)]
    assert min(diffs) > 20, diffs  # every frame moved: the moon crosses pixels each 1/6 s
