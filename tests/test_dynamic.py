"""Dynamic scenes: incremental equals full, and every skip rule is counted (issue 7)."""

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from conftest import random_rotation
from sdprt import designs
from sdprt.dynamic import DynamicScene
from sdprt.scene import load_scene


class Scripted:
    """A scene whose objects follow arbitrary per-time states given as tables."""

    def __init__(self, objects, max_distance=None):
        self.name = "scripted"
        self.objects = objects
        self.ao_max_distance = max_distance
        self.n_frames = 10 ** 6

    def frame_time(self, i):
        return float(i)


class ScriptedObject:
    def __init__(self, name, mesh, motion):
        self.name = name
        self.faces = np.asarray(mesh.faces, np.int32)
        self.rest_vertices = np.asarray(mesh.vertices, float)
        self.n_vertices, self.n_faces = len(self.rest_vertices), len(self.faces)
        self.motion = motion  # t -> (local vertices, 4x4)

    def local_vertices(self, t):
        return self.motion(t)[0]

    def local_normals(self, t):
        from sdprt.mesh import area_weighted_normals

        return area_weighted_normals(self.local_vertices(t), self.faces)

    def transform(self, t):
        return self.motion(t)[1]

    def world_vertices(self, t):
        v, M = self.motion(t)
        return v @ M[:3, :3].T + M[:3, 3]


def random_motion(mesh, seed, rigid_prob=0.5, deform_prob=0.5, static=False):
    table = {}
    base = np.asarray(mesh.vertices, float)

    def motion(t):
        t = int(t)
        if static or t == 0:
            return base.copy(), np.eye(4)
        if t not in table:
            r = np.random.default_rng(seed * 1000 + t)
            M = np.eye(4)
            if r.random() < rigid_prob:
                M[:3, :3] = random_rotation(r) if r.random() < 0.5 else np.eye(3)
                M[:3, 3] = r.uniform(-0.8, 0.8, 3)
            v = base.copy()
            if r.random() < deform_prob:
                # move a random patch of vertices
                c = v[r.integers(len(v))]
                near = np.linalg.norm(v - c, axis=1) < r.uniform(0.2, 0.6)
                v[near] += r.normal(scale=0.05, size=3)
            table[t] = (v, M)
        return table[t]

    return motion


def make_scene(seed, n_objects=3, max_distance=None, still_objects=()):
    """Random objects, o0 never moving; those in still_objects never move and say so
    (is_animated False: they occlude as the still group)."""
    rng = np.random.default_rng(seed)
    meshes = [trimesh.creation.box((3, 0.1, 3)), trimesh.creation.icosphere(2, radius=0.4),
              trimesh.creation.torus(0.5, 0.15, major_sections=16, minor_sections=8)]
    objs = []
    for i in range(n_objects):
        m = meshes[i % len(meshes)].copy()
        m.apply_translation(rng.uniform(-0.5, 0.5, 3) * [1, 0, 1] + [0, 0.5 * i, 0])
        objs.append(ScriptedObject(f"o{i}", m, random_motion(m, seed * 10 + i, static=(i == 0 or i in still_objects))))
        if i in still_objects:
            objs[-1].is_animated = False
    return Scripted(objs, max_distance)


def steps_equal_full(scene, x, w, times, **kw):
    """Bake time 0, then step through `times`; each state must equal a full bake of it and report
    as many changed words as it lists. Yields (t, report, stepped scene, full bake)."""
    inc = DynamicScene(scene, x, w, **kw)
    inc.bake_full(0)
    for t in times:
        rep = inc.step(t)
        full = DynamicScene(scene, x, w)
        full.bake_full(t)
        assert np.array_equal(inc.bits(), full.bits()), f"step {t}"
        assert rep.counters["words_changed"] == len(rep.changed_words)
        yield t, rep, inc, full


@pytest.mark.parametrize("seed", range(6))
def test_incremental_equals_full_under_random_motion(seed):
    x, w = designs.load(7)
    scene = make_scene(seed, max_distance=None if seed % 2 else 1.5)
    for _ in steps_equal_full(scene, x, w, range(1, 6)):
        pass


@pytest.mark.parametrize("seed", range(6))
def test_incremental_equals_full_with_still_occluders(seed):
    # objects that say they never move occlude as a group of their own: each receiver's rays
    # between objects are the product of a part against them and a part against the animated
    # ones; under random motion every step still equals a full bake, the still objects' own parts
    # are never retraced, and each part equals the group's trace from scratch
    x, w = designs.load(7)
    still_objects = (0, 3) if seed % 2 else (0,)
    scene = make_scene(seed, n_objects=4, max_distance=None if seed % 3 else 1.5, still_objects=still_objects)
    for t, rep, inc, full in steps_equal_full(scene, x, w, range(1, 5), cross="grid" if seed % 2 else "auto"):
        for i in still_objects:
            assert rep.by_object[i]["rays_traced_self"] == 0
            assert rep.by_object[i]["rays_skipped_static"] >= scene.objects[i].n_vertices * len(x)
        for i, (a, b) in enumerate(zip(inc.states, full.states)):
            for g in (0, 1):
                # a part is free where the parts before it block the ray (masked: 0 from scratch)
                free = a.self_bits & (a.cross_parts[0] if g else ~np.uint32(0))
                assert np.array_equal(a.cross_parts[g] & free, b.cross_parts[g] & free), (seed, t, i, g)


def test_an_object_that_said_it_was_still_and_moved_gets_a_full_bake():
    x, w = designs.load(5)
    ball = trimesh.creation.icosphere(2, radius=0.3)
    sheet = trimesh.creation.box((2, 0.05, 2))
    liar = translated("ball", ball, lambda t: [0.0, 0.5 + 0.1 * t, 0.0])
    liar.is_animated = False
    sheet_obj = still("sheet", sheet)
    sheet_obj.is_animated = False
    scene = Scripted([sheet_obj, liar])
    d = DynamicScene(scene, x, w)
    d.bake_full(0)
    b0 = d.bits()
    rep = d.step(1)
    assert rep.counters["full_rebakes"] == 1
    # what changed is reported as for any step (the viewer uploads just those words)
    assert np.array_equal(np.sort(rep.changed_words), np.flatnonzero((b0 != d.bits()).ravel()))
    assert rep.counters["words_changed"] == len(rep.changed_words) > 0
    full = DynamicScene(scene, x, w)
    full.bake_full(1)
    assert np.array_equal(d.bits(), full.bits())
    assert d.step(1).counters["full_rebakes"] == 0  # nothing moved since


