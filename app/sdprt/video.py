"""Writing frames: H.264/MP4 through PyAV (its bundled libx264, no system ffmpeg) or numbered PNGs,
an encoder thread behind a bounded queue so that encoding overlaps rendering, and asynchronous
readback of OpenGL framebuffers through a ring of pixel buffer objects.

A video is written to a hidden temporary file beside the target and moved onto the target name
only once the container is flushed and closed, so the target is either a complete, playable
file or absent: never half-written."""

from __future__ import annotations

import os
import queue
import tempfile
import threading
from fractions import Fraction
from pathlib import Path

import numpy as np

# Fixed encoder settings: libx264 is deterministic for a fixed thread count (its
# --non-deterministic mode is off by default), so fixing the count, rather than letting it
# follow the machine's cores, makes the same command give the same bytes everywhere.
X264_THREADS = 2
X264_OPTIONS = {"crf": "18", "preset": "medium"}
# x264 name <- /proc/cpuinfo flag, for every instruction set x264 uses below AVX-512
_X264_CPU = (("MMX2", "sse"), ("SSE", "sse"), ("SSE2", "sse2"), ("SSE3", "pni"), ("SSSE3", "ssse3"),
             ("SSE4.1", "sse4_1"), ("SSE4.2", "sse4_2"), ("LZCNT", "abm"), ("AVX", "avx"), ("FMA3", "fma"),
             ("BMI1", "bmi1"), ("BMI2", "bmi2"), ("AVX2", "avx2"))


