"""The gl-depth backend (sdprt.gl_depth) against the exact cpu bits and against analytic cases.

gl-depth answers each node with the texel its direction falls in, so it may differ from the
tracers near silhouettes; the bounds below come from measurements (see the constants)."""

import math

import numpy as np
import pytest
import trimesh

from sdprt import gl_depth, visibility
from sdprt.mesh import load_mesh
from sdprt.resources import resource_path
from sdprt.visibility import BakeResult, pack_bits, unpack_bits

# Measured with the t = 21 design at the default resolution (128): normalized-AO RMSE 0.003 and
# hemisphere-bit disagreement 0.1-0.2% on these meshes (0.5-0.6% at resolution 32). The bounds
# leave room for other GL drivers' rasterization rules, and stay far under the goal RMSE 0.02.
AO_RMSE_GOAL = 0.02
BIT_DISAGREEMENT_MAX = 0.006


@pytest.fixture(scope="module")
def ctx():
    try:
        c = gl_depth.create_context()
    except Exception as e:  # no EGL / no GL 4.3 on this machine
        pytest.skip(f"gl-depth needs an OpenGL 4.3 context: {e}")
    yield c
    c.release()


def sphere_on_plane():
    plane = trimesh.creation.box((4.0, 0.02, 4.0))
    plane.apply_translation((0.0, -0.51, 0.0))
    ball = trimesh.creation.icosphere(3, radius=0.5)
    m = trimesh.util.concatenate([ball, plane])
    m.apply_translation((0.0, 0.3, 0.0))
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int32), np.asarray(m.vertex_normals, float)


def gl_result(ctx, v, f, n, points, weights, **kw):
    bits, stats = gl_depth.bake_depth(v, f, n, points, ctx=ctx, progress=False, **kw)
    rows = n if kw.get("receivers") is None else n[np.asarray(kw["receivers"])]
    return BakeResult(bits, points, weights, rows, "gl-depth", kw.get("max_distance", math.inf), stats)


def accuracy(ref, test):
    err = test.ao_normalized() - ref.ao_normalized()
    front = gl_depth.hemisphere_mask(ref.normals, ref.points)
    differ = unpack_bits(ref.bits, ref.n_points) != unpack_bits(test.bits, test.n_points)
    return float(np.sqrt(np.mean(err ** 2))), float(differ[front].mean())


