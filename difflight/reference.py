"""The GL reference: the same `Scene` drawn by a real GL driver with the lecture's GLSL.

Through moderngl's standalone EGL context: Mesa llvmpipe on a machine without a GPU, the
NVIDIA driver on one with. RGBA8 colour, 24-bit depth, test LESS, no culling, the viewport of
the scene's size, the same matrices and uniforms as `difflight.render` (`difflight.glsl`),
shaders compiled as ``highp``. Images come back top row first, like `difflight.render`.
`render` makes and releases the GL objects per call; `prepare` makes them once for repeated
draws of one scene, as an application draws (what `experiments.bench` times).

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


def _release_all(objects: list) -> None:
    """Release each GL object in turn; one that fails still lets the rest go, then its error."""
    if objects:
        try:
            objects[0].release()
        finally:
            _release_all(objects[1:])


class Draw:
    """A scene made ready to draw repeatedly, as an application draws: the vertex and index
    buffers, the vertex array and the framebuffer are made once; each call sets the uniforms,
    clears, draws and reads back. Make one with `prepare`; release it with `release` or a
    ``with`` block (the program is shared between draws and stays cached).

    ``draw(params)`` gives the bytes of ``render(scene, params)``, ``draw.rgba(params)`` those of
    ``render_rgba(scene, params, float32)``: ``params`` (as `difflight.params_of` returns)
    overrides the scene's material and light for that call only, which only rewrites uniforms.
    """

    def __init__(self, scene: Scene, float32: bool = False):
        ctx = context()
        self.scene, self.float32 = scene, float32
        self._ctx = ctx
        self._prog = _program(*scene.shading)
        self._uniforms = self._uniform_bytes(None)  # the scene's own, written on every call
        self._objects: list = []  # released in reverse order of making
        try:
            data, index = vertex_data(scene)
            vbo = self._made(ctx.buffer(data.tobytes()))
            ibo = self._made(ctx.buffer(index.tobytes())) if index is not None else None
            attrs = [a for a in ("aVertexPosition", "aVertexNormal") if a in self._prog]
            layout = " ".join("3f" if a in attrs else "12x" for a in ("aVertexPosition", "aVertexNormal"))
            self._vao = self._made(
                ctx.vertex_array(self._prog, [(vbo, layout, *attrs)], index_buffer=ibo, index_element_size=4)
            )
            w, h = scene.size
            color = self._made(ctx.renderbuffer((w, h), components=4, dtype="f4" if float32 else "f1"))
            depth = self._made(ctx.depth_renderbuffer((w, h)))
            self._fbo = self._made(ctx.framebuffer(color_attachments=[color], depth_attachment=depth))
        except BaseException:
            self.release()
            raise

    def _made(self, obj):
        self._objects.append(obj)
        return obj

    def _uniform_bytes(self, params: dict | None) -> list[tuple[str, bytes]]:
        return [
            (name, np.ascontiguousarray(value, np.float32).tobytes())
            for name, value in uniforms(self.scene, params).items()
            if name in self._prog
        ]

    @property
    def released(self) -> bool:
        return self._objects is None

    def release(self) -> None:
        """Release the draw's GL objects (again: nothing happens)."""
        objects, self._objects = self._objects, None
        _release_all(list(reversed(objects or ())))

    def __enter__(self) -> Draw:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def rgba(self, params: dict | None = None) -> np.ndarray:
        """Draw: (H, W, 4), top row first; uint8 with alpha 255 where covered, or with
        ``float32`` the unquantized (but unclamped) float32 ``gl_FragColor``, alpha 1 where covered."""
        import moderngl

        if self.released:
            raise RuntimeError("this Draw has been released")
        ctx, prog = self._ctx, self._prog
        # The program and the context's state are shared with other draws: set them every call.
        for name, value in self._uniforms if params is None else self._uniform_bytes(params):
            prog[name].write(value)
        w, h = self.scene.size
        self._fbo.use()
        ctx.viewport = (0, 0, w, h)
        ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        self._fbo.clear(*self.scene.background, 0.0, depth=1.0)
        self._vao.render(moderngl.TRIANGLES)
        raw = self._fbo.read(components=4, alignment=1, dtype="f4" if self.float32 else "f1")
        img = np.frombuffer(raw, np.float32 if self.float32 else np.uint8).reshape(h, w, 4)
        return img[::-1].copy()  # GL rows are bottom-up: flip once, here

    def __call__(self, params: dict | None = None) -> np.ndarray:
        """Draw: (H, W, 3), top row first (uint8 unless ``float32``)."""
        return self.rgba(params)[..., :3]


def prepare(scene: Scene, float32: bool = False) -> Draw:
    """The scene made ready to draw repeatedly on the GL driver (`Draw`); ``float32`` draws into
    an RGBA32F target instead of RGBA8."""
    return Draw(scene, float32)


def render_rgba(scene: Scene, params: dict | None = None, float32: bool = False) -> np.ndarray:
    """Draw the scene on the GL driver: (H, W, 4) uint8, top row first; alpha 255 where covered.

    ``float32=True`` draws into an RGBA32F target instead and returns the unquantized (but
    unclamped) float32 ``gl_FragColor``, alpha 1 where covered.
    """
    with prepare(scene, float32) as draw:
        return draw.rgba(params)


def render(scene: Scene, params: dict | None = None) -> np.ndarray:
    """Draw the scene on the GL driver: (H, W, 3) uint8, top row first."""
    with prepare(scene) as draw:
        return draw(params)