@pytest.mark.parametrize("seed", range(4))
def test_cross_rays_by_sweep_or_grid_give_the_same_bits(seed):
    # the cost model picks the sweep or the grid for an object's cross rays from scratch; force
    # each, and both the full bakes and the incremental steps agree bit for bit
    x, w = designs.load(7)
    scene = make_scene(seed + 20, max_distance=None if seed % 2 else 1.5)
    runs = {}
    for way in ("sweep", "grid"):
        inc = DynamicScene(scene, x, w, cross=way)
        first = inc.bake_full(0)
        sweeps = first.counters["cross_sweeps"]
        bits = [inc.bits()]
        for t in range(1, 5):
            rep = inc.step(t)
            sweeps += rep.counters["cross_sweeps"]
            bits.append(inc.bits())
            full = DynamicScene(scene, x, w)
            full.bake_full(t)
            assert np.array_equal(bits[-1], full.bits()), f"{way}: seed {seed} step {t}"
            assert rep.counters["words_changed"] == len(rep.changed_words)
        runs[way] = (bits, sweeps, first.counters)
    # every object from scratch at frame 0, and a moved one in some step
    assert runs["grid"][1] == 0 and runs["sweep"][1] > len(scene.objects)
    for a, b in zip(runs["sweep"][0], runs["grid"][0]):
        assert np.array_equal(a, b)
    # the same rays, counted the same way
    for k in ("rays_traced_cross", "rays_skipped_hemisphere", "rays_skipped_self_occluded"):
        assert runs["sweep"][2][k] == runs["grid"][2][k], k
    with pytest.raises(ValueError, match="cross must be"):
        DynamicScene(scene, x, w, cross="bvh")


def test_incremental_equals_full_on_shipped_animated_scenes():
    x, w = designs.load(5)
    for name in ("default", "cornell", "spin", "flag", "bend"):
        scene = load_scene(name)
        assert any(o.is_animated for o in scene.objects)
        inc = DynamicScene(scene, x, w)
        inc.bake_full(scene.frame_time(0))
        before = inc.bits()
        total = 0
        for f in (1, 2, 3):
            rep = inc.step(scene.frame_time(f))
            total += rep.rays_traced
            prev = before
            before = inc.bits()
            changed = np.flatnonzero((prev != before).ravel())
            assert set(changed.tolist()) <= set(rep.changed_words.tolist()), name
        full = DynamicScene(scene, x, w)
        rf = full.bake_full(scene.frame_time(3))
        assert np.array_equal(inc.bits(), full.bits()), name
        assert total / 3 < rf.rays_traced, name  # a step costs less than a rebake


def test_rows_differ_marks_a_row_that_differs_in_any_column():
    from sdprt.dynamic import rows_differ

    rng = np.random.default_rng(3)
    a = rng.normal(size=(500, 3)).astype(np.float32)
    b = a.copy()
    changed = rng.choice(500, 40, replace=False)
    b[changed, rng.integers(0, 3, 40)] += 1.0
    b[7, 2] = np.nan  # a NaN differs from itself
    expect = np.zeros(500, bool)
    expect[changed] = True
    expect[7] = True
    assert np.array_equal(rows_differ(a, b), expect)
    assert not rows_differ(a, a.copy()).any()


def test_changed_words_are_exactly_the_changes():
    x, w = designs.load(9)
    scene = load_scene("default")
    d = DynamicScene(scene, x, w)
    d.bake_full(0.0)
    b0 = d.bits()
    rep = d.step(scene.frame_time(1))
    b1 = d.bits()
    assert np.array_equal(np.sort(rep.changed_words), np.flatnonzero((b0 != b1).ravel()))
    assert 0 < len(rep.changed_words) < b1.size


def test_static_scene_traces_nothing_per_frame():
    x, w = designs.load(9)
    scene = load_scene("buddha")
    assert not any(o.is_animated for o in scene.objects)
    d = DynamicScene(scene, x, w)
    first = d.bake_full(0.0)
    assert first.rays_traced > 0
    for f in (1, 2, 5):
        rep = d.step(scene.frame_time(f))
        assert rep.rays_traced == 0
        assert rep.counters["triangles_moved"] == 0 and rep.counters["dirty_cells"] == 0
        assert rep.counters["rays_skipped_static"] > 0


def test_still_objects_inputs_are_reused_and_moved_ones_are_not():
    # a still object's inputs (positions and normals in both frames) are made once: the step
    # recognises them without comparing them, and counts it; an object that moves, or an object
    # that comes back to a state it had, gets inputs made from its state
    x, w = designs.load(5)
    mesh = trimesh.creation.icosphere(subdivisions=2)
    box = trimesh.creation.box(extents=(4, 4, 0.2))
    shift = np.eye(4)
    shift[:3, 3] = (0.0, 0.0, 1.5)
    still = ScriptedObject("floor", box, lambda t: (np.asarray(box.vertices, float), np.eye(4)))
    moving = ScriptedObject("ball", mesh, lambda t: (np.asarray(mesh.vertices, float), shift if int(t) % 2 else np.eye(4)))
    scene = Scripted([still, moving])
    d = DynamicScene(scene, x, w)
    d.bake_full(0.0)
    for t in (1, 2, 3):
        rep = d.step(float(t))
        assert rep.counters["inputs_reused"] == 1  # the floor; the ball's transform changed
        assert rep.by_object[0]["rays_traced_cross"] > 0  # the floor's rays toward the ball, asked again
        full = DynamicScene(scene, x, w)
        full.bake_full(float(t))
        assert np.array_equal(d.bits(), full.bits())
    rep = d.step(3.0)  # the same time again: nothing changed anywhere
    assert rep.counters["inputs_reused"] == 2 and rep.rays_traced == 0


