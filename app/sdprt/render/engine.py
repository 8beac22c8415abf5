"""OpenGL contexts and render targets: a headless EGL context, an offscreen RGBA8 target that
reads back top-down RGB, and a window's default framebuffer."""

from __future__ import annotations

import numpy as np

GL_REQUIRE = 430  # compute shaders and SSBOs


def headless_context():
    import moderngl

    try:
        return moderngl.create_standalone_context(backend="egl", require=GL_REQUIRE)
    except Exception as e:
        raise RuntimeError(f"cannot create a headless OpenGL {GL_REQUIRE // 100}.{GL_REQUIRE % 100 // 10} "
                           f"context through EGL: {e}") from None


def window_context():
    """The context of the GLFW window that is current on this thread."""
    import moderngl

    return moderngl.create_context(require=GL_REQUIRE)


class OffscreenTarget:
    """A single-sample RGBA8 framebuffer of `size` (w, h) whose pixels can be read back."""

    def __init__(self, ctx, size):
        w, h = int(size[0]), int(size[1])
        if w < 1 or h < 1 or w > 16384 or h > 16384:
            raise ValueError(f"image size must be between 1x1 and 16384x16384, got {w}x{h}")
        self.ctx = ctx
        self.size = (w, h)
        self.texture = ctx.texture((w, h), 4)
        self.fbo = ctx.framebuffer(color_attachments=[self.texture])

    def read(self) -> np.ndarray:
        """(h, w, 3) uint8, first row at the top of the picture."""
        w, h = self.size
        data = self.fbo.read(components=3, alignment=1)
        return np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3)[::-1].copy()

    def release(self):
        self.fbo.release()
        self.texture.release()


class WindowTarget:
    """The window's default framebuffer; `size` is the framebuffer size in pixels (not the window
    size in screen coordinates: they differ on high-DPI displays)."""

    def __init__(self, ctx, size):
        self.ctx = ctx
        self.fbo = ctx.detect_framebuffer()
        self.size = (int(size[0]), int(size[1]))

    def resize(self, size):
        self.size = (int(size[0]), int(size[1]))

    def read(self) -> np.ndarray:
        w, h = self.size
        data = self.fbo.read(viewport=(0, 0, w, h), components=3, alignment=1)
        return np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3)[::-1].copy()
