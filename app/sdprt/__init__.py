"""sdprt: exact per-vertex visibility at the nodes of spherical designs, ambient occlusion and
SDPRT environment lighting for static and moving triangle meshes."""

__version__ = "0.1.0"

from .backend_info import backends  # noqa: E402

__all__ = ["backends", "__version__"]