def test_rotating_the_light_traces_nothing():
    # the environment's rotation is not an input of the visibility state at all: stepping a
    # scene whose objects stand still while its light turns changes no bit and traces no ray
    x, w = designs.load(9)
    import dataclasses

    scene = load_scene("buddha")
    scene.environment = dataclasses.replace(scene.environment, rotation_speed=90.0)
    d = DynamicScene(scene, x, w)
    d.bake_full(0.0)
    b = d.bits()
    rep = d.step(2.0)
    assert rep.rays_traced == 0 and np.array_equal(b, d.bits())


def still(name, mesh):
    v = np.asarray(mesh.vertices, float)
    return ScriptedObject(name, mesh, lambda t: (v, np.eye(4)))


def translated(name, mesh, where):
    """An object moved rigidly to where(t), a 3-vector."""
    v = np.asarray(mesh.vertices, float)

    def motion(t):
        M = np.eye(4)
        M[:3, 3] = where(t)
        return v, M

    return ScriptedObject(name, mesh, motion)


def test_object_moving_where_no_rays_reach_costs_no_cross_rays():
    x, w = designs.load(9)
    box = trimesh.creation.box((2, 0.05, 2))
    top = box.submesh([np.flatnonzero(box.face_normals[:, 1] > 0.9)], append=True)  # faces up only
    blob = trimesh.creation.icosphere(2, radius=0.2)
    # the blob moves about under the sheet, where its upward rays never go
    d = DynamicScene(Scripted([still("sheet", top),
                               translated("blob", blob, lambda t: [0.3 * np.sin(t), -1.0 - 0.2 * np.cos(t), 0.0])]),
                     x, w)
    d.bake_full(0)
    rep = d.step(1)
    sheet, moving = rep.by_object
    assert moving["rays_traced_cross"] > 0                      # the blob's own receivers moved
    assert sheet["rays_traced_cross"] == 0 and sheet["rays_traced_self"] == 0
    assert sheet["rays_skipped_clean"] > 0 and sheet["rays_skipped_hemisphere"] > 0
    assert rep.counters["dirty_cells"] > 0


def test_open_rays_of_still_receivers_meet_only_the_moved_triangles():
    # a ball slides low over a still sheet: the sheet's rays through the ball's cells are tested
    # against the ball's triangles first, which settle those that were open and those the ball
    # blocks; the others, blocked before, are traced in full (the ball may have left them), and
    # every step still equals a full bake
    x, w = designs.load(9)
    sheet = trimesh.creation.box((3, 0.05, 3)).subdivide().subdivide().subdivide()
    ball = trimesh.creation.icosphere(2, radius=0.25)
    scene = Scripted([still("sheet", sheet), translated("ball", ball, lambda t: [-0.9 + 0.35 * t, 0.4, 0.1 * t])])
    d = DynamicScene(scene, x, w, cross="grid")
    d.bake_full(0)
    for t in range(1, 5):
        rep = d.step(t)
        s = rep.by_object[0]
        assert 0 < s["rays_traced_moved_only"] < s["rays_traced_cross"], (t, s)
        assert rep.by_object[1]["rays_traced_moved_only"] == 0  # the ball's receivers all moved
        full = DynamicScene(scene, x, w)
        full.bake_full(t)
        assert np.array_equal(d.bits(), full.bits()), f"step {t}"


def roof_scene(declared_still: bool):
    """A ball passing under a still roof, over a still sheet; with declared_still the roof and the
    sheet say they never move. Returns the scene's objects and the three meshes."""
    sheet = trimesh.creation.box((3, 0.05, 3)).subdivide().subdivide().subdivide()
    roof = trimesh.creation.box((1.2, 0.05, 1.2)).apply_translation((0, 1.2, 0))
    ball = trimesh.creation.icosphere(2, radius=0.25)
    objs = [still("sheet", sheet), still("roof", roof), translated("ball", ball, lambda t: [-0.3 + 0.3 * t, 0.5, 0.0])]
    if declared_still:
        for o in objs[:2]:
            o.is_animated = False
    return objs, sheet, roof, ball


def blocked_by(d, i, faces, pos, mask):
    """(V, N) bool: the rays of object i of DynamicScene d, in front and open in `mask`, that the
    triangles `faces` at world positions `pos` block (the scene's own floats and offsets)."""
    from sdprt import _core
    from sdprt import visibility as V

    st = d.states[i]
    g = _core.Grid(pos, np.asarray(faces, np.int32), None, 0.0, 1)
    b = np.zeros_like(st.self_bits)
    _core.trace(g, st.world_pos, st.world_nrm, d.directions(i), b, 0, len(b), d._tmax_world(),
                V.offset_scale(st.world_pos), None, mask, "grid", 1, None)
    front = (st.world_nrm @ d.directions(i).T) > 0
    n = len(d.points)
    return V.unpack_bits(mask, n) & front & ~V.unpack_bits(b, n)


@pytest.mark.parametrize("declared_still", [False, True])
def test_still_receivers_trace_in_full_only_what_the_moved_object_blocked_before_and_not_now(declared_still):
    # a ball passes under a still roof, over a still sheet: a ray of the sheet the roof blocks is
    # blocked whatever the ball does, so it is traced in full only where the ball blocked it
    # before the step and does not block it after. The count of full traces is exactly that set,
    # computed here from the ball alone, before and after. When the roof and the sheet say they
    # never move, the roof's blocked rays are settled once, in the full bake (the still group's
    # part), and each step asks the ball only of the rays the roof leaves open: the set shrinks to
    # those
    from sdprt import visibility as V

    x, w = designs.load(9)
    objs, sheet, roof, ball = roof_scene(declared_still)
    d = DynamicScene(Scripted(objs), x, w, cross="grid")
    d.bake_full(0)
    sh = d.states[0]
    roof_open = ~blocked_by(d, 0, roof.faces, d.states[1].world_pos, sh.self_bits)
    if declared_still:
        closed = ~V.unpack_bits(sh.self_bits, len(x))
        assert np.array_equal(V.unpack_bits(sh.cross_parts[0], len(x)) | closed, roof_open | closed)
    for t in range(1, 4):
        before = blocked_by(d, 0, ball.faces, d.states[2].world_pos.copy(), sh.self_bits)
        if declared_still:
            before &= roof_open
        rep = d.step(t)
        after = blocked_by(d, 0, ball.faces, d.states[2].world_pos, sh.self_bits)
        s = rep.by_object[0]
        expected = int((before & ~after).sum())
        assert expected > 0
        assert s["rays_traced_cross"] - s["rays_traced_moved_only"] == expected, (t, s, expected)
        if declared_still:
            # the roof's rays toward the ball all end on the still sheet below: none is asked
            assert rep.by_object[1]["rays_traced_cross"] == 0
        full = DynamicScene(Scripted(objs), x, w)
        full.bake_full(t)
        assert np.array_equal(d.bits(), full.bits()), f"step {t}"


