"""Scene files: the shipped scenes load and evaluate sanely; animation behaves as specified;
bad files fail with messages that name the key or line."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from sdprt.resources import resource_dir
from sdprt.scene import load_scene, loads_scene

SHIPPED = ["default", "buddha", "cornell", "spin", "flag", "bend"]
TIMES = [0.0, 0.37, 1.0, 2.5, 3.9]


@pytest.fixture(scope="module", params=SHIPPED)
def shipped(request):
    return load_scene(request.param)


def test_every_shipped_scene_file_is_listed():
    on_disk = sorted(p.stem for p in resource_dir("scenes").glob("*.toml"))
    assert on_disk == sorted(SHIPPED)


def test_shipped_scene_evaluates(shipped):
    assert shipped.n_frames >= 25  # `bake --frame 24` must exist in every shipped scene
    assert shipped.frame_time(24) == pytest.approx(24 / shipped.fps)
    for obj in shipped.objects:
        V, F = obj.n_vertices, obj.n_faces
        assert obj.faces.dtype == np.int32 and obj.faces.shape == (F, 3)
        assert obj.faces.min() == 0 and obj.faces.max() == V - 1  # every vertex is used
        assert obj.rest_vertices.dtype == np.float64 and obj.rest_vertices.shape == (V, 3)
        for t in TIMES:
            lv, ln, M = obj.local_vertices(t), obj.local_normals(t), obj.transform(t)
            assert lv.shape == (V, 3) and lv.dtype == np.float64 and np.isfinite(lv).all()
            assert ln.shape == (V, 3) and np.isfinite(ln).all()
            assert np.allclose(np.linalg.norm(ln, axis=1), 1.0)
            assert M.shape == (4, 4) and M.dtype == np.float64
            R = M[:3, :3]
            assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
            assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
            assert np.array_equal(M[3], [0.0, 0.0, 0.0, 1.0])
            w = shipped.world_vertices(obj, t)
            assert np.allclose(w, lv @ R.T + M[:3, 3])
            if not obj.is_deforming:
                assert np.array_equal(lv, obj.rest_vertices)


def test_shipped_scene_points(shipped):
    pts, w = shipped.points()
    assert pts.shape[1] == 3 and len(w) == len(pts)
    assert np.allclose(np.linalg.norm(pts, axis=1), 1.0)
    assert w.sum() == pytest.approx(1.0)
    assert len(shipped.points(t=5)[0]) < len(pts)


def test_shipped_scenes_cover_rigid_and_deforming():
    scenes = {n: load_scene(n) for n in SHIPPED}
    assert any(o.is_rigid_animated for o in scenes["spin"].objects)
    assert any(o.is_deforming for o in scenes["flag"].objects)
    assert any(o.is_deforming for o in scenes["bend"].objects)
    assert scenes["cornell"].object("short_box").is_rigid_animated
    assert scenes["default"].object("moon").is_rigid_animated
    assert scenes["buddha"].is_static


@pytest.mark.parametrize("scene,model", [("default", "bunny"), ("buddha", "buddha"), ("spin", "spot"),
                                         ("spin", "teapot"), ("bend", "spot")])
def test_models_stand_on_the_ground(scene, model):
    s = load_scene(scene)
    ground = s.object("ground").world_vertices(0.0)[:, 1]
    assert np.ptp(ground) == 0.0
    for t in (0.0, 1.3, 2.9):
        low = s.object(model).world_vertices(t)[:, 1].min()
        assert low == pytest.approx(ground[0], abs=1e-6)


def test_animated_objects_move_and_static_ones_do_not():
    s = load_scene("default")
    t0, t1 = s.frame_time(0), s.frame_time(1)
    moon, bunny = s.object("moon"), s.object("bunny")
    assert not np.allclose(s.world_vertices(moon, t0), s.world_vertices(moon, t1))
    assert np.array_equal(s.world_vertices(bunny, t0), s.world_vertices(bunny, t1))
    assert not s.is_static
    # the orbit keeps its radius and height
    c = s.world_vertices(moon, 2.345).mean(0)
    assert math.hypot(c[0], c[2]) == pytest.approx(1.3, abs=1e-9)
    assert c[1] == pytest.approx(0.35, abs=1e-9)


@pytest.mark.parametrize("scene,name", [("flag", "flag"), ("bend", "spot"), ("bend", "column")])
def test_deformation_keeps_topology_and_is_continuous(scene, name):
    obj = load_scene(scene).object(name)
    faces = obj.faces.copy()
    a = obj.local_vertices(1.1)
    b = obj.local_vertices(1.1 + 1e-6)
    c = obj.local_vertices(1.6)
    assert a.shape == obj.rest_vertices.shape
    assert np.array_equal(obj.faces, faces)
    step = np.abs(b - a).max()
    assert 0 < step < 1e-4
    assert np.abs(c - a).max() > 100 * step  # it really moves over longer times
    # the normals follow the deformation
    assert not np.allclose(obj.local_normals(1.1), obj.local_normals(1.6))


def test_path_passes_through_keys():
    s = load_scene("cornell")
    box = s.object("short_box")
    anim = box.world_rigid[0]
    origin = box.transform(0.0)[:3, 3]
    for tk, pk, rk in zip(anim.positions.times, anim.positions.values, anim.rotations.values):
        M = box.transform(float(tk))
        assert np.array_equal(M[:3, 3], origin + pk)
        ang = math.radians(rk[1])
        assert np.allclose(M[:3, :3], [[math.cos(ang), 0, math.sin(ang)], [0, 1, 0], [-math.sin(ang), 0, math.cos(ang)]],
                           atol=1e-15)
    # between keys the path is smooth and looped
    assert np.allclose(box.transform(0.5), box.transform(4.5))
    mid = box.transform(0.5)[:3, 3] - origin
    assert 0 < mid[0] < 0.15


def _scene_text(obj_extra: str = "", top: str = "") -> str:
    return f"""{top}
