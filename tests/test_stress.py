"""Stress tests of numerical stability (issue 9): extreme scales and translations, slivers and
near-degenerate triangles, rays grazing faces and crossing shared edges and vertices, coplanar
overlapping triangles, the renderer's float32 AO sum at N = 7939, lighting with extreme dynamic
range, and a long headless run whose memory must not grow.

Where float32 stops: the CPU tracer works in float32 on geometry recentred in float64 and rescaled
by a power of two to unit size (sdprt.visibility.unit_exponent), which is exact, so a uniform
scale anywhere in the float64 range changes no bit. What remains is inherent to float32: a detail
smaller than about 2^-24 of the scene's extent rounds away (a triangle that rounds to zero area is
never hit), and coordinates of 3e38 or more are refused with a ValueError."""

import math

import numpy as np
import pytest
import trimesh

from conftest import baked_renderer
from sdprt import designs, lighting
from sdprt import mesh as M
from sdprt import visibility as V


def popcount(a: np.ndarray) -> int:
    return int(np.unpackbits(np.ascontiguousarray(a).view(np.uint8)).sum())


def rotation(seed: int) -> np.ndarray:
    from conftest import random_rotation

    return random_rotation(np.random.default_rng(seed))


def occluding_scene():
    """Boxes and a sphere on a subdivided ground: open, half-open and shut receivers (~3k faces)."""
    parts = [trimesh.creation.box(extents=(4, 0.1, 4)).subdivide().subdivide()]
    parts += [trimesh.creation.box(extents=(0.6, 1.2, 0.6)).subdivide().apply_translation((0.8, 0.65, 0.2))]
    parts += [trimesh.creation.icosphere(3, radius=0.5).apply_translation((-0.6, 0.55, -0.4))]
    parts += [trimesh.creation.box(extents=(1.5, 0.1, 1.5)).apply_translation((0.0, 1.6, 0.0))]
    m = trimesh.util.concatenate(parts)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int32), np.asarray(m.vertex_normals, float)


# -- scale and translation ---------------------------------------------------------------------

@pytest.mark.parametrize("max_distance", [math.inf, 0.7])
def test_any_uniform_scale_and_far_translation_keep_the_bits(max_distance):
    v, f, n = occluding_scene()
    v = v.astype(np.float32).astype(np.float64)
    x, _ = designs.load(15)
    ref, s = V.trace_cpu(v, f, n, x, max_distance=max_distance, progress=False)
    hemi = s["rays_traced"]
    assert 0 < popcount(ref) < hemi  # the scene occludes: a broken test would make every bit 1 or 0
    for k in (-100, -40, 40, 100):  # powers of two: exact, however far from 1
        b, _ = V.trace_cpu(np.ldexp(v, k), f, n, x, max_distance=math.ldexp(max_distance, k), progress=False)
        assert np.array_equal(ref, b), f"scale 2^{k}"
    size = float(np.ptp(v, axis=0).max())
    for scale in (1e-30, 1e-6, 1e6, 1e30):
        for shift in (0.0, 1e6 * size * scale):
            b, _ = V.trace_cpu(v * scale + shift, f, n, x, max_distance=max_distance * scale, progress=False)
            # a non-binary scale rounds the shape to float32 differently: a few bits may move
            flips = popcount(ref ^ b)
            assert flips <= 5e-4 * hemi, f"scale {scale:g}, shift {shift:g}: {flips} of {hemi} bits flipped"


def test_bake_front_end_scales_ao_and_normals():
    v, f, _ = occluding_scene()
    x, w = designs.load(9)
    ref = V.bake(v, f, None, x, w, progress=False)
    for scale in (1e-160, 1e160):  # products of two coordinates under/overflow float64 here
        assert np.allclose(M.area_weighted_normals(v * scale, f), ref.normals, atol=1e-12)
    for scale in (1e-150, 1e30):  # the front end refuses |coordinates| >= 3e38 (float32's range)
        r = V.bake(v * scale, f, None, x, w, progress=False)
        assert np.allclose(r.normals, ref.normals, atol=1e-12)
        assert np.isfinite(r.ao()).all()
        assert np.abs(r.ao_normalized() - ref.ao_normalized()).max() < 1e-3