@pytest.mark.parametrize("seed", range(3))
def test_dirty_sphere_holds_what_moved_and_no_more_than_its_box(seed):
    # the sphere the retrace filters by (a Ritter sphere of the dirty cells, or their box's when
    # smaller) holds every corner of every moved triangle, where it was and where it is
    from sdprt import _core

    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(3)
    v0 = np.asarray(m.vertices, np.float32)
    f = np.asarray(m.faces, np.int32)
    g = _core.Grid(v0, f, None, 0.0, 1)
    assert g.dirty_sphere[3] < 0                       # nothing moved yet
    v1 = v0.copy()
    patch = np.linalg.norm(v0 - v0[rng.integers(len(v0))], axis=1) < 0.5
    v1[patch] += rng.normal(scale=0.1, size=3).astype(np.float32)
    g.update(v1, 1)
    c, r = np.array(g.dirty_sphere[:3]), g.dirty_sphere[3]
    moved = np.any(patch[f], axis=1)
    for v in (v0, v1):
        assert np.linalg.norm(v[f[moved]].reshape(-1, 3) - c, axis=1).max() <= r
    lo, hi = np.minimum(v0[patch].min(0), v1[patch].min(0)), np.maximum(v0[patch].max(0), v1[patch].max(0))
    # no larger than the sphere of the dirty cells' box (at most a cell and its padding past
    # what moved, on every side)
    assert r <= 0.5 * np.linalg.norm(hi - lo + 2.1 * g.cell_size)
    g.update(v1, 1)                                     # nothing moved: no sphere
    assert g.dirty_sphere[3] < 0


def test_grid_updates_of_the_same_triangles_bin_as_the_first_time():
    # the update reuses its last binning of the triangles it moved when the same ones move again
    # (an animation). Back and forth between two states, through a third that moves another set,
    # the grid holds the same entries in the same state every time, and its bits equal a fresh
    # trace's: nothing is left behind in a cell a triangle left, nothing lost from one it entered
    from sdprt import _core
    from sdprt import visibility as V

    from conftest import ball_over_slab

    a, f, n, ball = ball_over_slab(2.0, 1.3)
    b = a.copy()
    b[ball] += np.float32([0.21, 0.13, -0.17])
    c = a.copy()
    c[ball & (a[:, 0] > 0)] += np.float32([0.0, 0.3, 0.0])
    g = _core.Grid(a, f, None, 0.0, 1)
    entries = {}
    x, _ = designs.load(9)
    W = V.words_per_vertex(len(x))
    for step, (name, v) in enumerate([("b", b), ("a", a), ("b", b), ("a", a), ("c", c), ("a", a), ("b", b),
                                      ("a", a), ("b", b)]):
        g.update(v, 1 + step % 2)
        entries.setdefault(name, g.entries)
        assert g.entries == entries[name], f"step {step} ({name})"
        bits = np.zeros((len(v), W), np.uint32)
        fresh = np.zeros_like(bits)
        _core.trace(g, v, n, x, bits, 0, len(v), np.inf, V.offset_scale(a), None, None, "grid", 1, None)
        _core.trace(_core.Grid(v, f, None, 0.0, 1), v, n, x, fresh, 0, len(v), np.inf, V.offset_scale(a), None,
                    None, "grid", 1, None)
        assert np.array_equal(bits, fresh), f"step {step} ({name})"


@pytest.mark.parametrize("threads", [1, 2])
def test_an_update_moving_most_cells_of_a_fine_grid_keeps_a_fresh_builds_cells(threads):
    # Forty triangles of about a fifth of the box at a cell of 1/200 of it, all moved two cells at
    # every step: they leave and enter tens of thousands of cells, most of them new to the table,
    # so updates grow the table (the fresh cells claim their slots in parallel) and then compact
    # its pool, dropping the cells they emptied. Two still specks at the box's corners fix the
    # grid's origin, so a fresh grid of any state bins on the same cells as the updated one: the
    # same entries and bits, and the dirty cells are the cells of the old and new triangles
    # together. (The table keeps the cells it emptied until it compacts, so occupied_cells only
    # bounds a fresh grid's, and falls when it compacts.)
    from sdprt import _core
    from sdprt import visibility as V

    rng = np.random.default_rng(7)
    k = 40
    centre = rng.uniform(0.3, 0.6, (k, 1, 3))
    movers = (centre + 0.1 * rng.uniform(-1, 1, (k, 3, 3))).reshape(-1, 3)
    specks = np.float32([[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0], [1, 1, 1], [1 - 1e-3, 1, 1], [1, 1 - 1e-3, 1]])

    def soup(*parts):
        v = np.concatenate([specks, *parts]).astype(np.float32)
        return v, np.arange(len(v), dtype=np.int32).reshape(-1, 3)

    cell = 1.0 / 200
    shift = np.float32([0.01, 0.007, 0.008])  # about two cells: most cells entered are new
    v, f = soup(movers)
    g = _core.Grid(v, f, None, cell, threads)
    specks_alone = _core.Grid(*soup(), None, cell, threads).occupied_cells
    x, _ = designs.load(5)
    W = V.words_per_vertex(len(x))
    n = np.tile(np.float64([0.0, 0.0, 1.0]), (len(v), 1))
    occupied = [g.occupied_cells]
    for step in range(1, 7):
        v, _ = soup(movers + step * shift)
        g.update(v, threads)
        occupied.append(g.occupied_cells)
        fresh = _core.Grid(v, f, None, cell, threads)
        assert g.entries == fresh.entries and g.occupied_cells >= fresh.occupied_cells, f"step {step}"
        both = _core.Grid(*soup(movers + (step - 1) * shift, movers + step * shift), None, cell, threads)
        assert g.dirty_cells == both.occupied_cells - specks_alone, f"step {step}"
        bits = np.zeros((len(v), W), np.uint32)
        want = np.zeros_like(bits)
        _core.trace(g, v, n, x, bits, 0, len(v), np.inf, V.offset_scale(v), None, None, "grid", threads, None)
        _core.trace(fresh, v, n, x, want, 0, len(v), np.inf, V.offset_scale(v), None, None, "grid", threads, None)
        assert np.array_equal(bits, want), f"step {step}"
    grew = sum(b > a for a, b in zip(occupied, occupied[1:]))
    compacted = sum(b < a for a, b in zip(occupied, occupied[1:]))
    assert grew and compacted and g._table_rebuilds >= 2, (occupied, g._table_rebuilds)


