#!/usr/bin/env python3
"""Pack Womersley's design tables (files sfTTT.NNNNN, "x y z" per line) into designs/womersley.npz.

    python tools/pack_designs.py FOLDER [--out designs/womersley.npz]

The npz holds one float64 (N, 3) array per design, keyed "t1", "t2", ..., and "index", an int64
(K, 2) array of (t, N) rows, so that listing the designs needs no point data. The values are the
tables' own (17 significant digits parse to the same float64), so the packed points are bit-identical
to the text files."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np

_NAME = re.compile(r"^sf(\d{3})\.(\d{5})$")


def pack(folder: Path, out: Path) -> list[tuple[int, int]]:
    if not folder.is_dir():
        raise SystemExit(f"pack_designs: {folder} is not a folder")
    arrays: dict[str, np.ndarray] = {}
    index = []
    for f in sorted(folder.iterdir()):
        m = _NAME.match(f.name)
        if not m:
            continue
        t, n = int(m.group(1)), int(m.group(2))
        pts = np.loadtxt(f, dtype=np.float64, ndmin=2)
        if pts.shape != (n, 3):
            raise SystemExit(f"pack_designs: {f.name} holds {pts.shape} values, expected ({n}, 3)")
        norms = np.linalg.norm(pts, axis=1)
        if not np.all(np.abs(norms - 1.0) < 1e-12):
            raise SystemExit(f"pack_designs: {f.name} has rows that are not unit vectors")
        if f"t{t}" in arrays:
            raise SystemExit(f"pack_designs: two tables for t = {t}")
        arrays[f"t{t}"] = pts
        index.append((t, n))
    if not index:
        raise SystemExit(f"pack_designs: no sfTTT.NNNNN tables in {folder}")
    index.sort()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez_compressed(tmp, index=np.asarray(index, dtype=np.int64), **arrays)
    tmp.replace(out)
    return index


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="folder holding the sfTTT.NNNNN tables")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "designs" / "womersley.npz")
    args = ap.parse_args(argv)
    index = pack(args.folder, args.out)
    print(f"packed {len(index)} designs (t = {index[0][0]}..{index[-1][0]}, "
          f"{sum(n for _, n in index)} points) into {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
