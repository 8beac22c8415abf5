"""Random malformed and extreme arguments into every entry of sdprt._core.

    python tests/core_fuzz.py SEED CASES [SECONDS]

Each case builds random geometry (soups of up to 40 triangles at scales 1e-6 to 1e6, with now and
then a huge, tiny or non-finite coordinate, a degenerate mesh or a face index out of range),
receivers, nodes (now and then one that is not a unit vector) and arguments (cell sizes from far
too fine to far too coarse, thread counts, receiver ranges, masks, orders, excludes, max
distances, offset scales), now and then an array one row short, one row long or of the wrong
width, and calls one entry: Grid, Grid.update (then retrace), trace, retrace, retrace_rule,
Sweep (run, bits), front_words, ao_sums, morton_order, ray_triangle_hits, area_weighted_normals,
grid_entries_lower_bound. Every call
must return or raise one of Python's ordinary errors. A crash ends the process, and a call that
runs past 60 s ends it through faulthandler; either way the last line of stdout names the case, and
the test (test_core_input.py) fails with it. Prints one JSON line of counts at the end.
"""
import faulthandler
import json
import math
import sys
import time
import warnings

import numpy as np

from sdprt import _core as C

ALLOWED = (ValueError, TypeError, RuntimeError, MemoryError, OverflowError, IndexError)