def _assert_unchanged_and_traces_like_fresh(g, entries, cells, a, f, n, x):
    # a refused update leaves the grid whole: its counts as before, and the bits of a fresh grid
    from sdprt import _core
    from sdprt import visibility as V

    assert not g.broken and g.entries == entries and g.occupied_cells == cells
    bits = np.zeros((len(a), V.words_per_vertex(len(x))), np.uint32)
    fresh = np.zeros_like(bits)
    _core.trace(g, a, n, x, bits, 0, len(a), np.inf, V.offset_scale(a), None, None, "grid", 1, None)
    _core.trace(_core.Grid(a, f, None, 0.0, 1), a, n, x, fresh, 0, len(a), np.inf, V.offset_scale(a), None, None,
                "grid", 1, None)
    assert np.array_equal(bits, fresh)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_grid_update_moving_a_vertex_past_the_cell_keys_is_refused_and_changes_nothing(threads):
    # the cells' keys hold 2^21 cells an axis: a vertex 2^19 cells or more from the grid's origin
    # is refused before the update changes anything, naming the first such vertex (a coordinate
    # that is not finite is refused before, by the binding's check of its input)
    from sdprt import _core

    from conftest import ball_over_slab

    a, f, n, ball = ball_over_slab(2.0, 1.3)
    i, j = (int(k) for k in np.flatnonzero(ball)[[3, 7]])
    x, _ = designs.load(5)
    g = _core.Grid(a, f, None, 0.0, 1)
    entries, cells = g.entries, g.occupied_cells
    far = a.copy()
    far[i, 1] += np.float32(2.0 ** 19) * np.float32(g.cell_size)
    far[j, 2] -= np.float32(2.0 ** 20) * np.float32(g.cell_size)
    with pytest.raises(ValueError, match=f"vertex {i} moved more than 2\\^19 cells"):
        g.update(far, threads)
    far[i] = a[i]
    with pytest.raises(ValueError, match=f"vertex {j} moved more than 2\\^19 cells"):
        g.update(far, threads)
    far[j, 0] = np.inf
    with pytest.raises(ValueError, match=f"non-finite value .* at row {j}"):
        g.update(far, threads)
    _assert_unchanged_and_traces_like_fresh(g, entries, cells, a, f, n, x)


def test_a_grid_update_that_stretches_triangles_over_too_many_cells_is_refused_at_once():
    # two corners of a triangle flung 2^18 cells away along two axes (within the keys' reach)
    # stretch it over 2^35 cells: refused from the triangles' areas before any cell is counted
    # (counting them would take minutes), with the grid as it was
    from sdprt import _core

    from conftest import ball_over_slab

    a, f, n, ball = ball_over_slab(2.0, 1.3)
    x, _ = designs.load(5)
    g = _core.Grid(a, f, None, 0.0, 1)
    entries, cells = g.entries, g.occupied_cells
    far = a.copy()
    i, j, _ = (int(k) for k in f[np.flatnonzero(ball[f].all(axis=1))[3]])  # two corners of one ball triangle
    far[i, 0] += np.float32(2.0 ** 18) * np.float32(g.cell_size)
    far[j, 1] += np.float32(2.0 ** 18) * np.float32(g.cell_size)
    with pytest.raises(ValueError, match=r"more than 2\^32 entries \(at least .* for the moved triangles\); choose a larger cell size"):
        g.update(far, 2)
    _assert_unchanged_and_traces_like_fresh(g, entries, cells, a, f, n, x)


def test_a_grid_update_that_fails_part_way_refuses_every_later_use():
    # An update can still fail after it has begun to change the grid (an allocation: a vector's
    # reallocation, the table's rebuild), which would leave lists that no longer match the
    # triangles' corners, and traces that give wrong bits without a word. The grid refuses every
    # use after that; a dynamic scene whose step failed so bakes afresh at its next step.
    from sdprt import _core
    from sdprt import visibility as V

    from conftest import ball_over_slab

    a, f, n, ball = ball_over_slab(2.0, 1.3)
    b = a.copy()
    b[ball] += np.float32([0.21, 0.13, -0.17])
    x, _ = designs.load(5)
    bits = np.zeros((len(a), V.words_per_vertex(len(x))), np.uint32)
    g = _core.Grid(a, f, None, 0.0, 1)
    assert not g.broken
    g._fail_next_update()
    with pytest.raises(MemoryError):
        g.update(b, 1)
    assert g.broken
    for use in (lambda: g.update(a, 1),
                lambda: _core.trace(g, b, n, x, bits, 0, len(b), np.inf, V.offset_scale(a), None, None, "grid", 1, None),
                lambda: _core.trace(g, b, n, x, bits, 0, len(b), np.inf, V.offset_scale(a), None, None, "beam", 1, None),
                lambda: _core.retrace(g, b, n, x, bits, np.ones(len(b), np.uint8), 0, len(b), np.inf,
                                      V.offset_scale(a), None, None, 1, None, None),
                lambda: _core.retrace_rule(g, b, n, x, bits, None, 0, len(b), np.inf, V.offset_scale(a))):
        with pytest.raises(RuntimeError, match="an update failed part way.*build a new grid"):
            use()
    # a scene's step that failed so: the next one bakes afresh, and equals a full bake
    xs, ws = designs.load(7)
    scene = make_scene(3)
    inc = DynamicScene(scene, xs, ws)
    inc.bake_full(0)
    inc.step(1)
    inc.world_grids[1]._fail_next_update()
    with pytest.raises(MemoryError):
        inc.step(2)
    rep = inc.step(3)
    assert rep.counters["full_rebakes"] == 0 and inc.t == 3
    full = DynamicScene(scene, xs, ws)
    full.bake_full(3)
    assert np.array_equal(inc.bits(), full.bits())