def grid_plane(size=10.0, n=8, y=0.0):
    """A flat square in the XZ plane, normals +Y, with a vertex at its centre (index returned)."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    gx, gz = np.meshgrid(xs, xs, indexing="ij")
    v = np.stack([gx.ravel(), np.full(gx.size, y), gz.ravel()], 1)
    idx = np.arange(v.shape[0]).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)]).astype(np.int32)
    nrm = np.tile([0.0, 1.0, 0.0], (len(v), 1))
    return v, f, nrm, int(idx[n // 2, n // 2])


def test_ao_matches_cpu_on_sphere_on_plane(ctx, t21):
    v, f, n = sphere_on_plane()
    p, w = t21
    ref = visibility.bake(v, f, n, p, w, backend="cpu", progress=False)
    test = visibility.bake(v, f, n, p, w, backend="gl-depth", progress=False)
    rmse, disagree = accuracy(ref, test)
    assert rmse <= AO_RMSE_GOAL
    assert disagree <= BIT_DISAGREEMENT_MAX
    # The sphere shadows the plane: the comparison is not between two all-open answers.
    assert ref.ao_normalized().min() < 0.5
    assert test.stats["rays_skipped_hemisphere"] == ref.stats["rays_skipped_hemisphere"]
    assert test.stats["rays_traced"] + test.stats["rays_skipped_hemisphere"] == len(v) * len(p)


def test_ao_matches_cpu_on_spot_subsample(ctx, t21):
    mesh = load_mesh(resource_path("scenes", "meshes/spot.obj"))
    p, w = t21
    recv = np.arange(0, mesh.n_vertices, 7)
    ref_all = visibility.bake(mesh.vertices, mesh.faces, mesh.normals, p, w, backend="cpu", progress=False)
    ref = BakeResult(ref_all.bits[recv], p, w, mesh.normals[recv], "cpu")
    test = gl_result(ctx, mesh.vertices, mesh.faces, mesh.normals, p, w, receivers=recv)
    rmse, disagree = accuracy(ref, test)
    assert rmse <= AO_RMSE_GOAL
    assert disagree <= BIT_DISAGREEMENT_MAX


def test_error_does_not_grow_with_resolution(ctx, t21):
    v, f, n = sphere_on_plane()
    p, w = t21
    ref = visibility.bake(v, f, n, p, w, backend="cpu", progress=False)
    err = {r: accuracy(ref, gl_result(ctx, v, f, n, p, w, resolution=r)) for r in (32, 64, 128)}
    rmse = [err[r][0] for r in (32, 64, 128)]
    bits = [err[r][1] for r in (32, 64, 128)]
    # Finer texels halve the band around silhouettes where a texel and its node disagree; allow
    # some noise from step to step but require the overall trend.
    assert rmse[1] <= 1.25 * rmse[0] and rmse[2] <= 1.25 * rmse[1]
    assert bits[2] < bits[0]


def test_vertex_on_large_plane_is_open(ctx, t21):
    v, f, n, centre = grid_plane()
    p, w = t21
    res = gl_result(ctx, v, f, n, p, w, receivers=[centre])
    assert res.ao_normalized()[0] == 1.0
    assert np.array_equal(unpack_bits(res.bits, len(p))[0], p[:, 1] > 0)


def test_vertex_inside_closed_box_sees_nothing(ctx, t21):
    box = trimesh.creation.box((2.0, 2.0, 2.0))
    ball = trimesh.creation.icosphere(1, radius=0.3)
    ball.apply_translation((0.2, -0.1, 0.3))
    m = trimesh.util.concatenate([ball, box])
    inner = np.arange(len(ball.vertices))
    p, w = t21
    res = gl_result(ctx, np.asarray(m.vertices), np.asarray(m.faces, np.int32), np.asarray(m.vertex_normals),
                    p, w, receivers=inner)
    assert res.stats["rays_traced"] > 0
    assert not res.bits.any()


def test_max_distance_ignores_occluders_beyond_it(ctx, t21):
    v0, f0, n0, centre = grid_plane()
    v1, f1, n1, _ = grid_plane(size=4.0, y=1.0)
    v = np.concatenate([v0, v1])
    f = np.concatenate([f0, f1 + len(v0)]).astype(np.int32)
    n = np.concatenate([n0, -n1])
    p, w = t21
    near = gl_result(ctx, v, f, n, p, w, receivers=[centre], max_distance=0.9)
    assert near.ao_normalized()[0] == 1.0  # the plate is at least 1 away

    far = gl_result(ctx, v, f, n, p, w, receivers=[centre], max_distance=1.6)
    vis = unpack_bits(far.bits, len(p))[0]
    up = p[:, 1]
    # distance to the plate's plane along each node, and how far from the axis it meets the plane
    # (infinite for the nodes that point away from it)
    dist = np.full(len(p), np.inf)
    lateral = np.full(len(p), np.inf)
    ahead = up > 0
    dist[ahead] = 1.0 / up[ahead]
    lateral[ahead] = np.abs(p[ahead][:, [0, 2]] * dist[ahead, None]).max(1)
    # Away from the texel-sized borders (the distance bound and the plate's edge) the answer is exact.
    hit = (dist < 1.6 * 0.97) & (lateral < 2.0 * 0.97)
    miss = (up > 0) & ((dist > 1.6 * 1.03) | (lateral > 2.0 * 1.03))
    assert hit.sum() > 10 and miss.sum() > 10
    assert not vis[hit].any()
    assert vis[miss].all()


def test_bit_layout_and_padding(ctx):
    v, f, n, centre = grid_plane()
    rng = np.random.default_rng(3)
    for count in (1, 31, 32, 33, 70):
        p = rng.normal(size=(count, 3))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        bits, _ = gl_depth.bake_depth(v, f, n, p, ctx=ctx, progress=False, receivers=[centre, 0])
        assert bits.dtype == np.uint32 and bits.shape == (2, (count + 31) // 32)
        # An open vertex on the plane sees exactly the upper nodes: bit k in word k // 32, bit k % 32.
        assert np.array_equal(bits[0], pack_bits((p[:, 1] > 0)[None])[0])
        if count % 32:
            assert (bits[:, -1] >> np.uint32(count % 32)).max() == 0


def test_all_vertices_by_default_and_batches_agree(ctx, t21):
    v, f, n = sphere_on_plane()
    p, w = t21
    whole, stats = gl_depth.bake_depth(v, f, n, p, ctx=ctx, progress=False)
    assert whole.shape == (len(v), 8)
    batched, bstats = gl_depth.bake_depth(v, f, n, p, ctx=ctx, progress=False, batch=37)
    assert bstats["batch_size"] == 37 and stats["batch_size"] > 37
    assert np.array_equal(whole, batched)
    assert stats["resolution"] == gl_depth.DEFAULT_RESOLUTION


def test_scale_and_translation_do_not_change_bits(ctx, t21):
    v, f, n = sphere_on_plane()
    p, _ = t21
    base, _ = gl_depth.bake_depth(v, f, n, p, ctx=ctx, progress=False, resolution=64)
    for scale, shift in ((1e-4, 0.0), (1e4, 0.0), (1.0, 1e4)):
        moved, _ = gl_depth.bake_depth(v * scale + shift, f, n, p, ctx=ctx, progress=False, resolution=64)
        differ = unpack_bits(base, len(p)) != unpack_bits(moved, len(p))
        # Only float32 rounding differs between the copies; it may flip a node lying on a texel edge.
        assert differ.mean() <= 1e-4


@pytest.mark.parametrize("bad", [4, 7, 2049, 64.5, "64", True])
def test_bad_resolution_is_refused(bad):
    v, f, n, _ = grid_plane()
    with pytest.raises(ValueError, match="resolution"):
        gl_depth.bake_depth(v, f, n, np.array([[0.0, 1.0, 0.0]]), resolution=bad)


def test_bad_receivers_are_refused(ctx):
    v, f, n, _ = grid_plane()
    with pytest.raises(ValueError, match="receivers"):
        gl_depth.bake_depth(v, f, n, np.array([[0.0, 1.0, 0.0]]), ctx=ctx, receivers=[len(v)])