class Case:
    def __init__(self, rng):
        self.rng = rng

    def weird_float(self):
        return float(self.rng.choice([0.0, -0.0, 1.0, -1.0, 1e-45, 1e-30, 1e-7, 0.5, 3.0, 1e7, 1e20, 1e30, 3e38,
                                      -3e38, math.inf, -math.inf, math.nan, 2.0 ** 19, 2.0 ** -19]))

    def weird_int(self):
        return int(self.rng.choice([0, 1, -1, 2, 3, 7, 31, 32, 33, 4096, 4097, 2 ** 31 - 1, -2 ** 31, 10 ** 6, -10]))

    def maybe(self, x, p=0.5):
        return x if self.rng.random() < p else None

    def misshape(self, a, dtype):
        """Now and then one row short, one row long, or a column too many."""
        if a is None or self.rng.random() < 0.85:
            return a
        k = self.rng.integers(3)
        if k == 0:
            return np.ascontiguousarray(a[: max(len(a) - 1, 0)], dtype=dtype)
        if k == 1:
            return np.ascontiguousarray(np.concatenate([a, a[:1]]) if len(a) else a, dtype=dtype)
        return np.zeros((len(a), a.shape[1] + 1) if a.ndim == 2 else (len(a) + 2,), dtype)

    def mesh(self):
        rng = self.rng
        nt = int(rng.integers(0, 40))
        nv = max(3 * nt, int(rng.integers(0, 5)))
        v = (rng.normal(size=(nv, 3)) * 10.0 ** rng.uniform(-6, 6)).astype(np.float32)
        if nv and rng.random() < 0.2:
            v[rng.integers(nv)] = self.weird_float()
        if nv and rng.random() < 0.1:
            v[:] = v[0]
        f = rng.integers(0, max(nv, 1), size=(nt, 3)).astype(np.int32)
        if nt and rng.random() < 0.1:
            f[rng.integers(nt), rng.integers(3)] = self.weird_int() % 2 ** 31 * (1 if rng.random() < 0.5 else -1)
        return v, f

    def nodes(self):
        rng = self.rng
        n = int(rng.choice([0, 1, 5, 31, 32, 33, 70]))
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        if n and rng.random() < 0.2:
            d[rng.integers(n)] = rng.choice([0.0, 1e-300, 1e300, math.nan, 2.0]) if rng.random() < 0.3 else d[0] * (1 + 1e-7)
        return np.ascontiguousarray(d)

    def receivers(self, v):
        rng = self.rng
        n = int(rng.integers(0, 20))
        if len(v) and rng.random() < 0.7:
            p = v[rng.integers(0, len(v), n)]
        else:
            p = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-3, 3)
        nrm = rng.normal(size=(n, 3))
        if n and rng.random() < 0.2:
            nrm[rng.integers(n)] = rng.choice([0.0, math.nan, 1e300])
        return np.ascontiguousarray(p, dtype=np.float32), np.ascontiguousarray(nrm)

    def make(self):
        """(name, call) of one random case."""
        rng, S = self.rng, self.misshape
        what = str(rng.choice(["grid", "trace", "retrace", "rule", "sweep", "update", "front", "morton", "hits",
                               "normals", "bound", "ao"]))
        v, f = self.mesh()
        finite = np.isfinite(v).all(axis=1)
        # the extent of the corners the grid bins (the faces' vertices, where the indices are in
        # range), which decides how many cells a cell size makes: the vertices' own extent can be far
        # larger, and a "far too fine" cell then made a legal grid of ~10^8 entries (seed 2425, case
        # 1189: two minutes)
        used = np.zeros(len(v), bool)
        if f.ndim == 2 and f.size and np.issubdtype(f.dtype, np.integer):
            ok = ((f >= 0) & (f < len(v))).all(axis=1)
            used[f[ok].ravel()] = True
        corners = finite & used if (finite & used).any() else finite
        ext = float(np.ptp(v[corners], axis=0).max()) if corners.any() else 1.0
        bulk = float(np.percentile(np.abs(v[finite] - np.median(v[finite], axis=0)), 90)) if finite.any() else 1.0
        cell = 0.0
        if rng.random() < 0.4:
            # cells fine enough for millions of entries that fit in memory are legal and slow
            # (seconds to minutes of binning): not drawn; far finer ones are refused at once
            cell = self.weird_float() if rng.random() < 0.3 else ext * float(rng.choice([1e-7, 0.02, 0.05, 0.3, 1, 100]))
            if ext * 1e-7 < cell < 0.02 * ext:
                cell = 0.0
        thr = self.weird_int() if rng.random() < 0.1 else int(rng.integers(0, 3))
        if what == "morton":
            pts = np.ascontiguousarray(rng.normal(size=(int(rng.integers(0, 30)), 3)) * self.weird_float())
            bits = self.weird_int()
            return what, lambda: C.morton_order(pts, bits)
        if what == "normals":
            return what, lambda: C.area_weighted_normals(S(v.astype(np.float64), np.float64), S(f, np.int32))
        if what == "bound":
            c = self.weird_float() if rng.random() < 0.5 else cell
            return what, lambda: C.grid_entries_lower_bound(v, f, c)
        if what == "hits":
            n = int(rng.integers(0, 10))
            o = rng.normal(size=(n, 3)).astype(np.float32)
            d = rng.normal(size=(n, 3)).astype(np.float32)
            if n and rng.random() < 0.2:
                d[0] = 0
            t = (rng.normal(size=(int(rng.integers(0, 10)), 9)) * self.weird_float()).astype(np.float32)
            tmax, width, d = self.weird_float(), int(rng.choice([1, 4, 8, 3])), S(d, np.float32)
            return what, lambda: C.ray_triangle_hits(o, d, t, tmax, width)
        D = self.nodes()
        W = (len(D) + 31) // 32
        p, n = self.receivers(v)
        R = len(p)
        tmax = self.weird_float() if rng.random() < 0.3 else math.inf
        scale = self.weird_float() if rng.random() < 0.2 else 1.0
        r0, r1 = (0, R) if rng.random() < 0.8 else (self.weird_int(), self.weird_int())
        if rng.random() < 0.8:
            excl = rng.integers(-2, 3, R).astype(np.int32)
        else:
            excl = np.full(R, self.weird_int() % 2 ** 31, np.int32)
        excl = self.maybe(excl, 0.3)
        mask = self.maybe(np.full((R, W), 0xFFFFFFFF, np.uint32), 0.2)
        if rng.random() < 0.8:
            order = rng.permutation(R).astype(np.int64)
        else:
            order = rng.integers(-1, R + 1, R).astype(np.int64)
        order = self.maybe(order, 0.3)
        bits = np.zeros((R, W if rng.random() < 0.9 else W + 1), np.uint32)
        if what == "front":
            nn = S(n, np.float64)
            return what, lambda: C.front_words(nn, D, thr)
        if what == "ao":
            nn, bb = S(n, np.float64), S(rng.integers(0, 2 ** 32, bits.shape, dtype=np.uint32), np.uint32)
            ww = np.full(len(D) if rng.random() < 0.9 else len(D) + 1, 1.0 / max(len(D), 1))
            if len(ww) and rng.random() < 0.1:
                ww[0] = self.weird_float()
            return what, lambda: C.ao_sums(bb, nn, D, ww, thr)
        if what == "sweep":
            pp, oo, mm = S(p, np.float32), S(order, np.int64), S(mask, np.uint32)
            k0, k1 = (0, len(D)) if rng.random() < 0.7 else (self.weird_int(), self.weird_int())

            def sweep():
                s = C.Sweep(v, f, pp, n, D, tmax, scale, cell, oo, thr, mm)
                s.run(k0, k1, thr)
                s.bits(bits, thr)
            return what, sweep
        if rng.random() < 0.8:
            objs = rng.integers(-3, 4, len(f)).astype(np.int32)
        else:
            objs = rng.integers(-2 ** 31, 2 ** 31 - 1, len(f)).astype(np.int32)
        objs = S(self.maybe(objs, 0.4), np.int32)

        def grid():
            return C.Grid(v, f, objs, cell, thr)
        if what == "grid":
            return what, lambda: grid()._distance_field(bool(rng.random() < 0.5))
        if what == "trace":
            method = str(rng.choice(["grid", "beam", "brute", "nope"]))
            args = (S(p, np.float32), S(n, np.float64), D, bits, r0, r1, tmax, scale, S(excl, np.int32),
                    S(mask, np.uint32), method, thr, S(order, np.int64))
            return what, lambda: C.trace(grid(), *args)
        if what == "update":
            moves = []
            for _ in range(int(rng.integers(1, 4))):
                # moves up to ~3 times the size of most of the mesh (farther, at a cell chosen for
                # the mesh, stretches its triangles over millions of cells: legal and slow)
                step = rng.normal(size=v.shape) * 10.0 ** rng.uniform(-6, 0.5) * bulk * (rng.random(len(v))[:, None] < 0.3)
                v2 = (v + step).astype(np.float32)
                if len(v2) and rng.random() < 0.2:  # refused at once (a finite one far off is legal and slow)
                    v2[0] = float(rng.choice([math.nan, math.inf, -math.inf, 1e30, -3e38]))
                moves.append((S(v2, np.float32), rng.random() < 0.5, rng.random() < 0.5))

            def update():
                g = grid()
                for v2, retrace, clear in moves:
                    g.update(v2, thr)
                    if retrace:
                        C.retrace(g, p, n, D, bits, np.ones(R, np.uint8), 0, R, tmax, scale, None, None, thr, None, None)
                    if clear:
                        g.clear_dirty()
            return what, update
        moved = (rng.random(R) < 0.5).astype(np.uint8)
        front = self.maybe(np.full((R, W), 0xFFFFFFFF, np.uint32), 0.3)
        shift = len(v) and rng.random() < 0.8
        if what == "retrace":
            args = (S(p, np.float32), n, D, bits, S(moved, np.uint8), r0, r1, tmax, scale, S(excl, np.int32),
                    S(mask, np.uint32), thr, S(order, np.int64), S(front, np.uint32))
            call = C.retrace
        else:
            args = (p, S(n, np.float64), D, bits, self.maybe(S(moved, np.uint8), 0.8), r0, r1, tmax, scale,
                    S(excl, np.int32), S(mask, np.uint32), S(order, np.int64), thr)
            call = C.retrace_rule

        def retrace():
            g = grid()
            if shift:
                g.update(v + np.float32(0.01), 0)
            call(g, *args)
        return what, retrace


def main(seed, cases, seconds=math.inf):
    rng = np.random.default_rng(seed)
    maker = Case(rng)
    counts = {}
    deadline = time.time() + seconds
    for i in range(cases):
        if time.time() > deadline:
            break
        what, call = maker.make()
        print(f"case {i} of seed {seed}: {what}", flush=True)
        faulthandler.dump_traceback_later(60, exit=True)
        try:
            call()
            result = "ok"
        except ALLOWED as e:
            result = type(e).__name__
        faulthandler.cancel_dump_traceback_later()
        key = f"{what} {result}"
        counts[key] = counts.get(key, 0) + 1
    print(json.dumps({"seed": seed, "cases": sum(counts.values()), "counts": counts}))


if __name__ == "__main__":
    faulthandler.enable()
    warnings.simplefilter("ignore")  # numpy's overflow warnings on the extreme values drawn
    main(int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]) if len(sys.argv) > 3 else math.inf)
