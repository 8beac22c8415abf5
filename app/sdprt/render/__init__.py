"""Real-time rendering of per-vertex AO and SDPRT shading with moderngl.

The same `Renderer` draws into a headless EGL context (`engine.headless_context`, `OffscreenTarget`)
or a GLFW window (`WindowTarget`): it only needs a moderngl context and a target framebuffer.
Rendering frame i at time t offscreen, as a recorder does:

    ctx = engine.headless_context()
    r = Renderer(ctx); r.set_stage(stage); r.set_visibility(bake_result); r.set_environment(env)
    target = engine.OffscreenTarget(ctx, (w, h))
    r.set_light_rotation(yaw0 + speed * t); r.render(camera, target); rgb = target.read()
"""

from .camera import OrbitCamera
from .engine import OffscreenTarget, WindowTarget, headless_context
from .renderer import MODES, Renderer
from .stage import Stage, build_stage

__all__ = ["OrbitCamera", "OffscreenTarget", "WindowTarget", "headless_context", "MODES", "Renderer", "Stage",
           "build_stage"]
