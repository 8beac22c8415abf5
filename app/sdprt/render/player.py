"""Playing an animated scene live: a clock (play, pause, scrub, speed, loop at the scene's
duration) and a worker thread that steps the visibility to the clock's time, so that the window
keeps drawing while a step runs. The window always shows the last finished state (geometry,
rotations and bits of one time together); when a step ends the next one starts at the clock's
time then, so a slow step skips times rather than falling behind. A step is exact for any target
time, backward or far ahead, so scrubbing needs nothing special."""

from __future__ import annotations

import math
import queue
import threading


class AnimationPlayer:
    def __init__(self, session, playing: bool = True, speed: float = 1.0, loop: bool = True):
        self.session = session
        self.playing = bool(playing)
        self.speed = float(speed)
        self.loop = bool(loop)
        self.time = float(session.anim_t)
        self.shown_t = None  # time of the state on screen
        self.error = None
        self.last = None  # the last applied Snapshot
        self.last_words_uploaded = 0
        self.updates = 0
        self._req: queue.Queue = queue.Queue()
        self._res: queue.Queue = queue.Queue()
        self._busy = False
        self._thread = threading.Thread(target=self._work, name="sdprt-step", daemon=True)
        self._thread.start()

    # --- the clock ---------------------------------------------------------------------------

    @property
    def duration(self) -> float:
        return self.session.duration

    @property
    def fps(self) -> float:
        return float(self.session.scene.fps) if self.session.scene is not None else 24.0

    def _wrap(self, t: float) -> float:
        d = self.duration
        if d <= 0:
            return 0.0
        if self.loop:
            return t % d
        return min(max(t, 0.0), d)

    def advance(self, dt: float):
        if not self.playing or dt <= 0 or self.duration <= 0:
            return
        t = self.time + self.speed * dt
        if not self.loop and not 0.0 <= t <= self.duration:
            self.playing = False  # stops at the end (or the start, playing backward)
        self.time = self._wrap(t)

    def toggle(self):
        self.playing = not self.playing

    def seek(self, t: float):
        if math.isfinite(t):
            self.time = self._wrap(float(t))

    def step_frames(self, n: int):
        """Pause and move the clock by n frames of the scene."""
        self.playing = False
        self.seek(round(self.time * self.fps + n) / self.fps)

    # --- the worker --------------------------------------------------------------------------

    def _work(self):
        while True:
            job = self._req.get()
            if job is None:
                return
            playback, t = job
            try:
                self._res.put(("ok", playback.compute(t)))
            except Exception as e:  # shown in the panel; the window stays usable
                self._res.put(("error", e))

    @property
    def busy(self) -> bool:
        return self._busy

    def poll(self, renderer) -> bool:
        """On the GL thread, once a frame: apply a finished step, start the next one if the clock
        moved away from the state shown. True if a new state was applied."""
        applied = False
        try:
            kind, val = self._res.get_nowait()
        except queue.Empty:
            pass
        else:
            self._busy = False
            if kind == "error":
                self.error = f"{type(val).__name__}: {val}"
            elif val.owner is self.session.playback:  # a rebake replaced the playback: drop it
                self.last_words_uploaded = val.owner.apply(val, renderer)
                self.last, self.shown_t = val, val.t
                self.updates += 1
                applied = True
        pb = self.session.playback
        if pb is not None and not self._busy and (self.last is None or self.last.owner is not pb):
            self.shown_t = pb.t  # a (re)bake's own state
        if not self._busy and pb is not None and self.error is None and pb.t != self.time:
            self._busy = True
            self._req.put((pb, self.time))
        return applied

    def wait(self, timeout: float = 60.0):
        """Block until the step in flight (if any) has finished; for tests and a clean exit."""
        import time

        end = time.monotonic() + timeout
        while self._busy and self._res.empty() and time.monotonic() < end:
            time.sleep(0.005)

    def close(self, timeout: float = 60.0):
        self._req.put(None)
        self._thread.join(timeout=timeout)