[scene]
fps = 10
frames = 30

[[objects]]
name = "ground"
primitive = "plane"
size = 2.0
subdivisions = 4

[[objects]]
name = "thing"
primitive = "box"
{obj_extra}
"""


def test_twist_rotates_by_rate_times_height():
    s = loads_scene(_scene_text('animation = { kind = "twist", axis = "y", center = [0, -0.5, 0], rate = 90.0 }'))
    obj = s.object("thing")
    v0, v = obj.rest_vertices, obj.local_vertices(0.0)
    h = v0[:, 1] + 0.5
    ang0 = np.arctan2(v0[:, 2], v0[:, 0])
    ang = np.arctan2(v[:, 2], v[:, 0])
    turned = np.angle(np.exp(1j * (ang0 - ang)))  # right-handed about +Y turns x toward -z
    off_axis = np.hypot(v0[:, 0], v0[:, 2]) > 1e-9
    assert np.allclose(turned[off_axis], np.radians(90.0) * h[off_axis])
    assert np.allclose(v[:, 1], v0[:, 1])


def test_twist_and_bend_with_a_start_move_only_what_lies_beyond_it():
    # twist: below start nothing moves, above it the turn is rate x (height - start)
    s = loads_scene(_scene_text('subdivisions = 16\n'
                                'animation = { kind = "twist", axis = "y", center = [0, -0.5, 0], rate = 90.0, start = 0.5 }'))
    obj = s.object("thing")
    v0, v = obj.rest_vertices, obj.local_vertices(0.0)
    h = v0[:, 1] + 0.5
    below = h <= 0.5 + 1e-12
    assert below.any() and (~below).any()
    assert np.array_equal(v[below], v0[below])
    ang = np.angle(np.exp(1j * (np.arctan2(v0[:, 2], v0[:, 0]) - np.arctan2(v[:, 2], v[:, 0]))))
    off_axis = np.hypot(v0[:, 0], v0[:, 2]) > 1e-9
    sel = off_axis & ~below
    assert np.allclose(ang[sel], np.radians(90.0) * (h[sel] - 0.5))
    # bend: below start nothing moves; the bent part joins it with the same direction (the top
    # face turns by the whole angle), and the default length is the extent past start
    s = loads_scene(_scene_text('subdivisions = 16\n'
                                'animation = { kind = "bend", axis = "y", direction = "x", angle = 60, start = 0.0 }'))
    obj = s.object("thing")
    v0, v = obj.rest_vertices, obj.local_vertices(0.0)
    below = v0[:, 1] <= 1e-12
    assert np.array_equal(v[below], v0[below]) and not np.allclose(v[~below], v0[~below])
    top = v0[:, 1] > 0.5 - 1e-12
    n = np.cross(v[obj.faces[:, 1]] - v[obj.faces[:, 0]], v[obj.faces[:, 2]] - v[obj.faces[:, 0]])
    n_top = n[top[obj.faces].all(1)].sum(0)
    n_top /= np.linalg.norm(n_top)
    assert math.degrees(math.acos(n_top @ [0, 1, 0])) == pytest.approx(60.0, abs=1e-6)
    # continuous at start: points just past it move by about their distance past it
    bend = obj.deformations[0]
    for eps in (1e-3, 1e-6):
        p = np.array([[0.5, eps, 0.3], [-0.5, eps, -0.2], [0.0, eps, 0.0]])
        assert np.abs(bend.apply(p, 0.0) - p).max() < 5 * eps
    # a start past the mesh's far end is refused, naming the key
    for kind in ('kind = "twist", rate = 10', 'kind = "bend", direction = "x", angle = 10'):
        with pytest.raises(ValueError, match="start: is at or past"):
            loads_scene(_scene_text(f'animation = {{ {kind}, axis = "y", start = 2.0 }}'))


def test_sinusoidal_parameter():
    s = loads_scene(_scene_text('animation = { kind = "bend", axis = "y", direction = "x", '
                                'angle = { from = 0, to = 60, period = 2 } }'))
    obj = s.object("thing")
    assert np.allclose(obj.local_vertices(0.0), obj.rest_vertices, atol=1e-15)
    assert np.allclose(obj.local_vertices(2.0), obj.rest_vertices, atol=1e-12)
    bent = obj.local_vertices(1.0)
    # a 60 degree bend over the unit height turns the top face by 60 degrees overall
    top = obj.rest_vertices[:, 1] > 0.5 - 1e-12
    n = np.cross(bent[obj.faces[:, 1]] - bent[obj.faces[:, 0]], bent[obj.faces[:, 2]] - bent[obj.faces[:, 0]])
    top_faces = top[obj.faces].all(1)
    n_top = n[top_faces].sum(0)
    n_top /= np.linalg.norm(n_top)
    assert math.degrees(math.acos(n_top @ [0, 1, 0])) == pytest.approx(30.0, abs=1e-6)  # half the arc


def test_composition_deform_then_rigid():
    text = _scene_text('transform = { translate = [0, 2, 0] }\n'
                       '[[objects.animation]]\nkind = "wave"\namplitude = 0.1\nwavelength = 1.0\nspeed = 0.5\n'
                       '[[objects.animation]]\nkind = "spin"\nspeed = 90\n')
    obj = loads_scene(text).object("thing")
    assert obj.is_deforming and obj.is_rigid_animated
    t = 1.0
    M = obj.transform(t)
    assert np.allclose(M[:3, :3], [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-15)
    assert np.allclose(M[:3, 3], [0, 2, 0])
    assert np.allclose(obj.world_vertices(t), obj.local_vertices(t) @ M[:3, :3].T + [0, 2, 0])
    # the wave displaces along local +Y in the local frame, before the spin
    d = obj.local_vertices(t) - obj.rest_vertices
    assert np.allclose(d[:, [0, 2]], 0.0) and np.abs(d[:, 1]).max() > 0.05


@pytest.mark.parametrize("extra,needle", [
    ('colour = [1, 0, 0]', "objects[1].colour: unknown key; expected one of: animation, material"),
    ('size = "big"', "objects[1].size: expected an array of 3 numbers, got string 'big'"),
    ('subdivisions = 0', "objects[1].subdivisions"),
    ('material = { albedo = "red" }', "objects[1].material.albedo: expected an array of 3 numbers"),
    ('animation = { kind = "spinn", speed = 1 }', "objects[1].animation.kind: unknown value 'spinn'; expected one of"),
    ('animation = { kind = "spin" }', "objects[1].animation.speed: missing"),
    ('[[objects.animation]]\nkind = "spin"\nspeed = 1\n[[objects.animation]]\nkind = "orbit"\nradius = 1\nsped = 3',
     "objects[1].animation[1].speed: missing (required) (is 'sped' a misspelling of it?)"),
    ('animation = { kind = "path", times = [0, 0], positions = [[0,0,0],[1,1,1]] }', "animation.times: must increase"),
    ('animation = { kind = "twist", rate = { from = 0, to = 1 } }', "animation.rate.period: missing"),
    ('radius = 3', "objects[1].radius: unknown key"),
])
def test_bad_object_keys_are_named(extra, needle):
    with pytest.raises(ValueError) as e:
        loads_scene(_scene_text(extra))
    assert needle in str(e.value)


def test_bad_top_level_values_are_named():
    with pytest.raises(ValueError, match=r"scene.fps: must be positive"):
        loads_scene(_scene_text().replace("fps = 10", "fps = -1"))
    with pytest.raises(ValueError, match=r"environment.kind: unknown value 'sunny'"):
        loads_scene(_scene_text(top='[environment]\nkind = "sunny"'))
    with pytest.raises(ValueError, match=r"lights: unknown key"):
        loads_scene(_scene_text(top='lights = 3'))
    # a scene whose objects are misspelled is told which table it meant
    with pytest.raises(ValueError, match=r"the scene has no \[\[objects\]\] \(is \[\[object\]\] a misspelling"):
        loads_scene('[[object]]\nprimitive = "sphere"\n')


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_toml_syntax_error_names_file_and_line(tmp_path):
    p = _write(tmp_path, "[scene]\nfps = 24\nname = \"oops\n")
    with pytest.raises(ValueError) as e:
        load_scene(p)
    msg = str(e.value)
    assert str(p) in msg and "line 3" in msg


def test_missing_mesh_file_names_key_and_path(tmp_path):
    p = _write(tmp_path, '[[objects]]\nname = "a"\nmesh = "meshes/nothere.obj"\n')
    with pytest.raises(FileNotFoundError) as e:
        load_scene(p)
    assert "objects[0].mesh" in str(e.value) and "nothere.obj" in str(e.value)


def test_mesh_paths_are_relative_to_the_scene_file(tmp_path):
    src = resource_dir("scenes") / "meshes" / "spot.obj"
    (tmp_path / "m").mkdir()
    shutil.copy(src, tmp_path / "m" / "cow.obj")
    p = _write(tmp_path, '[[objects]]\nname = "cow"\nmesh = "m/cow.obj"\n'
                         'transform = { scale = 2.0, rotate = { axis = [0, 1, 0], angle = 90 } }\n')
    obj = load_scene(p).object("cow")
    raw = np.loadtxt([l for l in src.read_text().splitlines() if l.startswith("v ")], usecols=(1, 2, 3))
    assert np.allclose(obj.rest_vertices, 2.0 * raw)  # file order, scale in the local frame
    R = obj.transform(0.0)[:3, :3]
    assert np.allclose(R @ [1, 0, 0], [0, 0, -1])


def test_unknown_scene_name_lists_shipped():
    with pytest.raises(FileNotFoundError, match="shipped scenes: .*default"):
        load_scene("no-such-scene")


def test_camera_paths():
    s = load_scene("default")
    eye0, target, up = s.camera.pose(0.0)
    assert np.allclose(eye0, [1.2, 1.4, 3.6])
    eye = s.camera.pose(4.5)[0]
    assert np.hypot(*(eye - target)[[0, 2]]) == pytest.approx(np.hypot(1.2, 3.6))
    assert not np.allclose(eye, eye0)
    f = load_scene("flag").camera
    assert np.array_equal(f.pose(3.0)[0], [2.4, 1.9, 3.2])


def test_environment_rotation_is_about_tilted_axis():
    s = loads_scene(_scene_text(top='[environment]\nkind = "constant"\nrotation_speed = 30\ntilt = 20'))
    env = s.environment
    R = env.rotation_matrix(2.0)
    assert np.allclose(R @ env.axis, env.axis)
    assert math.degrees(math.acos((np.trace(R) - 1) / 2)) == pytest.approx(60.0)
