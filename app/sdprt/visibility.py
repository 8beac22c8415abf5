"""Per-vertex visibility at the nodes of a point set, and the AO it gives.

Where a bit is born: `bake` hands validated arrays to a backend. The `brute` and `cpu` backends
(sdprt._core, cuda_ext/cpu) and `cuda` (cuda_ext/cuda) share the ray code of
cuda_ext/include/sdprt; `gl-depth` (sdprt.gl_depth) is the depth-buffer method of the paper."""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from . import backend_info as _backends
from .mesh import from_arrays

BACKENDS = (*_backends.NAMES, "auto")


def words_per_vertex(n: int) -> int:
    return (n + 31) // 32


def unpack_bits(bits: np.ndarray, n: int) -> np.ndarray:
    """(V, W) uint32 -> (V, n) bool, bit k of a vertex in word k // 32 at bit k % 32."""
    b = np.ascontiguousarray(bits, dtype="<u4")
    as_bytes = b.view(np.uint8).reshape(len(b), -1)
    return np.unpackbits(as_bytes, axis=1, bitorder="little")[:, :n].astype(bool)


def pack_bits(v: np.ndarray) -> np.ndarray:
    """(V, n) bool -> (V, ceil(n/32)) uint32; the inverse of unpack_bits."""
    v = np.asarray(v, dtype=bool)
    n = v.shape[1]
    w = words_per_vertex(n)
    padded = np.zeros((len(v), 32 * w), dtype=bool)
    padded[:, :n] = v
    return np.packbits(padded, axis=1, bitorder="little").view("<u4").reshape(len(v), w).astype(np.uint32)


def validate_points(points, weights=None) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {x.shape}")
    if len(x) == 0:
        raise ValueError("points: the point set is empty")
    if not np.isfinite(x).all():
        raise ValueError(f"points: row {int(np.flatnonzero(~np.isfinite(x).all(1))[0])} is not finite")
    norm = np.linalg.norm(x, axis=1)
    bad = np.abs(norm - 1.0) > 1e-6
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"points: row {i} is not a unit vector (|x| = {norm[i]:.9g})")
    if weights is None:
        w = np.full(len(x), 1.0 / len(x))
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (len(x),):
            raise ValueError(f"weights must have shape ({len(x)},), got {w.shape}")
        if not np.isfinite(w).all() or abs(w.sum() - 1.0) > 1e-9:
            raise ValueError(f"weights must be finite and sum to 1 (they sum to {w.sum():.12g})")
    return x, w


@dataclass
class BakeResult:
    bits: np.ndarray  # (V, W) uint32
    points: np.ndarray  # (N, 3) float64
    weights: np.ndarray  # (N,) float64, sum 1
    normals: np.ndarray  # (V, 3) float64
    backend: str
    max_distance: float = math.inf
    stats: dict = field(default_factory=dict)

    @property
    def n_points(self) -> int:
        return len(self.points)

    def visible(self) -> np.ndarray:
        return unpack_bits(self.bits, self.n_points)

    def _weighted_sums(self) -> tuple[np.ndarray, np.ndarray]:
        """(4 sum_k w_k V (n . x_k)_+, 4 sum_k w_k (n . x_k)_+) per vertex, in the core
        (cpu/ao_cpu.h): numpy's (V, N) cosines took 120-200 ms each on the bunny."""
        from . import _core

        return _core.ao_sums(np.ascontiguousarray(self.bits, np.uint32),
                             np.ascontiguousarray(self.normals, np.float64),
                             np.ascontiguousarray(self.points, np.float64),
                             np.ascontiguousarray(self.weights, np.float64))

    def ao(self) -> np.ndarray:
        """The paper's formula (3): A_p = 4 sum_k w_k V_p(x_k) (n_p . x_k)_+ (open vertex ~ 1)."""
        return self._weighted_sums()[0]

    def ao_normalized(self) -> np.ndarray:
        """A_p divided by 4 sum_k w_k (n_p . x_k)_+, so that an open vertex is exactly 1."""
        return self.ao_both()[1]

    def ao_both(self) -> tuple[np.ndarray, np.ndarray]:
        """(ao(), ao_normalized()) from one pass over the bits, for callers that want both."""
        vis, full = self._weighted_sums()
        out = np.zeros_like(vis)
        ok = full > 0
        out[ok] = vis[ok] / full[ok]
        return vis, out


