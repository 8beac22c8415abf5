"""A moving scene on the renderer: sdprt.dynamic keeps the visibility exact at time t, this hands
each new state to the GPU (positions and normals, per-object node rotations R_o, and only the
visibility words that changed).

The work is split so that a viewer can step on a worker thread: `compute(t)` touches no OpenGL
(it steps the DynamicScene and gathers a `Snapshot`), `apply(snapshot)` runs on the GL thread.
Snapshots of one Playback must be applied in the order they were computed, none skipped: each
carries the words changed since the one before. `update(t)` does both at once, for a recorder."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np


@dataclass
class Snapshot:
    owner: "Playback"
    serial: int  # 0 for the full bake, then 1, 2, ... per step
    t: float
    report: object  # dynamic.StepReport
    full: bool  # a full bake: upload every word
    vertices: np.ndarray  # (V, 3) float64 world positions at t
    normals: np.ndarray  # (V, 3) float64 world normals at t
    rotations: np.ndarray  # (n_objects, 3, 3) R_o
    bits: np.ndarray  # (V, W) uint32, a copy
    changed: np.ndarray  # flat word indices changed since the previous snapshot


class Playback:
    """The DynamicScene of `scene` with `points`, and the totals of the work it did."""

    def __init__(self, scene, points, weights, max_distance=None, threads: int = 0):
        from ..dynamic import DynamicScene

        self.scene = scene
        self.dyn = DynamicScene(scene, points, weights, max_distance, threads)
        self.offsets = np.asarray(self.dyn.offsets, dtype=np.int64)
        self._lock = threading.Lock()  # one compute at a time, whichever thread asks
        self._serial = 0
        self._applied = -1
        self.full_report = None  # the first (full) bake: the cost a full rebake per frame would have
        self.last_report = None
        self.steps = 0
        self.rays_traced_steps = 0
        self.seconds_steps = 0.0
        self.seconds_thread_steps = 0.0  # the steps' own work (StepReport.seconds_thread)
        self.words_changed_steps = 0
        self.last_words_uploaded = 0
        self.words_uploaded = 0

    @property
    def duration(self) -> float:
        return float(self.scene.duration)

    @property
    def t(self) -> float | None:
        return self.dyn.t

    def compute(self, t: float) -> Snapshot:
        """Bring the visibility to time t (a full bake the first time, then exact steps: forward,
        backward or far, a step is always right) and gather what the GPU needs. No OpenGL."""
        t = float(t)
        with self._lock:
            full = self.dyn.t is None
            rep = self.dyn.bake_full(t) if full else self.dyn.step(t)
            objs = self.dyn.objects
            snap = Snapshot(self, self._serial, t, rep, full,
                            np.concatenate([o.world_vertices(t) for o in objs]),
                            np.concatenate([o.world_normals(t) for o in objs]),
                            self.dyn.rotations(), self.dyn.bits(),
                            np.asarray(rep.changed_words, dtype=np.int64))
            self._serial += 1
            if full:
                self.full_report = rep
            else:
                self.steps += 1
                self.rays_traced_steps += rep.rays_traced
                self.seconds_steps += rep.seconds
                self.seconds_thread_steps += rep.seconds_thread
                self.words_changed_steps += len(snap.changed)
            self.last_report = rep
        return snap

    def apply(self, snap: Snapshot, renderer) -> int:
        """Hand a snapshot to the renderer; returns the visibility words uploaded."""
        if snap.owner is not self:
            raise ValueError("a snapshot of another playback")
        if snap.serial != self._applied + 1:
            raise ValueError(f"snapshot {snap.serial} applied after {self._applied}: "
                             "the changed words would be wrong")
        if len(renderer.points) != len(self.dyn.points) or not np.array_equal(renderer.points, self.dyn.points):
            renderer.set_points(self.dyn.points, self.dyn.weights)
        if not np.array_equal(renderer.object_offsets, self.offsets):
            renderer.set_objects(self.offsets)
        renderer.set_geometry(snap.vertices, snap.normals)
        renderer.set_object_rotations(snap.rotations)
        before = renderer.words_uploaded
        if snap.full:
            renderer.set_bits(snap.bits)
        else:
            renderer.update_bits(snap.changed, snap.bits.ravel()[snap.changed])
        self._applied = snap.serial
        self.last_words_uploaded = renderer.words_uploaded - before
        self.words_uploaded += self.last_words_uploaded
        return self.last_words_uploaded

    def update(self, t: float, renderer) -> Snapshot:
        snap = self.compute(t)
        self.apply(snap, renderer)
        return snap

    # --- what it cost ------------------------------------------------------------------------

    @property
    def full_bake_rays(self) -> int:
        return 0 if self.full_report is None else self.full_report.rays_traced

    @property
    def full_bake_seconds(self) -> float:
        return 0.0 if self.full_report is None else self.full_report.seconds

    def summary(self) -> str:
        """Rays the steps traced against what a full bake per frame would have traced (the
        frame-0 bake's rays times the steps)."""
        full = self.full_bake_rays * self.steps
        share = f" = {100 * self.rays_traced_steps / full:.2f}%" if full else ""
        return (f"visibility: {self.steps} incremental steps traced {self.rays_traced_steps:,} rays "
                f"in {self.seconds_steps:.2f} s ({self.seconds_thread_steps:.2f} s of work); a full bake per frame would trace about {full:,} "
                f"({self.full_bake_rays:,} per bake, {1000 * self.full_bake_seconds:.0f} ms){share}; "
                f"{self.words_changed_steps:,} words changed")

