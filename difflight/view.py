"""``difflight view``: the lecture's two WebGL pages, live in a browser, served from this package.

A stdlib `ThreadingHTTPServer` bound to 127.0.0.1 serves the static page in ``difflight/web/``
(``index.html``, ``view.js``, ``mat4.js``: no network fetch, no CDN) and three JSON/PNG endpoints:

* ``/scene.json`` (``?preset=ex11_01|ex11_02`` for a preset instead of the served scene): the
  vertex data laid out exactly as `difflight.reference` uploads it (interleaved position +
  normal float32; flat shading unwelded with face normals), the index buffer, the size, the
  background, `difflight.params_of`, both light vectors, the camera and model transform (for
  the turning mesh), and every uniform as `difflight.glsl.uniforms` computes it: the page
  draws the still mesh with bit-identical float32 matrices;
* ``/shaders.json``: `difflight.glsl.program_sources` for every model x interpolation x light,
  the one source of truth shared with the GL reference (no shader text lives in the page);
* ``/target.png``: the ``--target`` image, if one was given (the page's loss panel loads it).

Binary arrays travel base64-encoded, little-endian.
"""

from __future__ import annotations

import base64
import itertools
import json
import mimetypes
import signal
import threading
import urllib.parse
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

import numpy as np

from .errors import InputError
from .glsl import program_sources, uniforms, vertex_data
from .interpolate import INTERPS
from .reflect import MODELS
from .scene import LIGHT_KINDS, PRESETS, Scene, preset

HOST = "127.0.0.1"
DEFAULT_PORT = 8000
WEB_FILES = ("index.html", "view.js", "mat4.js", "style.css")
# The lecture's ex11_02.html offers only Lambert and Phong reflection x Gouraud and Phong interpolation.
LECTURE_CHOICES = {
    "ex11_01": {"models": list(MODELS), "interps": list(INTERPS)},
    "ex11_02": {"models": ["lambert", "phong"], "interps": ["gouraud", "phong"]},
}


def _b64(a: np.ndarray, dtype) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype).astype(np.dtype(dtype).newbyteorder("<")).tobytes()).decode()


def _floats(a) -> list:
    """float32 values as JSON numbers: the float64 nearest a float32 is that float32, so they round-trip exactly."""
    return np.asarray(a, np.float32).astype(np.float64).ravel().tolist()


def scene_payload(scene: Scene, page: str | None = None) -> dict:
    """What ``/scene.json`` sends for ``scene``; ``page`` names the lecture page it stands for."""
    from .pipeline import params_of

    li, c, mat = scene.light, scene.camera, scene.material
    both_lights = {
        "light_direction": np.asarray(li.direction, np.float32),
        "light_position": np.asarray(li.position, np.float32),
    }
    params = {k: _floats(v) if np.ndim(v) else float(np.float32(v)) for k, v in params_of(scene).items()}
    params.update({k: _floats(v) for k, v in both_lights.items()})
    indexed, index = vertex_data(scene, "phong")
    flat, _ = vertex_data(scene, "flat")
    choices = LECTURE_CHOICES.get(page or "", {"models": list(MODELS), "interps": list(INTERPS)})
    # the scene's own model and interpolation are always offered (a preset with --model blinn, say)
    choices = {
        "models": [x for x in MODELS if x in choices["models"] or x == mat.model],
        "interps": [x for x in INTERPS if x in choices["interps"] or x == mat.interp],
    }
    return {
        "source": scene.source,
        "page": page,
        "mesh": scene.mesh.name,
        "size": [int(scene.width), int(scene.height)],
        "background": _floats(scene.background),
        "model": mat.model,
        "interp": mat.interp,
        "light": li.kind,
        "params": params,
        "uniforms": {k: _floats(v) for k, v in uniforms(scene, both_lights).items()},
        "camera": {
            "eye": list(map(float, c.eye)),
            "target": list(map(float, c.target)),
            "up": list(map(float, c.up)),
            "fovy_deg": float(c.fovy_deg),
            "near": float(c.near),
            "far": float(c.far),
        },
        "transform": {
            "translate": list(map(float, scene.translate)),
            "rotate_deg": list(map(float, scene.rotate_deg)),
            "scale": float(scene.scale),
        },
        "vertices": {
            "indexed": {"data": _b64(indexed, np.float32), "index": _b64(index, np.uint32), "count": int(index.size)},
            "flat": {"data": _b64(flat, np.float32), "count": int(len(flat))},
        },
        "ambient_by_model": {m: _floats(scene.with_overrides(model=m).material.ambient_rgb) for m in MODELS},
        "choices": {**choices, "lights": list(LIGHT_KINDS), "all_models": list(MODELS), "all_interps": list(INTERPS)},
        "presets": list(PRESETS),
    }


def shader_payload() -> dict:
    """``/shaders.json``: ``{"model/interp/light": {"vs": ..., "fs": ...}}`` for every program."""
    out = {}
    for model, interp, light in itertools.product(MODELS, INTERPS, LIGHT_KINDS):
        vs, fs = program_sources(model, interp, light)
        out[f"{model}/{interp}/{light}"] = {"vs": vs, "fs": fs}
    return out


def _web_file(name: str) -> bytes:
    return resources.files("difflight").joinpath(f"web/{name}").read_bytes()


