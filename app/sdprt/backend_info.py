"""Which visibility backends this build has and which can run here, and why not."""

from __future__ import annotations

NAMES = ("brute", "cpu", "sweep", "cuda", "gl-depth")


def _core():
    try:
        from . import _core
    except ImportError as e:  # the extension did not build or was not installed
        return None, f"sdprt._core could not be imported: {e}"
    return _core, ""


def _gl_depth_status() -> tuple[bool, str]:
    try:
        import moderngl
    except ImportError as e:
        return False, f"moderngl is not installed: {e}"
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=430)
    except Exception as e:  # no EGL, no GL 4.3
        try:
            ctx = moderngl.create_standalone_context(require=430)
        except Exception:
            return False, f"no OpenGL 4.3 context could be created: {e}"
    ctx.release()
    return True, ""


def status(name: str) -> dict:
    """{"compiled": bool, "available": bool, "reason": str} for one backend."""
    if name not in NAMES:
        raise ValueError(f"unknown backend {name!r}; expected one of {', '.join(NAMES)}")
    if name == "gl-depth":
        if "gl-depth" not in _GL_CACHE:
            ok, why_gl = _gl_depth_status()
            _GL_CACHE["gl-depth"] = {"compiled": True, "available": ok, "reason": why_gl}
        return dict(_GL_CACHE["gl-depth"])
    core, why = _core()
    if core is None:
        return {"compiled": False, "available": False, "reason": why}
    if name == "cuda":
        info = core.cuda_info()
        return {"compiled": bool(info["compiled"]), "available": bool(info["available"]),
                "reason": info["reason"], "device": info["device"], "emulated": bool(info.get("emulated", False))}
    return {"compiled": True, "available": True, "reason": ""}


_GL_CACHE: dict = {}


def backends() -> dict[str, dict]:
    """One entry per backend: {"compiled": bool, "available": bool, "reason": str}."""
    return {name: status(name) for name in NAMES}


def worth_choosing(st: dict) -> bool:
    """Whether `auto` may pick a backend of this status: it can run, and not on an emulated device
    (a test build, cuda_ext/emu, whose kernels run on the host)."""
    return bool(st["available"]) and not st.get("emulated")


def best_available() -> str:
    for name in ("cuda", "sweep", "cpu"):
        if worth_choosing(status(name)):
            return name
    raise RuntimeError("no visibility backend can run here: " + status("cpu")["reason"])
