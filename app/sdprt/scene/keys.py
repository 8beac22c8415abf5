"""Values over time: key-framed curves (linear or Catmull-Rom) and animated scalar parameters."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .reader import Table, check_number

INTERPOLATIONS = ("linear", "catmull-rom")


@dataclass(frozen=True)
class Keyframes:
    """A curve through `values` (K, d) at strictly increasing `times` (K,). Before the first and
    after the last key it holds the end value, unless `loop`, which repeats times[0]..times[-1].
    Catmull-Rom is the cubic Hermite spline with tangents (p[i+1] - p[i-1]) / (t[i+1] - t[i-1])
    (one-sided at the ends), so it passes through every key exactly at its time."""

    times: np.ndarray
    values: np.ndarray
    interpolation: str = "linear"
    loop: bool = False

    def _local_time(self, t: float) -> float:
        t0, t1 = float(self.times[0]), float(self.times[-1])
        if self.loop and t1 > t0 and (t < t0 or t > t1):
            t = t0 + math.fmod(t - t0, t1 - t0)
            if t < t0:
                t += t1 - t0
        return min(max(t, t0), t1)

    def at(self, t: float) -> np.ndarray:
        T, P = self.times, self.values
        if len(T) == 1:
            return P[0].copy()
        t = self._local_time(float(t))
        # segment i with T[i] <= t < T[i+1]; t == T[i] gives s == 0 exactly, so keys are hit exactly
        i = int(np.searchsorted(T, t, side="right")) - 1
        if i >= len(T) - 1:
            return P[-1].copy()
        dt = float(T[i + 1] - T[i])
        s = (t - float(T[i])) / dt
        if s == 0.0:
            return P[i].copy()
        if self.interpolation == "linear":
            return P[i] + s * (P[i + 1] - P[i])
        m0 = self._tangent(i)
        m1 = self._tangent(i + 1)
        s2, s3 = s * s, s * s * s
        h00 = 2 * s3 - 3 * s2 + 1
        h10 = s3 - 2 * s2 + s
        h01 = -2 * s3 + 3 * s2
        h11 = s3 - s2
        return h00 * P[i] + h10 * dt * m0 + h01 * P[i + 1] + h11 * dt * m1

    def _tangent(self, i: int) -> np.ndarray:
        T, P = self.times, self.values
        lo, hi = max(i - 1, 0), min(i + 1, len(T) - 1)
        return (P[hi] - P[lo]) / float(T[hi] - T[lo])


def read_keyframes(tab: Table, values_key: str, dim: int, values=None) -> Keyframes:
    """times + values_key (+ interpolation, loop) from a table; `values` may be given pre-read."""
    times = tab.numbers("times")
    if np.any(np.diff(times) <= 0):
        i = int(np.flatnonzero(np.diff(times) <= 0)[0])
        raise tab.error("times", f"must increase strictly; times[{i}] = {times[i]} >= times[{i + 1}] = {times[i + 1]}")
    if values is None:
        values = tab.vectors(values_key, dim) if dim > 1 else tab.numbers(values_key)[:, None]
    if len(values) != len(times):
        raise tab.error(values_key, f"has {len(values)} entries but times has {len(times)}")
    interp = tab.string("interpolation", "linear", choices=INTERPOLATIONS)
    loop = tab.boolean("loop", False)
    return Keyframes(times, np.asarray(values, dtype=np.float64), interp, loop)


@dataclass(frozen=True)
class Param:
    """A scalar that may vary over time: a constant, a sinusoid between `lo` and `hi` (at lo when
    t = 0 and phase = 0, at hi half a period later), or key frames."""

    constant: float | None = None
    lo: float = 0.0
    hi: float = 0.0
    period: float = 1.0
    phase: float = 0.0  # degrees
    keys: Keyframes | None = None

    def at(self, t: float) -> float:
        if self.constant is not None:
            return self.constant
        if self.keys is not None:
            return float(self.keys.at(t)[0])
        c = math.cos(2.0 * math.pi * float(t) / self.period + math.radians(self.phase))
        return self.lo + (self.hi - self.lo) * 0.5 * (1.0 - c)

    @property
    def is_constant(self) -> bool:
        return self.constant is not None


def read_param(tab: Table, name: str, default=None) -> Param:
    """A number, {from, to, period[, phase]} or {times, values[, interpolation, loop]}."""
    if not tab.has(name):
        if default is None:
            tab.raw(name)  # raises "missing"
        return Param(constant=float(default))
    v = tab.raw(name)
    if not isinstance(v, dict):
        return Param(constant=check_number(v, tab.key(name)))
    sub = Table(v, tab.key(name))
    if sub.has("times"):
        keys = read_keyframes(sub, "values", 1)
        sub.done()
        return Param(keys=keys)
    if sub.has("from") or sub.has("to") or sub.has("period"):
        p = Param(lo=sub.number("from"), hi=sub.number("to"), period=sub.number("period", positive=True),
                  phase=sub.number("phase", 0.0))
        sub.done()
        return p
    raise ValueError(f"{tab.key(name)}: expected a number, {{from, to, period}} (sinusoid) "
                     f"or {{times, values}} (key frames)")
