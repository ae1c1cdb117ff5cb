"""``difflight view``: the lecture's two pages in real headless Chromium (issue 7).

One browser per session (the ``browser`` fixture), one page and one in-process server for the
module. The page loads without console errors; every control changes the picture; the hook
``window.difflight.render`` returns top-first RGBA with alpha 255 on the covered pixels; a
subset of the parity matrix is held to the GL reference's thresholds against ``dl.render``
(the cases SwiftShader cannot meet are strict xfails whose reasons were measured: see
``DRIVER_DIFFERENCES``); the loss panel's loss and curve; the command line.
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import urllib.request

import numpy as np
import pytest

import difflight as dl
from difflight import browser as br
from difflight import cli, glsl, parity, view
from difflight.image import to_unorm8

pytestmark = pytest.mark.browser

DOCS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs")


def png_bytes(img: np.ndarray) -> bytes:
    import imageio.v3 as iio

    return iio.imwrite("<bytes>", img, extension=".png")


@pytest.fixture(scope="module")
def page(browser):
    s = br.Session(dl.preset("ex11_01"), browser=browser)
    yield s
    s.close()


@pytest.fixture
def fresh(page):
    """The page on ex11_01 with no target; fails the test if it logged a console error."""
    page.server.target = None
    page.server.set_scene(dl.preset("ex11_01"), "ex11_01")
    page.open("?preset=ex11_01")
    page.scene = dl.preset("ex11_01")
    page.console.clear()
    yield page
    assert page.console == [], page.console


def pixels(page) -> np.ndarray:
    return br.decode(page.page.evaluate("window.difflight.pixels()"), page.scene.size)


# --- the page ----------------------------------------------------------------------------------


@pytest.mark.parametrize("query", ["", "?preset=ex11_01", "?preset=ex11_02"])
def test_page_loads_without_console_errors(page, query):
    page.console.clear()
    page.open(query)
    assert page.console == [], page.console
    # every program of /shaders.json compiles and links in Chromium (WebGL rejects GLSL that Mesa accepts)
    keys = page.page.evaluate("window.difflight.compileAll()")
    assert sorted(keys) == sorted(view.shader_payload()), keys
    assert page.console == [], page.console
    renderer = page.renderer
    print(f"\nWebGL renderer: {renderer}")
    assert "SwiftShader" in renderer, renderer


def test_pages_offer_the_lectures_choices(page):
    page.open("?preset=ex11_02")
    opts = lambda sel: page.page.eval_on_selector_all(f"#{sel} option", "os => os.map(o => o.value)")  # noqa: E731
    assert opts("model") == ["lambert", "phong"] and opts("interp") == ["gouraud", "phong"]
    assert page.page.evaluate("window.difflight.scene().then(s => s.mesh)") == "torus"
    page.open("?preset=ex11_01")
    assert opts("model") == list(dl.MODELS) and opts("interp") == list(dl.INTERPS)
    assert opts("light") == ["directional", "point"]
    assert page.page.evaluate("window.difflight.scene().then(s => s.mesh)") == "teapot"
    assert page.page.locator("#page-ex11_01").get_attribute("class") == "current"


# (control, how to set it, a model under which it matters)
CONTROLS = [
    ("model", lambda p: p.select_option("#model", "lambert"), None),
    ("interp", lambda p: p.select_option("#interp", "flat"), None),
    ("light", lambda p: p.select_option("#light", "directional"), None),
    ("color", lambda p: p.fill("#color", "#20c040"), None),
    ("shininess", lambda p: p.fill("#shininess", "4"), None),
    ("k", lambda p: p.fill("#k", "0.1"), "minnaert"),
    ("ambient", lambda p: p.fill("#ambient", "0.4"), None),
    ("light-x", lambda p: p.fill("#light-x", "-3"), None),
]


@pytest.mark.parametrize("name,act,model", CONTROLS, ids=[c[0] for c in CONTROLS])
def test_each_control_changes_the_picture(fresh, name, act, model):
    if model:
        fresh.page.select_option("#model", model)
    before, state0 = pixels(fresh), fresh.page.evaluate("window.difflight.state()")
    act(fresh.page)
    after, state1 = pixels(fresh), fresh.page.evaluate("window.difflight.state()")
    assert state1 != state0, name
    changed = (before != after).any(-1)
    assert changed.sum() > 100, f"{name}: only {changed.sum()} pixels changed"
    # the canvas shows what the hook renders for the controls' state
    assert (br.decode(fresh.page.evaluate("p => window.difflight.render(p)", state1), fresh.scene.size) == after).all()


def test_hook_is_top_first_rgba_with_alpha_on_coverage(fresh):
    scene = fresh.scene
    img = fresh.render({})
    assert img.shape == (scene.height, scene.width, 4) and img.dtype == np.uint8
    assert set(np.unique(img[..., 3])) == {0, 255}
    cov = dl.coverage(scene)
    mism = int(((img[..., 3] == 255) ^ cov).sum())
    # SwiftShader snaps to 1/16 pixel, llvmpipe (and difflight) to 1/256: a few silhouette pixels may differ
    assert mism <= parity.MASK_FRAC_MAX * cov.size, mism
    assert int(((img[::-1, :, 3] == 255) ^ cov).sum()) > 50 * max(mism, 1)  # the other row order is far off
    bg = to_unorm8(np.asarray(scene.background))
    assert (img[img[..., 3] == 0][:, :3] == bg).all()  # uncovered pixels keep the clear colour
    # the hook's params are difflight's: a change of shininess alone changes the picture
    assert (fresh.render({"shininess": 5.0}) != img).any()
    # bad params reject with a message naming them
    with pytest.raises(Exception, match="unknown key shine"):
        fresh.page.evaluate("window.difflight.render({shine: 3})")
    with pytest.raises(Exception, match="model: expected one of"):
        fresh.page.evaluate("window.difflight.render({model: 'cook-torrance'})")


def test_hook_called_at_once_after_load_waits_for_ready(browser):
    """A call of any hook method made as soon as the page has loaded, before its scene has
    arrived (here held back by the server), waits for ``ready`` and answers as one made later."""
    scene = dl.preset("ex11_01")
    server = view.make_server(scene, 0, page="ex11_01")
    gate, payload = threading.Event(), server.payload
    server.payload = lambda which: gate.wait(20) and payload(which)
    threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True).start()
    context = browser.new_context(viewport={"width": 1100, "height": 760})
    try:
        page = context.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server.url)  # the script has run; /scene.json waits on the gate
        assert page.evaluate("typeof window.difflight.render") == "function" and not gate.is_set()
        threading.Timer(0.5, gate.set).start()
        hook = "window.difflight"
        b64, doc, state, pixels_b64 = page.evaluate(
            f"Promise.all([{hook}.render({{}}), {hook}.scene(), {hook}.state(), {hook}.pixels()])"
        )
        assert doc["mesh"] == "teapot" and doc["size"] == list(scene.size) and state["model"] == scene.material.model
        img = br.decode(b64, scene.size)
        assert (img == br.decode(page.evaluate("window.difflight.render({})"), scene.size)).all()
        assert (img[..., 3] == 255).sum() > 1000  # the teapot, drawn
        assert br.decode(pixels_b64, scene.size).shape == img.shape
        assert errors == []
    finally:
        gate.set()
        context.close()
        server.shutdown()
        server.server_close()


def test_matrices_are_pythons_and_the_turning_mesh_returns_to_them(fresh):
    u = glsl.uniforms(fresh.scene)
    js = fresh.page.evaluate("window.difflight.jsMatrices(0)")
    for name in ("uMVMatrix", "uNMatrix", "uPMatrix", "uLightMatrix"):
        np.testing.assert_allclose(np.asarray(js[name]), np.asarray(u[name]).ravel(), atol=2e-6, err_msg=name)
    sent = json.loads(fresh.server.payload(None))["uniforms"]
    for name, value in u.items():  # the still mesh is drawn with Python's float32 values, bit for bit
        assert (np.asarray(sent[name], np.float32) == np.asarray(value, np.float32).ravel()).all(), name
    still = pixels(fresh)
    fresh.page.check("#turn")
    turned = """async () => {
      for (const t0 = performance.now(); performance.now() - t0 < 20000; await new Promise((r) => setTimeout(r, 20))) {
        if ((await window.difflight.state()).angle > 5) return true;
      }
      return false;
    }"""
    assert fresh.page.evaluate(turned)
    assert (pixels(fresh) != still).any()
    fresh.page.uncheck("#turn")
    assert (pixels(fresh) == still).all()


# --- parity with difflight (bit-exact with llvmpipe) on a subset of the matrix -----------------


# The subset: every model x interpolation x light on the quick matrix's sphere (256x256, the
# near-cut camera), and per-pixel Phong on its teapot (64x64) and torus (320x200).
def _subset():
    cases = parity.matrix(quick=True)
    pick = [c for c in cases if c.scene.mesh.name == "sphere"]
    pick += [
        c for c in cases if c.scene.mesh.name != "sphere" and c.model == "phong" and c.scene.material.interp == "phong"
    ]
    return pick


SUBPIXEL = "SwiftShader rasterizes with 4 sub-pixel bits (WebGL SUBPIXEL_BITS), llvmpipe with 8: "
# Measured 2026-12-14 with Chromium 156 / SwiftShader (Subzero) against difflight (= llvmpipe).
DRIVER_DIFFERENCES = {
    **{
        f"sphere/near-cut/256x256/{light}/{model}/flat": SUBPIXEL + "on ~0.1% of the pixels, next to edges between two "
        "flat-shaded triangles, the other triangle wins (max_lsb 16-98); the interiors are exact"
        for light in parity.LIGHTS
        for model in ("lambert", "phong", "blinn", "minnaert")
    },
    **{
        f"sphere/near-cut/256x256/{light}/{model}/gouraud": "Gouraud colour with a specular term: 1 LSB off on 16-35% "
        "of the pixels (max_lsb 1 and no mask mismatch hold; exact_frac 0.65-0.84 < 0.97); it grows with the exponent "
        "(Phong/Gouraud exact_frac 0.94 at s = 1, 0.84 at 30, 0.79 at 100; per pixel 0.97-0.985); cause not isolated "
        "(SwiftShader's vertex-stage pow, or its interpolation of steep colour gradients)"
        for light in parity.LIGHTS
        for model in ("phong", "blinn")
    },
    **{
        f"teapot/front/64x64/{light}/phong/phong": SUBPIXEL + "at 64x64 two silhouette pixels change coverage "
        "(> 0.01%), where the spout and handle overlap the body other triangles win (max_lsb 7-12), "
        "and the fast colour "
        "gradients per pixel likely turn the shifted sample positions into 1-LSB differences on ~25% of the pixels"
        for light in parity.LIGHTS
    },
    **{
        f"torus/oblique/320x200/{light}/phong/phong": SUBPIXEL + "along the torus' inner silhouette, where it overlaps "
        "itself, other triangles win (max_lsb 9-192), and ~11-15% of the pixels are 1 LSB off (exact_frac 0.85-0.90)"
        for light in parity.LIGHTS
    },
}
SUBSET = _subset()


def test_the_subset_spans_models_interps_and_lights():
    combos = {(c.model, c.scene.material.interp, c.scene.light.kind) for c in SUBSET if c.scene.mesh.name == "sphere"}
    assert combos == set(itertools.product(dl.MODELS, dl.INTERPS, parity.LIGHTS))
    assert set(DRIVER_DIFFERENCES) <= {c.name for c in SUBSET}


@pytest.mark.parametrize(
    "case",
    [
        pytest.param(
            c,
            id=c.name,
            marks=[pytest.mark.xfail(strict=True, reason=DRIVER_DIFFERENCES[c.name])]
            if c.name in DRIVER_DIFFERENCES
            else [],
        )
        for c in SUBSET
    ],
)
def test_page_meets_the_gl_thresholds_against_difflight(page, case):
    web = page.render_rgba(case.scene)
    ours = to_unorm8(dl.render_rgba(case.scene))
    m = parity.compare(web, ours)
    fails = parity.failures(m, case.model)
    print(
        f"\n{case.name:55s} mask {m.mask_mismatch:3d} max_lsb {m.max_lsb:3d} exact {m.exact_frac:.4f} "
        f"over1 {m.over1_frac:.4f}  [{page.renderer}]"
    )
    assert not fails, (case.name, page.renderer, m, fails)


# --- the loss panel ----------------------------------------------------------------------------


def mse(a: np.ndarray, t: np.ndarray) -> float:
    mask = t[..., 3] > 0
    d = (a[..., :3].astype(np.float64) - t[..., :3]) / 255.0
    return float((d[mask] ** 2).sum() / (3 * mask.sum()))


def test_loss_of_a_target_equal_to_the_render_is_zero_and_of_another_positive(fresh, tmp_path):
    same = tmp_path / "same.png"
    same.write_bytes(png_bytes(pixels(fresh)))
    fresh.page.set_input_files("#target-file", str(same))
    fresh.page.evaluate("window.difflight.targetLoaded")
    assert fresh.page.evaluate("window.difflight.loss()") == 0.0
    assert fresh.page.locator("#loss").inner_text() == "0.0000e+0"
    other_img = fresh.render({"shininess": 8.0, "color": [0.3, 0.5, 0.7]})
    other = tmp_path / "other.png"
    other.write_bytes(png_bytes(other_img))
    fresh.page.set_input_files("#target-file", str(other))
    fresh.page.evaluate("window.difflight.targetLoaded")
    loss = fresh.page.evaluate("window.difflight.loss()")
    assert loss > 0
    assert loss == pytest.approx(mse(pixels(fresh), other_img), rel=1e-12)
    # the loss of given parameters (the controls untouched): 0 at the target's own
    assert fresh.page.evaluate("window.difflight.loss({shininess: 8, color: [0.3, 0.5, 0.7]})") == 0.0


def test_loss_curve_is_lowest_at_the_targets_shininess(fresh):
    # the target from difflight itself (not the page), RGBA: alpha is the mask, as for `difflight fit`
    true_s = 40.0
    assert true_s in fresh.page.evaluate("window.difflight.curveGrid")
    target = to_unorm8(dl.render_rgba(fresh.scene.with_overrides(shininess=true_s)))
    url = "data:image/png;base64," + base64.b64encode(png_bytes(target)).decode()
    fresh.page.evaluate("u => window.difflight.setTarget(u)", url)
    curve = fresh.page.evaluate("window.difflight.curve()")
    s, loss = np.asarray(curve["shininess"]), np.asarray(curve["loss"])
    assert len(s) == 32 and s[int(np.argmin(loss))] == true_s, list(zip(s, loss))
    assert loss.max() > 10 * loss.min()
    assert "lowest at shininess 40" in fresh.page.locator("#curve-note").inner_text()
    # an explicit sweep, and the Python loss of the page's images agrees
    sweep = fresh.page.evaluate("window.difflight.lossCurve([30, 40, 50])")
    for si, li in zip(sweep["shininess"], sweep["loss"]):
        assert li == pytest.approx(mse(fresh.render({"shininess": si}), target), rel=1e-12)


def test_served_target_is_loaded_by_the_page(page):
    scene = dl.preset("ex11_02")
    page.server.set_scene(scene, "ex11_02")
    page.server.target = None
    page.scene = scene
    page.open()
    page.server.target = png_bytes(page.render({}))
    page.server.set_scene(scene, "ex11_02")
    page.open()
    assert json.loads(urllib.request.urlopen(page.url + "scene.json").read())["target"] is True
    assert page.page.evaluate("window.difflight.loss()") == 0.0
    assert page.page.evaluate("window.difflight.curve()") is not None


def test_screenshot(page, tmp_path):
    """The screenshot in README.md and docs/browser.md: ex11_02 with a target in the loss panel
    (DIFFLIGHT_WRITE_DOCS=1 writes docs/view.png)."""
    scene = dl.preset("ex11_02")
    page.server.target = png_bytes(to_unorm8(dl.render_rgba(scene.with_overrides(shininess=40.0))))
    page.server.set_scene(scene, "ex11_02")
    page.scene = scene
    page.open()
    page.page.evaluate("window.difflight.set({shininess: 20})")
    out = (
        os.path.join(DOCS, "view.png") if os.environ.get("DIFFLIGHT_WRITE_DOCS") == "1" else str(tmp_path / "view.png")
    )
    page.page.screenshot(path=out, full_page=True)
    import imageio.v3 as iio

    shot = iio.imread(out)
    assert shot.shape[0] > 300 and shot.shape[1] > 600
    assert "lowest at shininess 40" in page.page.locator("#curve-note").inner_text()
    print(f"\nscreenshot: {out}")
    page.server.target = None


# --- the command line ----------------------------------------------------------------------------


def test_view_serves_on_localhost_and_exits_0_on_ctrl_c(tmp_path):
    env = dict(
        os.environ,
        PYTHONPATH=os.path.dirname(DOCS) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        PYTHONFAULTHANDLER="1",
    )  # a hang below is reported with every thread's stack (SIGABRT)
    p = subprocess.Popen(
        [sys.executable, "-m", "difflight.cli", "view", "--no-browser", "--port", "0", "--preset", "ex11_02"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        url = p.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and url.endswith("/"), url
        shaders = json.loads(urllib.request.urlopen(url + "shaders.json").read())
        assert len(shaders) == 5 * 3 * 2
        for model, interp, light in itertools.product(dl.MODELS, dl.INTERPS, parity.LIGHTS):
            vs, fs = glsl.program_sources(model, interp, light)
            assert shaders[f"{model}/{interp}/{light}"] == {"vs": vs, "fs": fs}
        doc = json.loads(urllib.request.urlopen(url + "scene.json").read())
        assert (
            doc["page"] == "ex11_02" and doc["size"] == [320, 320] and doc["choices"]["models"] == ["lambert", "phong"]
        )
        html = urllib.request.urlopen(url).read().decode()
        assert "view.js" in html and "http" not in html.replace("http-equiv", "")  # nothing fetched from the network
        for name in view.WEB_FILES:
            body = urllib.request.urlopen(url + name).read().decode()
            assert "https://" not in body and "http://" not in body, name
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(url + "target.png")  # no --target
        p.send_signal(signal.SIGINT)
        try:
            out, err = p.communicate(timeout=20)
        except subprocess.TimeoutExpired:  # not stopped within 20 s: fail, with where it hangs
            p.send_signal(signal.SIGABRT)
            out, err = p.communicate(timeout=20)
            pytest.fail(f"difflight view did not stop within 20 s of Ctrl-C; its threads:\n{err}")
        assert p.returncode == 0, err
        assert "Traceback" not in err and out == ""
    finally:
        if p.poll() is None:
            p.kill()


def _stopped_by(sig, sigint_ignored=False, block=()):
    """Start ``difflight view`` (``block``: modules made unimportable first; ``sigint_ignored``:
    with SIGINT ignored from the start, as a POSIX shell starts a background job), wait for its
    URL, send ``sig``; (returncode, stderr), failing with every thread's stack if it does not stop."""
    env = dict(
        os.environ,
        PYTHONPATH=os.path.dirname(DOCS) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        PYTHONFAULTHANDLER="1",
    )  # a hang below is reported with every thread's stack (SIGABRT)
    code = (
        "import sys; sys.modules.update(dict.fromkeys(sys.argv[1].split(), None)); "
        "from difflight.cli import main; sys.exit(main(sys.argv[2:]))"
    )
    argv = [sys.executable, "-c", code, " ".join(block), "view", "--no-browser", "--port", "0", "--preset", "ex11_02"]
    if sigint_ignored:  # the shell's way, inherited through exec (a preexec_fn would fork this multithreaded process)
        argv = ["sh", "-c", 'trap \'\' INT; exec "$0" "$@"', *argv]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        url = p.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:"), (url, p.stderr.read() if p.poll() is not None else "")
        assert json.loads(urllib.request.urlopen(url + "scene.json").read())["page"] == "ex11_02"
        p.send_signal(sig)
        try:
            out, err = p.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGABRT)
            out, err = p.communicate(timeout=20)
            pytest.fail(f"difflight view did not stop within 20 s of {sig.name}; its threads:\n{err}")
        assert out == "", out
        return p.returncode, err
    finally:
        if p.poll() is None:
            p.kill()


