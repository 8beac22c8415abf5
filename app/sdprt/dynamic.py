"""Visibility of a moving scene, kept exact incrementally (DESIGN.md, "When something moves").

Where a bit is updated. Each object o has a rigid transform T_o(t) = [R_o | p_o] and local
vertices that may deform. Its bit k refers to the world direction R_o x_k: the nodes ride with
the object (a rotated design is again a design), so the light for o is sampled at R_o x_k.

    V_o = S_o & C_o
    S_o  self-visibility: o's rays against o's own triangles, traced in o's local frame. Rigid
         motion leaves it untouched; deformation retraces only what can have changed.
    C_o  cross-visibility: o's rays (only those with S_o = 1) against every other object's
         triangles, traced in world space over one spatial hash grid of all objects (on the
         host by beams through its hierarchy of triangles); from scratch, by the sweep over the
         other objects' triangles where that costs less (`cross`).

A full bake and an incremental step compute S and C with the same arithmetic on the same
float32 inputs (geometry relative to fixed centres taken at t = 0), so incremental equals full,
bit for bit. An incremental step re-bins only the triangles that moved (their cells are the dirty
cells), retraces every ray of a receiver that moved (by beams, cuda_ext/include/sdprt/beam.h), and,
of the others, only the rays toward the dirty cells, first against the moved triangles alone, now
and before the move, tracing in full only a ray they blocked before and do not block now
(cuda_ext/cpu/trace_cpu.h, retrace_host). Every skip is counted."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .visibility import faces_in_z_order, morton_order, offset_scale, unit_exponent, unit_float32, words_per_vertex
from .progress import sweep_running

GROUPS = (0, 1)  # the occluders' groups: objects without animation, then the others

COUNTERS = ("rays_traced_self", "rays_traced_cross", "rays_traced_moved_only", "rays_skipped_hemisphere",
            "rays_skipped_self_occluded",
            "rays_skipped_clean", "rays_skipped_static", "triangles_moved", "dirty_cells", "words_changed",
            "full_rebakes", "cross_sweeps", "inputs_reused")

# A deforming object of which more than this fraction of the vertices moved is re-traced in full
# (same bits, measured cheaper than an update: bench/incremental.py).
REBAKE_FRACTION = 0.5

# The cost model that picks, per object, how its cross rays are traced from scratch (both give the
# same bits): beams over the world grid's triangles cost about BEAM_RAY_NS per ray; the sweep
# SWEEP_BIN_NS per (node, occluding triangle) for its 2D grids plus SWEEP_RAY_NS per ray.
# Thread-nanoseconds, measured on the 2-core development VM over the cross rays of the shipped
# scenes and bench/incremental.py's (beams 21-280 a ray, most 60-250); only their ratios matter.
# Beams through the surface-area-heuristic tree (seventh session) take 0.61-0.63 of the time they
# took through the implicit one (a whole bunny by beams, its moved patch's rays): 150 -> 100.
BEAM_RAY_NS, SWEEP_BIN_NS, SWEEP_RAY_NS = 100.0, 22.0, 35.0


def rows_differ(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rows of two (n, 3) arrays that differ in a column (a NaN differs from itself). Column by
    column: numpy's axis-1 reduction of an (n, 3) array took 9x as long (the bunny 1.0 -> 0.1 ms)."""
    ne = a != b
    return ne[:, 0] | ne[:, 1] | ne[:, 2]


def _popcount(bits: np.ndarray) -> int:
    return int(np.unpackbits(np.ascontiguousarray(bits).view(np.uint8)).sum())


def _count(total: dict, per_object: dict, key: str, n: int) -> None:
    total[key] += n
    per_object[key] += n


def _add(total: dict, s: dict, kind: str, per_object: dict | None = None) -> None:
    for d in (total, per_object) if per_object is not None else (total,):
        d[f"rays_traced_{kind}"] += s["rays_traced"]
        d["rays_skipped_hemisphere"] += s["rays_skipped_hemisphere"]
        d["rays_skipped_self_occluded"] += s["rays_skipped_mask"]
        d["rays_skipped_clean"] += s["rays_skipped_clean"]
        # of the rays traced: those of receivers that stayed that the moved triangles alone settle
        # (open before and not blocked by them, blocked by them, or, on the host, blocked before
        # by what did not move: cuda_ext/cpu/trace_cpu.h, retrace_host)
        d["rays_traced_moved_only"] += s.get("rays_moved_only", 0)