def device_coordinates(vertices, center=None, e: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """float32 geometry relative to `center` (default: the middle of the bounding box) and scaled
    by 2^-e, taken in float64 before rounding: moving a scene far from the origin then costs no
    precision, and float32 holds the shape as well as it would at the origin (DESIGN.md invariant
    3). Coordinates that overflow float32 are refused."""
    v = np.asarray(vertices, dtype=np.float64)
    center = box_center(v) if center is None else np.asarray(center, dtype=np.float64)
    rel = unit_float32(v, center, e)
    if largest_magnitude(rel) >= 3.0e38:  # rounded to infinity, or within float32's last steps
        raise ValueError("coordinates relative to the scene centre overflow float32")
    return rel, center


def box_center(v: np.ndarray) -> np.ndarray:
    """The middle of the bounding box of (n, 3) float64 points (the origin for none). Per column:
    numpy's axis-0 reduction of an (n, 3) array took 20x as long (1.7 ms for buddha-100k)."""
    if not len(v):
        return np.zeros(3)
    return 0.5 * (np.array([v[:, a].min() for a in range(3)]) + np.array([v[:, a].max() for a in range(3)]))


def largest_magnitude(d: np.ndarray) -> float:
    """max |d| without an array of |d| (NaN if d holds one: numpy's max and min pass it on)."""
    return max(float(d.max()), -float(d.min())) if d.size else 0.0


def unit_exponent(vertices, center) -> int:
    """k such that (vertices - center) * 2^-k has its largest magnitude in [0.5, 1). Scaling by a
    power of two is exact in float32 and leaves every bit unchanged (the ray test, the offset and
    the grid all scale with it), while the unit range keeps the test's products of two and three
    coordinates clear of float32 underflow (extents below ~1e-13) and overflow (above ~1e12)."""
    m = largest_magnitude(np.asarray(vertices, dtype=np.float64) - np.asarray(center, dtype=np.float64))
    return math.frexp(m)[1] if m > 0 and math.isfinite(m) else 0


def unit_float32(vertices, center, e: int) -> np.ndarray:
    """(vertices - center) * 2^-e in float64, rounded once to float32. The product by a power of
    two is exact, as ldexp is, at a fifth of np.ldexp's time (the bunny's vertices 1.7 -> 0.3 ms);
    ldexp only where 2^-e itself would leave float64's range."""
    d = np.asarray(vertices, dtype=np.float64) - np.asarray(center, dtype=np.float64)
    if -1000 < e < 1000:
        d *= 2.0 ** -e
    else:
        d = np.ldexp(d, -e)
    return d.astype(np.float32, order="C")


def tracer_inputs(vertices, cell_size=0.0, max_distance=math.inf) -> tuple[np.ndarray, float, float, int]:
    """What every tracer (cpu, brute, cuda) is given: float32 geometry about its centre, scaled by
    a power of two (2^-e) to unit size, and the cell size and max_distance in those units; and e."""
    cell_size = float(cell_size)
    if not (math.isfinite(cell_size) and cell_size >= 0):
        raise ValueError(f"cell_size must be finite and >= 0 (0: chosen from the mesh), got {cell_size}")
    v = np.asarray(vertices, dtype=np.float64)
    center = box_center(v)
    e2 = unit_exponent(v, center)
    v32, _ = device_coordinates(v, center, e2)
    tmax = math.ldexp(float(max_distance), -e2) if math.isfinite(max_distance) else math.inf
    return v32, math.ldexp(float(cell_size), -e2), tmax, e2


def morton_order(points: np.ndarray, bits: int = 10) -> np.ndarray:
    """Permutation that sorts points along a Z-order curve. Tracing receivers (and storing
    triangles) in this order keeps neighbouring work on neighbouring cells and cache lines; the
    bits do not depend on it. Each coordinate is quantized to `bits` bits over the points' box and
    the interleaved codes sorted stably (in the core: cuda_ext/cpu/order_cpu.h)."""
    from . import _core

    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"morton_order: points must have shape (n, 3), got {p.shape}")
    return _core.morton_order(p, bits) if len(p) else np.zeros(0, np.int64)