@pytest.mark.parametrize(
    "sig,sigint_ignored", [(signal.SIGINT, True), (signal.SIGTERM, False)], ids=["sigint-ignored-at-start", "sigterm"]
)
def test_view_stops_cleanly_on_sigint_ignored_at_start_and_on_sigterm(sig, sigint_ignored):
    # without the gl and browser extras: the viewer needs neither
    rc, err = _stopped_by(sig, sigint_ignored, block=("moderngl", "playwright", "playwright.sync_api"))
    assert rc == 0, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "stopped", err


def test_serve_stops_on_sigterm_and_puts_the_handlers_back(capsys):
    """In the main thread `serve` stops on SIGTERM with 0 and ``stopped`` and then the process's
    own handlers are back; off the main thread, where no signal reaches it, it refuses."""
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    timer = threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:
        assert view.serve(dl.preset("ex11_02"), 0, open_browser=False) == 0
    finally:
        timer.cancel()
    assert capsys.readouterr().err.strip().splitlines()[-1] == "stopped"
    assert {sig: signal.getsignal(sig) for sig in before} == before
    errors = []
    t = threading.Thread(target=lambda: errors.append(pytest.raises(RuntimeError, view.serve, dl.preset("ex11_02"), 0)))
    t.start()
    t.join(20)
    assert len(errors) == 1 and "main thread" in str(errors[0].value)