def x264_asm() -> str | None:
    """x264's instruction sets without AVX-512 on a CPU that has it, else None (x264's own
    choice). Measured: in a process that has already run Mesa (llvmpipe), libx264's AVX-512 code
    turns the same frames into different bytes from one encode to the next; without it, and with
    every other set x264 would pick, the output is bit-identical to a clean process's."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    flags = set(line.partition(":")[2].split())
    if not any(f.startswith("avx512") for f in flags):
        return None
    return ",".join(name for name, flag in _X264_CPU if flag in flags)


def parse_even_size(text: str) -> tuple[int, int]:
    """'WxH' with both even (yuv420p stores chroma at half resolution in each direction)."""
    try:
        w, h = (int(s) for s in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"--size {text!r}: expected WxH, e.g. 640x360") from None
    if not (2 <= w <= 8192 and 2 <= h <= 8192):
        raise ValueError(f"--size {text!r}: width and height must be between 2 and 8192")
    if w % 2 or h % 2:
        raise ValueError(f"--size {text!r}: H.264 in yuv420p needs an even width and height "
                         f"(try {w + w % 2}x{h + h % 2})")
    return w, h


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def fps_fraction(fps: float) -> Fraction:
    f = Fraction(fps).limit_denominator(1001)
    if f <= 0:
        raise ValueError(f"frame rate must be positive, got {fps}")
    return f


class VideoWriter:
    """H.264 (libx264, yuv420p) in MP4. `write(rgb)` takes (h, w, 3) uint8 top-down frames;
    `pts` lets a live recording place frames by the wall clock (in units of 1/fps); otherwise
    frame i gets pts i. `close()` flushes and moves the file into place (or, with no frames,
    removes it); `abort()` removes it."""

    suffixes = (".mp4",)

    def __init__(self, path, size, fps: float = 24.0, crf: int | None = None):
        import av

        self.path = Path(path)
        if self.path.suffix.lower() not in self.suffixes:
            raise ValueError(f"{self.path}: expected an .mp4 file name")
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"{self.path}: folder {self.path.parent} does not exist")
        w, h = (int(x) for x in size)
        if w % 2 or h % 2 or w < 2 or h < 2:
            raise ValueError(f"video size {w}x{h}: H.264 in yuv420p needs an even width and height")
        self.size = (w, h)
        self.rate = fps_fraction(fps)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".partial")
        os.close(fd)
        self.tmp = Path(tmp)
        self.frames = 0
        self._last_pts = -1
        try:
            # faststart: the index goes in front, so players can start before reading the end
            self._container = av.open(str(self.tmp), mode="w", format="mp4", options={"movflags": "+faststart"})
            st = self._container.add_stream("libx264", rate=self.rate)
            st.width, st.height, st.pix_fmt = w, h, "yuv420p"
            st.time_base = 1 / self.rate
            opts = dict(X264_OPTIONS)
            if crf is not None:
                opts["crf"] = str(int(crf))
            asm = x264_asm()
            if asm:
                opts["x264-params"] = f"asm={asm}"
            st.options = opts
            st.codec_context.thread_count = X264_THREADS
            self._stream = st
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise

    def write(self, rgb: np.ndarray, pts: int | None = None) -> None:
        import av

        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        if rgb.shape != (self.size[1], self.size[0], 3):
            raise ValueError(f"frame of shape {rgb.shape}, the video is {self.size[0]}x{self.size[1]} RGB")
        pts = self.frames if pts is None else int(pts)
        if pts <= self._last_pts:
            raise ValueError(f"frame pts {pts} does not follow {self._last_pts}")
        frame = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(format="yuv420p")
        frame.pts = pts
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self._last_pts = pts
        self.frames += 1

    def close(self) -> Path | None:
        """Flush, close and move into place; returns the path, or None when there were no
        frames (then nothing is left behind)."""
        try:
            if self.frames == 0:
                self._container.close()
                self.tmp.unlink(missing_ok=True)
                return None
            for packet in self._stream.encode(None):
                self._container.mux(packet)
            self._container.close()
            os.chmod(self.tmp, 0o666 & ~_umask())  # mkstemp made it private; a video is not
            os.replace(self.tmp, self.path)
            return self.path
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        try:
            self._container.close()
        except Exception:
            pass  # the file is discarded anyway
        self.tmp.unlink(missing_ok=True)


class PngFramesWriter:
    """frame_00000.png, frame_00001.png, ... in a folder; each PNG is written under a temporary
    name and renamed, so an interruption never leaves a truncated picture."""

    def __init__(self, folder, size=None):
        self.path = Path(folder)
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"--frames-dir {self.path}: exists and is not a folder")
        self.path.mkdir(parents=True, exist_ok=True)
        self.size = size
        self.frames = 0

    def write(self, rgb: np.ndarray, pts: int | None = None) -> None:
        from PIL import Image

        name = self.path / f"frame_{self.frames:05d}.png"
        tmp = name.with_name("." + name.name + ".partial")
        Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).save(tmp, format="PNG")
        os.replace(tmp, name)
        self.frames += 1

    def close(self) -> Path | None:
        return self.path if self.frames else None

    def abort(self) -> None:
        pass


_STOP = object()


class AsyncEncoder:
    """Runs a writer's `write` on its own thread, fed in order through a bounded queue (so a
    slow encoder holds the renderer back instead of piling frames up in memory). An error on
    the encoder thread is raised again in the caller at the next `put` or at `close`."""

    def __init__(self, writer, depth: int = 4):
        self.writer = writer
        self._q: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="sdprt-encoder", daemon=True)
        self._thread.start()

    def _work(self):
        while True:
            item = self._q.get()
            if item is _STOP:
                return
            if self._error is not None:
                continue  # drain without writing after a failure
            try:
                self.writer.write(*item)
            except BaseException as e:
                self._error = e

    def _check(self):
        if self._error is not None:
            raise self._error

    def put(self, rgb: np.ndarray, pts: int | None = None) -> None:
        self._check()
        while True:
            try:
                self._q.put((rgb, pts), timeout=0.2)
                return
            except queue.Full:
                self._check()  # the encoder died: do not wait for it forever

    @property
    def frames(self) -> int:
        return self.writer.frames

    def _join(self):
        self._q.put(_STOP)
        self._thread.join()

    def close(self) -> Path | None:
        """Encode what is queued, then finish the file."""
        self._join()
        if self._error is not None:
            self.writer.abort()
            raise self._error
        return self.writer.close()

    def abort(self) -> None:
        self._error = self._error or RuntimeError("aborted")
        self._join()
        self.writer.abort()


class ReadbackRing:
    """Asynchronous readback through `depth` pixel buffer objects: `push(fbo, tag)` starts a
    copy of the framebuffer into the next buffer (glReadPixels into a bound PIXEL_PACK buffer
    returns at once) and, once the ring is full, maps the oldest buffer, whose copy has had
    depth-1 frames of time to finish, and returns (tag, rgb). `drain()` returns the rest, oldest
    first. Frames come out in the order they went in."""

    def __init__(self, ctx, size, depth: int = 3):
        self.ctx = ctx
        self.size = (int(size[0]), int(size[1]))
        self.depth = max(1, int(depth))
        nbytes = self.size[0] * self.size[1] * 3
        self._bufs = [ctx.buffer(reserve=nbytes) for _ in range(self.depth)]
        self._pending: list[tuple[int, object]] = []  # (buffer index, tag), oldest first
        self._next = 0

    def push(self, fbo, tag=None, viewport=None) -> list[tuple[object, np.ndarray]]:
        out = []
        if len(self._pending) == self.depth:
            out.append(self._take())
        i = self._next
        self._next = (i + 1) % self.depth
        vp = viewport or (0, 0, *self.size)
        fbo.read_into(self._bufs[i], viewport=vp, components=3, alignment=1)
        self._pending.append((i, tag))
        return out

    def _take(self) -> tuple[object, np.ndarray]:
        i, tag = self._pending.pop(0)
        w, h = self.size
        data = self._bufs[i].read()
        return tag, np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3)[::-1].copy()

    def drain(self) -> list[tuple[object, np.ndarray]]:
        out = []
        while self._pending:
            out.append(self._take())
        return out

    def discard(self) -> None:
        self._pending.clear()

    def release(self) -> None:
        for b in self._bufs:
            b.release()
        self._bufs = []


class LiveRecording:
    """A recording of an interactive view: frames placed by the wall clock at a constant frame
    rate (pts = round(elapsed * fps); a frame drawn faster than that is skipped, a slow one holds
    the previous picture), so the video plays at the speed it was seen. Same writer, encoder
    thread and PBO ring as `sdprt record`."""

    def __init__(self, ctx, path, size, fps: float = 30.0, crf: int | None = None):
        w, h = int(size[0]) // 2 * 2, int(size[1]) // 2 * 2  # yuv420p: drop an odd last row/column
        self.size = (w, h)
        self.fps = float(fps)
        self.writer = VideoWriter(path, self.size, fps, crf=crf)
        self.encoder = AsyncEncoder(self.writer, depth=8)
        self.ring = ReadbackRing(ctx, self.size, depth=3)
        self.path = self.writer.path
        self.started: float | None = None
        self._last_pts = -1
        self.captured = 0

    def elapsed(self, now: float) -> float:
        return 0.0 if self.started is None else now - self.started

    def capture(self, fbo, now: float) -> bool:
        """Start reading the bottom-left `size` pixels of `fbo`; True if the frame was taken."""
        if self.started is None:
            self.started = now
        pts = int(round((now - self.started) * self.fps))
        if pts <= self._last_pts:
            return False
        self._last_pts = pts
        for tag, rgb in self.ring.push(fbo, pts):
            self.encoder.put(rgb, tag)
        self.captured += 1
        return True

    def stop(self) -> Path | None:
        """Encode what is in flight and close the file; returns its path (None if empty)."""
        try:
            for tag, rgb in self.ring.drain():
                self.encoder.put(rgb, tag)
        except BaseException:
            self.encoder.abort()
            raise
        finally:
            self.ring.release()
        return self.encoder.close()

    def abort(self) -> None:
        self.ring.discard()
        self.ring.release()
        self.encoder.abort()