class ViewServer(ThreadingHTTPServer):
    """The page's server. ``scene`` (and ``target``, PNG bytes or None) may be replaced while it runs."""

    daemon_threads = True
    allow_reuse_address = False

    def __init__(self, scene: Scene, port: int = 0, target: bytes | None = None, page: str | None = None):
        self.scene, self.target, self.page = scene, target, page
        self._cache: dict = {}
        self._lock = threading.Lock()
        super().__init__((HOST, port), _Handler)

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.server_address[1]}/"

    def set_scene(self, scene: Scene, page: str | None = None) -> None:
        with self._lock:
            self.scene, self.page = scene, page
            self._cache.pop("scene", None)

    def payload(self, which: str | None) -> bytes:
        with self._lock:
            key = "scene" if which is None else f"preset:{which}"
            if key not in self._cache:
                doc = scene_payload(self.scene, self.page) if which is None else scene_payload(preset(which), which)
                doc["target"] = self.target is not None and which is None
                self._cache[key] = json.dumps(doc).encode()
            return self._cache[key]

    def shaders(self) -> bytes:
        with self._lock:
            if "shaders" not in self._cache:
                self._cache["shaders"] = json.dumps(shader_payload()).encode()
            return self._cache["shaders"]


class _Handler(BaseHTTPRequestHandler):
    server: ViewServer

    def log_message(self, format, *args):  # noqa: A002  keep stdout to the one URL line
        pass

    def _send(self, body: bytes, ctype: str, status=HTTPStatus.OK):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _not_found(self, what: str):
        self._send(f"not found: {what}\n".encode(), "text/plain; charset=utf-8", HTTPStatus.NOT_FOUND)

    def do_HEAD(self):  # noqa: N802
        self.do_GET()

    def do_GET(self):  # noqa: N802
        url = urllib.parse.urlsplit(self.path)
        path = url.path.lstrip("/") or "index.html"
        query = urllib.parse.parse_qs(url.query)
        try:
            if path == "scene.json":
                which = query.get("preset", [None])[0] or None
                if which is not None and which not in PRESETS:
                    return self._send(
                        json.dumps({"error": f"preset: expected one of {', '.join(PRESETS)}, got {which!r}"}).encode(),
                        "application/json",
                        HTTPStatus.BAD_REQUEST,
                    )
                return self._send(self.server.payload(which), "application/json")
            if path == "shaders.json":
                return self._send(self.server.shaders(), "application/json")
            if path == "target.png":
                if self.server.target is None:
                    return self._not_found("no --target image was given")
                return self._send(self.server.target, "image/png")
            if path in WEB_FILES:
                ctype = (
                    {"js": "text/javascript", "html": "text/html", "css": "text/css"}.get(path.rsplit(".", 1)[-1])
                    or mimetypes.guess_type(path)[0]
                    or "application/octet-stream"
                )
                return self._send(_web_file(path), ctype + "; charset=utf-8")
            if path == "favicon.ico":
                return self._send(b"", "image/x-icon", HTTPStatus.NO_CONTENT)
            return self._not_found(path)
        except (BrokenPipeError, ConnectionResetError):
            pass


def read_target(path: str, scene: Scene) -> bytes:
    """The ``--target`` PNG's bytes, checked: a readable image of the scene's size."""
    from .image import read_png

    img = read_png(path)
    h, w = img.shape[:2]
    if (w, h) != tuple(scene.size):
        raise InputError(
            f"--target {path}: expected an image of {scene.width}x{scene.height} (the scene's size), got {w}x{h}"
        )
    with open(path, "rb") as fh:
        return fh.read()


def make_server(scene: Scene, port: int = 0, target: bytes | None = None, page: str | None = None) -> ViewServer:
    """Bind the server on 127.0.0.1 (``port`` 0: a free one); `InputError` if the port cannot be had."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise InputError(f"--port: expected an integer in [0, 65535] (0: any free port), got {port!r}")
    try:
        return ViewServer(scene, port, target, page)
    except OSError as exc:
        raise InputError(f"--port {port}: expected a free port on {HOST}, got {exc.strerror or exc}") from None


def serve(
    scene: Scene,
    port: int = DEFAULT_PORT,
    target: bytes | None = None,
    page: str | None = None,
    open_browser: bool = True,
    query: str = "",
) -> int:
    """Serve until SIGINT (Ctrl-C) or SIGTERM; print the URL on one line, and ``stopped`` on
    stderr at the end. Returns 0.

    scene: what the page draws; port: where (0: any free port); target: a PNG's bytes for the
    loss panel, or None; page: ``ex11_01`` or ``ex11_02``'s controls (None: the scene's);
    open_browser: open the page in the system's browser; query: appended to the URL.

    Its own handlers for both signals replace what it inherited while it serves (a shell starts
    a background job with SIGINT ignored, and SIGTERM's default would end the process without
    closing the server), and are put back after. A handler only asks the server to stop, from a
    thread of its own, so a signal never interrupts a request half-way. Signals reach the main
    thread only: elsewhere, use `make_server` and its ``serve_forever`` and ``shutdown``.
    """
    import sys
    import webbrowser

    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError(
            "difflight.view.serve: call it in the main thread (signals stop it); elsewhere use make_server"
        )
    server = make_server(scene, port, target, page)
    url = server.url + (f"?{query}" if query else "")
    stopping = threading.Event()

    def stop(signum, frame):
        if not stopping.is_set():  # a second signal while stopping changes nothing
            stopping.set()
            threading.Thread(target=server.shutdown, daemon=True).start()

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(url, flush=True)
        if open_browser:
            threading.Thread(target=webbrowser.open, args=(url,), daemon=True).start()
        server.serve_forever(poll_interval=0.2)
        print("stopped", file=sys.stderr, flush=True)
    finally:
        server.server_close()
        for sig, handler in previous.items():
            if handler is not None:  # None: a handler set outside Python, which cannot be put back
                signal.signal(sig, handler)
    return 0