def test_server_binds_127_0_0_1_only():
    s = view.make_server(dl.preset("ex11_01"), 0)
    try:
        assert s.server_address[0] == "127.0.0.1"
    finally:
        s.server_close()


@pytest.fixture
def busy_port():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(1)
    yield sock.getsockname()[1]
    sock.close()


def _bad(capsys, tmp_path, busy_port):
    wrong_size = tmp_path / "small.png"
    wrong_size.write_bytes(png_bytes(np.zeros((8, 8, 4), np.uint8)))
    not_png = tmp_path / "text.png"
    not_png.write_text("not an image\n")
    return [
        (["--port", "http"], ["--port", "'http'"]),
        (["--port", "70000"], ["--port", "[0, 65535]"]),
        (["--port", str(busy_port)], [f"--port {busy_port}", "free port"]),
        (["--preset", "ex11_03"], ["--preset", "ex11_01, ex11_02", "'ex11_03'"]),
        (["ex11_01", "--preset", "ex11_02"], ["got both"]),
        ([str(tmp_path / "nope.toml")], ["nope.toml", "expected an existing TOML file"]),
        (["--target", str(tmp_path / "none.png")], ["none.png", "expected an existing image"]),
        (["--target", str(wrong_size)], ["small.png", "320x320", "got 8x8"]),
        (["--target", str(not_png)], ["text.png", "expected a PNG file"]),
        (["--model", "cook"], ["material.model", "'cook'"]),
    ]


