"""Reading scene files (TOML). See scenes/README.md for the format."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ..mesh import area_weighted_normals, load_mesh
from . import primitives
from .animation import read_animation
from .keys import read_keyframes
from .model import Camera, Environment, Material, Scene, SceneObject
from .reader import Table, check_vector
from .rotation import axis_angle, euler_xyz

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

POINT_KINDS = ("design", "fibonacci", "random")
ENV_KINDS = ("sky", "constant", "image")
CAMERA_KINDS = ("fixed", "orbit", "keyframes")
DEFAULT_FPS = 24.0
DEFAULT_DURATION = 4.0


def resolve(path_or_name) -> Path:
    """A path to a scene file, or the name of a shipped scene ("default" -> scenes/default.toml)."""
    p = Path(path_or_name)
    if p.suffix.lower() == ".toml" or p.is_file() or len(p.parts) > 1:
        if not p.exists():
            raise FileNotFoundError(f"scene file not found: {p}")
        if p.is_dir():
            raise ValueError(f"{p} is a folder, not a scene file")
        return p
    from ..resources import resource_dir, resource_path

    try:
        return resource_path("scenes", p.name + ".toml")
    except FileNotFoundError:
        shipped = sorted(q.stem for q in resource_dir("scenes").glob("*.toml"))
        raise FileNotFoundError(f"no scene file {str(p)!r} and no shipped scene of that name; "
                                f"shipped scenes: {', '.join(shipped)}") from None


def load_scene(path_or_name) -> Scene:
    path = resolve(path_or_name)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: TOML syntax error: {e}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a UTF-8 text file ({e})") from None
    try:
        return parse_scene(data, path)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    except FileNotFoundError as e:
        raise FileNotFoundError(f"{path}: {e}") from None


def loads_scene(text: str, base_dir=".", name: str = "<string>") -> Scene:
    """A scene from TOML text; mesh and image paths are relative to base_dir."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{name}: TOML syntax error: {e}") from None
    return parse_scene(data, Path(base_dir) / name)


def parse_scene(data: dict, path: Path) -> Scene:
    root = Table(data, "")
    base = Path(path).parent
    sc = root.table("scene", required=False) or Table({}, "scene")
    name = sc.string("name", Path(path).stem)
    fps = sc.number("fps", DEFAULT_FPS, positive=True)
    if sc.has("frames") and sc.has("duration"):
        raise sc.error("frames", "give frames or duration, not both")
    if sc.has("frames"):
        n_frames = sc.integer("frames", min=1)
    else:
        duration = sc.number("duration", DEFAULT_DURATION, positive=True)
        n_frames = max(1, int(round(duration * fps)))
    points = _points(sc)
    ao_max = sc.number("ao_max_distance", math.inf, positive=True, finite=False)
    sc.done()

    env_tab = root.table("environment", required=False)
    environment = _environment(env_tab, base) if env_tab is not None else Environment()
    cam_tab = root.table("camera", required=False)
    camera = _camera(cam_tab) if cam_tab is not None else _camera(Table({}, "camera"))

    objs = root.tables("objects")
    if not objs:
        import difflib

        close = difflib.get_close_matches("objects", [k for k in root.data if isinstance(k, str) and k != "objects"], n=1)
        hint = f" (is [[{close[0]}]] a misspelling of it?)" if close else ""
        raise ValueError(f"objects: the scene has no [[objects]]{hint}")
    objects = [_object(t, base, i) for i, t in enumerate(objs)]
    seen: dict[str, int] = {}
    for i, o in enumerate(objects):
        if o.name in seen:
            raise ValueError(f"objects[{i}].name: {o.name!r} is already the name of objects[{seen[o.name]}]")
        seen[o.name] = i
    root.done()
    return Scene(name, Path(path), fps, n_frames, points, ao_max, environment, camera, objects)


def _points(sc: Table) -> dict:
    if not sc.has("points"):
        return {"kind": "design", "t": 21}
    pt = sc.table("points")
    kind = pt.string("kind", "design", choices=POINT_KINDS)
    spec = {"kind": kind}
    if kind == "design":
        spec["t"] = pt.integer("t", 21, min=1)
    else:
        if pt.has("t"):
            spec["t"] = pt.integer("t", min=1)
        if pt.has("n") or not pt.has("t"):
            spec["n"] = pt.integer("n", min=1)
        if kind == "random":
            spec["seed"] = pt.integer("seed", 0)
    pt.done()
    return spec