def faces_in_z_order(vertices: np.ndarray, faces) -> np.ndarray:
    """int32 faces sorted along a Z-order curve of their first corners: a cell's triangles then
    sit close together in memory (locality only; the bits do not depend on it)."""
    f32 = np.ascontiguousarray(faces, dtype=np.int32)
    if not len(f32):
        return f32
    # np.take: a quarter of fancy indexing's time on rows (buddha-100k 1.3 -> 0.3 ms each)
    return np.take(f32, morton_order(np.take(vertices, f32[:, 0], axis=0)), axis=0)


def offset_scale(vertices32: np.ndarray) -> float:
    """The magnitude the ray-origin offset is relative to (cuda_ext/include/sdprt/offset.h)."""
    s = float(np.abs(vertices32).max()) if len(vertices32) else 1.0
    return s if s > 0 else 1.0


def resolve_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    if backend == "auto":
        return _backends.best_available()
    info = _backends.status(backend)
    if not info["available"]:
        raise RuntimeError(f"backend {backend!r} cannot run here: {info['reason']}")
    return backend


def bake(vertices, faces, normals=None, points=None, weights=None, backend: str = "sweep",
         max_distance: float = math.inf, cell_size: float = 0.0, threads: int = 0,
         progress: bool | None = None, gl_resolution: int | None = None) -> BakeResult:
    """Visibility bits of every vertex at every node of `points`.

    A bit is 1 iff n.x > 0 and no triangle meets the ray from the offset vertex along x within
    max_distance. `progress`: None shows a bar on stderr when the bake takes over a second."""
    if points is None:
        from . import designs

        points, weights = designs.load(21)
    mesh = from_arrays(vertices, faces, normals)
    x, w = validate_points(points, weights)
    max_distance = float(max_distance)
    if not (max_distance > 0):
        raise ValueError(f"max_distance must be positive, got {max_distance}")
    name = resolve_backend(backend)
    if name == "gl-depth":
        from . import gl_depth

        bits, stats = gl_depth.bake_depth(mesh.vertices, mesh.faces, mesh.normals, x, max_distance=max_distance,
                                          resolution=gl_resolution, progress=progress)
        return BakeResult(bits, x, w, mesh.normals, name, max_distance, stats)
    if name == "cuda":
        from . import cuda_backend

        bits, stats = cuda_backend.bake(mesh, x, max_distance, cell_size, progress)
        return BakeResult(bits, x, w, mesh.normals, name, max_distance, stats)
    if name == "sweep":
        bits, stats = trace_sweep(mesh.vertices, mesh.faces, mesh.normals, x, max_distance, cell_size=cell_size,
                                  threads=threads, progress=progress)
        return BakeResult(bits, x, w, mesh.normals, name, max_distance, stats)
    bits, stats = trace_cpu(mesh.vertices, mesh.faces, mesh.normals, x, max_distance,
                            method="brute" if name == "brute" else "grid", cell_size=cell_size,
                            threads=threads, progress=progress)
    return BakeResult(bits, x, w, mesh.normals, name, max_distance, stats)