@dataclass
class ObjectState:
    local_pos: np.ndarray  # (V, 3) float32, relative to the object's local centre
    local_nrm: np.ndarray  # (V, 3) float64
    world_pos: np.ndarray | None  # (V, 3) float32, relative to the scene centre; None alone in a scene
    world_nrm: np.ndarray  # (V, 3) float64
    rotation: np.ndarray  # (3, 3) R_o
    self_bits: np.ndarray  # (V, W) uint32
    cross_bits: np.ndarray  # (V, W) uint32: parts[0] & parts[1]
    # the rays between objects against each group apart (GROUPS): the still objects', then the
    # animated objects' (traced where the first part leaves them open); all ones for an empty group
    cross_parts: list = field(default_factory=list)


@dataclass
class StepReport:
    t: float
    counters: dict
    seconds: float
    by_object: list = field(default_factory=list)  # the same counters for each object's receivers
    changed_words: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # flat indices into bits()
    # the processor time of the thread that ran it (its Python and its share of the core's parallel
    # work): `seconds` less the time it waited, for the GIL behind a renderer on the same process
    # (llvmpipe draws inside calls that hold it: a viewer's step of ~6 ms showed ~86 ms of wall)
    seconds_thread: float = 0.0

    @property
    def rays_traced(self) -> int:
        return int(self.counters["rays_traced_self"] + self.counters["rays_traced_cross"])


