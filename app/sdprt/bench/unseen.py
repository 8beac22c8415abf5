"""Issue 3's check on meshes the project was never tuned on: procedural meshes unlike the shipped
ones (a torus knot's tube wound close to itself, a terrain of sharp bumps, a city of boxes standing
on a plate, and that terrain shrunk and moved far from the origin), each baked by the `cpu` backend
at the t = 21 design. Against Embree on the same hemisphere rays: the share of the bits that differ;
against Embree at t = 125: the normalized AO's RMSE; against `brute`: equality on a subsample. The
far terrains are also compared with the same terrain at the origin, which is the truth there. sdprt
traces in coordinates relative to the scene's centre, taken in float64 before they are rounded
(visibility.device_coordinates), so a move costs it nothing; Embree is given the coordinates as
they are, the reference's offset (a fixed 1e-5 of the diagonal) is below their float spacing, its
origins stay on the surface and it counts the receivers' own triangles as hits (as it does at the
origin with no offset: 99% of the rays blocked). Where the AO misses 0.012, sdprt also bakes the
mesh at t = 125, which says whose error it is: the tracer's (far from Embree's t = 125) or the
t = 21 cubature's (far from sdprt's own t = 125). Each row also has the error as sdprt estimates it
without any reference (sdprt.error_estimate: one more bake with the design turned at random)."""

from __future__ import annotations

import numpy as np

from .. import designs, mesh as M
from ..error_estimate import estimate_ao_error
from ..visibility import BakeResult, bake, pack_bits, trace_cpu, unpack_bits
from . import peers


def _grid_faces(nu: int, nv: int, wrap_u: bool, wrap_v: bool) -> np.ndarray:
    i, j = np.meshgrid(np.arange(nu if wrap_u else nu - 1), np.arange(nv if wrap_v else nv - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a, b = i * nv + j, ((i + 1) % nu) * nv + j
    c, d = ((i + 1) % nu) * nv + (j + 1) % nv, i * nv + (j + 1) % nv
    return np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)]).astype(np.int64)


