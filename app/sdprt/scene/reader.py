"""Typed, key-checked reading of a parsed TOML table, so every error names the key it is about
(``objects[2].animation.kind: ...``)."""

from __future__ import annotations

import difflib
import math

import numpy as np

_MISSING = object()


class Table:
    """A TOML table being read. Every key read is recorded; `done()` rejects the rest, which
    catches misspelled keys instead of silently ignoring them."""

    def __init__(self, data, where: str):
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected a table, got {_kind(data)}")
        self.data = data
        self.where = where
        self._used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default=_MISSING):
        self._used.add(name)
        if name not in self.data:
            if default is _MISSING:
                close = difflib.get_close_matches(name, [k for k in self.data if isinstance(k, str)], n=1)
                hint = f" (is {close[0]!r} a misspelling of it?)" if close else ""
                raise ValueError(f"{self.key(name)}: missing (required){hint}")
            return default
        return self.data[name]

    def error(self, name: str, message: str) -> ValueError:
        return ValueError(f"{self.key(name)}: {message}")

    def table(self, name: str, required: bool = True) -> "Table | None":
        v = self.raw(name) if required else self.raw(name, None)
        return None if v is None else Table(v, self.key(name))

    def tables(self, name: str) -> list["Table"]:
        """A table or an array of tables, as a list (empty when absent)."""
        v = self.raw(name, None)
        if v is None:
            return []
        if isinstance(v, dict):
            return [Table(v, self.key(name))]
        if isinstance(v, list) and all(isinstance(x, dict) for x in v):
            return [Table(x, f"{self.key(name)}[{i}]") for i, x in enumerate(v)]
        raise self.error(name, f"expected a table or an array of tables, got {_kind(v)}")

    def string(self, name: str, default=_MISSING, choices=None) -> str:
        v = self.raw(name, default)
        if v is default and default is not _MISSING:
            return v
        if not isinstance(v, str):
            raise self.error(name, f"expected a string, got {_kind(v)}")
        if choices is not None and v not in choices:
            raise self.error(name, f"unknown value {v!r}; expected one of {', '.join(map(repr, choices))}")
        return v

    def boolean(self, name: str, default=_MISSING) -> bool:
        v = self.raw(name, default)
        if not isinstance(v, bool):
            raise self.error(name, f"expected true or false, got {_kind(v)}")
        return v

    def integer(self, name: str, default=_MISSING, min=None) -> int:
        v = self.raw(name, default)
        if v is default and default is not _MISSING:
            return v
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(name, f"expected an integer, got {_kind(v)}")
        if min is not None and v < min:
            raise self.error(name, f"must be at least {min}, got {v}")
        return v

    def number(self, name: str, default=_MISSING, min=None, positive=False, finite=True) -> float:
        v = self.raw(name, default)
        if v is default and default is not _MISSING:
            return v
        return check_number(v, self.key(name), min=min, positive=positive, finite=finite)

    def vector(self, name: str, n: int = 3, default=_MISSING, unit=False) -> np.ndarray:
        v = self.raw(name, default)
        if v is default and default is not _MISSING:
            return None if v is None else np.asarray(v, dtype=np.float64)
        return check_vector(v, self.key(name), n=n, unit=unit)

    def vectors(self, name: str, n: int = 3) -> np.ndarray:
        """An array of n-vectors, as (K, n) float64."""
        v = self.raw(name)
        if not isinstance(v, list) or not v:
            raise self.error(name, f"expected a non-empty array of {n}-vectors, got {_kind(v)}")
        return np.stack([check_vector(x, f"{self.key(name)}[{i}]", n=n) for i, x in enumerate(v)])

    def numbers(self, name: str) -> np.ndarray:
        v = self.raw(name)
        if not isinstance(v, list) or not v:
            raise self.error(name, f"expected a non-empty array of numbers, got {_kind(v)}")
        return np.array([check_number(x, f"{self.key(name)}[{i}]") for i, x in enumerate(v)])

    def done(self) -> None:
        extra = [k for k in self.data if k not in self._used]
        if extra:
            expected = ", ".join(sorted(self._used)) or "none"
            raise ValueError(f"{self.key(extra[0])}: unknown key; expected one of: {expected}")


def check_number(v, where: str, min=None, positive=False, finite=True) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: expected a number, got {_kind(v)}")
    v = float(v)
    if math.isnan(v) or (finite and math.isinf(v)):
        raise ValueError(f"{where}: expected a finite number, got {v}")
    if positive and not v > 0:
        raise ValueError(f"{where}: must be positive, got {v}")
    if min is not None and v < min:
        raise ValueError(f"{where}: must be at least {min}, got {v}")
    return v


_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0),
         "-x": (-1.0, 0.0, 0.0), "-y": (0.0, -1.0, 0.0), "-z": (0.0, 0.0, -1.0)}


def check_vector(v, where: str, n: int = 3, unit=False) -> np.ndarray:
    """An n-vector of finite numbers; with unit=True also "x", "-y", ... and normalized."""
    if unit and isinstance(v, str):
        if v.lower() not in _AXES:
            raise ValueError(f"{where}: unknown axis {v!r}; expected a 3-vector or one of {', '.join(_AXES)}")
        return np.array(_AXES[v.lower()])
    if not isinstance(v, list) or len(v) != n:
        raise ValueError(f"{where}: expected an array of {n} numbers, got {_kind(v)}")
    out = np.array([check_number(x, f"{where}[{i}]") for i, x in enumerate(v)], dtype=np.float64)
    if unit:
        length = float(np.linalg.norm(out))
        if not length > 0:
            raise ValueError(f"{where}: a direction must not be the zero vector")
        out = out / length
    return out


def _kind(v) -> str:
    if isinstance(v, bool):
        return f"boolean {str(v).lower()}"
    if isinstance(v, (int, float)):
        return f"number {v}"
    if isinstance(v, str):
        return f"string {v!r}"
    if isinstance(v, list):
        return f"an array of {len(v)}"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__
