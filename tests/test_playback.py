"""Animated scenes on the renderer (render.playback): after a visibility step the compute pass's
per-vertex radiance equals the per-object formula with the object's node rotation R_o (and not
the one without it), only the changed visibility words go up (none for a frame where nothing
moved), the GPU's bits equal the stepped bits, and geometry follows the scene."""

import math

import numpy as np
import pytest

from sdprt import lighting
from sdprt.visibility import unpack_bits




def session(ctx, name, t=7):
    from sdprt.render.session import RenderSession

    s = RenderSession(ctx, name, t=t)
    s.bake(progress=False)
    assert s.animated and s.playback is not None
    return s


def gpu_bits(r):
    return np.frombuffer(r._bufs["bits"].read(), dtype=np.uint32).reshape(r.stage.n_vertices, -1)


def reference(s, eye=None, rotate_light=True, rotate_dirs=True, shininess=None):
    """numpy: B_p = 4 a sum_k w_k L_k^(o) V_p(x_k) (n_p . R_o x_k)_+ (+ the glossy lobe)."""
    r, dyn = s.renderer, s.playback.dyn
    pts, w = dyn.points, dyn.weights
    vis = unpack_bits(dyn.bits(), len(pts))
    t = dyn.t
    out = []
    for o, ob in enumerate(dyn.objects):
        Ro = dyn.rotations()[o]
        dirs = pts @ Ro.T if rotate_dirs else pts
        Lo = lighting.sample_at_nodes(r.env, pts, (Ro.T if rotate_light else np.eye(3)) @ r.rotation).astype(float)
        a, b = dyn.offsets[o], dyn.offsets[o + 1]
        n = ob.world_normals(t)
        mat = r.stage.material[a:b].astype(float)
        cos = np.maximum(n @ dirs.T, 0) * vis[a:b]
        val = 4 * mat[:, :3] * ((cos * w) @ Lo)
        if shininess is not None:
            view = eye - ob.world_vertices(t)
            view /= np.linalg.norm(view, axis=1, keepdims=True)
            refl = 2 * (n * view).sum(1, keepdims=True) * n - view
            lobe = (shininess + 2) / (2 * math.pi) * np.maximum(refl @ dirs.T, 0) ** shininess
            val = val + mat[:, 3:4] * 4 * math.pi * ((cos * lobe * w) @ Lo)
        out.append(val)
    return np.concatenate(out)


def rel_err(gpu, ref):
    return np.abs(gpu - ref).max() / np.abs(ref).max()


def test_rotating_object_radiance_uses_its_node_rotation(ctx):
    s = session(ctx, "spin")
    r = s.renderer
    s.update_scene(1.25)  # spot has turned 75 degrees
    R = s.playback.dyn.rotations()
    spot = [o.name for o in s.playback.dyn.objects].index("spot")
    assert not np.allclose(R[spot], np.eye(3), atol=0.1)
    np.testing.assert_array_equal(r.object_rotations(), R)
    r.set_rotation_matrix(lighting.rotation_matrix(33.0, 8.0))
    eye = np.array([0.5, 1.8, 4.5])
    r.mode = "diffuse"
    assert r.update_radiance(eye)
    gpu = r.vertex_radiance()[:, :3].astype(float)
    assert rel_err(gpu, reference(s)) < 1e-3
    a, b = s.playback.offsets[spot], s.playback.offsets[spot + 1]
    # the same sums without R_o in the light, or without it in the directions, are far off on spot
    for wrong in (reference(s, rotate_light=False), reference(s, rotate_dirs=False)):
        assert rel_err(gpu[a:b], wrong[a:b]) > 2e-2
    r.mode, r.shininess = "glossy", 16.0
    assert r.update_radiance(eye)
    gpu = r.vertex_radiance()[:, :3].astype(float)
    assert rel_err(gpu, reference(s, eye, shininess=16.0)) < 1e-3
    # AO in world terms equals the rotation-invariant AO of the local frame
    r.mode = "ao-only"
    r.update_radiance(eye)
    np.testing.assert_allclose(r.vertex_radiance()[:, 3], s.playback.dyn.ao(), rtol=1e-4, atol=1e-5)


def test_uploads_only_changed_words_and_nothing_for_a_still_frame(ctx):
    from sdprt.render import OffscreenTarget

    s = session(ctx, "default")
    r = s.renderer
    cam = s.default_camera(4 / 3)
    target = OffscreenTarget(ctx, (40, 30))
    r.render(cam, target)
    np.testing.assert_array_equal(gpu_bits(r), s.playback.dyn.bits())
    for t in (0.5, 1.0, 4.0, 0.25):  # forward, far ahead, and back
        w0, u0 = r.words_uploaded, r.radiance_updates
        snap = s.update_scene(t)
        assert len(snap.changed) > 0  # the moon's shadow moved
        assert r.words_uploaded - w0 == len(snap.changed) == s.playback.last_words_uploaded
        r.render(cam, target)
        assert r.radiance_updates == u0 + 1
        np.testing.assert_array_equal(gpu_bits(r), s.playback.dyn.bits())
        want = np.concatenate([o.world_vertices(t) for o in s.playback.dyn.objects])
        np.testing.assert_allclose(r.stage.vertices, want)
        got = np.frombuffer(r._bufs["pos"].read(), dtype=np.float32).reshape(-1, 4)[:, :3]
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    # the same time again: nothing moved, nothing goes up, the radiance is not recomputed
    w0, u0, g0 = r.words_uploaded, r.radiance_updates, r.geometry_uploads
    snap = s.update_scene(0.25)
    assert snap.report.rays_traced == 0 and len(snap.changed) == 0
    r.render(cam, target)
    r.render(cam, target)
    assert (r.words_uploaded, r.radiance_updates, r.geometry_uploads) == (w0, u0, g0)


def test_update_bits_coalesces_runs_and_checks_indices(ctx):
    from sdprt import designs
    from sdprt.render import Renderer, build_stage

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]])
    f = np.array([[0, 1, 2], [1, 3, 2]], np.int32)
    n = np.tile([0, 0, 1.0], (4, 1))
    r = Renderer(ctx)
    r.set_stage(build_stage(v, f, n, plane=False))
    r.set_points(*designs.load(11))  # N = 70: 3 words per vertex, 12 in all
    r.set_bits(np.zeros((4, 3), np.uint32))
    w0, b0 = r.words_uploaded, r.bit_writes
    idx = np.array([7, 2, 3, 4, 11])
    assert r.update_bits(idx, idx * 10) == 5
    assert r.words_uploaded - w0 == 5 and r.bit_writes - b0 == 3  # runs 2-4, 7, 11
    want = np.zeros(12, np.uint32)
    want[idx] = idx * 10
    np.testing.assert_array_equal(gpu_bits(r).ravel(), want)
    assert r.update_bits([], []) == 0 and r.words_uploaded - w0 == 5
    with pytest.raises(ValueError, match="out of range"):
        r.update_bits([12], [1])
    with pytest.raises(ValueError, match="twice"):
        r.update_bits([1, 1], [1, 2])
    with pytest.raises(ValueError, match="object offsets"):
        r.set_objects([0, 3])
    r.set_objects([0, 1, 4])
    with pytest.raises(ValueError, match="shape"):
        r.set_object_rotations(np.eye(3)[None])
    with pytest.raises(ValueError, match="rotation"):
        r.set_object_rotations(np.stack([np.eye(3), 2 * np.eye(3)]))