def trace_cpu(vertices, faces, normals, points, max_distance=math.inf, method="grid", cell_size=0.0,
              threads=0, progress=None, receivers=None):
    """Bits of the vertices (or of the vertex indices `receivers`) against the whole mesh.

    method: "grid" (ray by ray through the hash grid: the `cpu` backend), "beam" (32 nearby
    receivers' rays along one node at a time through a hierarchy of the triangles,
    cuda_ext/include/sdprt/beam.h) or "brute"; the bits are the same."""
    from . import _core
    from .progress import progress_bar

    t0 = time.perf_counter()  # the build includes preparing and ordering the geometry
    v32, cell_size, tmax, e2 = tracer_inputs(vertices, cell_size, max_distance)
    f32 = faces_in_z_order(v32, faces)
    x = np.ascontiguousarray(points, dtype=np.float64)
    if cell_size > 0 and progress is not False:
        _note_a_slow_grid(_core.grid_entries_lower_bound(v32, f32, cell_size), math.ldexp(cell_size, e2))
    grid = _core.Grid(v32, f32, None, cell_size, int(threads))
    t1 = time.perf_counter()
    scale = offset_scale(v32)
    if receivers is None:
        pos, nrm = v32, np.ascontiguousarray(normals, dtype=np.float64)
    else:
        idx = np.asarray(receivers, dtype=np.int64)
        pos = np.ascontiguousarray(v32[idx])
        nrm = np.ascontiguousarray(np.asarray(normals, dtype=np.float64)[idx])
    order = np.ascontiguousarray(morton_order(pos), dtype=np.int64)
    n_recv = len(pos)
    bits = np.zeros((n_recv, words_per_vertex(len(x))), dtype=np.uint32)
    totals: dict = {}
    # about 25 calls: enough for a progress bar, few enough that the per-call checks of the
    # arrays (~0.6 ms on the bunny) stay out of the bake time
    chunk = max(1024, -(-n_recv // 25))
    with progress_bar(f"tracing ({method})", n_recv, enabled=progress is not False) as update:
        for r0 in range(0, n_recv, chunk):
            r1 = min(n_recv, r0 + chunk)
            s = _core.trace(grid, pos, nrm, x, bits, r0, r1, tmax, scale, None, None, method, int(threads), order)
            for k, val in s.items():
                totals[k] = totals.get(k, 0) + val
            update(r1)
    t2 = time.perf_counter()
    totals.update(seconds_build=(t1 - t0) if method in ("grid", "beam") else 0.0, seconds_trace=t2 - t1,
                  cell_size=math.ldexp(grid.cell_size, e2), occupied_cells=grid.occupied_cells, grid_entries=grid.entries)
    return bits, totals


# A grid of at least this many (cell, triangle) entries takes ten seconds or more to build here
# (about 0.5-1 us an entry on the 2-core development VM), with no bar: the build is one call.
SLOW_GRID_ENTRIES = 1e7


def _note_a_slow_grid(at_least: float, cell_size: float) -> None:
    """One line on stderr before a build that will take a while, which the user's cell_size chose."""
    if at_least >= SLOW_GRID_ENTRIES:
        print(f"sdprt: cell size {cell_size:.3g} makes a grid of at least {at_least:.3g} (cell, triangle) entries; "
              "building it may take minutes (leave the cell size out to let sdprt choose one from the mesh)",
              file=sys.stderr, flush=True)


def trace_sweep(vertices, faces, normals, points, max_distance=math.inf, cell_size=0.0, threads=0, progress=None):
    """Bits of every vertex by the sweep (cuda_ext/include/sdprt/sweep.h): node by node, all rays
    parallel, a 2D grid across each node; the same ray test, hence the same bits, as brute force."""
    from . import _core
    from .progress import progress_bar, run_polled, sweep_running

    t0 = time.perf_counter()
    v32, cell_size, tmax, e2 = tracer_inputs(vertices, cell_size, max_distance)
    f32 = faces_in_z_order(v32, faces)
    x = np.ascontiguousarray(points, dtype=np.float64)
    nrm = np.ascontiguousarray(normals, dtype=np.float64)
    order = np.ascontiguousarray(morton_order(v32), dtype=np.int64)
    sweep = _core.Sweep(v32, f32, v32, nrm, x, tmax, offset_scale(v32), cell_size, order, int(threads))
    t1 = time.perf_counter()
    n = len(x)
    # all nodes in one call (a call's last node keeps one thread waiting on the other), polled
    # for the progress bar from this thread
    with sweep_running(sweep):
        if progress is False:
            totals = sweep.run(0, n, int(threads))
        else:
            with progress_bar("tracing (sweep)", n, enabled=True) as update:
                totals = run_polled(lambda: sweep.run(0, n, int(threads)), lambda: sweep.nodes_done, update,
                                    sweep.cancel)
    bits = np.zeros((len(v32), words_per_vertex(n)), dtype=np.uint32)
    sweep.bits(bits, int(threads))
    t2 = time.perf_counter()
    totals.update(seconds_build=t1 - t0, seconds_trace=t2 - t1, cell_size=math.ldexp(sweep.cell_size, e2),
                  grid_entries=sweep.entries, seconds_binning_threads=sweep.seconds_binning)
    return bits, totals
