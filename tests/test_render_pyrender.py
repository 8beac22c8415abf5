"""The camera and projection checked against an independent renderer: pyrender (its own OpenGL
code through PyOpenGL), same mesh, same camera pose and field of view; the silhouettes agree."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import assert_same_silhouette, iou
from sdprt import lighting
from sdprt.render import OffscreenTarget, OrbitCamera, Renderer, build_stage
from sdprt.resources import resource_path


PYRENDER = textwrap.dedent("""
    import json, os, sys
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import numpy as np, pyrender, trimesh
    a = json.loads(sys.argv[1])
    m = trimesh.Trimesh(np.load(a["v"]), np.load(a["f"]), process=False)
    scene = pyrender.Scene(bg_color=[0, 0, 0, 0])
    scene.add(pyrender.Mesh.from_trimesh(m, smooth=False))
    w, h = a["size"]
    cam = pyrender.PerspectiveCamera(yfov=np.radians(a["fov"]), aspectRatio=w / h, znear=a["near"], zfar=a["far"])
    scene.add(cam, pose=np.array(a["pose"]))
    r = pyrender.OffscreenRenderer(w, h)
    _, depth = r.render(scene)
    np.save(a["out"], depth)
""")


def test_silhouette_and_depth_agree_with_pyrender(tmp_path, ctx):
    pytest.importorskip("pyrender")
    from sdprt.mesh import load_mesh
    mesh = load_mesh(resource_path("scenes", "meshes/spot.obj"))
    st = build_stage(mesh.vertices, mesh.faces, mesh.normals, plane=False)
    from sdprt.visibility import BakeResult

    from sdprt import designs

    x, wts = designs.load(5)
    r = Renderer(ctx)
    r.set_stage(st)
    # every vertex open in every direction, under a constant light: the model is uniformly lit
    r.set_visibility(BakeResult(np.full((len(st.vertices), 1), 0xFFFFFFFF, np.uint32), x, wts, st.normals, "cpu"))
    r.set_environment(lighting.ConstantEnv(color=np.ones(3)))
    r.mode, r.background = "ao", False
    w, h = 200, 150
    cam = OrbitCamera(yaw=35.0, pitch=20.0, fov_y=40.0)
    cam.frame(st.center, st.radius, w / h, margin=1.2)
    target = OffscreenTarget(ctx, (w, h))
    r.render(cam, target)
    img = target.read().max(2).astype(float)
    # uniformly lit model on a black background; MSAA blends the edge pixels, so a pixel is the
    # model's when it is more than half covered
    ours = img > 0.5 * np.median(img[img > 0])

    near, far = cam.clip_planes()
    pose = np.linalg.inv(cam.view())  # camera to world
    np.save(tmp_path / "v.npy", st.vertices)
    np.save(tmp_path / "f.npy", st.faces)
    args = {"v": str(tmp_path / "v.npy"), "f": str(tmp_path / "f.npy"), "size": [w, h], "fov": cam.fov_y,
            "near": near, "far": far, "pose": pose.tolist(), "out": str(tmp_path / "depth.npy")}
    p = subprocess.run([sys.executable, "-c", PYRENDER, json.dumps(args)], capture_output=True, text=True,
                       timeout=120)
    if p.returncode != 0:
        pytest.skip(f"pyrender could not render here: {p.stderr.strip().splitlines()[-1:]}")
    depth = np.load(tmp_path / "depth.npy")
    theirs = depth > 0
    agreement = assert_same_silhouette(ours, theirs)
    # pyrender's linear depth at the silhouette's pixels matches the distance along the view axis
    # of the mesh's nearest point there (bounded by the mesh's extent)
    d_in = depth[theirs]
    eye_dist = np.linalg.norm(cam.eye - st.center)
    assert eye_dist - st.radius - 1e-3 <= d_in.min() and d_in.max() <= eye_dist + st.radius + 1e-3
    # a camera mirrored left-right must not agree: the test can fail
    assert iou(ours, theirs[:, ::-1]) < agreement - 0.05
