"""Which visibility backends this build has and which can run here, and why not."""

from __future__ import annotations

NAMES = ("brute", "cpu", "cuda", "gl-depth")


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


def backends() -> dict[str, dict]:
    """One entry per backend: {"compiled": bool, "available": bool, "reason": str}."""
    core, why = _core()
    out: dict[str, dict] = {}
    for name in ("brute", "cpu"):
        out[name] = {"compiled": core is not None, "available": core is not None, "reason": why}
    if core is None:
        out["cuda"] = {"compiled": False, "available": False, "reason": why}
    else:
        info = core.cuda_info()
        out["cuda"] = {"compiled": bool(info["compiled"]), "available": bool(info["available"]),
                       "reason": info["reason"], "device": info["device"]}
    ok, why_gl = _gl_depth_status()
    out["gl-depth"] = {"compiled": True, "available": ok, "reason": why_gl}
    return out


def best_available() -> str:
    b = backends()
    for name in ("cuda", "cpu"):
        if b[name]["available"]:
            return name
    raise RuntimeError("no visibility backend can run here: " + b["cpu"]["reason"])