def test_max_distance_limits_what_a_move_touches():
    x, w = designs.load(9)
    ground = trimesh.creation.box((4, 0.05, 4)).subdivide().subdivide().subdivide()
    ball = trimesh.creation.icosphere(2, radius=0.2)

    # 3 above the ground, beyond max_distance 1
    objs = [still("ground", ground), translated("ball", ball, lambda t: [0.2 * t, 3.0, 0.0])]
    near = DynamicScene(Scripted(objs, max_distance=1.0), x, w)
    near.bake_full(0)
    far = DynamicScene(Scripted(objs), x, w)
    far.bake_full(0)
    rn, rf = near.step(1), far.step(1)
    assert rn.by_object[0]["rays_traced_cross"] == 0
    assert rf.by_object[0]["rays_traced_cross"] > 0


def test_rigid_motion_keeps_self_visibility():
    x, w = designs.load(9)
    scene = load_scene("spin")
    d = DynamicScene(scene, x, w)
    d.bake_full(0.0)
    spinning = [i for i, o in enumerate(scene.objects) if o.is_rigid_animated and not o.is_deforming]
    assert spinning
    s0 = [d.states[i].self_bits.copy() for i in spinning]
    rep = d.step(scene.frame_time(5))
    for i, s in zip(spinning, s0):
        assert np.array_equal(d.states[i].self_bits, s)
        assert rep.by_object[i]["rays_traced_self"] == 0
        assert rep.by_object[i]["rays_traced_cross"] > 0
    # the bits ride with the object: its directions are R x_k
    R = d.rotations()[spinning[0]]
    assert np.allclose(d.directions(spinning[0]), x @ R.T)


def test_full_scene_bake_agrees_with_a_direct_world_bake():
    # S & C (self in the local frame, cross in world) against one trace of the joined world mesh
    from sdprt import visibility as V

    x, w = designs.load(9)
    scene = load_scene("default")
    d = DynamicScene(scene, x, w)
    d.bake_full(0.0)
    v, f, n = scene.world_mesh(0.0)
    direct = V.bake(v, f, n, x, w, progress=False)  # identity rotations at t = 0 for this scene
    if not np.allclose(d.rotations(), np.eye(3)):
        pytest.skip("objects are rotated at t = 0")
    diff = np.unpackbits((direct.bits ^ d.bits()).view(np.uint8)).sum()
    assert diff <= 1e-3 * direct.stats["rays_traced"]