def _environment(tab: Table, base: Path) -> Environment:
    kind = tab.string("kind", "sky", choices=ENV_KINDS)
    kw = {}
    if kind == "sky":
        if tab.has("sun"):
            kw["sun_direction"] = tab.vector("sun", unit=True)
        elif tab.has("elevation") or tab.has("azimuth"):
            el = math.radians(tab.number("elevation", 45.0))
            az = math.radians(tab.number("azimuth", 0.0))
            # azimuth from +Z toward +X, elevation above the horizon
            kw["sun_direction"] = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
        kw["turbidity"] = tab.number("turbidity", 3.0, min=1.0)
    elif kind == "constant":
        kw["color"] = _color(tab, "color", [1.0, 1.0, 1.0])
    else:
        image = base / tab.string("path")
        if not image.is_file():
            raise FileNotFoundError(f"{tab.key('path')}: environment image not found: {image}")
        if image.suffix.lower() not in (".hdr", ".exr"):
            raise tab.error("path", f"expected an .hdr or .exr image, got {image.name}")
        kw["image"] = image
    kw["intensity"] = tab.number("intensity", 1.0, min=0.0)
    kw["rotation_speed"] = tab.number("rotation_speed", 0.0)
    kw["tilt"] = tab.number("tilt", 0.0)
    kw["rotation"] = tab.number("rotation", 0.0)
    tab.done()
    return Environment(kind=kind, **kw)


def _camera(tab: Table) -> Camera:
    position = tab.vector("position", default=[0.0, 1.0, 4.0])
    target = tab.vector("target", default=[0.0, 0.5, 0.0])
    up = tab.vector("up", unit=True, default=[0.0, 1.0, 0.0])
    fov = tab.number("fov", 45.0, positive=True)
    if not fov < 180:
        raise tab.error("fov", f"must be below 180 degrees, got {fov}")
    path = tab.table("path", required=False)
    kind = "fixed"
    kw = {}
    if path is not None:
        kind = path.string("kind", choices=CAMERA_KINDS)
        if kind == "orbit":
            center = path.vector("center", default=list(target))
            rel = position - center
            kw["center"] = center
            kw["radius"] = path.number("radius", float(math.hypot(rel[0], rel[2])), min=0.0)
            kw["height"] = path.number("height", float(rel[1]))
            kw["speed"] = path.number("speed")
            kw["phase"] = path.number("phase", math.degrees(math.atan2(rel[0], rel[2])))
        elif kind == "keyframes":
            kw["positions"] = read_keyframes(path, "positions", 3)
            if path.has("targets"):
                tg = path.vectors("targets", 3)
                k = kw["positions"]
                if len(tg) != len(k.times):
                    raise path.error("targets", f"has {len(tg)} entries but times has {len(k.times)}")
                kw["targets"] = type(k)(k.times, tg, k.interpolation, k.loop)
        path.done()
    tab.done()
    return Camera(position=position, target=target, up=up, fov=fov, kind=kind, **kw)


def _color(tab: Table, name: str, default) -> np.ndarray:
    if not tab.has(name):
        return np.array(default, dtype=np.float64)
    v = tab.raw(name)
    c = np.full(3, float(v)) if isinstance(v, (int, float)) and not isinstance(v, bool) else check_vector(v, tab.key(name))
    if np.any(c < 0):
        raise tab.error(name, f"colour components must not be negative, got {c.tolist()}")
    return c


def _material(tab: Table | None) -> Material:
    if tab is None:
        return Material()
    m = Material(albedo=_color(tab, "albedo", [0.8, 0.8, 0.8]),
                 specular=tab.number("specular", 0.0, min=0.0),
                 exponent=tab.number("exponent", 32.0, positive=True))
    tab.done()
    return m


def _size(tab: Table, name: str, n: int, default) -> np.ndarray:
    if not tab.has(name):
        return np.array(default, dtype=np.float64)
    v = tab.raw(name)
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        out = np.full(n, float(v))
    else:
        out = check_vector(v, tab.key(name), n=n)
    if not np.all(out > 0) or not np.all(np.isfinite(out)):
        raise tab.error(name, f"must be positive, got {out.tolist()}")
    return out


def _counts(tab: Table, name: str, n: int, default: int) -> list[int]:
    if not tab.has(name):
        return [default] * n
    v = tab.raw(name)
    vals = [v] * n if not isinstance(v, list) else v
    if len(vals) != n or any(isinstance(x, bool) or not isinstance(x, int) or x < 1 for x in vals):
        raise tab.error(name, f"expected a positive integer or an array of {n} of them, got {v!r}")
    return [int(x) for x in vals]