def test_float32_limits_are_clear_errors():
    v, f, n = occluding_scene()
    x, w = designs.load(5)
    with pytest.raises(ValueError, match="float32"):
        V.bake(v * 1e39, f, n, x, w, progress=False)  # beyond float32's 3.4e38
    with pytest.raises(ValueError, match="float32"):
        V.bake(v + 4e38, f, n, x, w, progress=False)


def test_detail_below_float32_resolution_rounds_away_never_to_garbage():
    """A tiny triangle far out (1e-9 of the extent) rounds to zero area: never hit, no NaN."""
    v, f, n = occluding_scene()
    x, w = designs.load(9)
    above = np.array([0.0, 0.3, 1.5])
    tiny = above + np.array([[0, 0.1, 0], [1e-9, 0.1, 0], [0, 0.1, 1e-9]])
    wall = above + np.array([[-1, 0.1, -1], [1, 0.1, -1], [0, 0.1, 1]])
    recv = np.concatenate([v, above[None]])
    nrm = np.concatenate([n, [[0, 1.0, 0]]])
    for extra, expect_up_open in ((tiny, True), (wall, False)):
        vv = np.concatenate([recv, extra])
        ff = np.concatenate([f, [np.arange(3) + len(recv)]])
        nn = np.concatenate([nrm, np.tile([0, 1.0, 0], (3, 1))])
        bits, _ = V.trace_cpu(vv, ff, nn, x, receivers=[len(recv) - 1], progress=False)
        up = V.unpack_bits(bits, len(x))[0]
        straight_up = int(np.argmax(x[:, 1]))
        assert up[straight_up] == expect_up_open


# -- slivers, near-degenerate and coplanar triangles ------------------------------------------