class DynamicScene:
    """Bits of a scene at a time t, computed in full (`bake_full`) or stepped (`step`)."""

    def __init__(self, scene, points=None, weights=None, max_distance: float | None = None,
                 threads: int = 0, backend: str = "cpu", cross: str = "auto"):
        """cross: how rays between objects are traced from scratch on the host: "auto" (the cost
        model), "grid" (the world grid's triangles, by beams) or "sweep"; the bits are the same."""
        from . import _core

        if cross not in ("auto", "grid", "sweep"):
            raise ValueError(f"cross must be 'auto', 'grid' or 'sweep' (got {cross!r})")
        self.cross = cross

        if backend not in ("cpu", "cuda", "auto"):
            raise ValueError(f"dynamic scenes run on the 'cpu' or 'cuda' backend (asked for {backend!r})")
        if backend != "cpu":
            from .backend_info import status, worth_choosing

            info = status("cuda")
            if backend == "auto":
                backend = "cuda" if worth_choosing(info) else "cpu"
            elif not info["available"]:
                raise RuntimeError(f"backend 'cuda' cannot run here: {info['reason']}")
        # Both backends share the host's hash grid and its in-place update; `cuda` traces and
        # retraces on the device over a mirror of it (cuda_ext/cuda/retrace_cuda.cu).
        self.backend = backend
        self._core = _core
        self.scene = scene
        if points is None:
            points, weights = scene.points()
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.weights = (np.full(len(self.points), 1.0 / len(self.points)) if weights is None
                        else np.asarray(weights, dtype=np.float64))
        md = scene.ao_max_distance if max_distance is None else max_distance
        self.max_distance = math.inf if md is None else float(md)
        self.threads = int(threads)
        self.W = words_per_vertex(len(self.points))
        self.objects = list(scene.objects)
        if not self.objects:
            raise ValueError(f"scene {scene.name!r} has no objects")
        # fixed centres (from t = 0): the float32 inputs of a state do not depend on its history
        self.local_centres = [0.5 * (o.rest_vertices.min(0) + o.rest_vertices.max(0)) for o in self.objects]
        wv = np.concatenate([o.world_vertices(0.0) for o in self.objects])
        self.scene_centre = 0.5 * (wv.min(0) + wv.max(0))
        # and fixed power-of-two unit scales (exact; keep float32 products clear of under/overflow)
        self.local_exp = [unit_exponent(o.rest_vertices, c) for o, c in zip(self.objects, self.local_centres)]
        self.world_exp = unit_exponent(wv, self.scene_centre)
        self.offsets = np.cumsum([0] + [o.n_vertices for o in self.objects])
        # receivers run in Z-order of their rest positions, and the grids store triangles in the
        # Z-order of their first corners: locality only, the bits do not depend on either
        self.orders = [np.ascontiguousarray(morton_order(o.rest_vertices), dtype=np.int64) for o in self.objects]
        self.local_faces = [faces_in_z_order(o.rest_vertices, o.faces) for o in self.objects]
        self._faces_world = np.concatenate([f.astype(np.int64) + b for f, b in
                                            zip(self.local_faces, self.offsets[:-1])]).astype(np.int32)
        self._face_object = np.concatenate([np.full(o.n_faces, i, np.int32) for i, o in enumerate(self.objects)])
        # Two groups of occluders: objects that never move (no animation) and the others. A
        # receiver's rays between objects are traced against each group apart, C = C_still &
        # C_animated, so that a step retraces only the part against what can move, and only the
        # rays the still objects leave open. An object without `is_animated` counts as animated.
        self._group = np.array([1 if getattr(o, "is_animated", True) else 0 for o in self.objects], np.int8)
        self._face_group = self._group[self._face_object]
        self._group_faces = [int(np.count_nonzero(self._face_group == g)) for g in GROUPS]
        self.t: float | None = None
        self.states: list[ObjectState] = []
        self._fronts: list[np.ndarray | None] = [None] * len(self.objects)
        self._self_fronts: list[np.ndarray | None] = [None] * len(self.objects)
        # each object's last inputs, with what they were made from: a state that did not change
        # hands back the same arrays, which the step then recognises without comparing them
        self._input_cache: list[tuple | None] = [None] * len(self.objects)
        self._input_reused = [False] * len(self.objects)  # by the last _inputs of each object
        self.local_grids = []
        self.world_grids: list = [None, None]  # per group: its objects' triangles (None: no triangles)

    # -- where the rays run: the host, or the device over a mirror of the host's grid --------
    def _trace(self, g, pos, nrm, dirs, bits, tmax, scale, exclude, mask, order) -> dict:
        if self.backend == "cuda":  # a retrace in which every receiver moved is a full trace
            return self._core.cuda_retrace(g, pos, nrm, dirs, bits, None, 0, len(pos), tmax, scale, exclude, mask,
                                           order)[0]
        # on the host by beams: receivers in clusters, through the grid's hierarchy of its triangles
        return self._core.trace(g, pos, nrm, dirs, bits, 0, len(pos), tmax, scale, exclude, mask, "beam",
                                self.threads, order)

    def _self_trace(self, i, g, lp, ln, bits) -> dict:
        """An object's self-visibility from scratch. On the host the sweep computes it (the same
        bits as the grid, sooner: cuda_ext/include/sdprt/sweep.h); the grid g is kept for the
        incremental steps that follow."""
        if self.backend == "cuda":
            return self._trace(g, lp, ln, self.points, bits, self._tmax_local(i), offset_scale(lp), None, None,
                               self.orders[i])
        return self._sweep(lp, self.local_faces[i], lp, ln, self.points, self._tmax_local(i), self.orders[i], bits)

    def _sweep(self, vertices, faces, pos, nrm, dirs, tmax, order, bits, mask=None) -> dict:
        """All nodes of one sweep (host): `bits` of the receivers pos, nrm against `faces`."""
        sw = self._core.Sweep(vertices, faces, pos, nrm, dirs, tmax, offset_scale(pos), 0.0, order, self.threads,
                              mask=mask)
        with sweep_running(sw):  # the viewer's close can stop it
            s = sw.run(0, len(dirs), self.threads)
        sw.bits(bits, self.threads)
        return s

    def _others(self, g: int, i: int) -> int:
        """How many triangles of group g are not object i's: its occluders in that group."""
        return self._group_faces[g] - (self.objects[i].n_faces if self._group[i] == g else 0)

    def _cross_by_sweep(self, i: int, g: int, mask: np.ndarray, moved: np.ndarray | None = None) -> bool:
        """Are object i's rays against group g (those of its `moved` receivers; all, when None)
        cheaper traced by a sweep of all its receivers over the group's other triangles than by
        beams over the group's grid? (Host only.)"""
        if self.backend == "cuda" or self.cross == "grid":
            return False
        if self.cross == "sweep":
            return True
        open_rays = _popcount(mask)  # the rays the mask leaves open are the ones traced
        rays = open_rays if moved is None or moved.all() else _popcount(mask[moved])
        return len(self.points) * self._others(g, i) * SWEEP_BIN_NS + open_rays * SWEEP_RAY_NS < rays * BEAM_RAY_NS

    def _cross_sweep(self, i: int, g: int, allpos: np.ndarray, part: np.ndarray, mask: np.ndarray) -> dict:
        """Object i's rays against group g from scratch by the sweep: its receivers, the rays the
        mask leaves open, against the group's other triangles (the grid's exclude, as a choice of
        faces). The same bits as the group grid's trace."""
        st = self.states[i]
        faces = self._faces_world[(self._face_group == g) & (self._face_object != i)]
        return self._sweep(allpos, faces, st.world_pos, st.world_nrm, self.directions(i), self._tmax_world(),
                           self.orders[i], part, mask=mask)

    def _trace_receivers(self, i: int, g: int, part: np.ndarray, mask: np.ndarray, idx: np.ndarray | None) -> dict:
        """Object i's rays against group g's grid from scratch, for its receivers idx (all when
        None), written into their rows of `part`: offsets scaled as for the whole object, in its
        processing order."""
        st = self.states[i]
        if idx is None:
            return self._trace(self.world_grids[g], st.world_pos, st.world_nrm, self.directions(i), part,
                               self._tmax_world(), offset_scale(st.world_pos),
                               np.full(len(st.world_pos), i, np.int32), mask, self.orders[i])
        rank = np.full(len(st.world_pos), -1, np.int64)
        rank[idx] = np.arange(len(idx))
        order = rank[self.orders[i]]
        sub = np.zeros((len(idx), self.W), np.uint32)
        s = self._trace(self.world_grids[g], np.ascontiguousarray(st.world_pos[idx]),
                        np.ascontiguousarray(st.world_nrm[idx]), self.directions(i), sub, self._tmax_world(),
                        offset_scale(st.world_pos), np.full(len(idx), i, np.int32), np.ascontiguousarray(mask[idx]),
                        np.ascontiguousarray(order[order >= 0]))
        part[idx] = sub
        return s

    def _cross_parts(self, i: int, allpos: np.ndarray, counters: dict, per: dict, moved: np.ndarray | None = None,
                     n_moved: int = 0) -> None:
        """Object i's rays between objects, group by group: from scratch (moved None), or a
        step's update, where `moved` marks its receivers that moved (or whose mask changed) and
        n_moved counts the animated group's triangles that moved."""
        st = self.states[i]
        scratch = moved is None
        if scratch:
            st.cross_parts = [None, None]
        mask = st.self_bits
        for g in GROUPS:
            if self._others(g, i) == 0:  # nothing of this group can block its rays
                st.cross_parts[g] = np.full_like(st.self_bits, 0xFFFFFFFF)
                continue
            part = st.cross_parts[g]
            if not scratch and not moved.any() and (g == 0 or n_moved == 0):
                # still receivers and still occluders: this part cannot have changed
                _count(counters, per, "rays_skipped_static", self.objects[i].n_vertices * len(self.points))
            elif (scratch or moved.mean() > REBAKE_FRACTION) and self._cross_by_sweep(i, g, mask, moved):
                # from scratch, or most of its receivers moved (a rigid motion moves them all): the
                # sweep, when that costs less than the group grid's beams
                part = np.zeros_like(st.self_bits)
                _add(counters, self._cross_sweep(i, g, allpos, part, mask), "cross", per)
                counters["cross_sweeps"] += 1
            elif scratch:
                part = np.zeros_like(st.self_bits)
                _add(counters, self._trace_receivers(i, g, part, mask, None), "cross", per)
            elif g == 0:
                # the still group's grid never changes: only the moved receivers' rays, traced anew
                idx = np.flatnonzero(moved)
                _add(counters, self._trace_receivers(i, g, part, mask, idx), "cross", per)
                _count(counters, per, "rays_skipped_static", (len(moved) - len(idx)) * len(self.points))
            else:
                s, _ = self._retrace(self.world_grids[g], st.world_pos, st.world_nrm, self.directions(i), part, moved,
                                     self._tmax_world(), offset_scale(st.world_pos),
                                     np.full(len(st.world_pos), i, np.int32), mask, self.orders[i], self._front(i))
                _add(counters, s, "cross", per)
            st.cross_parts[g] = part
            mask = np.ascontiguousarray(st.self_bits & part)  # the next group traces what this leaves open
        st.cross_bits = st.cross_parts[0] & st.cross_parts[1]

    def _retrace(self, g, pos, nrm, dirs, bits, moved, tmax, scale, exclude, mask, order, front=None):
        m = np.ascontiguousarray(moved, dtype=np.uint8)
        if self.backend == "cuda":
            return self._core.cuda_retrace(g, pos, nrm, dirs, bits, m, 0, len(pos), tmax, scale, exclude, mask, order)
        return self._core.retrace(g, pos, nrm, dirs, bits, m, 0, len(pos), tmax, scale, exclude, mask, self.threads,
                                  order, front)

    def _front(self, i: int) -> np.ndarray | None:
        """Object i's hemisphere words (in_front of each receiver's world normal and each world
        node), kept while the object does not turn (the rows of receivers whose normals turned
        are made anew at each step): what its retrace would compute again."""
        if self.backend == "cuda":
            return None
        if self._fronts[i] is None:
            st = self.states[i]
            self._fronts[i] = self._core.front_words(st.world_nrm, self.directions(i), self.threads)
        return self._fronts[i]

    def _self_front(self, i: int, ln: np.ndarray, moved: np.ndarray) -> np.ndarray | None:
        """Object i's hemisphere words in its own frame (its local normals and the nodes), for
        its self-visibility's retrace: kept between steps, the rows of the receivers that moved
        made anew. A step would otherwise compute every receiver's words again, most of them only
        to count the rays it skips (with the world-frame words kept too, ~5% of a bunny bulge
        step's instructions, BENCHMARKS)."""
        if self.backend == "cuda":
            return None
        if self._self_fronts[i] is None:
            self._self_fronts[i] = self._core.front_words(np.ascontiguousarray(ln), self.points, self.threads)
        else:
            self._renew_front_rows(self._self_fronts[i], ln, moved, self.points)
        return self._self_fronts[i]

    def _renew_front_rows(self, words: np.ndarray, nrm: np.ndarray, rows: np.ndarray, dirs: np.ndarray) -> None:
        """The hemisphere words of the receivers flagged in `rows`, made anew in place from their
        normals `nrm` (all receivers') and the directions."""
        idx = np.flatnonzero(rows)
        if len(idx):
            words[idx] = self._core.front_words(np.ascontiguousarray(nrm[idx]), dirs, self.threads)

    # -- the inputs of a state ---------------------------------------------------------------
    def _inputs(self, i: int, t: float):
        o = self.objects[i]
        lv = o.local_vertices(t)
        ln = o.local_normals(t)
        M = o.transform(t)
        hit = self._input_cache[i]
        if (hit is not None and np.array_equal(M, hit[0]) and np.array_equal(lv, hit[1])
                and np.array_equal(ln, hit[2])):
            self._input_reused[i] = True
            return hit[3]
        self._input_reused[i] = False
        out = self._make_inputs(i, lv, ln, M)
        self._input_cache[i] = (M, lv, ln, out)
        return out

    def _make_inputs(self, i: int, lv, ln, M):
        R = M[:3, :3]
        wn = ln @ R.T
        local_pos = unit_float32(lv, self.local_centres[i], self.local_exp[i])
        # world positions serve only the rays between objects: a scene of one object has none
        world_pos = (unit_float32(lv @ R.T + M[:3, 3], self.scene_centre, self.world_exp) if self._multi
                     else None)
        return local_pos, np.ascontiguousarray(ln), world_pos, np.ascontiguousarray(wn), R

    def _tmax_local(self, i: int) -> float:
        return math.ldexp(self.max_distance, -self.local_exp[i]) if math.isfinite(self.max_distance) else math.inf

    def _tmax_world(self) -> float:
        return math.ldexp(self.max_distance, -self.world_exp) if math.isfinite(self.max_distance) else math.inf

    def directions(self, i: int) -> np.ndarray:
        """World directions of object i's bits: R_o x_k."""
        return np.ascontiguousarray(self.points @ self.states[i].rotation.T)

    @property
    def _multi(self) -> bool:
        return len(self.objects) > 1

    # -- full bake ---------------------------------------------------------------------------
    def bake_full(self, t: float) -> StepReport:
        self.t = None  # until the bake is whole: one cut short is not stepped from
        core = self._core
        t0, c0 = time.perf_counter(), time.thread_time()
        counters = dict.fromkeys(COUNTERS, 0)
        per = [dict.fromkeys(COUNTERS, 0) for _ in self.objects]
        self.states, self.local_grids = [], []
        self._fronts = [None] * len(self.objects)
        self._self_fronts = [None] * len(self.objects)
        for i, o in enumerate(self.objects):
            lp, ln, wp, wn, R = self._inputs(i, t)
            g = core.Grid(lp, self.local_faces[i], None, 0.0, self.threads)
            self.local_grids.append(g)
            S = np.zeros((o.n_vertices, self.W), np.uint32)
            s = self._self_trace(i, g, lp, ln, S)
            _add(counters, s, "self", per[i])
            C = np.full((o.n_vertices, self.W), 0xFFFFFFFF, np.uint32)
            self.states.append(ObjectState(lp, ln, wp, wn, R, S, C))
        if self._multi:
            allpos = np.concatenate([st.world_pos for st in self.states])
            for g in GROUPS:
                sel = self._face_group == g
                self.world_grids[g] = (core.Grid(allpos, np.ascontiguousarray(self._faces_world[sel]),
                                                 np.ascontiguousarray(self._face_object[sel]), 0.0, self.threads)
                                       if sel.any() else None)
            for i in range(len(self.objects)):
                self._cross_parts(i, allpos, counters, per[i])
        self.t = float(t)
        return StepReport(self.t, counters, time.perf_counter() - t0, per, seconds_thread=time.thread_time() - c0)

    # -- incremental step --------------------------------------------------------------------
    def step(self, t: float) -> StepReport:
        """Move the state to time t, recomputing only what can have changed."""
        if self.t is None:
            return self.bake_full(t)
        try:
            return self._step(t)
        except BaseException:  # cut short (cancelled, Ctrl-C): no half-updated state is stepped from
            self.t = None
            raise

    def _step(self, t: float) -> StepReport:
        core = self._core
        t0, c0 = time.perf_counter(), time.thread_time()
        counters = dict.fromkeys(COUNTERS, 0)
        per = [dict.fromkeys(COUNTERS, 0) for _ in self.objects]
        changed: list[np.ndarray] = []
        new = [self._inputs(i, t) for i in range(len(self.objects))]
        counters["inputs_reused"] = sum(self._input_reused)
        before = [(st.self_bits & st.cross_bits) for st in self.states] if self._multi else None
        self_changed = []
        # self-visibility: only deforming objects can change it
        for i, (o, st) in enumerate(zip(self.objects, self.states)):
            lp, ln = new[i][0], new[i][1]
            if lp is st.local_pos and ln is st.local_nrm:  # the cached inputs: nothing changed
                moved = np.zeros(o.n_vertices, bool)
            else:
                moved = rows_differ(lp, st.local_pos) | rows_differ(ln, st.local_nrm)
            if not moved.any():
                self_changed.append(np.zeros(o.n_vertices, bool))
                _count(counters, per[i], "rays_skipped_static", o.n_vertices * len(self.points))
                continue
            if moved.mean() > REBAKE_FRACTION:
                # most receivers moved: a fresh grid and a full trace cost less than an update
                old_bits = st.self_bits
                g = core.Grid(lp, self.local_faces[i], None, 0.0, self.threads)
                self.local_grids[i] = g
                st.self_bits = np.zeros_like(old_bits)
                s = self._self_trace(i, g, lp, ln, st.self_bits)
                self._self_fronts[i] = None  # most receivers' hemispheres turned
                counters["full_rebakes"] += 1
                counters["triangles_moved"] += o.n_faces
                words = np.flatnonzero((st.self_bits != old_bits).ravel())
            else:
                g = self.local_grids[i]
                counters["triangles_moved"] += g.update(lp, self.threads)
                counters["dirty_cells"] += g.dirty_cells
                s, words = self._retrace(g, lp, ln, self.points, st.self_bits, moved, self._tmax_local(i),
                                         offset_scale(lp), None, None, self.orders[i], self._self_front(i, ln, moved))
            _add(counters, s, "self", per[i])
            sc = moved.copy()
            sc[np.asarray(words, np.int64) // self.W] = True
            self_changed.append(sc)
            st.local_pos, st.local_nrm = lp, ln
            if not self._multi:
                changed.append(np.asarray(words, np.int64) + self.offsets[i] * self.W)
        if self._multi:
            allpos = np.concatenate([n[2] for n in new])
            for i, st in enumerate(self.states):
                wp, wn = new[i][2], new[i][3]
                if self._group[i] == 0 and not (wp is st.world_pos and wn is st.world_nrm) and not (
                        np.array_equal(wp, st.world_pos) and np.array_equal(wn, st.world_nrm)):
                    # an object without animation moved after all: its group's grid and every
                    # part traced against it are stale, so the state is baked afresh
                    rep = self.bake_full(t)
                    rep.counters["full_rebakes"] += 1
                    rep.changed_words = self._changed_words(before)
                    rep.counters["words_changed"] = int(len(rep.changed_words))
                    return rep
            g1 = self.world_grids[1]
            n_moved = g1.update(allpos, self.threads) if g1 is not None else 0
            counters["triangles_moved"] += n_moved
            counters["dirty_cells"] += g1.dirty_cells if g1 is not None else 0
            for i, (o, st) in enumerate(zip(self.objects, self.states)):
                _, _, wp, wn, R = new[i]
                rotated = not np.array_equal(R, st.rotation)
                st.rotation = R
                if wp is st.world_pos and wn is st.world_nrm:  # the cached inputs
                    turned = np.zeros(o.n_vertices, bool)
                    moved = self_changed[i] | rotated
                else:
                    turned = rows_differ(wn, st.world_nrm)
                    moved = rows_differ(wp, st.world_pos) | turned | self_changed[i] | rotated
                if rotated:
                    self._fronts[i] = None  # every receiver's hemisphere turned
                elif turned.any() and self._fronts[i] is not None:  # a deforming object: its turned receivers
                    self._renew_front_rows(self._fronts[i], wn, turned, self.directions(i))
                st.world_pos, st.world_nrm = wp, wn
                if not moved.any() and n_moved == 0:
                    _count(counters, per[i], "rays_skipped_static", o.n_vertices * len(self.points))
                    continue
                self._cross_parts(i, allpos, counters, per[i], moved, n_moved)
            changed.append(self._changed_words(before))
        else:
            self.states[0].rotation = new[0][4]
            self.states[0].world_pos, self.states[0].world_nrm = new[0][2], new[0][3]
        cw = np.concatenate(changed) if changed else np.zeros(0, np.int64)
        counters["words_changed"] = int(len(cw))
        self.t = float(t)
        return StepReport(self.t, counters, time.perf_counter() - t0, per, cw, time.thread_time() - c0)

    def _changed_words(self, before: list) -> np.ndarray:
        """Flat indices into bits() of the words that differ from `before` (each object's S & C)."""
        return np.concatenate([np.flatnonzero(((st.self_bits & st.cross_bits) != b).ravel()) + self.offsets[i] * self.W
                               for i, (st, b) in enumerate(zip(self.states, before))])

    # -- results -----------------------------------------------------------------------------
    def bits(self) -> np.ndarray:
        """V = S & C of all objects, concatenated in scene order, (sum V_o, W) uint32."""
        return np.concatenate([st.self_bits & st.cross_bits for st in self.states])

    def faces(self) -> np.ndarray:
        """All objects' faces in scene order, as indices into bits() rows."""
        return np.concatenate([o.faces.astype(np.int64) + b for o, b in
                               zip(self.objects, self.offsets[:-1])]).astype(np.int32)

    def normals_local(self) -> np.ndarray:
        return np.concatenate([st.local_nrm for st in self.states])

    def rotations(self) -> np.ndarray:
        """(n_objects, 3, 3): R_o of each object; bit k of object o is the direction R_o x_k."""
        return np.stack([st.rotation for st in self.states])

    def ao(self, normalized: bool = False) -> np.ndarray:
        return self.ao_both()[1 if normalized else 0]

    def ao_both(self) -> tuple[np.ndarray, np.ndarray]:
        """(ao, ao_normalized) of every vertex in scene order, from one pass over the bits."""
        # n_world . R x_k = n_local . x_k: AO in the local frame with the design itself
        from .visibility import BakeResult

        r = BakeResult(self.bits(), self.points, self.weights, self.normals_local(), "cpu", self.max_distance)
        return r.ao_both()


def run_to_frame(scene, frame: int, incremental: bool, points=None, weights=None, max_distance=None,
                 threads: int = 0, progress=None, backend: str = "cpu"):
    """State at `frame`: a full bake, or a full bake of frame 0 then incremental steps to it."""
    from .progress import progress_bar

    if frame < 0:
        raise ValueError(f"--frame must be >= 0, got {frame}")
    if frame >= scene.n_frames:
        raise ValueError(f"--frame {frame} is past the scene's last frame ({scene.n_frames - 1})")
    dyn = DynamicScene(scene, points, weights, max_distance, threads, backend=backend)
    steps: list[StepReport] = []
    if not incremental:
        first = dyn.bake_full(scene.frame_time(frame))
        return dyn, first, steps
    first = dyn.bake_full(scene.frame_time(0))
    with progress_bar("stepping", frame, enabled=progress is not False) as update:
        for f in range(1, frame + 1):
            steps.append(dyn.step(scene.frame_time(f)))
            update(f)
    return dyn, first, steps


def bake_scene_cli(args) -> int:
    """`sdprt bake SCENE [--frame F [--incremental]]`."""
    import json
    from pathlib import Path

    from .bake_cli import write_npz_atomic
    from .scene import load_scene

    t_start = time.perf_counter()
    scene = load_scene(args.input)
    if args.backend not in ("cpu", "sweep", "cuda", "auto"):
        raise ValueError(f"scene bakes run on the host (cpu, sweep) or on cuda; --backend {args.backend} is for mesh files")
    if args.points is not None:
        from . import designs

        points, weights = designs.from_file(args.points)
    elif args.t is not None:
        points, weights = scene.points(t=args.t)
    else:
        points, weights = scene.points()
    frame = 0 if args.frame is None else int(args.frame)
    md = None if math.isinf(args.max_distance) else args.max_distance
    dyn, first, steps = run_to_frame(scene, frame, args.incremental, points, weights, md, args.threads,
                                     progress=False if args.no_progress else None,
                                     backend="cpu" if args.backend == "sweep" else args.backend)
    bits = dyn.bits()
    ao, aon = dyn.ao_both()
    extra, est = {}, None
    if args.error_estimate:
        from . import designs, error_estimate

        R = error_estimate.rotation()
        t0 = time.perf_counter()
        other, other_first, _ = run_to_frame(scene, frame, False, designs.rotate(points, R), weights, md, args.threads,
                                             progress=False if args.no_progress else None, backend=dyn.backend)
        ao_r, aon_r = other.ao_both()
        oc = other_first.counters
        est = error_estimate.from_pair(ao, aon, ao_r, aon_r, R, oc["rays_traced_self"] + oc["rays_traced_cross"],
                                       time.perf_counter() - t0)
        extra["ao_normalized_error"] = est.per_vertex.astype(np.float32)
    out = args.out or Path(f"{scene.name}.frame{frame:04d}.bake.npz")
    names = np.array([o.name for o in dyn.objects])
    write_npz_atomic(out, bits=bits, ao=ao.astype(np.float32), ao_normalized=aon.astype(np.float32),
                     directions=dyn.points, weights=dyn.weights, rotations=dyn.rotations(),
                     object_offsets=dyn.offsets, object_names=names,
                     vertices=np.concatenate([o.world_vertices(scene.frame_time(frame)) for o in dyn.objects]),
                     normals=np.concatenate([st.world_nrm for st in dyn.states]), faces=dyn.faces(), **extra)
    c = first.counters
    info = {
        "input": str(args.input), "scene": scene.name, "out": str(out), "frame": frame,
        "incremental": bool(args.incremental), "vertices": int(dyn.offsets[-1]), "faces": int(sum(o.n_faces for o in dyn.objects)),
        "objects": len(dyn.objects), "directions": len(dyn.points), "backend": dyn.backend,
        "rays_traced": int(c["rays_traced_self"] + c["rays_traced_cross"]),
        "rays_traced_self": int(c["rays_traced_self"]), "rays_traced_cross": int(c["rays_traced_cross"]),
        "rays_skipped_hemisphere": int(c["rays_skipped_hemisphere"]),
        "rays_skipped_self_occluded": int(c["rays_skipped_self_occluded"]),
        "seconds_build": 0.0, "seconds_trace": first.seconds, "seconds_total": time.perf_counter() - t_start,
        "mrays_per_s": (c["rays_traced_self"] + c["rays_traced_cross"]) / first.seconds / 1e6 if first.seconds else None,
    }
    if args.incremental:
        info["rays_traced_incremental"] = int(sum(s.rays_traced for s in steps))
        info["seconds_incremental"] = float(sum(s.seconds for s in steps))
        info["rays_traced_per_step_max"] = int(max((s.rays_traced for s in steps), default=0))
        info["rays_skipped_clean_incremental"] = int(sum(s.counters["rays_skipped_clean"] for s in steps))
        info["words_changed_incremental"] = int(sum(s.counters["words_changed"] for s in steps))
    if est is not None:
        info.update(est.info())
    print(json.dumps(info))
    return 0
