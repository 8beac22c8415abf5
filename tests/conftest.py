import os
from pathlib import Path

import numpy as np
import pytest


def shared_dir() -> Path | None:
    """The project's shared data (meshes, references), beside the checkout; None when absent."""
    env = os.environ.get("SDPRT_SHARED")
    cands = [Path(env)] if env else []
    cands.append(Path(__file__).resolve().parents[1].parent / "shared")
    for c in cands:
        if (c / "reference").is_dir():
            return c
    return None


@pytest.fixture(scope="session")
def shared():
    d = shared_dir()
    if d is None:
        pytest.skip("../shared (meshes and references) is not present")
    return d


@pytest.fixture(scope="session")
def ctx():
    """One headless OpenGL 4.3 context for the session (EGL); its objects live with the process."""
    from sdprt.render.engine import headless_context

    try:
        return headless_context()
    except RuntimeError as e:
        pytest.skip(f"no headless OpenGL 4.3: {e}")


@pytest.fixture(scope="session")
def t21():
    from sdprt import designs

    return designs.load(21)


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    a, b, c, d = q
    return np.array([
        [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
        [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
        [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d],
    ])


def iou(a, b) -> float:
    return float((a & b).sum() / (a | b).sum())


def assert_same_silhouette(ours, theirs, min_iou=0.97):
    """Two boolean masks agree: overlap above min_iou, bounding boxes within a pixel. Returns the IoU."""
    v = iou(ours, theirs)
    assert v > min_iou, v
    ys, xs = np.nonzero(ours)
    ry, rx = np.nonzero(theirs)
    assert abs(xs.min() - rx.min()) <= 1 and abs(xs.max() - rx.max()) <= 1
    assert abs(ys.min() - ry.min()) <= 1 and abs(ys.max() - ry.max()) <= 1
    return v


# -- test geometry shared by the exactness tests of the backends ----------------------------------

def soup(rng, n_tri, spread=1.0, size=0.3):
    """A random triangle soup (no shared vertices) with random unit normals."""
    c = rng.uniform(-spread, spread, size=(n_tri, 1, 3))
    v = (c + rng.normal(scale=size, size=(n_tri, 3, 3))).reshape(-1, 3)
    f = np.arange(3 * n_tri).reshape(-1, 3)
    n = rng.normal(size=v.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return v, f, n


def ball_over_slab(size=3.0, below=1.2):
    """A unit icosphere (3 subdivisions) over a subdivided slab size x 0.1 x size whose centre is
    `below` under the ball's: (float32 vertices, int32 faces, float64 vertex normals, a mask of the
    ball's vertices)."""
    import trimesh

    ball = trimesh.creation.icosphere(3)
    m = trimesh.util.concatenate([ball, trimesh.creation.box((size, 0.1, size)).subdivide()
                                  .apply_translation((0, -below, 0))])
    v = np.asarray(m.vertices, np.float32)
    return (v, np.asarray(m.faces, np.int32), np.asarray(m.vertex_normals, np.float64),
            np.arange(len(v)) < len(ball.vertices))


def ball_on_floor():
    """A ball (icosphere, 2 subdivisions, radius 0.4) over a 4 x 0.1 x 4 box, two objects:
    (float32 vertices, int32 faces, each face's object, each vertex's object, float64 normals
    area-weighted per object, the floor's vertex count)."""
    import trimesh

    from sdprt.mesh import area_weighted_normals

    floor = trimesh.creation.box((4, 0.1, 4))
    ball = trimesh.creation.icosphere(2, radius=0.4)
    ball.apply_translation([0, 0.6, 0])
    v = np.concatenate([floor.vertices, ball.vertices]).astype(np.float32)
    f = np.concatenate([floor.faces, ball.faces + len(floor.vertices)]).astype(np.int32)
    face_obj = np.concatenate([np.zeros(len(floor.faces)), np.ones(len(ball.faces))]).astype(np.int32)
    vert_obj = np.concatenate([np.zeros(len(floor.vertices)), np.ones(len(ball.vertices))]).astype(np.int32)
    nrm = np.ascontiguousarray(np.concatenate([area_weighted_normals(floor.vertices, floor.faces),
                                               area_weighted_normals(ball.vertices, ball.faces)]))
    return v, f, face_obj, vert_obj, nrm, len(floor.vertices)


def closed_meshes_moved(rng):
    """A sphere, a slab and a torus, overlapping, randomly rotated and moved far from the origin:
    (vertices, faces, area-weighted normals)."""
    import trimesh

    from sdprt import mesh as M

    parts = [trimesh.creation.icosphere(2, radius=0.5), trimesh.creation.box((1.5, 0.2, 1.5)),
             trimesh.creation.torus(0.6, 0.15, major_sections=24, minor_sections=12)]
    offs = [(0, 0.5, 0), (0, -0.1, 0), (0.3, 0.5, 0.1)]
    m = trimesh.util.concatenate([p.apply_translation(o) for p, o in zip(parts, offs)])
    v = m.vertices @ random_rotation(rng).T + rng.uniform(-50, 50, size=3)
    return v, np.asarray(m.faces), M.area_weighted_normals(v, m.faces)


def baked_renderer(ctx, stage, env=None, t=9, max_distance=float("inf")):
    """A Renderer on `stage`, its visibility baked at the t-design (cpu backend), `env` set when
    given. Returns (renderer, bake result)."""
    from sdprt import designs
    from sdprt.render import Renderer
    from sdprt.visibility import bake

    pts, w = designs.load(t)
    res = bake(stage.vertices, stage.faces, stage.normals, pts, w, backend="cpu", max_distance=max_distance,
               progress=False)
    r = Renderer(ctx)
    r.set_stage(stage)
    r.set_visibility(res)
    if env is not None:
        r.set_environment(env)
    return r, res
