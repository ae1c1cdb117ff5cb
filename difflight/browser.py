"""The second real-driver reference: the `difflight view` page in headless Chromium (WebGL).

`Session` starts the page's server (`difflight.view`) in this process, launches Debian's
``chromium`` through Playwright (never ``playwright install``: the system browser, with the
flags under which its SwiftShader WebGL works here) and drives ``window.difflight``:
``session.render_rgba(scene)`` draws a `Scene` on the browser's WebGL with the same GLSL
sources, vertex layout and float32 uniforms as `difflight.reference`, and returns (H, W, 4)
uint8, top row first, alpha 255 on covered pixels: the same contract as
`difflight.reference.render_rgba`.

Needs the ``browser`` extra (playwright) and, on Debian, the ``chromium`` package.
"""

from __future__ import annotations

import base64
import os
import threading

import numpy as np

from .scene import Scene

CHROMIUM = os.environ.get("DIFFLIGHT_CHROMIUM", "/usr/bin/chromium")
# --use-gl=swiftshader and --use-angle=gl-egl both turn WebGL off here (docs/parity.md, "The reference drivers").
CHROMIUM_ARGS = (
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


class BrowserUnavailable(RuntimeError):
    """Chromium or Playwright is missing, or the browser would not start."""


def launch():
    """(playwright, browser): headless Chromium with WebGL on SwiftShader. Close both when done."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise BrowserUnavailable("playwright is not installed: pip install 'difflight[browser]'") from exc
    if not os.path.exists(CHROMIUM):
        raise BrowserUnavailable(f"no browser at {CHROMIUM} (on Debian: apt-get install chromium)")
    pw = sync_playwright().start()
    try:
        return pw, pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS), headless=True)
    except Exception as exc:
        pw.stop()
        raise BrowserUnavailable(f"chromium at {CHROMIUM} would not start: {str(exc).splitlines()[0]}") from exc


def decode(b64: str, size) -> np.ndarray:
    """The page's base64 RGBA (top row first) as (H, W, 4) uint8."""
    w, h = size
    return np.frombuffer(base64.b64decode(b64), np.uint8).reshape(h, w, 4).copy()


def params_json(scene: Scene, params: dict | None = None) -> dict:
    """The hook's parameters for a scene: model, interp, light and `difflight.params_of` (overridden by ``params``)."""
    from .pipeline import params_of

    p = {k: np.asarray(v, np.float32) for k, v in params_of(scene).items()}
    p.update({k: np.asarray(v, np.float32) for k, v in (params or {}).items()})
    out = {k: (np.asarray(v, np.float64).tolist()) for k, v in p.items()}
    m = scene.material
    return {"model": m.model, "interp": m.interp, "light": scene.light.kind, **out}


class Session:
    """One browser, one page, one server; `load` swaps the scene without reloading the page."""

    def __init__(self, scene: Scene, browser=None, target: bytes | None = None, query: str = ""):
        from . import view

        self._own = browser is None
        self._pw, self.browser = launch() if browser is None else (None, browser)
        self.server = view.make_server(scene, 0, target)
        self._thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
        self._thread.start()
        self.console: list[str] = []  # console errors and page errors, as text
        self.context = self.browser.new_context(viewport={"width": 1100, "height": 760}, device_scale_factor=1)
        self.page = self.context.new_page()
        self.page.on(
            "console", lambda m: m.type in ("error", "warning") and self.console.append(f"console.{m.type}: {m.text}")
        )
        self.page.on("pageerror", lambda e: self.console.append(f"pageerror: {e}"))
        self.page.on("requestfailed", lambda r: self.console.append(f"requestfailed: {r.url}"))
        self.open(query)
        self.scene = scene

    @property
    def url(self) -> str:
        return self.server.url

    def open(self, query: str = "") -> None:
        self.page.goto(self.url + query)
        self.page.wait_for_function("window.difflight && window.difflight.ready")
        self.page.evaluate("window.difflight.ready.then(() => true)")

    @property
    def renderer(self) -> str:
        return self.page.evaluate("window.difflight.renderer")

    def load(self, scene: Scene) -> None:
        """Serve ``scene`` and make the page fetch it."""
        self.server.set_scene(scene)
        self.page.evaluate("window.difflight.reload()")
        self.scene = scene

    def render(self, params: dict | None = None, size=None) -> np.ndarray:
        """``window.difflight.render(params)`` as (H, W, 4) uint8, top row first."""
        b64 = self.page.evaluate("p => window.difflight.render(p)", params or {})
        return decode(b64, size or self.scene.size)

    def render_rgba(self, scene: Scene, params: dict | None = None) -> np.ndarray:
        """Draw ``scene`` (its own material and light, overridden by ``params``) on the browser's WebGL."""
        if scene is not self.scene:
            self.load(scene)
        return self.render(params_json(scene, params))

    def close(self) -> None:
        try:
            self.context.close()
        finally:
            self.server.shutdown()
            self.server.server_close()
            if self._own:
                self.browser.close()
                self._pw.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
