"""Data the package ships (shaders, designs, scenes), found through importlib.resources.

An installed wheel carries them inside the package (CMake installs them into sdprt/). In a
source checkout used in place (tools/dev-build.sh + PYTHONPATH=app) they are the top-level
folders of the checkout."""

from __future__ import annotations

import importlib.resources
from pathlib import Path

_KINDS = ("shaders", "designs", "scenes")


def resource_dir(kind: str) -> Path:
    if kind not in _KINDS:
        raise ValueError(f"unknown resource kind {kind!r}; expected one of {_KINDS}")
    packaged = importlib.resources.files("sdprt") / kind
    if packaged.is_dir():
        return Path(str(packaged))
    checkout = Path(__file__).resolve().parents[2] / kind
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(f"sdprt's {kind} folder is missing from the installation ({packaged})")


def resource_path(kind: str, name: str) -> Path:
    p = resource_dir(kind) / name
    if not p.exists():
        raise FileNotFoundError(f"sdprt ships no {kind} file named {name!r} (looked in {p.parent})")
    return p


def is_installed_copy(kind: str) -> bool:
    """True when the resource comes from the installed package, not from a source checkout."""
    return (importlib.resources.files("sdprt") / kind).is_dir()
