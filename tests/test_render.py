"""Headless (EGL) renders with invariants: uniform AO on a convex sphere under constant light, darker
occluded regions, the compute shader's SDPRT radiance against independent numpy sums and
integrals, flicker-free rotation of a sharp light, and the projection against an independent
pinhole rasterization."""

import math

import numpy as np

from conftest import assert_same_silhouette
from conftest import baked_renderer as make
from sdprt import lighting
from sdprt.render import OffscreenTarget, OrbitCamera, build_stage
from sdprt.visibility import unpack_bits




def sphere(subdiv=3, radius=1.0, center=(0, 0, 0)):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    v = np.asarray(m.vertices) + np.asarray(center)
    return v, np.asarray(m.faces, dtype=np.int32), np.asarray(m.vertex_normals)


def box(extent, center):
    import trimesh

    m = trimesh.creation.box(extents=extent)
    m = m.subdivide().subdivide()
    v = np.asarray(m.vertices) + np.asarray(center)
    return v, np.asarray(m.faces, dtype=np.int32), np.asarray(m.vertex_normals)


def test_convex_sphere_in_constant_light_has_uniform_ao(ctx):
    v, f, n = sphere(3)
    st = build_stage(v, f, n, plane=False)
    r, res = make(ctx, st, lighting.ConstantEnv(color=np.ones(3)))
    r.mode = "ao"
    r.background = False
    cam = OrbitCamera(fov_y=40)
    cam.frame(st.center, st.radius, 1.0)
    target = OffscreenTarget(ctx, (96, 96))
    r.render(cam, target)
    img = target.read().astype(float).mean(2)
    mask = img > 20
    assert 0.3 < mask.mean() < 0.9
    from scipy.ndimage import binary_erosion

    inner = binary_erosion(mask, iterations=3)
    vals = img[inner]
    assert vals.std() / vals.mean() < 0.03, (vals.min(), vals.max())
    rad = r.vertex_radiance()
    # A_p of a fully open vertex: 4 sum w (n.x)_+, about 1; the same on every vertex up to cubature error
    assert np.allclose(rad[:, 3], rad[:, 3].mean(), rtol=0.05)
    assert abs(rad[:, 3].mean() - 1.0) < 0.05
    assert np.allclose(rad[:, :3], rad[:, 3:4] * st.material[:, :3], rtol=1e-3)


def test_occluded_region_is_darker_than_open_region(ctx):
    bv, bf, bn = box((0.5, 1.0, 0.5), (0, 0.5, 0))
    st = build_stage(bv, bf, bn, plane=True)
    r, res = make(ctx, st, lighting.ConstantEnv(color=np.ones(3)))
    r.mode = "ao-only"
    r.update_radiance(np.array([0, 3.0, 3.0]))
    ao = r.vertex_radiance()[:, 3]
    plane = st.vertices[st.n_model_vertices:]
    pao = ao[st.n_model_vertices:]
    d = np.maximum(np.abs(plane[:, 0]), np.abs(plane[:, 2]))
    near = pao[(d > 0.26) & (d < 0.33)]
    far = pao[(d > 1.2) & (d < 1.6)]
    assert len(near) and len(far)
    assert near.max() < far.min()
    assert near.mean() < far.mean() - 0.2
    # and in the picture: the ground in front of the box, next to it, is darker than far from it
    cam = OrbitCamera(yaw=0, pitch=40.0, fov_y=40)
    cam.frame(np.array([0, 0, 0.0]), 1.6, 1.0)
    target = OffscreenTarget(ctx, (128, 128))
    r.render(cam, target)
    img = target.read().astype(float).mean(2)
    px = project(np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.8]]), cam, 128, 128)
    (x0, y0), (x1, y1) = np.round(px).astype(int)
    assert img[y0, x0] < img[y1, x1] - 10


