"""Parity with a real GL driver: the metrics of docs/conventions.md and the matrix of scenes.

Both renderers draw the same `Scene`; the 8-bit images are compared:

* ``mask_mismatch``: pixels covered in one image only (count, and fraction of all pixels);
* ``max_lsb``: the largest channel difference over pixels covered in both;
* ``exact_frac``: the share of pixels covered in both whose channels are all equal;
* ``over1_frac``: the share of pixels covered in both that differ by more than 1 (toon's
  thresholds make a few such pixels legitimate: where the Lambert term sits on a threshold).

Thresholds (every scene): ``mask_mismatch`` at most 0.01% of the pixels, and 0 on at least
95% of the scenes; ``max_lsb`` at most 1 (toon: at most 0.2% of the pixels over 1);
``exact_frac`` at least 0.97.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import time
from typing import NamedTuple

import numpy as np

from .image import to_unorm8, write_png
from .interpolate import INTERPS
from .mesh import builtin
from .pipeline import render_rgba
from .reflect import MODELS
from .scene import Camera, Light, Material, Scene

MASK_FRAC_MAX = 1e-4
MASK_ZERO_SCENES_MIN = 0.95
MAX_LSB = 1
TOON_OVER1_MAX = 0.002
EXACT_MIN = 0.97


class Metrics(NamedTuple):
    mask_mismatch: int
    mask_frac: float
    max_lsb: int
    exact_frac: float
    over1_frac: float
    covered: int
    pixels: int


def compare(ours: np.ndarray, ref: np.ndarray) -> Metrics:
    """Compare two (H, W, 4) uint8 RGBA images (alpha 255 = covered)."""
    ma, mb = ours[..., 3] == 255, ref[..., 3] == 255
    both = ma & mb
    diff = np.abs(ours[..., :3].astype(np.int16) - ref[..., :3].astype(np.int16)).max(-1)[both]
    n = int(both.sum())
    mism = int((ma ^ mb).sum())
    return Metrics(
        mask_mismatch=mism,
        mask_frac=mism / ma.size,
        max_lsb=int(diff.max()) if n else 0,
        exact_frac=float((diff == 0).mean()) if n else 1.0,
        over1_frac=float((diff > 1).mean()) if n else 0.0,
        covered=n,
        pixels=int(ma.size),
    )


def failures(m: Metrics, model: str) -> list[str]:
    """The thresholds a scene misses (empty when it passes)."""
    out = []
    if m.mask_frac > MASK_FRAC_MAX:
        out.append(f"mask_mismatch {m.mask_mismatch} > {MASK_FRAC_MAX:.2%} of pixels")
    if model == "toon":
        if m.over1_frac > TOON_OVER1_MAX:
            out.append(f"toon pixels over 1 LSB {m.over1_frac:.3%} > {TOON_OVER1_MAX:.1%}")
    elif m.max_lsb > MAX_LSB:
        out.append(f"max_lsb {m.max_lsb} > {MAX_LSB}")
    if m.exact_frac < EXACT_MIN:
        out.append(f"exact_frac {m.exact_frac:.4f} < {EXACT_MIN}")
    return out


def pair(scene: Scene, driver=None):
    """(ours, reference) RGBA uint8 images of one scene; the reference on the EGL driver, or on
    ``driver`` (a function scene -> (H, W, 4) uint8, such as `difflight.browser.Session.render_rgba`)."""
    if driver is None:
        from . import reference

        driver = reference.render_rgba
    ours = to_unorm8(render_rgba(scene))
    return ours, driver(scene)


def difference_image(ours: np.ndarray, ref: np.ndarray, gain: int = 64) -> np.ndarray:
    """Amplified |ours - ref| (RGB), with mask mismatches in magenta."""
    d = np.abs(ours[..., :3].astype(np.int16) - ref[..., :3].astype(np.int16)) * gain
    img = np.clip(d, 0, 255).astype(np.uint8)
    img[(ours[..., 3] == 255) ^ (ref[..., 3] == 255)] = (255, 0, 255)
    return img


def write_pair(out_dir: str, ours: np.ndarray, ref: np.ndarray) -> list[str]:
    os.makedirs(out_dir, exist_ok=True)
    return [
        write_png(os.path.join(out_dir, "difflight.png"), ours),
        write_png(os.path.join(out_dir, "reference.png"), ref),
        write_png(os.path.join(out_dir, "difference.png"), difference_image(ours, ref)),
    ]


# --- the matrix -----------------------------------------------------------------------------

MESHES = ("teapot", "torus", "sphere")
SIZES = ((64, 64), (256, 256), (320, 200))
LIGHTS = ("directional", "point")

# name -> (camera, light override or None); the lights are in world space.
CAMERAS = {
    "front": (Camera(eye=(0.0, 0.0, 3.5)), None),
    "oblique": (Camera(eye=(2.2, 1.6, 2.4), up=(0.0, 1.0, 0.0)), None),
    # the near plane (at distance 0.9) cuts the mesh, whose nearest point is at distance ~0.5
    "near-cut": (Camera(eye=(0.3, 0.2, 1.5), target=(0.0, 0.0, 0.0), near=0.9, fovy_deg=60.0), None),
    # light skimming the surface seen by the camera: d is small almost everywhere
    "grazing": (
        Camera(eye=(0.0, 0.0, 3.5)),
        Light(kind="directional", direction=(-1.0, -0.05, 0.02), position=(8.0, 0.3, -0.1)),
    ),
}


# the uniforms the lecture leaves at their defaults, at other values on two of the cameras (the
# quick subset has both): the light's intensity, and a highlight of another colour than the material
EXTRA = {
    "oblique": ({"intensity": 1.25}, {"specular": (0.95, 0.9, 0.55)}),
    "near-cut": ({"intensity": 0.7}, {"specular": (0.3, 0.6, 0.9)}),
}


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    scene: Scene
    model: str


def matrix(quick: bool = False) -> list[Case]:
    """The parity matrix: 5 models x 3 interpolations x 2 lights x 3 meshes x 4 cameras.

    Each (mesh, camera) pair has one of the three sizes, so every mesh and every camera meets
    every size somewhere. ``quick`` keeps one camera per mesh (the CI smoke subset is the full one).
    """
    cases = []
    meshes = {name: builtin(name) for name in MESHES}
    for mi, mesh_name in enumerate(MESHES):
        for ci, (cam_name, (camera, light_override)) in enumerate(CAMERAS.items()):
            if quick and ci != mi % len(CAMERAS):
                continue
            size = SIZES[(mi + ci) % len(SIZES)]
            light_extra, material_extra = EXTRA.get(cam_name, ({}, {}))
            for light_kind, model, interp in itertools.product(LIGHTS, MODELS, INTERPS):
                base = light_override or Light()
                light = dataclasses.replace(base, kind=light_kind, **light_extra)
                scene = Scene(
                    mesh=meshes[mesh_name],
                    size=size,
                    rotate_deg=(25.0, -35.0, 0.0),
                    camera=camera,
                    light=light,
                    material=Material(model=model, interp=interp, color=(0.8, 0.45, 0.25), **material_extra),
                    source=f"{mesh_name}/{cam_name}/{size[0]}x{size[1]}/{light_kind}/{model}/{interp}",
                )
                cases.append(Case(scene.source, scene, model))
    return cases


def run_matrix(cases, progress=None, driver=None):
    """[(case, metrics, failures)], and the summary dict (``driver``: as for `pair`)."""
    rows = []
    t0 = time.perf_counter()
    for i, case in enumerate(cases):
        ours, ref = pair(case.scene, driver)
        m = compare(ours, ref)
        rows.append((case, m, failures(m, case.model)))
        if progress:
            progress(i + 1, len(cases))
    zero_mask = np.mean([m.mask_mismatch == 0 for _, m, _ in rows]) if rows else 1.0
    summary = {
        "scenes": len(rows),
        "failed": sum(bool(f) for _, _, f in rows),
        "mask_zero_scenes": float(zero_mask),
        "mask_zero_ok": bool(zero_mask >= MASK_ZERO_SCENES_MIN),
        "max_mask_frac": max((m.mask_frac for _, m, _ in rows), default=0.0),
        "max_lsb_non_toon": max((m.max_lsb for c, m, _ in rows if c.model != "toon"), default=0),
        "max_toon_over1": max((m.over1_frac for c, m, _ in rows if c.model == "toon"), default=0.0),
        "min_exact_frac": min((m.exact_frac for _, m, _ in rows), default=1.0),
        "mean_exact_frac": float(np.mean([m.exact_frac for _, m, _ in rows])) if rows else 1.0,
        "seconds": time.perf_counter() - t0,
    }
    return rows, summary