def test_view_bad_input_exits_2_with_one_line(capsys, tmp_path, busy_port, monkeypatch):
    opened = []
    monkeypatch.setattr("webbrowser.open", lambda *a, **k: opened.append(a))
    for argv, names in _bad(capsys, tmp_path, busy_port):
        rc = cli.main(["view", "--no-browser", *argv])
        out, err = capsys.readouterr()
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and lines[0].startswith("difflight: error: "), (argv, err)
        assert all(n in lines[0] for n in names), (argv, lines[0])
        assert out == "", (argv, out)
    assert opened == []


def test_parity_browser_command_prints_the_renderer(browser):  # browser: Chromium is there (or CI fails)
    # a process of its own: Playwright's sync API allows one driver per thread, and this session's is in use
    env = dict(os.environ, PYTHONPATH=os.path.dirname(DOCS) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "difflight.cli",
            "parity",
            "ex11_02",
            "--browser",
            "--model",
            "lambert",
            "--interp",
            "phong",
            "--size",
            "96x96",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    out = p.stdout
    assert "reference driver: Chromium WebGL (difflight view): " in out and "SwiftShader" in out, (out, p.stderr)
    assert "exact_frac" in out and p.returncode in (0, 1) and "Traceback" not in p.stderr, p.stderr
    assert (p.returncode == 1) == ("FAIL" in out)
