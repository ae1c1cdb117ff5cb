"""A reproducible dataset of rendered scenes with known (true) parameters, for fitting experiments.

    python -m data_gen.make --out DIR --n N [--seed S] [--models lambert,phong,...]
        [--interps gouraud,phong] [--mesh sphere|torus|teapot] [--size WxH] [--noise SIGMA]
        [--force] [--quiet]

Layout of ``DIR``::

    DIR/manifest.json                   written last: it lists only samples already complete
    DIR/sample_00000/scene.toml         the true scene (`difflight.save_scene`; mesh {"builtin": name})
    DIR/sample_00000/target_gl.png      RGBA, the GL driver's image (`difflight.reference.render_rgba`),
                                        with --noise: plus Gaussian noise on the covered pixels
    DIR/sample_00000/target_difflight.png   RGBA, ``to_unorm8(difflight.render_rgba(scene))``, noise-free
    DIR/sample_00001/...

Alpha is 255 where the mesh covers a pixel and 0 elsewhere, in both images. With ``--noise 0``
the two images are byte-identical (difflight is bit-exact with llvmpipe).

``manifest.json`` (sorted keys, indent 2)::

    {"version": 1, "seed": S, "n": N, "noise": SIGMA, "driver": "...", "mesh": "sphere",
     "size": [W, H], "models": [...], "interps": [...],
     "samples": [{"id": "sample_00000", "scene": "sample_00000/scene.toml",
                  "target_gl": "sample_00000/target_gl.png",
                  "target_difflight": "sample_00000/target_difflight.png",
                  "model": "phong", "interp": "gouraud", "light": "directional" | "point",
                  "params": {"color": [r, g, b], "shininess": s, "k": k, "ambient": [r, g, b],
                             "light_direction" | "light_position": [x, y, z]}}, ...]}

Paths in the manifest are relative to ``DIR``; nothing written depends on where ``DIR`` is or
when the run happened, so the same arguments give the same files byte for byte.

How the samples are chosen
--------------------------
The model and the interpolation are not random: sample ``i`` gets ``models[i % M]`` and
``interps[(i // M) % I]`` (M, I the lengths of the lists), so every model appears in every
block of M samples and every (model, interp) pair in every block of M*I samples.

Everything else comes from one stream, ``numpy.random.default_rng(S)``, drawn in this order:
first, for each sample in turn, the parameters (always the same eleven draws, whatever the
light kind, so a sample's parameters depend only on the seed and its index):

1. colour: 3 uniform in [0.15, 0.85];
2. shininess: log-uniform in [5, 120];
3. k (Minnaert): uniform in [0.2, 0.9];
4. light kind: one uniform u, a point light when u < 1/3, else directional;
5. direction: ``normalize((2, -1, -1)/sqrt(6) + N(0, 0.2^2 I))`` (the lecture's light, perturbed);
6. position: ``(2, 2, 2) + N(0, 0.5^2 I)`` (the lecture's point light, perturbed);

then, only with ``--noise SIGMA > 0``, for each sample in turn, an (H, W, 3) array of N(0,
SIGMA^2) noise. The parameters thus do not depend on --noise or --size. Every drawn number is
rounded to 6 decimals before use, so that ``scene.toml`` and the manifest hold exactly the
values rendered (both are written with Python's shortest round-trip float repr). The ambient is
the model's lecture default (0.1 for phong and blinn, 0 otherwise), recorded in ``params``.
Scene set-up: the chosen built-in mesh at the origin, camera eye (0, 0, 3.2) looking at the
origin, fovy 45 degrees, black background.

A noisy target is the driver's float32 output (``render_rgba(scene, float32=True)``) plus the
noise on the covered pixels, clipped to [0, 1] and quantized with `difflight.to_unorm8`; the
background stays the clear colour.

``--out``: a missing folder is created; an existing folder is reused only if it is empty or a
previous dataset (it has a ``manifest.json`` of version 1, or holds only ``sample_NNNNN``
folders and manifest files, as an interrupted run leaves); otherwise ``--force`` is needed.
Reusing a folder first deletes its ``manifest.json`` and its ``sample_NNNNN`` folders (nothing
else), so an interrupted run never leaves a manifest pointing at missing or stale files.

Bad input prints one line, ``data_gen: error: ...``, exits with code 2 and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import sys

import numpy as np

import difflight as dl
from difflight.errors import InputError
from difflight.memory import check_memory
from difflight.mesh import BUILTINS
from difflight.scene import INTERPS, MAX_SIZE, MODELS, default_ambient

VERSION = 1
EYE = (0.0, 0.0, 3.2)
LECTURE_DIRECTION = np.array([2.0, -1.0, -1.0]) / math.sqrt(6.0)
LECTURE_POSITION = np.array([2.0, 2.0, 2.0])
COLOR_RANGE = (0.15, 0.85)
SHININESS_RANGE = (5.0, 120.0)
K_RANGE = (0.2, 0.9)
POINT_FRACTION = 1.0 / 3.0
DIRECTION_SIGMA = 0.2
POSITION_SIGMA = 0.5
DECIMALS = 6
SAMPLE_RE = re.compile(r"^sample_\d{5,}$")
OWN_FILES = {"manifest.json", "manifest.json.tmp"}


# --- arguments ------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, through main's handler, instead of usage + exit
        raise InputError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m data_gen.make", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder (created; see --force)")
    p.add_argument("--n", required=True, type=int, help="number of samples (>= 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the one random stream (>= 0; default 0)")
    p.add_argument("--models", default=",".join(MODELS), help=f"comma-separated, cycled (default {','.join(MODELS)})")
    p.add_argument("--interps", default="gouraud,phong", help="comma-separated, cycled (default gouraud,phong)")
    p.add_argument("--mesh", default="sphere", help=" | ".join(BUILTINS) + " (default sphere)")
    p.add_argument("--size", default="96x96", help="WIDTHxHEIGHT (default 96x96)")
    p.add_argument("--noise", type=float, default=0.0, help="Gaussian noise sigma on target_gl, 0..1 units (default 0)")
    p.add_argument("--force", action="store_true", help="write into an existing non-empty folder that is not a dataset")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _names(text: str, options, flag: str) -> list[str]:
    names = [x.strip() for x in text.split(",")]
    for x in names:
        if x not in options:
            raise InputError(f"{flag}: expected a comma-separated list of {' | '.join(options)}, got {x!r} in {text!r}")
    if len(set(names)) != len(names):
        raise InputError(f"{flag}: expected distinct names, got {text!r}")
    return names


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or not all(1 <= int(v) <= MAX_SIZE for v in m.groups()):
        raise InputError(f"--size: expected WIDTHxHEIGHT with integers in [1, {MAX_SIZE}] such as 96x96, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def parse_args(argv=None) -> argparse.Namespace:
    """Parse and validate the command line; raise `InputError` naming the first bad argument."""
    args = _parser().parse_args(argv)
    if args.n < 1:
        raise InputError(f"--n: expected an integer >= 1, got {args.n}")
    if args.seed < 0:
        raise InputError(f"--seed: expected an integer >= 0, got {args.seed}")
    if not (math.isfinite(args.noise) and args.noise >= 0):
        raise InputError(f"--noise: expected a finite number >= 0, got {args.noise!r}")
    args.models = _names(args.models, MODELS, "--models")
    args.interps = _names(args.interps, INTERPS, "--interps")
    if args.mesh not in BUILTINS:
        raise InputError(f"--mesh: expected one of {' | '.join(BUILTINS)}, got {args.mesh!r}")
    args.size = _size(args.size)
    return args


# --- the samples ----------------------------------------------------------------------------


def _r(x) -> float:
    return round(float(x), DECIMALS) + 0.0  # + 0.0: no "-0.0"


def draw_params(rng: np.random.Generator, n: int, models, interps) -> list[dict]:
    """The n samples' (model, interp, light kind, params), in the documented draw order."""
    out = []
    for i in range(n):
        color = rng.uniform(*COLOR_RANGE, size=3)
        shininess = math.exp(rng.uniform(math.log(SHININESS_RANGE[0]), math.log(SHININESS_RANGE[1])))
        k = rng.uniform(*K_RANGE)
        point = rng.uniform() < POINT_FRACTION
        d = LECTURE_DIRECTION + rng.normal(scale=DIRECTION_SIGMA, size=3)
        d = d / np.linalg.norm(d)
        pos = LECTURE_POSITION + rng.normal(scale=POSITION_SIGMA, size=3)
        model = models[i % len(models)]
        params = {
            "color": [_r(c) for c in color],
            "shininess": _r(shininess),
            "k": _r(k),
            "ambient": [_r(a) for a in default_ambient(model)],
        }
        if point:
            params["light_position"] = [_r(x) for x in pos]
        else:
            params["light_direction"] = [_r(x) for x in d]
        out.append(
            {
                "model": model,
                "interp": interps[(i // len(models)) % len(interps)],
                "light": "point" if point else "directional",
                "params": params,
            }
        )
    return out


def make_scene(sample: dict, mesh, size) -> dl.Scene:
    """The true scene of one sample."""
    p = sample["params"]
    light = (
        dl.Light(kind="point", position=tuple(p["light_position"]))
        if sample["light"] == "point"
        else dl.Light(kind="directional", direction=tuple(p["light_direction"]))
    )
    material = dl.Material(
        model=sample["model"],
        interp=sample["interp"],
        color=tuple(p["color"]),
        ambient=tuple(p["ambient"]),
        shininess=p["shininess"],
        k=p["k"],
    )
    return dl.Scene(
        mesh=mesh, size=tuple(size), camera=dl.Camera(eye=EYE), light=light, material=material, source="data_gen"
    )


def gl_target(reference, scene: dl.Scene, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """The driver's RGBA uint8 image; with sigma > 0, plus noise on the covered pixels."""
    if sigma <= 0:
        return reference.render_rgba(scene)
    clean = reference.render_rgba(scene, float32=True)
    covered = clean[..., 3] > 0
    noise = rng.normal(scale=sigma, size=clean[..., :3].shape).astype(np.float32)
    rgb = clean[..., :3] + np.where(covered[..., None], noise, np.float32(0.0))
    out = np.empty(clean.shape, np.uint8)
    out[..., :3] = dl.to_unorm8(np.clip(rgb, 0.0, 1.0))
    out[..., 3] = np.where(covered, 255, 0)
    return out


# --- the output folder ----------------------------------------------------------------------


def _is_dataset(out: str, entries: list[str]) -> bool:
    try:
        with open(os.path.join(out, "manifest.json")) as fh:
            doc = json.load(fh)
        if isinstance(doc, dict) and doc.get("version") == VERSION and isinstance(doc.get("samples"), list):
            return True
    except (OSError, ValueError):
        pass
    return all(e in OWN_FILES or (SAMPLE_RE.match(e) and os.path.isdir(os.path.join(out, e))) for e in entries)


def check_out(out: str, force: bool) -> None:
    """Refuse an output path that is a file, or a non-empty folder that is not a dataset (without --force)."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError(f"--out {out}: expected a folder, got a file")
    if os.path.isdir(out):
        entries = sorted(os.listdir(out))
        if entries and not force and not _is_dataset(out, entries):
            raise InputError(
                f"--out {out}: expected a missing or empty folder or a previous dataset, got a folder "
                f"with other files ({', '.join(entries[:3])}{', ...' if len(entries) > 3 else ''}); "
                "use --force to write into it"
            )


def prepare_out(out: str) -> None:
    """Create the folder, or clear the manifest (first) and the sample folders of a previous dataset."""
    try:
        os.makedirs(out, exist_ok=True)
        for name in ("manifest.json", "manifest.json.tmp"):
            if os.path.lexists(os.path.join(out, name)):
                os.unlink(os.path.join(out, name))
        for e in sorted(os.listdir(out)):
            if SAMPLE_RE.match(e) and os.path.isdir(os.path.join(out, e)):
                shutil.rmtree(os.path.join(out, e))
    except OSError as exc:
        raise InputError(f"--out {out}: expected a writable folder, got {exc.strerror or exc}") from None


def write_manifest(out: str, doc: dict) -> str:
    """manifest.json, atomically (temporary file, then rename), deterministic text."""
    path = os.path.join(out, "manifest.json")
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(json.dumps(doc, sort_keys=True, indent=2, ensure_ascii=True, allow_nan=False) + "\n")
    os.replace(tmp, path)
    return path


# --- the run --------------------------------------------------------------------------------


def _setup_jax() -> None:
    try:  # the command line's persistent compilation cache: a second run starts fast
        from difflight.cli import _setup_jax as setup

        setup()
    except Exception:
        pass


def generate(args: argparse.Namespace) -> dict:
    """Write the dataset described by parsed arguments; return the manifest."""
    from tqdm import tqdm

    from difflight import reference

    check_out(args.out, args.force)
    mesh = dl.builtin(args.mesh)
    w, h = args.size
    check_memory(len(mesh.faces), w, h)
    try:
        driver = reference.driver()
    except reference.DriverUnavailable as exc:
        raise InputError(f"GL reference: expected a GL driver through EGL, got none: {exc}") from None

    rng = np.random.default_rng(args.seed)
    samples = draw_params(rng, args.n, args.models, args.interps)
    scenes = [make_scene(s, mesh, (w, h)) for s in samples]  # validated before anything is written
    _setup_jax()
    prepare_out(args.out)

    entries = []
    for i in tqdm(
        range(args.n), desc="data_gen", unit="sample", file=sys.stderr, disable=args.quiet, dynamic_ncols=True
    ):
        sid = f"sample_{i:05d}"
        d = os.path.join(args.out, sid)
        os.makedirs(d, exist_ok=True)
        scene = scenes[i]
        target_gl = gl_target(reference, scene, args.noise, rng)
        target_dl = dl.to_unorm8(dl.render_rgba(scene))
        dl.save_scene(scene, os.path.join(d, "scene.toml"), mesh={"builtin": args.mesh})
        dl.write_png(os.path.join(d, "target_gl.png"), target_gl)
        dl.write_png(os.path.join(d, "target_difflight.png"), target_dl)
        entries.append(
            {
                "id": sid,
                "scene": f"{sid}/scene.toml",
                "target_gl": f"{sid}/target_gl.png",
                "target_difflight": f"{sid}/target_difflight.png",
                **samples[i],
            }
        )

    doc = {
        "version": VERSION,
        "seed": args.seed,
        "n": args.n,
        "noise": float(args.noise),
        "driver": driver,
        "mesh": args.mesh,
        "size": [w, h],
        "models": list(args.models),
        "interps": list(args.interps),
        "samples": entries,
    }
    write_manifest(args.out, doc)
    return doc


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        generate(args)
    except InputError as exc:
        print(f"data_gen: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
