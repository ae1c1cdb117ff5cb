"""Recovery of true parameters from the GL driver's images, per model and interpolation.

    python -m experiments.recovery [--size 96] [--seeds 3] [--noise SIGMA]

For each reflection model x Gouraud and Phong: draws targets with the GL reference (real GLSL
on the driver) from random true parameters, fits them with `difflight.fit` (Levenberg-Marquardt)
from the lecture's defaults, and prints a markdown table of the worst errors over the seeds,
the steps, and the fit time after compilation (the median of the warm fits).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time

import numpy as np

import difflight as dl

# what each model's fit recovers (toon: the level boundaries do not move with a continuous
# parameter, so only the colour; toon levels and colour are not separately identifiable)
FITS = {
    "lambert": ["color", "light_direction"],
    "phong": ["color", "shininess", "light_direction"],
    "blinn": ["color", "shininess", "light_direction"],
    "toon": ["color"],
    "minnaert": ["color", "k", "light_direction"],
}
LECTURE_LIGHT = dl.Light(kind="directional", direction=(2.0, -1.0, -1.0))


def true_and_start(model: str, interp: str, seed: int, size: int = 96):
    """(true scene, starting scene, fitted names): random truth, start at the lecture's defaults."""
    rng = np.random.default_rng(seed)
    base = dl.Scene(
        mesh=dl.builtin("sphere"),
        size=(size, size),
        camera=dl.Camera(eye=(0.0, 0.0, 3.2)),
        light=LECTURE_LIGHT,
        material=dl.Material(model=model, interp=interp),
    )
    d = np.array([2.0, -1.0, -1.0]) / np.sqrt(6.0) + rng.normal(scale=0.2, size=3)
    true = dataclasses.replace(
        base.with_overrides(
            color=tuple(rng.uniform(0.2, 0.8, 3)),
            shininess=float(rng.uniform(10.0, 80.0)),
            k=float(rng.uniform(0.3, 0.9)),
        ),
        light=dataclasses.replace(base.light, direction=tuple(d / np.linalg.norm(d))),
    )
    names = FITS[model]
    defaults = dl.Material(model=model, interp=interp)  # the lecture's values
    start = true.with_overrides(**{n: getattr(defaults, n) for n in names if n in ("color", "shininess", "k")})
    if "light_direction" in names:
        start = dataclasses.replace(start, light=base.light)
    return true, start, names


def angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def errors(res: dl.FitResult, true: dl.Scene) -> dict:
    """Worst colour channel error, relative shininess error, k error, light angle (degrees)."""
    e = {"color": float(np.abs(res.params["color"] - np.asarray(true.material.color)).max())}
    if "shininess" in res.params:
        e["shininess"] = abs(float(res.params["shininess"]) / true.material.shininess - 1.0)
    if "k" in res.params:
        e["k"] = abs(float(res.params["k"]) - true.material.k)
    if "light_direction" in res.params:
        e["light_direction"] = angle_deg(res.params["light_direction"], true.light.direction)
    return e


def noisy_target(true: dl.Scene, sigma: float, seed: int = 7) -> np.ndarray:
    """The driver's float output plus Gaussian noise, quantized to 8 bits, alpha = coverage."""
    from difflight import reference

    clean = reference.render_rgba(true, float32=True)
    noisy = clean.copy()
    noisy[..., :3] += np.random.default_rng(seed).normal(scale=sigma, size=noisy[..., :3].shape).astype(np.float32)
    target = dl.to_unorm8(np.clip(noisy, 0, 1))
    target[..., 3] = np.where(clean[..., 3] > 0, 255, 0)
    return target


def main(argv=None) -> int:
    from difflight import reference

    ap = argparse.ArgumentParser(prog="python -m experiments.recovery", description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--noise", type=float, default=0.0, help="Gaussian noise sigma added to the targets (0..1 units)")
    args = ap.parse_args(argv)
    print(
        f"# recovery, {time.strftime('%Y-%m-%d')}, driver {reference.driver()}, sphere {args.size}x{args.size}, "
        f"{args.seeds} seeds, noise {args.noise:g}"
    )
    print(
        "| model | interp | fitted | colour err (1/255) | shininess err | k err | light err (deg) "
        "| steps | fit s (warm) | success |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for model in dl.MODELS:
        for interp in ("gouraud", "phong"):
            worst, steps, times, ok = {}, [], [], 0
            for seed in range(args.seeds):
                true, start, names = true_and_start(model, interp, seed, args.size)
                target = noisy_target(true, args.noise) if args.noise else reference.render_rgba(true)
                res = dl.fit(start, target, fit=names)
                if seed > 0:  # the first fit of a configuration compiles
                    times.append(res.seconds)
                ok += res.success
                steps.append(res.steps)
                for k, v in errors(res, true).items():
                    worst[k] = max(worst.get(k, 0.0), v)

            def fmt(key, spec, scale=1.0):
                return format(worst[key] * scale, spec) if key in worst else "-"

            med = statistics.median(times) if times else float("nan")
            print(
                f"| {model} | {interp} | {', '.join(FITS[model])} | {fmt('color', '.3f', 255.0)} "
                f"| {fmt('shininess', '.3%')} | {fmt('k', '.4f')} | {fmt('light_direction', '.4f')} "
                f"| {max(steps)} | {med:.3f} | {ok}/{args.seeds} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