def _cpu_equals_brute(v, f, n, x, receivers=None, max_distance=math.inf):
    a, sa = V.trace_cpu(v, f, n, x, method="grid", receivers=receivers, max_distance=max_distance, progress=False)
    b, sb = V.trace_cpu(v, f, n, x, method="brute", receivers=receivers, max_distance=max_distance, progress=False)
    assert np.array_equal(a, b), f"{popcount(a ^ b)} bits differ between cpu and brute"
    assert sa["rays_traced"] == sb["rays_traced"]
    c, _ = V.trace_cpu(v, f, n, x, method="beam", receivers=receivers, max_distance=max_distance, progress=False)
    assert np.array_equal(c, b), f"{popcount(c ^ b)} bits differ between beams and brute"
    return a


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_slivers_and_near_degenerate_triangles(seed):
    rng = np.random.default_rng(seed)
    base = rng.uniform(-1, 1, size=(120, 3))
    axis = rng.normal(size=(120, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    side = np.cross(axis, rng.normal(size=(120, 3)))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    tris = []
    for eps in (1e-3, 1e-6, 1e-9, 0.0):  # needles: two long edges, one of width eps
        tris.append(np.stack([base, base + axis, base + axis + eps * side], axis=1))
    # near-collinear: the middle vertex off the line by eps relative to the length
    for eps in (1e-7, 1e-12):
        tris.append(np.stack([base - axis, base + eps * side, base + axis], axis=1))
    tris.append(np.stack([base, base + 1e-8 * axis, base + 1e-8 * side], axis=1))  # specks
    t = np.concatenate(tris)
    v = (t.reshape(-1, 3) @ rotation(seed).T).astype(np.float32).astype(np.float64)
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)
    n = rng.normal(size=v.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    x, w = designs.load(15)
    recv = rng.choice(len(v), 300, replace=False)
    bits = _cpu_equals_brute(v, f, n, x, receivers=recv)
    assert popcount(bits) > 0
    r = V.bake(v, f, n, x, w, progress=False)
    assert np.isfinite(r.ao()).all() and np.isfinite(r.ao_normalized()).all()
    assert (r.ao_normalized() >= 0).all() and (r.ao_normalized() <= 1 + 1e-12).all()


def test_coplanar_overlapping_triangles():
    rng = np.random.default_rng(7)
    g1 = trimesh.creation.box(extents=(2, 1e-9, 2)).subdivide().subdivide()
    # the same plane triangulated differently, rotated about its normal, and an exact duplicate
    g2 = g1.copy().apply_transform(trimesh.transformations.rotation_matrix(0.3, (0, 1, 0)))
    g3 = g1.copy()
    pieces = [g1, g2, g3]
    for k in range(20):  # overlapping squares on another plane, all in y = 0.7
        s = trimesh.creation.box(extents=(0.5, 0.0, 0.5))
        s.apply_translation((rng.uniform(-0.5, 0.5), 0.7, rng.uniform(-0.5, 0.5)))
        pieces.append(s)
    m = trimesh.util.concatenate(pieces)
    R = rotation(11)
    v = np.asarray(m.vertices) @ R.T
    f = np.asarray(m.faces, np.int32)
    # receivers between and on the planes, facing both ways
    p = np.column_stack([rng.uniform(-0.9, 0.9, 400), rng.choice([0.0, 0.35, 0.7, 1.0], 400), rng.uniform(-0.9, 0.9, 400)])
    nrm = np.where(rng.random(400)[:, None] < 0.5, 1.0, -1.0) * np.array([[0, 1.0, 0]])
    nrm = nrm + 0.2 * rng.normal(size=nrm.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    vv = np.concatenate([v, p @ R.T])
    nn = np.concatenate([np.asarray(m.vertex_normals) @ R.T, nrm @ R.T])
    x, _ = designs.load(21)
    bits = _cpu_equals_brute(vv, f, nn, x, receivers=np.arange(len(v), len(vv)))
    vis = V.unpack_bits(bits, len(x))
    between = (p[:, 1] == 0.35) & (np.abs(p[:, 0]) < 0.8) & (np.abs(p[:, 2]) < 0.8)
    # between the full ground (y = 0) and the squares (y = 0.7): nothing seen straight down
    down = int(np.argmin(x @ (R @ [0, 1.0, 0])))
    assert not vis[between, down].any()


# -- watertightness: grazing rays, shared edges and vertices ----------------------------------

@pytest.mark.parametrize("rotated", [False, True])
def test_no_ray_escapes_a_closed_cube_through_edges_vertices_or_grazing(rotated):
    cube = trimesh.creation.box(extents=(2, 2, 2)).subdivide().subdivide()  # shared edges on grid lines
    R = rotation(3) if rotated else np.eye(3)
    v = np.asarray(cube.vertices) @ R.T
    f = np.asarray(cube.faces, np.int32)
    edges = cube.edges_unique
    mid = 0.5 * (cube.vertices[edges[:, 0]] + cube.vertices[edges[:, 1]])
    rng = np.random.default_rng(4)
    # interior points: the centre, near a face (rays graze the faces they run along), near an edge
    # and a corner, and points on the planes through the cube's internal vertex grid
    # (farther from the walls than the origin offset, 256 float ulps of the extent ~ 3e-5 here: a
    # receiver closer than that to a wall is pushed through it by design)
    inside = np.array([[0, 0, 0], [0, 0, 1 - 1e-3], [0.5, 0.5, 0.5], [1 - 1e-3, 1 - 1e-3, 0],
                       [1 - 2e-3, 1 - 2e-3, 1 - 2e-3], [0.5, 0, 0], [0, -0.5, 0.5], [-0.999, 0.25, -0.5]])
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    escaped = 0
    traced = 0
    for p in inside:
        # directions from p exactly through the mesh's vertices and edge midpoints, the axes
        # (parallel to four faces) and random ones
        d = np.concatenate([cube.vertices - p, mid - p, axes, rng.normal(size=(2000, 3))])
        d = d[np.linalg.norm(d, axis=1) > 1e-9]
        d = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ R.T
        pr = p @ R.T
        verts = np.concatenate([v, np.tile(pr, (6, 1))])
        nrm = np.concatenate([np.asarray(cube.vertex_normals) @ R.T, axes @ R.T])
        recv = np.arange(len(v), len(v) + 6)
        bits, s = V.trace_cpu(verts, f, nrm, d, receivers=recv, progress=False)
        escaped += popcount(bits)
        traced += s["rays_traced"]
        brute, _ = V.trace_cpu(verts, f, nrm, d, receivers=recv, method="brute", progress=False)
        assert np.array_equal(bits, brute)
        beam, _ = V.trace_cpu(verts, f, nrm, d, receivers=recv, method="beam", progress=False)
        assert np.array_equal(beam, brute)
    assert traced > 50_000
    assert escaped == 0, f"{escaped} of {traced} rays escaped the closed cube"


def test_rays_along_a_face_plane():
    """Receivers lying in the plane of a ground made of triangles, with nodes exactly in that
    plane: cpu and brute agree bit for bit, and tilting the nodes slightly up opens them."""
    g = trimesh.creation.box(extents=(2, 1, 2)).subdivide().subdivide()
    v = np.asarray(g.vertices)
    f = np.asarray(g.faces, np.int32)
    top = np.flatnonzero(np.isclose(v[:, 1], 0.5))
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    flat = np.column_stack([np.cos(ang), np.zeros_like(ang), np.sin(ang)])
    up = np.column_stack([np.cos(ang) * 0.999, np.full_like(ang, math.sqrt(1 - 0.999 ** 2)), np.sin(ang) * 0.999])
    x = np.concatenate([flat, up])
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    n = np.tile([0.0, 1.0, 0.0], (len(v), 1))
    n[top] = [0.05, 1, 0.05] / np.linalg.norm([0.05, 1, 0.05])  # flat nodes on both sides of n.x = 0
    bits = _cpu_equals_brute(v, f, n, x, receivers=top)
    vis = V.unpack_bits(bits, len(x))
    front = (n[top] @ x.T) > 0
    assert vis[:, 64:][front[:, 64:]].all(), "rays rising off the top face must leave the box"


# -- float32 AO accumulation at N = 7939 -------------------------------------------------------

def _shader_ao_float32(normals, points, weights, vis) -> np.ndarray:
    """shaders/radiance.comp's AO sum emulated in numpy: for k = 0..N-1 in order, skip when
    c = dot(n, x_k) <= 0 or the bit is 0, else ao += w_k * c, all in float32; then ao *= 4."""
    n32 = normals.astype(np.float32)
    x32 = points.astype(np.float32)
    w32 = weights.astype(np.float32)
    ao = np.zeros(len(n32), np.float32)
    for k in range(len(x32)):
        c = n32[:, 0] * x32[k, 0] + n32[:, 1] * x32[k, 1] + n32[:, 2] * x32[k, 2]  # GLSL dot, no fma assumed
        term = np.where((c > 0) & vis[:, k], w32[k] * c, np.float32(0))
        ao = ao + term
    return ao * np.float32(4)


def test_float32_ao_sum_at_n7939_matches_float64():
    m = trimesh.creation.icosphere(2)
    base = trimesh.util.concatenate([m.copy().apply_translation((0, 1.0, 0)),
                                     trimesh.creation.box(extents=(4, 0.1, 4)).subdivide().subdivide()])
    v, f = np.asarray(base.vertices), np.asarray(base.faces, np.int32)
    n = np.asarray(base.vertex_normals)
    x, w = designs.load(125)
    assert len(x) == 7939
    r = V.bake(v, f, n, x, w, progress=False)
    vis = r.visible()
    ao64 = r.ao()
    ao32 = _shader_ao_float32(n, x, w, vis).astype(np.float64)
    ok = ao64 > 0.05
    rel = np.abs(ao32[ok] - ao64[ok]) / ao64[ok]
    # Each float32 add rounds by at most 2^-24 of the running sum: the worst case for N terms is
    # ~N * 2^-24 ~ 5e-4; rounding errors of a long sum mostly cancel, so the real error is far less.
    assert rel.max() < 1e-5, rel.max()
    assert np.abs(ao32 - ao64).max() < 2e-5


# -- extreme dynamic range --------------------------------------------------------------------

def _hdr_environments():
    sky = lighting.SkyEnv(elevation=30, azimuth=60, sun_ratio=1e5)
    const = lighting.ConstantEnv(color=np.array([1e-3, 1e-3, 1e-3]))
    const.lights = [lighting.SunLight(np.array([0.3, 1.0, 0.2]), np.array([1e2, 1e2, 1e2]), 0.27)]
    return [sky, const]


@pytest.mark.parametrize("t", [5, 21, 60])
def test_extreme_dynamic_range_light_at_nodes_is_finite_and_non_negative(t):
    x, _ = designs.load(t)
    for env in _hdr_environments():
        for yaw in (0.0, 13.7, 200.0):
            R = lighting.rotation_matrix(yaw, 20.0)
            for pre in (True, False):
                L = lighting.sample_at_nodes(env, x, R, prefilter=pre)
                assert np.isfinite(L).all() and (L >= 0).all(), (env.name, yaw, pre)
            sh = env.sh9(R)
            assert np.isfinite(sh).all()


@pytest.fixture(scope="module")
def gl(ctx):
    return ctx


def _small_stage():
    from sdprt.render import build_stage

    m = trimesh.creation.icosphere(2, radius=0.5).apply_translation((0, 0.5, 0))
    return build_stage(np.asarray(m.vertices), np.asarray(m.faces, np.int32), np.asarray(m.vertex_normals),
                       plane=True, plane_cells=8)


def test_extreme_dynamic_range_radiance_buffer(gl):
    st = _small_stage()
    r, res = baked_renderer(gl, st, t=21)
    for env in _hdr_environments():
        r.set_environment(env)
        for mode in ("ao", "diffuse", "glossy"):
            r.mode = mode
            for yaw in (0.0, 77.0):
                r.set_light_rotation(yaw, 15.0)
                r.update_radiance(np.array([0.0, 1.0, 3.0]), force=True)
                rad = r.vertex_radiance()
                assert np.isfinite(rad).all(), (env.name, mode)
                assert (rad[:, :3] >= 0).all(), (env.name, mode, rad[:, :3].min())
                assert rad[:, :3].max() > 0
    r.release()


# -- a long headless run ----------------------------------------------------------------------

def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    pytest.skip("no /proc/self/status")


def test_ten_thousand_frames_do_not_grow_memory(gl):
    """10,000 frames at 64x64 with the light turning every frame (the radiance pass reruns each
    time) and the image read back: resident memory after warm-up grows by less than 20 MB."""
    from sdprt.render import OffscreenTarget, OrbitCamera

    st = _small_stage()
    r, res = baked_renderer(gl, st, lighting.SkyEnv(), t=7)
    r.mode = "diffuse"
    cam = OrbitCamera(fov_y=40)
    cam.frame(st.center, st.radius, 1.0)
    target = OffscreenTarget(gl, (64, 64))
    for i in range(200):
        r.set_light_rotation(0.5 * i)
        r.render(cam, target)
        target.read()
    before = _rss_mb()
    updates = r.radiance_updates
    for i in range(10_000):
        r.set_light_rotation(0.37 * i)
        r.render(cam, target)
        img = target.read()
    grown = _rss_mb() - before
    assert r.radiance_updates - updates >= 9_000  # the light really moved: the compute pass ran
    assert img.mean() > 1
    assert grown < 20, f"resident memory grew by {grown:.1f} MB over 10,000 frames"
    r.release()


def test_renderer_ao_buffer_at_n7939_matches_float64(gl):
    """The compute shader's own float32 sum, read back from its radiance buffer."""
    from sdprt.render import build_stage

    m = trimesh.creation.icosphere(2, radius=0.5).apply_translation((0, 0.5, 0))
    st = build_stage(np.asarray(m.vertices), np.asarray(m.faces, np.int32), np.asarray(m.vertex_normals),
                     plane=True, plane_cells=8)
    r, res = baked_renderer(gl, st, lighting.ConstantEnv(), t=125)
    r.mode = "ao-only"
    r.update_radiance(np.array([0.0, 1.0, 3.0]), force=True)
    gpu = r.vertex_radiance()[:, 3].astype(np.float64)
    r.release()
    ao64 = res.ao()
    ok = ao64 > 0.05
    assert ok.sum() > 0.5 * len(ao64)
    rel = np.abs(gpu[ok] - ao64[ok]) / ao64[ok]
    # the stage's normals reach the shader as float32 too, so allow for that on top of the sum
    assert rel.max() < 1e-5, rel.max()
