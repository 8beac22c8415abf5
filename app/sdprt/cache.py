"""On-disk cache of visibility bits, keyed by a content hash of everything the bits depend on.

A file holds its key and a checksum of its bits; both are verified on load, and a file that does
not match (different inputs, a truncated or corrupt file, an older format) is rebuilt and never
trusted. Writes go to a temporary file in the same folder and are moved into place atomically, so
an interrupted bake leaves no corrupt file behind. Location: $SDPRT_CACHE_DIR, else
$XDG_CACHE_HOME/sdprt, else ~/.cache/sdprt."""

from __future__ import annotations

import hashlib
import math
import os
import zipfile
from pathlib import Path

import numpy as np

FORMAT = "sdprt-bits-1"


def core_version() -> str:
    from . import __version__

    return f"{__version__}/{FORMAT}"


def cache_dir() -> Path:
    if os.environ.get("SDPRT_CACHE_DIR"):
        return Path(os.environ["SDPRT_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sdprt"


def _feed(h, name: str, a) -> None:
    a = np.ascontiguousarray(a)
    h.update(f"{name}:{a.dtype.str}:{a.shape}:".encode())
    h.update(a.tobytes())


# The host's exact backends compute the same bits (tests/test_sweep.py, test_visibility.py), so a
# bake by one serves the others; cuda keeps a key of its own until it has been checked on a GPU,
# and gl-depth approximates.
_SAME_BITS = {"brute": "exact-host", "cpu": "exact-host", "sweep": "exact-host"}


def bake_key(vertices, faces, normals, points, weights, backend: str, max_distance: float) -> str:
    backend = _SAME_BITS.get(backend, backend)
    h = hashlib.sha256()
    h.update(core_version().encode())
    _feed(h, "vertices", np.asarray(vertices, dtype=np.float64))
    _feed(h, "faces", np.asarray(faces, dtype=np.int64))
    _feed(h, "normals", np.asarray(normals, dtype=np.float64))
    _feed(h, "points", np.asarray(points, dtype=np.float64))
    _feed(h, "weights", np.asarray(weights, dtype=np.float64))
    h.update(f"backend:{backend}:max_distance:{float(max_distance)!r}".encode())
    return h.hexdigest()


def _checksum(bits: np.ndarray) -> str:
    b = np.ascontiguousarray(bits, dtype="<u4")
    return hashlib.sha256(f"{b.shape}".encode() + b.tobytes()).hexdigest()


def path_for(key: str) -> Path:
    return cache_dir() / f"bits-{key[:32]}.npz"


def load_bits(key: str, shape: tuple[int, int] | None = None) -> np.ndarray | None:
    """The cached bits for `key`, or None when absent, for another key, or corrupt."""
    p = path_for(key)
    if not p.exists():
        return None
    try:
        with np.load(p, allow_pickle=False) as z:
            if str(z["format"]) != FORMAT or str(z["key"]) != key:
                return None
            bits = np.array(z["bits"], dtype=np.uint32)
            if str(z["checksum"]) != _checksum(bits):
                return None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if shape is not None and bits.shape != tuple(shape):
        return None
    return bits


def save_bits(key: str, bits: np.ndarray) -> Path:
    p = path_for(key)
    p.parent.mkdir(parents=True, exist_ok=True)
    bits = np.ascontiguousarray(bits, dtype=np.uint32)
    from .atomic import atomic_file

    with atomic_file(p, prefix=".bits-") as fh:
        np.savez(fh, format=np.array(FORMAT), key=np.array(key), checksum=np.array(_checksum(bits)), bits=bits)
    return p


def cached_bake(vertices, faces, normals, points, weights=None, backend: str = "sweep", max_distance: float = math.inf,
                progress=None, use_cache: bool = True):
    """sdprt.visibility.bake through the cache: (BakeResult, from_cache)."""
    from . import visibility

    x, w = visibility.validate_points(points, weights)
    key = bake_key(vertices, faces, normals, x, w, backend, max_distance)
    words = visibility.words_per_vertex(len(x))
    if use_cache:
        bits = load_bits(key, (len(vertices), words))
        if bits is not None:
            res = visibility.BakeResult(bits, x, w, np.asarray(normals, dtype=np.float64), backend, float(max_distance),
                                        {"cached": True})
            return res, True
    res = visibility.bake(vertices, faces, normals, x, w, backend=backend, max_distance=max_distance,
                          progress=progress)
    if use_cache:
        try:
            save_bits(key, res.bits)
        except OSError:
            pass  # a read-only cache folder costs a rebake next time, nothing else
    return res, False