def test_bake_command_on_scene_incremental_matches_full(tmp_path):
    def bake(*extra):
        out = tmp_path / ("_".join(extra) or "full") 
        p = subprocess.run([sys.executable, "-m", "sdprt", "bake", "default", "--t", "5", "--frame", "4",
                            "--out", str(out.with_suffix(".npz")), *extra], capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        return json.loads(p.stdout.strip().splitlines()[-1]), np.load(out.with_suffix(".npz"))

    info_i, z_i = bake("--incremental")
    info_f, z_f = bake()
    assert np.array_equal(z_i["bits"], z_f["bits"])
    assert np.array_equal(z_i["ao"], z_f["ao"]) and np.array_equal(z_i["ao_normalized"], z_f["ao_normalized"])
    aon = z_f["ao_normalized"]
    assert aon.min() >= 0.0 and aon.max() == 1.0 and not np.array_equal(aon, z_f["ao"])
    assert info_i["rays_traced_incremental"] / 4 < info_f["rays_traced"]
    assert "seconds_incremental" in info_i
    p = subprocess.run([sys.executable, "-m", "sdprt", "bake", "default", "--frame", "100000"],
                       capture_output=True, text=True)
    assert p.returncode == 1 and "past the scene's last frame" in p.stderr


# -- the cuda backend of dynamic scenes -----------------------------------------------------------

def test_cuda_backend_refused_clearly_without_device():
    import sdprt

    if sdprt.backends()["cuda"]["available"]:
        pytest.skip("a CUDA device is present")
    x, w = designs.load(5)
    with pytest.raises(RuntimeError, match="backend 'cuda' cannot run here"):
        DynamicScene(make_scene(0), x, w, backend="cuda")
    with pytest.raises(ValueError, match="'cpu' or 'cuda'"):
        DynamicScene(make_scene(0), x, w, backend="gl-depth")
    assert DynamicScene(make_scene(0), x, w, backend="auto").backend == "cpu"


@pytest.fixture
def device_rule(monkeypatch):
    """The cuda backend of dynamic scenes with the kernel's rule (include/sdprt/retrace.h) run on
    the host by _core.retrace_rule in its place: everything the device computes but the launch, the
    grid's mirror and the transfers (which tests/test_cuda.py checks on a GPU). Lists, per call,
    whether it was a full trace (moved=None)."""
    from sdprt import _core, backend_info

    calls = []

    def rule(g, pos, nrm, dirs, bits, moved, *rest, **kw):
        calls.append(moved is None)
        return _core.retrace_rule(g, pos, nrm, dirs, bits, moved, *rest, **kw)

    real_status = backend_info.status
    monkeypatch.setattr(_core, "cuda_retrace", rule)
    monkeypatch.setattr(backend_info, "status",
                        lambda n: {"compiled": True, "available": True, "reason": ""} if n == "cuda" else real_status(n))
    return calls


@pytest.mark.parametrize("seed", range(6))
def test_device_rule_steps_equal_full_bakes_under_random_motion(seed, device_rule):
    # the invariant for the cuda backend's rule: random rigid motion and deformation, with none, one
    # or two still occluders, max_distance on and off; every step equals the host's full bake, the
    # changed words are exactly the words that differ, and the rule settles rays by the moved
    # triangles alone and skips rays that meet no dirty cell
    x, w = designs.load(7)
    still_objects = ((), (0,), (0, 3))[seed % 3]
    scene = make_scene(seed, n_objects=4, max_distance=None if seed % 2 else 1.5, still_objects=still_objects)
    totals = dict.fromkeys(("rays_traced_moved_only", "rays_skipped_clean"), 0)
    for t, rep, inc, full in steps_equal_full(scene, x, w, range(1, 6), backend="cuda"):
        assert inc.backend == "cuda"
        for k in totals:
            totals[k] += rep.counters.get(k, 0)
    assert True in device_rule and False in device_rule  # full traces and incremental ones
    assert totals["rays_skipped_clean"] > 0 and totals["rays_traced_moved_only"] > 0, totals


def test_device_rule_agrees_with_the_host_step_for_step(device_rule):
    # the two routes to the same bits, side by side: the host's (beams) and the device's rule (ray by
    # ray through the dirty cells, then the grid); the same bits and changed words at every step,
    # and the same full traces
    x, w = designs.load(7)
    scene = make_scene(3)
    dev = DynamicScene(scene, x, w, backend="cuda")
    cpu = DynamicScene(scene, x, w, backend="cpu")
    a, b = dev.bake_full(0), cpu.bake_full(0)
    assert np.array_equal(dev.bits(), cpu.bits())
    assert a.counters["rays_traced_self"] == b.counters["rays_traced_self"]
    for t in range(1, 5):
        ra, rb = dev.step(t), cpu.step(t)
        assert np.array_equal(dev.bits(), cpu.bits()), t
        assert np.array_equal(np.sort(ra.changed_words), np.sort(rb.changed_words)), t
    assert True in device_rule and False in device_rule


def test_device_rule_counts_what_it_skips():
    # the rule on one grid, by hand: a ball over a floor, the ball moved a little; the floor's
    # receivers are still. Every counted ray is accounted for once; receivers whose dirty sphere is
    # behind them are skipped whole (clean); rays settled by the moved triangles alone are counted as
    # traced too; the result equals a full trace of the new state; a second call with nothing dirty
    # changes nothing and traces nothing
    from conftest import ball_on_floor

    from sdprt import _core
    from sdprt.visibility import offset_scale

    x, _ = designs.load(9)
    W = (len(x) + 31) // 32
    v, f, obj, _, normals, n_floor = ball_on_floor()
    g = _core.Grid(v, f, obj, 0.0, 1)
    pos = np.ascontiguousarray(v[:n_floor])
    nrm = np.ascontiguousarray(normals[:n_floor])
    ex = np.zeros(len(pos), np.int32)
    scale = offset_scale(v)
    bits = np.zeros((len(pos), W), np.uint32)
    s0, _ = _core.retrace_rule(g, pos, nrm, x, bits, None, 0, len(pos), np.inf, scale, ex)
    assert s0["rays_traced"] == int(np.count_nonzero(nrm @ x.T > 0)) and s0["rays_skipped_clean"] == 0
    v2 = v.copy()
    v2[n_floor:] += [0.3, 0.0, 0.0]
    g.update(v2, 1)
    new = bits.copy()
    s1, changed = _core.retrace_rule(g, pos, nrm, x, new, np.zeros(len(pos), np.uint8), 0, len(pos), np.inf, scale, ex)
    ref = np.zeros_like(bits)
    _core.trace(_core.Grid(v2, f, obj, 0.0, 1), pos, nrm, x, ref, 0, len(pos), np.inf, scale, ex)
    assert np.array_equal(new, ref)
    assert np.array_equal(changed, np.flatnonzero((new != bits).ravel()))
    assert s1["words_changed"] == len(changed) > 0
    counted = s1["rays_traced"] + s1["rays_skipped_hemisphere"] + s1["rays_skipped_mask"] + s1["rays_skipped_clean"]
    assert counted == len(pos) * len(x)
    assert 0 < s1["rays_moved_only"] <= s1["rays_traced"] < s0["rays_traced"]
    assert s1["rays_skipped_clean"] > 0
    g.update(v2, 1)  # nothing moved: nothing dirty
    again = new.copy()
    s2, changed2 = _core.retrace_rule(g, pos, nrm, x, again, np.zeros(len(pos), np.uint8), 0, len(pos), np.inf,
                                      scale, ex)
    assert s2["rays_traced"] == 0 and len(changed2) == 0 and np.array_equal(again, new)


@pytest.mark.parametrize("bad, message", [
    (dict(moved=np.zeros(3, np.uint8)), "moved: expected one flag per receiver"),
    (dict(bits=np.zeros((2, 1), np.uint32)), "bits: expected shape"),
    (dict(r1=99), "receiver range out of bounds"),
    (dict(pos="nan"), "non-finite"),
])
def test_device_rule_refuses_bad_input_clearly(bad, message):
    from sdprt import _core

    x, _ = designs.load(5)
    b = trimesh.creation.box()
    v = b.vertices.astype(np.float32)
    a = dict(pos=v, moved=None, bits=np.zeros((len(v), 1), np.uint32), r1=len(v))
    a.update(bad)
    if isinstance(a["pos"], str):
        a["pos"] = np.full_like(v, np.nan)
    g = _core.Grid(v, b.faces.astype(np.int32), None, 0.0, 1)
    with pytest.raises(ValueError, match=message):
        _core.retrace_rule(g, a["pos"], np.ascontiguousarray(b.vertex_normals, dtype=np.float64), x, a["bits"],
                           a["moved"], 0, a["r1"], np.inf, 1.0)


@pytest.mark.parametrize("motion", ["bulge", "rigid"])
def test_benchmark_motions_step_to_the_full_bake(motion):
    # bench/incremental.py's two motions on a small closed mesh: one step equals a full bake; a
    # patch split off and moved rigidly traces no self rays; a bulge retraces at least every ray
    # of its moved receivers (the floor the benchmark reports)
    from sdprt.bench import incremental
    from sdprt.mesh import from_arrays

    ico = trimesh.creation.icosphere(subdivisions=3)
    bumpy = ico.vertices * (1.0 + 0.15 * np.sin(5.0 * ico.vertices[:, :1]))
    mesh = from_arrays(bumpy, ico.faces, name="bumpy")
    rows = incremental.run(mesh, fractions=(0.05, 0.15), t=7, log=lambda *_: None, motion=motion)
    for r in rows:
        assert r["bits_equal"], r
        assert 0 < r["step_rays"] < r["full_rays"]
        if motion == "bulge":
            assert r["step_rays"] >= r["moved_receiver_rays"] > 0
        else:
            assert r["triangles_moved"] == round(r["fraction"] * mesh.n_faces)
    if motion == "rigid":
        scene = incremental.rigid_scene(mesh, 0.05)
        d = DynamicScene(scene, *designs.load(7))
        d.bake_full(0.0)
        rep = d.step(1.0)
        assert rep.counters["rays_traced_self"] == 0 and rep.by_object[0]["rays_traced_cross"] > 0
    with pytest.raises(ValueError, match="motion"):
        incremental.run(mesh, fractions=(0.05,), t=7, log=lambda *_: None, motion="wobble")


def test_cost_model_sweeps_a_big_ball_over_a_small_slab_and_beams_a_small_moon():
    # the cost model in a step: a finely meshed ball moving over a 12-triangle slab (all its
    # receivers moved, almost nothing to bin) has its rays between objects traced by the sweep; the
    # default scene's small moon (a few hundred receivers, the bunny and ground to bin) by beams;
    # cross="grid" never sweeps; all give the same bits
    x, w = designs.load(9)
    objs = [still("slab", trimesh.creation.box((1.0, 0.05, 1.0))),
            translated("ball", trimesh.creation.icosphere(5, radius=0.3), lambda t: [0.1 * t, 0.4, 0.0])]
    d = DynamicScene(Scripted(objs), x, w)
    d.bake_full(0)
    rep = d.step(1)
    assert rep.counters["cross_sweeps"] == 1
    assert rep.by_object[1]["rays_traced_cross"] > 0 and rep.by_object[1]["rays_skipped_clean"] == 0
    g = DynamicScene(Scripted(objs), x, w, cross="grid")
    g.bake_full(0)
    assert g.step(1).counters["cross_sweeps"] == 0
    assert np.array_equal(g.bits(), d.bits())
    default = load_scene("default")
    d = DynamicScene(default, x, w)
    d.bake_full(default.frame_time(0))
    rep = d.step(default.frame_time(1))
    assert rep.counters["cross_sweeps"] == 0 and rep.counters["rays_traced_cross"] > 0


def test_a_cancelled_bake_or_step_leaves_no_state_to_step_from():
    # the viewer's close cancels a scene's bake on its thread (progress.Cancel): the sweep stops,
    # and the scene, cut short, bakes afresh the next time instead of stepping from half a state
    from sdprt.progress import Cancel, cancellable

    x, w = designs.load(7)
    scene = make_scene(3)
    token = Cancel()
    token.cancel()
    d = DynamicScene(scene, x, w)
    with cancellable(token), pytest.raises(RuntimeError, match="cancelled"):
        d.bake_full(0.0)
    assert d.t is None and token.stopped and all(s.entries == 0 for s in token.stopped)
    rep = d.step(0.5)  # no state: a full bake
    assert rep.counters["rays_skipped_clean"] == 0 and d.t == 0.5
    ref = DynamicScene(scene, x, w)
    ref.bake_full(0.5)
    assert np.array_equal(d.bits(), ref.bits())
    # a step cut short (here by a Ctrl-C in its retrace)
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    d._retrace = interrupted
    with pytest.raises(KeyboardInterrupt):
        d.step(1.0)
    assert d.t is None
    del d._retrace
    d.step(1.5)
    ref.bake_full(1.5)
    assert np.array_equal(d.bits(), ref.bits())


def _chessboard(occupied, cap=8):
    # scipy's chessboard distance to the nearest occupied cell, cells outside counting as occupied,
    # capped as the grid caps it (kMaxSkip)
    from scipy import ndimage

    d = ndimage.distance_transform_cdt(np.pad(~occupied, 1, constant_values=False), metric="chessboard")
    return np.minimum(d[1:-1, 1:-1, 1:-1], cap)


@pytest.mark.parametrize("cell", [0.0, 0.02])
def test_the_grids_empty_space_distances_are_scipys_chessboard_transform(cell):
    # the fields that let a ray skip empty space (and a retrace skip all but the dirty cells) must
    # never claim more room than there is; they are also as large as they can be, so they equal an
    # independent transform: after a build, after an update's refresh of a window of the field, and
    # for the dirty cells. Their zeros are the occupied (dirty) cells, each counted once.
    from sdprt import _core

    from conftest import ball_over_slab

    a, f, n, ball = ball_over_slab(2.0, 1.3)
    g = _core.Grid(a, f, None, cell, 2)
    _, field = g._distance_field()
    assert field.size > 0 and (field == 0).sum() == g.occupied_cells
    assert np.array_equal(field, _chessboard(field == 0))
    moved = a.copy()
    moved[ball] += np.float32([0.03, 0.1, -0.02])  # the ball rises (within the field's margin of 8 cells)
    g.update(moved, 2)
    _, field = g._distance_field()
    assert (field == 0).sum() == g.occupied_cells
    assert np.array_equal(field, _chessboard(field == 0))
    _, dirty = g._distance_field(dirty=True)
    assert dirty.size > 0 and (dirty == 0).sum() == g.dirty_cells > 0
    assert np.array_equal(dirty, _chessboard(dirty == 0))