def torus_knot(p: int = 2, q: int = 3, nu: int = 600, nv: int = 24, r: float = 0.25):
    """A tube of radius r around the (p, q) torus knot, its strands 0.5-1 apart: deep, narrow gaps."""
    u = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    c = np.stack([(2 + np.cos(q * u)) * np.cos(p * u), (2 + np.cos(q * u)) * np.sin(p * u), np.sin(q * u)], 1)
    t = np.roll(c, -1, 0) - np.roll(c, 1, 0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.cross(t, [0.0, 0.0, 1.0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    b = np.cross(t, n)
    v = np.linspace(0, 2 * np.pi, nv, endpoint=False)
    ring = np.cos(v)[None, :, None] * n[:, None] + np.sin(v)[None, :, None] * b[:, None]
    return (c[:, None] + r * ring).reshape(-1, 3), _grid_faces(nu, nv, True, True)


def terrain(n: int = 110, seed: int = 3):
    """A height field of 30 Gaussian bumps, some sharp: grazing rays along the ground, +Y up."""
    rng = np.random.default_rng(seed)
    g = np.linspace(-1, 1, n)
    X, Z = np.meshgrid(g, g, indexing="ij")
    a, cx, cz, s = (rng.uniform(0.05, 0.4, 30), rng.uniform(-1, 1, 30), rng.uniform(-1, 1, 30),
                    rng.uniform(0.002, 0.05, 30))
    Y = (a[:, None, None] * np.exp(-((X - cx[:, None, None]) ** 2 + (Z - cz[:, None, None]) ** 2) / s[:, None, None])).sum(0)
    f = _grid_faces(n, n, False, False)
    return np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1), f


def city(k: int = 60, seed: int = 4):
    """k boxes standing on a plate, some overlapping: coplanar faces, T-junctions, closed corners."""
    import trimesh

    rng = np.random.default_rng(seed)
    parts = [trimesh.creation.box(extents=(4.0, 0.05, 4.0))]
    for _ in range(k):
        e = np.array([rng.uniform(0.1, 0.5), rng.uniform(0.2, 1.5), rng.uniform(0.1, 0.5)])
        b = trimesh.creation.box(extents=e)
        b.apply_translation([rng.uniform(-1.7, 1.7), 0.025 + e[1] / 2, rng.uniform(-1.7, 1.7)])
        parts.append(b.subdivide().subdivide())
    m = trimesh.util.concatenate(parts)
    return np.asarray(m.vertices), np.asarray(m.faces)


def far(v: np.ndarray, size: float, distance: float) -> np.ndarray:
    """v scaled to `size` across and moved `distance` times that size from the origin."""
    v = np.asarray(v, np.float64)
    v = (v - v.mean(0)) * (size / float(np.ptp(v, axis=0).max()))
    return v + distance * size * np.array([0.6, -0.7, 0.4]) / np.linalg.norm([0.6, -0.7, 0.4])


def meshes(small: bool = False) -> dict:
    """name -> (vertices, faces, name of the same mesh at the origin or None)."""
    t = terrain(40 if small else 80)
    out = {"torus-knot": torus_knot(nu=150 if small else 600, nv=12 if small else 24) + (None,)}
    if not small:
        out["terrain"] = terrain(110) + (None,)
        out["city"] = city() + (None,)
    out["small-terrain"] = (far(t[0], 2e-3, 0.0), t[1], None)
    for d in (1e4, 1e6):
        out[f"small-terrain at {d:.0e} sizes"] = (far(t[0], 2e-3, d), t[1], "small-terrain")
    return out


def _embree_ao_normalized(m, points, weights) -> np.ndarray:
    """The normalized AO of Embree's bits at `points` (the hemisphere rays), by BakeResult's own
    formula."""
    rays, vi, ki = peers.hemisphere_rays(m.vertices, m.normals, points)
    occ, _, _ = peers.embree_occlusion(m.vertices, m.faces, rays, repeat=1)
    open_ = np.zeros((m.n_vertices, len(points)), bool)
    open_[vi, ki] = ~occ
    return BakeResult(pack_bits(open_), points, weights, m.normals, "embree").ao_normalized()


def run(log=print, small: bool = False, t_ref: int = 125, brute_subset: int = 300) -> list[dict]:
    have_embree, why = peers.embree_available()
    x, w = designs.load(21)
    xr, wr = designs.load(t_ref)
    rng = np.random.default_rng(0)
    rows, bits_of = [], {}
    for name, (v, f, twin) in meshes(small).items():
        m = M.from_arrays(v, f, name=name)
        r = bake(m.vertices, m.faces, m.normals, x, w, backend="cpu", progress=False)
        bits_of[name] = r.bits
        aon = r.ao_normalized()
        row = {"mesh": name, "vertices": m.n_vertices, "faces": m.n_faces, "seconds": r.stats["seconds_build"] + r.stats["seconds_trace"],
               "ao_normalized_mean": float(aon.mean()),
               # the error as a user gets it without a reference: one more bake, the design turned
               "ao_rmse_estimate": estimate_ao_error(m.vertices, m.faces, r, progress=False).rmse}
        idx = rng.choice(m.n_vertices, size=min(brute_subset, m.n_vertices), replace=False)
        a, _ = trace_cpu(m.vertices, m.faces, m.normals, x, receivers=idx, progress=False)
        b, _ = trace_cpu(m.vertices, m.faces, m.normals, x, method="brute", receivers=idx, progress=False)
        row["brute_equal"] = bool(np.array_equal(a, b))
        if twin is not None:
            row["bits_differing_from_origin"] = int(np.unpackbits((r.bits ^ bits_of[twin]).view(np.uint8)).sum())
        if have_embree:
            rays, vi, ki = peers.hemisphere_rays(m.vertices, m.normals, x)
            occ, _, _ = peers.embree_occlusion(m.vertices, m.faces, rays, repeat=1)
            ours = unpack_bits(r.bits, len(x))[vi, ki]
            row["embree_bits_differing"] = float(np.mean(ours == occ))  # ours: open; occ: blocked
            ref = _embree_ao_normalized(m, xr, wr)
            row[f"rmse_vs_embree_t{t_ref}"] = rmse = float(np.sqrt(np.mean((aon - ref) ** 2)))
            if rmse > 0.012 and twin is None:  # whose error: sdprt's own bake at t_ref says
                own = bake(m.vertices, m.faces, m.normals, xr, wr, backend="sweep", progress=False).ao_normalized()
                row[f"rmse_t{t_ref}_vs_embree_t{t_ref}"] = float(np.sqrt(np.mean((own - ref) ** 2)))
                row[f"rmse_vs_own_t{t_ref}"] = float(np.sqrt(np.mean((aon - own) ** 2)))
        else:
            row["embree"] = why
        log(f"  unseen {name}: " + ", ".join(f"{k} {v}" for k, v in row.items() if k != "mesh"))
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    def pct(x):
        return "-" if x is None else f"{100 * x:.4f}%"

    def num(x, fmt="{:.4f}"):
        return "-" if x is None else fmt.format(x)

    t_key = next((k for r in rows for k in r if k.startswith("rmse_vs_embree_t")), "rmse_vs_embree_t125")
    L = ["| mesh | V | F | cpu bake s | bits differing from Embree's, same rays | normalized AO RMSE vs Embree "
         f"t = {t_key.rsplit('t', 1)[1]} | the same, estimated without a reference | cpu = brute (subsample) | "
         "bits differing from the same mesh at the origin |",
         "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['mesh']} | {r['vertices']} | {r['faces']} | {r['seconds']:.2f} | {pct(r.get('embree_bits_differing'))} | "
                 f"{num(r.get(t_key))} | {num(r.get('ao_rmse_estimate'))} | {r['brute_equal']} | "
                 f"{r.get('bits_differing_from_origin', '-')} |")
    return "\n".join(L)
