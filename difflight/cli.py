"""The command line: ``difflight render | demo | parity | fit | landscape | view | fit-dataset``.

A user's mistake (a bad file, an unknown model, a size of 0...) prints one line on stderr,
``difflight: error: <input>: expected <what>, got <what>``, and exits with code 2, before any
output file is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import warnings

import numpy as np

from .errors import InputError

DEFAULT_VIEW_PORT = 8000
CACHE_DIR = os.path.join(os.path.expanduser("~"), ".cache", "difflight", "jax")
# The cache keeps at most about this many bytes: beyond it, the least recently used programs
# are deleted, down to three quarters of it, when the command line starts, at most once every
# `CACHE_PRUNE_EVERY_S`, rather than by JAX's own size limit, which scans the whole directory
# on every write (docs/performance.md).
CACHE_MAX_BYTES = 1 << 30
CACHE_PRUNE_EVERY_S = 24 * 3600


def _setup_jax() -> None:
    """Keep JAX's persistent compilation cache so a second run of the same shapes starts fast,
    within `CACHE_MAX_BYTES` (`_prune_cache`); a cache the process has configured already (a
    program calling `main`, the test suite's) is left as it is."""
    import jax

    if jax.config.jax_compilation_cache_dir:
        return
    try:
        os.makedirs(CACHE_DIR, exist_ok=True)
        _prune_cache(CACHE_DIR, CACHE_MAX_BYTES)
        jax.config.update("jax_compilation_cache_dir", CACHE_DIR)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
    except OSError:
        pass


def _prune_cache(path: str, max_bytes: int) -> None:
    """Delete the least recently used files of the cache directory ``path`` (by access time, or
    write time where that is later) while it holds more than ``max_bytes``, down to three
    quarters of it; at most once every `CACHE_PRUNE_EVERY_S` (a stamp file keeps the time)."""
    stamp = os.path.join(path, ".pruned")
    try:
        if time.time() - os.stat(stamp).st_mtime < CACHE_PRUNE_EVERY_S:
            return
    except OSError:
        pass
    entries = []
    with os.scandir(path) as it:
        for e in it:
            if not e.name.startswith(".") and e.is_file(follow_symlinks=False):
                st = e.stat(follow_symlinks=False)
                entries.append((max(st.st_atime, st.st_mtime), st.st_size, e.path))
    total = sum(size for _, size, _ in entries)
    if total > max_bytes:
        for _, size, file in sorted(entries):  # oldest first
            if total <= max_bytes * 3 // 4:
                break
            try:
                os.remove(file)
                total -= size
            except OSError:  # removed meanwhile by another process
                pass
    with open(stamp, "w"):
        pass


def _floats(text: str, n: int, name: str) -> tuple:
    parts = text.split(",")
    try:
        vals = tuple(float(x) for x in parts)
    except ValueError:
        raise InputError(f"--{name}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) == 1 and n == 3:
        vals = vals * 3
    if len(vals) != n:
        raise InputError(f"--{name}: expected {n} comma-separated numbers, got {text!r}")
    return vals


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size: expected WIDTHxHEIGHT such as 320x200, got {text!r}") from None
    return (w, h)


def _overrides(args) -> dict:
    kw = {}
    if args.model is not None:
        kw["model"] = args.model
    if args.interp is not None:
        kw["interp"] = args.interp
    if args.color is not None:
        kw["color"] = _floats(args.color, 3, "color")
    if args.ambient is not None:
        kw["ambient"] = _floats(args.ambient, 3, "ambient")
    if args.shininess is not None:
        kw["shininess"] = args.shininess
    if args.k is not None:
        kw["k"] = args.k
    if args.size is not None:
        kw["size"] = _size(args.size)
    return kw


def _scene_args(p: argparse.ArgumentParser, nargs=None) -> None:
    p.add_argument("scene", nargs=nargs, help="scene TOML file, or a preset: ex11_01, ex11_02")
    p.add_argument("--model", help="lambert | phong | blinn | toon | minnaert")
    p.add_argument("--interp", help="gouraud | phong | flat")
    p.add_argument("--color", help="material colour r,g,b in [0, 1]")
    p.add_argument("--ambient", help="ambient colour: a or r,g,b in [0, 1]")
    p.add_argument("--shininess", type=float, help="Phong/Blinn exponent s >= 0")
    p.add_argument("--k", type=float, help="Minnaert k in [0, 1]")
    p.add_argument("--size", help="image size WIDTHxHEIGHT, each 1..8192")


def _load(args):
    from .scene import load_scene

    scene = load_scene(args.scene)
    kw = _overrides(args)
    for name, value in kw.items():  # a bad option's message names the option, not the scene file
        dataclasses.replace(scene, source=f"--{name}").with_overrides(**{name: value})
    return scene.with_overrides(**kw) if kw else scene


def cmd_render(args) -> int:
    from . import image
    from .pipeline import render_rgba, render_unorm8

    scene = _load(args)
    out = args.output
    image.write_png(out, image.to_unorm8(render_rgba(scene)) if args.rgba else render_unorm8(scene))
    print(out)
    return 0


def cmd_demo(args) -> int:
    from .demo import contact_sheet

    try:
        os.makedirs(args.output, exist_ok=True)
    except OSError as exc:
        raise InputError(
            f"output folder {args.output}: expected a folder or a path where one can be made, got {exc.strerror or exc}"
        ) from None
    print(contact_sheet(args.output))
    return 0


def _browser_session(scene):
    from . import browser

    try:
        return browser.Session(scene)
    except browser.BrowserUnavailable as exc:
        raise InputError(f"parity --browser: expected Chromium and Playwright, got none: {exc}") from None


def cmd_parity(args) -> int:
    import contextlib

    from . import parity, reference

    if args.matrix == (args.scene is not None):
        raise InputError("parity: expected either SCENE or --matrix, got " + ("both" if args.matrix else "neither"))
    with contextlib.ExitStack() as stack:
        if args.browser:
            first = _load(args) if args.scene is not None else parity.matrix(quick=args.quick)[0].scene
            session = stack.enter_context(_browser_session(first))
            driver, name = session.render_rgba, f"Chromium WebGL (difflight view): {session.renderer}"
        else:
            try:
                driver, name = reference.render_rgba, reference.driver()
            except reference.DriverUnavailable as exc:
                raise InputError(f"parity: expected a GL driver through EGL, got none: {exc}") from None
        return _parity(args, parity, driver, name)


def _parity(args, parity, driver, name) -> int:
    print(f"reference driver: {name}")
    if args.scene is not None:
        scene = _load(args)
        ours, ref = parity.pair(scene, driver)
        m = parity.compare(ours, ref)
        print(
            f"mask_mismatch {m.mask_mismatch} ({m.mask_frac:.4%} of {m.pixels} pixels)  max_lsb {m.max_lsb}  "
            f"exact_frac {m.exact_frac:.4f}  (covered in both: {m.covered})"
        )
        if args.out:
            for path in parity.write_pair(args.out, ours, ref):
                print(path)
        fails = parity.failures(m, scene.material.model)
        for f in fails:
            print(f"FAIL {f}")
        return 1 if fails else 0
    cases = parity.matrix(quick=args.quick)
    print(f"{'scene':58s} {'mask':>5s} {'max_lsb':>7s} {'exact':>7s}  result")

    rows, summary = parity.run_matrix(cases, driver=driver)
    for case, m, fails in rows:
        print(
            f"{case.name:58s} {m.mask_mismatch:5d} {m.max_lsb:7d} {m.exact_frac:7.4f}  "
            + ("FAIL " + "; ".join(fails) if fails else "ok")
        )
    print(
        f"summary: {summary['scenes']} scenes, {summary['failed']} failed; "
        f"mask 0 on {summary['mask_zero_scenes']:.1%} of scenes "
        f"(need >= {parity.MASK_ZERO_SCENES_MIN:.0%}); max mask fraction {summary['max_mask_frac']:.4%}; "
        f"max_lsb (non-toon) {summary['max_lsb_non_toon']}; "
        f"toon over 1 LSB at most {summary['max_toon_over1']:.3%}; "
        f"exact_frac min {summary['min_exact_frac']:.4f} mean {summary['mean_exact_frac']:.4f}; "
        f"{summary['seconds']:.0f} s"
    )
    return 1 if summary["failed"] or not summary["mask_zero_ok"] else 0


def _fmt(v) -> str:
    a = np.asarray(v, np.float64)
    if a.ndim == 0:
        return f"{float(a):.5g}"
    if a.size > 4:  # a vertex fit's (V, 3): its size, not every value
        return f"{a.shape[0]}x{a.shape[1]}, max |.| {np.max(np.abs(a)):.4g}" if a.ndim == 2 else f"{a.size} values"
    return "(" + ", ".join(f"{x:.4g}" for x in a.ravel()) + ")"


def _json_ready(v):
    """``v`` (nested dicts and lists) with every non-finite number (an undetermined standard
    error is inf) as None: strict JSON has no Infinity or NaN."""
    if isinstance(v, dict):
        return {k: _json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_ready(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def _folder_of(option: str, path: str) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"{option} {path}: expected a path in an existing folder, got no folder {folder}")


def _weight(option: str, value: float) -> float:
    if not (np.isfinite(value) and value >= 0):
        raise InputError(f"{option}: expected a finite number >= 0, got {value!r}")
    return float(value)


def _silhouette(path: str, scene):
    """The ``--silhouette`` PNG, checked against the scene (size, coverage), messages naming it."""
    from . import image
    from .geometry_fit import silhouette_of

    raw = image.read_png(path)  # a missing or bad file: named by read_png
    try:
        sil = silhouette_of(scene, None, raw)
    except InputError as exc:
        raise InputError(f"--silhouette {path}: {str(exc).removeprefix('silhouette: ')}") from None
    if not (sil > 0).any():
        raise InputError(f"--silhouette {path}: expected a mask that covers some pixel, got an empty one")
    return raw


def _scene_text(scene, path: str, vertex_fit: bool) -> tuple[str, tuple | None]:
    """The TOML text of the fitted scene for ``--save-scene path``, and for a vertex fit the moved
    mesh (path, PLY bytes) to write beside it (the scene's [mesh] then names it)."""
    import io

    import tomli_w

    from .scene import scene_to_dict

    mesh = None
    spec = None
    if vertex_fit:
        import trimesh

        mesh_path = os.path.splitext(path)[0] + ".ply"
        tm = trimesh.Trimesh(scene.mesh.vertices, scene.mesh.faces, process=False)
        buf = io.BytesIO()
        tm.export(buf, file_type="ply", vertex_normal=False)  # normals: the lecture's rule on reading
        mesh = (mesh_path, buf.getvalue())
        rel = os.path.relpath(os.path.abspath(mesh_path), os.path.dirname(os.path.abspath(path)))
        spec = {"path": rel}
    return tomli_w.dumps(scene_to_dict(scene, spec)), mesh


def cmd_fit(args) -> int:

    from . import fitting as fit_mod
    from . import image
    from .geometry_fit import GEOMETRY_NAMES, expand, moves_geometry
    from .scene import write_atomic
    from .target import ENCODINGS

    names = [n.strip() for n in args.fit.split(",") if n.strip()]
    if not names:
        raise InputError(f"--fit: expected comma-separated parameter names, got {args.fit!r}")
    if args.capture is not None:
        return _fit_capture(args, names)
    if args.target is None or args.scene is None:
        raise InputError(
            "fit: expected TARGET and SCENE (or --capture CAPTURE.toml), got "
            + ("neither" if args.target is None else "no SCENE")
        )
    for option in ("shared", "per_image"):
        if getattr(args, option) is not None:
            raise InputError(
                f"--{option.replace('_', '-')}: expected --capture (a joint fit of several images), got none"
            )
    scene = _load(args)
    loss, loss_scale = _loss_of(args)
    if args.encoding not in ENCODINGS:
        raise InputError(f"--encoding: expected one of {', '.join(ENCODINGS)}, got {args.encoding!r}")
    geometry = moves_geometry(names)
    no_target = args.target.lower() == "none"
    if not geometry:
        for option, given in (
            ("--silhouette", args.silhouette is not None),
            ("--silhouette-weight", args.silhouette_weight is not None),
            ("--smoothness", args.smoothness is not None),
            ("TARGET none", no_target),
        ):
            if given:
                raise InputError(
                    f"{option}: expected a fit that moves geometry ({', '.join(('pose', *GEOMETRY_NAMES))}), "
                    f"got --fit {','.join(names)}"
                )
    elif args.starts != 1:
        raise InputError(
            f"--starts: a fit that moves geometry starts from the scene's values; expected 1, got {args.starts}"
        )
    if no_target and args.silhouette is None:
        raise InputError("TARGET none: expected --silhouette MASK.png to fit to, got none")
    vertex_fit = "vertices" in expand(names)
    out = args.output
    _folder_of("-o", out)
    if args.json:
        _folder_of("--json", args.json)
    if args.save_scene:
        _folder_of("--save-scene", args.save_scene)
    target = None if no_target else image.read_image(args.target)
    kw = {}
    if geometry:
        kw["silhouette"] = None if args.silhouette is None else _silhouette(args.silhouette, scene)
        kw["silhouette_weight"] = _weight(
            "--silhouette-weight", 1.0 if args.silhouette_weight is None else args.silhouette_weight
        )
        kw["smoothness"] = _weight("--smoothness", 1.0 if args.smoothness is None else args.smoothness)
    res = fit_mod.fit(scene, target, fit=names, encoding=args.encoding, **_solve_options(args, loss, loss_scale), **kw)
    # everything to write is made before the first file is: a mistake writes nothing
    doc = _json_text(args, res)
    saved = _scene_text(res.scene, args.save_scene, vertex_fit) if args.save_scene else None
    _print_params(res.params, res.initial, res.stderr)
    _print_summary(res)
    paths = _write_images(out, res.image, target, args.encoding)
    if doc is not None:
        paths.append(write_atomic(args.json, doc))
    if saved is not None:
        text, mesh = saved
        if mesh is not None:
            paths.append(write_atomic(*mesh))
        paths.append(write_atomic(args.save_scene, text))
    for path in paths:
        print(path)
    return 0 if res.success else 1


def _fit_capture(args, names) -> int:
    """``difflight fit --capture CAPTURE.toml``: a joint fit of the capture's images."""

    from . import fitting as fit_mod
    from .capture import capture_to_dict, load_capture
    from .scene import write_atomic

    for option, given in (
        ("TARGET", args.target is not None),
        ("SCENE", args.scene is not None),
        ("--encoding", args.encoding != "linear"),
        ("--silhouette", args.silhouette is not None),
    ):
        if given:
            raise InputError(
                f"{option}: a capture brings its own targets, encodings and scenes; expected none with --capture"
            )
    if _overrides(args):
        raise InputError("--capture: expected the capture file's values, got scene options (--model, --color, ...)")
    loss, loss_scale = _loss_of(args)
    _folder_of("-o", args.output)
    if args.json:
        _folder_of("--json", args.json)
    if args.save_scene:
        _folder_of("--save-scene", args.save_scene)
    capture = load_capture(args.capture)
    split = {
        k: [n.strip() for n in v.split(",") if n.strip()]
        for k, v in (("shared", args.shared), ("per_image", args.per_image))
        if v is not None
    }
    res = fit_mod.fit(capture, fit=names, **_solve_options(args, loss, loss_scale), **split)
    # everything to write is made before the first file is: a mistake writes nothing
    doc = _json_text(args, res)
    saved = None
    if args.save_scene:
        import tomli_w

        folder = os.path.dirname(os.path.abspath(args.save_scene))
        saved = tomli_w.dumps(capture_to_dict(capture, [v.scene for v in res.views], folder))
    print(f"shared by the {len(capture.scenes)} images:")
    _print_params(res.params, res.initial, res.stderr)
    for i, v in enumerate(res.views, start=1):
        print(f"image {i} ({os.path.basename(capture.paths[i - 1])}): loss {v.loss:.4g}")
        if v.params:
            _print_params(v.params, v.initial, v.stderr)
    _print_summary(res)
    stem, ext = os.path.splitext(args.output)
    paths = []
    for i, (v, t, e) in enumerate(zip(res.views, capture.targets, capture.encodings), start=1):
        paths += _write_images(f"{stem}-{i}{ext or '.png'}", v.image, t, e)
    if doc is not None:
        paths.append(write_atomic(args.json, doc))
    if saved is not None:
        paths.append(write_atomic(args.save_scene, saved))
    for path in paths:
        print(path)
    return 0 if res.success else 1


def _solve_options(args, loss: str, loss_scale: float) -> dict:
    """`difflight.fit`'s solver, starts, step limit and loss from the command line."""
    return {
        "solver": args.solver,
        "starts": args.starts,
        "max_steps": args.max_steps,
        "loss": loss,
        "loss_scale": loss_scale,
    }


def _json_text(args, res) -> str | None:
    """``--json``'s text for the `FitResult` ``res`` (None without ``--json``): strict JSON."""
    import json

    return json.dumps(_json_ready(res.to_json()), indent=2, allow_nan=False) + "\n" if args.json else None


def _loss_of(args) -> tuple[str, float]:
    """``--loss`` and ``--loss-scale``, checked (messages naming the options)."""
    from .fitting import LOSSES

    if args.loss not in LOSSES:
        raise InputError(f"--loss: expected one of {', '.join(LOSSES)}, got {args.loss!r}")
    if args.loss_scale is None:
        return args.loss, 0.05
    if args.loss == "l2":
        raise InputError("--loss-scale: expected --loss huber or cauchy (l2 has no scale), got --loss l2")
    if not (np.isfinite(args.loss_scale) and args.loss_scale > 0):
        raise InputError(f"--loss-scale: expected a number > 0 (colour units, [0, 1]), got {args.loss_scale!r}")
    return args.loss, float(args.loss_scale)


def _print_params(params, initial, stderr) -> None:
    print(f"{'parameter':16s} {'initial':>28s} {'fitted':>28s} {'std. error':>28s}")
    for n in params:
        print(f"{n:16s} {_fmt(initial[n]):>28s} {_fmt(params[n]):>28s} {_fmt(stderr[n]):>28s}")


def _print_summary(res) -> None:
    status = "converged" if res.success else f"did not converge: {res.message}"
    print(f"loss (MSE) {res.loss:.4g}, {res.steps} steps, {res.seconds:.2f} s, {status}")
    if res.saturated:
        print(f"{res.saturated} saturated pixels (a channel at its top value) left out of the fit")
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)


def _write_images(out: str, fitted, target, encoding: str) -> list[str]:
    """The fitted image at ``out`` (in the target's encoding) and, with a target, its residual
    beside it (NAME-residual.png: |fitted - target| in 8 bits, times 8)."""
    from . import image
    from .target import linear_to_srgb

    shown = linear_to_srgb(fitted) if encoding == "srgb" else fitted
    fitted8 = image.to_unorm8(np.asarray(shown, np.float32))
    paths = [image.write_png(out, fitted8)]
    if target is not None:
        t = np.asarray(target)[..., :3]
        tgt8 = np.rint(t / 257.0).astype(np.uint8) if t.dtype == np.uint16 else t
        residual = np.clip(np.abs(fitted8.astype(np.int16) - tgt8.astype(np.int16)) * 8, 0, 255).astype(np.uint8)
        paths.append(image.write_png(os.path.splitext(out)[0] + "-residual.png", residual))
    return paths


def cmd_landscape(args) -> int:
    from . import image
    from . import landscape as ls

    scene = _load(args)
    target = image.read_png(args.target)
    params = [p.strip() for p in args.param.split(",") if p.strip()]
    if not 1 <= len(params) <= 2:
        raise InputError(f"--param: expected one parameter or a pair such as color.r,shininess, got {args.param!r}")
    for p in params:
        ls.parse_param(scene, p)
    ranges = args.range.split(",")
    if len(ranges) != len(params):
        raise InputError(f"--range: expected one LO:HI per parameter ({len(params)}), got {args.range!r}")
    steps = args.steps or (200 if len(params) == 1 else 40)
    if not 2 <= steps <= 100_000:
        raise InputError(f"--steps: expected an integer in [2, 100000], got {steps}")
    axes = [
        ls.grid(*ls.parse_range(r, args.log and k == len(params) - 1), steps, args.log and k == len(params) - 1)
        for k, r in enumerate(ranges)
    ]
    true = None
    if args.true is not None:
        true = _floats(args.true, len(params), "true") if len(params) > 1 else (float(args.true),)
    if len(params) == 1:
        values = axes[0]
    else:
        a, b = np.meshgrid(axes[0], axes[1], indexing="xy")
        values = np.stack([a.ravel(), b.ravel()], axis=1)
    if os.path.exists(args.output) and not os.path.isdir(args.output):
        raise InputError(f"-o {args.output}: expected a folder, got a file")
    loss, grad = ls.landscape(scene, target, params, values)
    best = int(np.argmin(loss))
    where = ", ".join(f"{p} = {v:.6g}" for p, v in zip(params, np.atleast_1d(values[best])))
    print(f"{len(values)} points; lowest loss {loss[best]:.6g} at {where}")
    for path in ls.write_outputs(args.output, params, values, loss, grad, true, args.log):
        print(path)
    return 0


def cmd_fit_dataset(args) -> int:
    import json

    from .dataset import fit_dataset

    names = [n.strip() for n in args.fit.split(",") if n.strip()] if args.fit else None
    if args.json and not os.path.isdir(os.path.dirname(os.path.abspath(args.json))):
        raise InputError(f"--json {args.json}: expected a path in an existing folder")
    res = fit_dataset(args.dataset, fit=names, solver=args.solver, target=args.target)
    print(f"{'sample':14s} {'model':9s} {'interp':8s} {'steps':>5s} {'loss':>10s}  ok  max |fitted - true|")
    for s in res["samples"]:
        err = max(
            float(np.max(np.abs(np.subtract(s["params"][k], s["true"][k]))))
            for k in s["params"]
            if s["true"][k] is not None
        )
        print(
            f"{s['id']:14s} {s['model']:9s} {s['interp']:8s} {s['steps']:5d} {s['loss']:10.3g}  "
            f"{'yes' if s['success'] else 'NO ':3s} {err:.4g}"
        )
    ok = sum(s["success"] for s in res["samples"])
    solves = f"{res['solves']} compiled solve{'s' if res['solves'] != 1 else ''}"
    print(f"{ok}/{len(res['samples'])} converged on {res['devices']} device(s), {solves}, in {res['seconds']:.1f} s")
    if args.json:
        with open(args.json + ".tmp", "w") as fh:
            json.dump(res, fh, indent=2, sort_keys=True)
        os.replace(args.json + ".tmp", args.json)
        print(args.json)
    return 0 if ok == len(res["samples"]) else 1


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise InputError(f"--port: expected an integer in [0, 65535] (0: any free port), got {text!r}")
    return port


def cmd_view(args) -> int:
    from . import view
    from .scene import PRESETS

    if args.preset is not None and args.scene is not None:
        raise InputError(f"view: expected SCENE.toml or --preset, got both ({args.scene!r} and --preset {args.preset})")
    if args.preset is not None and args.preset not in PRESETS:
        raise InputError(f"--preset: expected one of {', '.join(PRESETS)}, got {args.preset!r}")
    port = _port(args.port)
    args.scene = args.preset or args.scene or "ex11_01"
    page = args.scene if args.scene in PRESETS else None
    scene = _load(args)
    target = view.read_target(args.target, scene) if args.target else None
    return view.serve(scene, port, target, page, open_browser=not args.no_browser)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = argparse.ArgumentParser(prog="difflight", description="Differentiable, GL-exact lighting models in JAX.")
    p.add_argument("--version", action="version", version=f"difflight {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render a scene to PNG")
    _scene_args(r)
    r.add_argument("-o", "--output", required=True, help="output PNG")
    r.add_argument("--rgba", action="store_true", help="write alpha: 255 on covered pixels, 0 elsewhere")
    r.set_defaults(func=cmd_render)
    d = sub.add_parser(
        "demo", help="the teapot and the torus in all five models x Gouraud and Phong, as one contact sheet"
    )
    d.add_argument("-o", "--output", default="demo-out", help="output folder (default: demo-out)")
    d.set_defaults(func=cmd_demo)
    q = sub.add_parser("parity", help="compare with the GL reference driver: one scene, or the whole matrix")
    _scene_args(q, nargs="?")
    q.set_defaults(scene=None)
    q.add_argument("--matrix", action="store_true", help="run the parity matrix")
    q.add_argument("--quick", action="store_true", help="with --matrix: one camera per mesh")
    q.add_argument("--out", help="with SCENE: write difflight.png, reference.png, difference.png here")
    q.add_argument(
        "--browser",
        action="store_true",
        help="compare with Chromium's WebGL (the difflight view page) instead of the EGL driver",
    )
    q.set_defaults(func=cmd_parity)
    f = sub.add_parser("fit", help="fit material and light parameters to a target image, or to several")
    f.add_argument(
        "target",
        nargs="?",
        help="target PNG (8 or 16 bits; RGBA: alpha is the mask) or JPEG; none: no colour target (a geometry fit "
        "to --silhouette)",
    )
    _scene_args(f, nargs="?")
    f.add_argument(
        "--capture", metavar="CAPTURE.toml", help="a joint fit of a capture file's images (no TARGET, no SCENE)"
    )
    f.add_argument("--shared", help="with --capture: the parameters all images share (default: the material's)")
    f.add_argument(
        "--per-image", help="with --capture: the parameters each image has its own of (default: the light's)"
    )
    f.add_argument("--encoding", default="linear", help="the target's encoding: linear (default) | srgb (photographs)")
    f.add_argument("--loss", default="l2", help="l2 (default) | huber | cauchy: robust to outliers")
    f.add_argument("--loss-scale", type=float, help="huber and cauchy: their scale in colour units [0, 1] (0.05)")
    f.add_argument(
        "--fit",
        default="color,shininess",
        help="comma-separated parameters (default color,shininess): material and light, and geometry: "
        "translate, rotate, scale, pose (the three), camera_eye, camera_target, fovy, vertices",
    )
    f.add_argument("--solver", default="lm", help="lm | gauss-newton | dogleg | bfgs")
    f.add_argument("--starts", type=int, default=1, help="multi-start from N spread initial values")
    f.add_argument("--max-steps", type=int, default=256)
    f.add_argument("--json", help="write the result as JSON here (an undetermined standard error: null)")
    f.add_argument(
        "--save-scene",
        metavar="FITTED.toml",
        help="write the fitted scene here (a vertex fit: and FITTED.ply; with --capture: the fitted capture file)",
    )
    f.add_argument(
        "--silhouette", metavar="MASK.png", help="geometry fits: the coverage to fit (default: the target's alpha)"
    )
    f.add_argument("--silhouette-weight", type=float, help="geometry fits: the silhouette term's weight (default 1)")
    f.add_argument("--smoothness", type=float, help="vertex fits: the Laplacian term's weight (default 1)")
    f.add_argument("-o", "--output", default="fitted.png", help="fitted image (and NAME-residual.png)")
    f.set_defaults(func=cmd_fit)
    g = sub.add_parser("landscape", help="the loss and its derivative along a parameter (or over a pair)")
    _scene_args(g)
    g.add_argument("--target", required=True, help="target PNG (RGBA: alpha is the mask)")
    g.add_argument("--param", required=True, help="shininess, k, color.r, ... or a pair: color.r,shininess")
    g.add_argument("--range", required=True, help="LO:HI (a pair: LO:HI,LO:HI)")
    g.add_argument("--steps", type=int, help="points per axis (default 200; 40 for a pair)")
    g.add_argument("--log", action="store_true", help="logarithmic spacing (of the last parameter, for a pair)")
    g.add_argument("--true", help="the true value(s), marked on the plot")
    g.add_argument("-o", "--output", default="landscape-out", help="output folder")
    g.set_defaults(func=cmd_landscape)
    v = sub.add_parser("view", help="the lecture's two pages, live in a browser (WebGL), served on 127.0.0.1")
    _scene_args(v, nargs="?")
    v.set_defaults(scene=None)
    v.add_argument(
        "--preset", help="ex11_01 (five reflection models) or ex11_02 (Lambert/Phong x Gouraud/Phong); default ex11_01"
    )
    v.add_argument("--port", default=str(DEFAULT_VIEW_PORT), help="port on 127.0.0.1 (default 8000; 0: any free port)")
    v.add_argument("--no-browser", action="store_true", help="do not open a browser; only print the URL")
    v.add_argument("--target", help="target PNG for the loss panel (served at /target.png)")
    v.set_defaults(func=cmd_view)
    ds = sub.add_parser("fit-dataset", help="fit every sample of a data_gen dataset, batched over the JAX devices")
    ds.add_argument("dataset", help="a folder written by python -m data_gen.make")
    ds.add_argument("--fit", help="parameters to fit (default: the model's material parameters)")
    ds.add_argument("--solver", default="lm", help="lm | gauss-newton | dogleg | bfgs")
    ds.add_argument("--target", default="target_gl", choices=("target_gl", "target_difflight"))
    ds.add_argument("--json", help="write the per-sample results here")
    ds.set_defaults(func=cmd_fit_dataset)
    return p


def _warn_line(message, category, filename, lineno, file=None, line=None):
    print(f"difflight: warning: {message}", file=sys.stderr)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    warnings.showwarning = _warn_line
    _setup_jax()
    try:
        return args.func(args)
    except InputError as exc:
        print(f"difflight: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