def test_sdprt_diffuse_matches_numpy_sum_and_integral(ctx):
    v, f, n = sphere(2, 0.5, (0, 0.5, 0))
    st = build_stage(v, f, n, plane=True, plane_cells=32)
    env = lighting.SkyEnv(elevation=40, azimuth=70)
    r, res = make(ctx, st, env, t=21)
    r.mode = "diffuse"
    R = lighting.rotation_matrix(37.0, 10.0)
    r.set_rotation_matrix(R)
    r.update_radiance(np.array([0, 1, 4.0]))
    gpu = r.vertex_radiance()[:, :3].astype(np.float64)
    pts, w = res.points, res.weights
    Lk = lighting.sample_at_nodes(env, pts, R).astype(np.float64)
    vis = unpack_bits(res.bits, len(pts))
    cos = np.maximum(st.normals @ pts.T, 0) * vis
    ref = 4 * st.material[:, :3] * ((cos * w) @ Lk)
    assert np.allclose(gpu, ref, rtol=1e-4, atol=1e-6)
    # Fully open vertices (the sphere's top): the design sum equals the integral
    # of the same prefiltered light over the hemisphere, computed on 20000 Fibonacci points.
    sampler = lighting.NodeSampler(pts)
    dense = lighting.fibonacci_sphere(20000)
    Ld = lighting.NodeSampler(dense, sigma=sampler.sigma).sample(env, R).astype(np.float64)
    front = st.normals @ pts.T > 0
    open_ = np.flatnonzero((vis == front).all(1))
    assert len(open_) >= 5  # the sphere's upper cap
    for i in open_[:: max(1, len(open_) // 6)]:
        integral = 4 * st.material[i, :3] * (np.maximum(dense @ st.normals[i], 0) @ Ld) / len(dense)
        assert np.allclose(gpu[i], integral, rtol=0.01), (i, gpu[i], integral)


def test_glossy_matches_numpy_and_lobe_is_normalized(ctx):
    s = 16.0
    d = lighting.fibonacci_sphere(200000)
    c = np.maximum(d[:, 1], 0)
    assert abs(((s + 2) / (2 * math.pi) * c ** s * c).sum() * 4 * math.pi / len(d) - 1.0) < 1e-3
    v, f, n = sphere(2, 0.5, (0, 0.5, 0))
    st = build_stage(v, f, n, plane=True, plane_cells=16)
    env = lighting.SkyEnv()
    r, res = make(ctx, st, env, t=21)
    r.mode, r.shininess = "glossy", s
    eye = np.array([0.3, 1.2, 3.0])
    r.update_radiance(eye)
    gpu = r.vertex_radiance()[:, :3].astype(np.float64)
    pts, w = res.points, res.weights
    Lk = lighting.sample_at_nodes(env, pts).astype(np.float64)
    vis = unpack_bits(res.bits, len(pts))
    nrm = st.normals
    view = eye - st.vertices
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    refl = 2 * (nrm * view).sum(1, keepdims=True) * nrm - view
    cos = np.maximum(nrm @ pts.T, 0) * vis
    lobe = (s + 2) / (2 * math.pi) * np.maximum(refl @ pts.T, 0) ** s
    ref = 4 * st.material[:, :3] * ((cos * w) @ Lk) + st.material[:, 3:4] * 4 * math.pi * ((cos * lobe * w) @ Lk)
    assert np.allclose(gpu, ref, rtol=1e-3, atol=1e-5)


def test_rotating_sun_does_not_flicker(ctx):
    import trimesh

    m = trimesh.creation.torus(0.6, 0.25, 32, 16)
    v = np.asarray(m.vertices)[:, [0, 2, 1]] + [0, 0.25, 0]  # lying on the ground
    st = build_stage(v, np.asarray(m.faces)[:, [0, 2, 1]], np.asarray(m.vertex_normals)[:, [0, 2, 1]],
                     plane=True, plane_cells=24)
    sun = lighting.SunLight(direction=[0.3, 0.8, 0.5], irradiance=[5, 5, 5], angular_radius=0.5)
    env = lighting.ConstantEnv(color=np.full(3, 0.05), lights=[sun])
    r, res = make(ctx, st, env, t=21)
    r.mode = "diffuse"
    steps = []
    for deg in range(0, 91):
        r.set_light_rotation(float(deg), 0.0)
        r.update_radiance(np.zeros(3))
        steps.append(r.vertex_radiance()[:, 0].copy())
    b = np.array(steps)
    jump = np.abs(np.diff(b, axis=0)).max()
    assert jump < 0.08 * b.max(), jump / b.max()
    # the same light without prefiltering jumps from node to node
    pts = res.points
    raw = []
    for deg in range(0, 91):
        lk = lighting.sample_at_nodes(env, pts, lighting.rotation_matrix(deg, 0), prefilter=False)
        raw.append(lk[:, 0])
    assert np.abs(np.diff(np.array(raw), axis=0)).max() > 10 * jump


def test_still_frames_recompute_nothing(ctx):
    v, f, n = sphere(1)
    st = build_stage(v, f, n, plane=True, plane_cells=8)
    r, _ = make(ctx, st, lighting.SkyEnv(), t=5)
    target = OffscreenTarget(ctx, (32, 24))
    cam = OrbitCamera()
    cam.frame(st.center, st.radius, 32 / 24)
    r.mode = "diffuse"
    r.render(cam, target)
    n0 = r.radiance_updates
    r.render(cam, target)
    r.render(cam, target)
    assert r.radiance_updates == n0
    cam.orbit(10, 0)  # diffuse does not depend on the eye
    r.render(cam, target)
    assert r.radiance_updates == n0
    r.set_light_rotation(5.0)
    r.render(cam, target)
    assert r.radiance_updates == n0 + 1
    r.mode = "glossy"
    r.render(cam, target)
    cam.orbit(10, 0)
    r.render(cam, target)
    r.render(cam, target)
    assert r.radiance_updates == n0 + 3


def project(points, cam, w, h):
    """An independent pinhole model: pixel coordinates (x right, y down) of world points."""
    eye, tgt = cam.eye, np.asarray(cam.target, float)
    fwd = (tgt - eye) / np.linalg.norm(tgt - eye)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    if np.linalg.norm(right) < 1e-6:
        right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rel = points - eye
    z = rel @ fwd
    focal = (h / 2) / math.tan(math.radians(cam.fov_y) / 2)
    x = w / 2 + focal * (rel @ right) / z
    y = h / 2 - focal * (rel @ up) / z
    return np.column_stack([x, y])


def test_silhouette_matches_independent_projection(ctx):
    from PIL import Image, ImageDraw

    v, f, n = box((1.0, 0.6, 0.4), (0.2, 0.1, -0.3))
    st = build_stage(v, f, n, plane=False)
    r, _ = make(ctx, st, lighting.ConstantEnv(), t=3)
    r.mode, r.background = "ao", False
    w, h = 160, 120
    cam = OrbitCamera(yaw=35.0, pitch=25.0, fov_y=45.0)
    cam.frame(st.center, st.radius, w / h, margin=1.3)
    target = OffscreenTarget(ctx, (w, h))
    r.render(cam, target)
    mask = target.read().max(2) > 8
    px = project(st.vertices, cam, w, h)
    ref = Image.new("L", (w, h))
    draw = ImageDraw.Draw(ref)
    for tri in st.faces:
        draw.polygon([tuple(px[i] - 0.5) for i in tri], fill=255)
    ref = np.asarray(ref) > 0
    assert_same_silhouette(mask, ref)
