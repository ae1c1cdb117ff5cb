"""The GL reference: the same `Scene` drawn by a real GL driver with the lecture's GLSL.

Through moderngl's standalone EGL context: Mesa llvmpipe on a machine without a GPU, the
NVIDIA driver on one with. RGBA8 colour, 24-bit depth, test LESS, no culling, the viewport of
the scene's size, the same matrices and uniforms as `difflight.render` (`difflight.glsl`),
shaders compiled as ``highp``. Images come back top row first, like `difflight.render`.

Needs the ``gl`` extra (moderngl) and, on Debian, ``libegl1 libegl-mesa0 libgl1-mesa-dri``.
"""

from __future__ import annotations

import functools

import numpy as np

from .glsl import program_sources, uniforms, vertex_data
from .scene import Scene


class DriverUnavailable(RuntimeError):
    """No GL driver could be opened through EGL (moderngl or the EGL/Mesa packages missing)."""


@functools.lru_cache(maxsize=1)
def context():
    """The shared standalone EGL context (created once per process)."""
    try:
        import moderngl
    except ImportError as exc:
        raise DriverUnavailable("moderngl is not installed: pip install 'difflight[gl]'") from exc
    try:
        return moderngl.create_standalone_context(backend="egl")
    except Exception as exc:
        raise DriverUnavailable(
            f"no EGL driver: {exc} (on Debian: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)"
        ) from exc


def driver() -> str:
    """The driver's name and version, e.g. ``llvmpipe (LLVM 15.0.6, 256 bits) 4.5 (Core Profile) Mesa 22.3.6``."""
    info = context().info
    return f"{info['GL_RENDERER']} {info['GL_VERSION']}"


@functools.lru_cache(maxsize=64)
def _program(model: str, interp: str, light: str):
    vs, fs = program_sources(model, interp, light)
    return context().program(vertex_shader=vs, fragment_shader=fs)


def render_rgba(scene: Scene, params: dict | None = None, float32: bool = False) -> np.ndarray:
    """Draw the scene on the GL driver: (H, W, 4) uint8, top row first; alpha 255 where covered.

    ``float32=True`` draws into an RGBA32F target instead and returns the unquantized (but
    unclamped) float32 ``gl_FragColor``, alpha 1 where covered.
    """
    import moderngl

    ctx = context()
    m = scene.material
    prog = _program(m.model, m.interp, scene.light.kind)
    for name, value in uniforms(scene, params).items():
        if name in prog:
            prog[name].write(np.ascontiguousarray(value, np.float32).tobytes())
    data, index = vertex_data(scene)
    w, h = scene.size
    vbo = ctx.buffer(data.tobytes())
    ibo = ctx.buffer(index.tobytes()) if index is not None else None
    attrs = [a for a in ("aVertexPosition", "aVertexNormal") if a in prog]
    layout = " ".join("3f" if a in attrs else "12x" for a in ("aVertexPosition", "aVertexNormal"))
    vao = ctx.vertex_array(prog, [(vbo, layout, *attrs)], index_buffer=ibo, index_element_size=4)
    color = ctx.renderbuffer((w, h), components=4, dtype="f4" if float32 else "f1")
    depth = ctx.depth_renderbuffer((w, h))
    fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
    try:
        fbo.use()
        ctx.viewport = (0, 0, w, h)
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        fbo.clear(*scene.background, 0.0, depth=1.0)
        vao.render(moderngl.TRIANGLES)
        raw = fbo.read(components=4, alignment=1, dtype="f4" if float32 else "f1")
    finally:
        for obj in (vao, vbo, ibo, fbo, color, depth):
            if obj is not None:
                obj.release()
    img = np.frombuffer(raw, np.float32 if float32 else np.uint8).reshape(h, w, 4)
    return img[::-1].copy()  # GL rows are bottom-up: flip once, here


def render(scene: Scene, params: dict | None = None) -> np.ndarray:
    """Draw the scene on the GL driver: (H, W, 3) uint8, top row first."""
    return render_rgba(scene, params)[..., :3]
