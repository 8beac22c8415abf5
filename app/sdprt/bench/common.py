"""What the benchmark sections share: finding ../shared, loading the reference meshes, timing."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

MESHES = ("spot", "stanford-bunny", "buddha-100k")


def find_shared(explicit: str | None = None) -> Path | None:
    """--shared DIR, else $SDPRT_SHARED, else ./../shared, else beside the package's checkout."""
    cands = []
    if explicit:
        cands.append(Path(explicit))
    elif os.environ.get("SDPRT_SHARED"):
        cands.append(Path(os.environ["SDPRT_SHARED"]))
    else:
        cands.append(Path.cwd().parent / "shared")
        cands.append(Path(__file__).resolve().parents[3].parent / "shared")
    for c in cands:
        if (c / "reference").is_dir() or (c / "meshes").is_dir():
            return c.resolve()
    if explicit:
        raise FileNotFoundError(f"--shared {explicit}: no reference/ or meshes/ folder in it")
    return None


class Meshes:
    """The reference meshes (shared/reference/NAME.ply, the vertex order of the AO references),
    loaded once; records which were asked for and missing."""

    def __init__(self, shared: Path | None):
        self.shared = shared
        self.missing: dict[str, str] = {}
        self._cache: dict = {}

    def get(self, name: str):
        if name in self._cache:
            return self._cache[name]
        from ..mesh import load_mesh

        m = None
        if self.shared is None:
            self.missing[name] = "no shared folder found (use --shared DIR or SDPRT_SHARED)"
        else:
            p = self.shared / "reference" / f"{name}.ply"
            if p.exists():
                m = load_mesh(p)
            else:
                self.missing[name] = f"{p} not found"
        self._cache[name] = m
        return m

    def reference_ao(self, name: str):
        if self.shared is None:
            return None
        p = self.shared / "reference" / f"{name}.ao-t125.npz"
        if not p.exists():
            self.missing[f"{name} (AO reference)"] = f"{p} not found"
            return None
        return np.load(p)


def best_of(fn, repeat: int):
    """(result of the last call, best wall seconds)."""
    best = float("inf")
    out = None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def loglog_slope(x, y) -> float | None:
    """Least-squares slope of log y against log x (None with fewer than two usable points)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2 or np.ptp(np.log(x[ok])) == 0:
        return None
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])