def _rotation(tab: Table) -> np.ndarray:
    if not tab.has("rotate"):
        return np.eye(3)
    v = tab.raw("rotate")
    if isinstance(v, dict):
        r = Table(v, tab.key("rotate"))
        R = axis_angle(r.vector("axis", unit=True), math.radians(r.number("angle")))
        r.done()
        return R
    return euler_xyz(check_vector(v, tab.key("rotate")))


def _object(tab: Table, base: Path, index: int) -> SceneObject:
    name = tab.string("name", f"object{index}")
    if tab.has("mesh") == tab.has("primitive"):
        raise ValueError(f"{tab.where}: give exactly one of mesh = \"file\" or primitive = "
                         f"{' | '.join(map(repr, primitives.KINDS))}")
    tr = tab.table("transform", required=False) or Table({}, tab.key("transform"))
    scale = _size(tr, "scale", 3, [1.0, 1.0, 1.0])
    translate = tr.vector("translate", default=[0.0, 0.0, 0.0])
    rotation = _rotation(tr)
    origin = tr.vector("origin", default=[0.0, 0.0, 0.0])
    tr.done()

    normals = None
    if tab.has("mesh"):
        kind = "mesh"
        mesh_path = base / tab.string("mesh")
        if not mesh_path.is_file():
            raise FileNotFoundError(f"{tab.key('mesh')}: mesh file not found: {mesh_path}")
        group = tab.string("group", None)
        if group is None:
            try:
                m = load_mesh(mesh_path)
            except ValueError as e:
                raise tab.error("mesh", str(e)) from None
            verts, faces = m.vertices, m.faces
            if m.normals_from_file:
                # normals transform by the inverse transpose of the scale
                normals = m.normals / scale
                normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        else:
            verts, faces = _load_group(tab, mesh_path, group)
        source = str(mesh_path)
        verts = (verts - origin) * scale
        refine = tab.number("refine", None, positive=True)
        if refine is not None:
            import trimesh

            verts, faces = trimesh.remesh.subdivide_to_size(verts, faces, refine, max_iter=20)
            faces = faces.astype(np.int32)
            normals = None
    else:
        kind = tab.string("primitive", choices=primitives.KINDS)
        if kind == "plane":
            verts, faces = primitives.plane(_size(tab, "size", 2, [1.0, 1.0]),
                                            _counts(tab, "subdivisions", 2, 64))
        elif kind == "sphere":
            verts, faces = primitives.sphere(tab.number("radius", 0.5, positive=True),
                                             tab.integer("subdivisions", 3, min=0))
        else:
            verts, faces = primitives.box(_size(tab, "size", 3, [1.0, 1.0, 1.0]),
                                          _counts(tab, "subdivisions", 3, 8))
        source = f"primitive:{kind}"
        verts = (verts - origin) * scale

    material = _material(tab.table("material", required=False))
    animations = [read_animation(a, verts) for a in tab.tables("animation")]
    tab.done()
    if normals is None:
        normals = area_weighted_normals(verts, faces)
    return SceneObject(name, faces, verts, material, rest_normals=normals, translate=translate,
                       rotation=rotation, animations=animations, source=source, kind=kind)


def _load_group(tab: Table, path: Path, group: str) -> tuple[np.ndarray, np.ndarray]:
    """One group (`g name`) of an OBJ file, its unreferenced vertices dropped (order kept)."""
    import trimesh

    if path.suffix.lower() != ".obj":
        raise tab.error("group", f"groups are read from .obj files only, not {path.name}")
    try:
        sc = trimesh.load(str(path), process=False, force="scene", group_material=False,
                          split_groups=True, maintain_order=True)
    except Exception as e:  # trimesh raises many kinds for unreadable files
        raise tab.error("mesh", f"cannot read mesh file {path}: {type(e).__name__}: {e}") from None
    if group not in sc.geometry:
        raise tab.error("group", f"unknown group {group!r} in {path.name}; it has "
                                 f"{', '.join(map(repr, sorted(sc.geometry)))}")
    g = sc.geometry[group]
    faces = np.asarray(g.faces, dtype=np.int64)
    used = np.unique(faces)
    remap = np.full(len(g.vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return np.asarray(g.vertices, dtype=np.float64)[used], remap[faces].astype(np.int32)
