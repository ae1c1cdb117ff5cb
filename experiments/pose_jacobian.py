"""How well the continuous residual's change follows its Jacobian, with and without the
visibility edge term, in every reflection model x interpolation x light kind.

    python -m experiments.pose_jacobian [--size 40] [--steps 0.3,1] [--seeds 2]

A torus turned so that its inner rim hides part of its far side (a silhouette and an occlusion
edge), pose and camera at once (translate, rotate, camera_eye, fovy): per configuration, the
relative mismatch ``|J d - FD| / |J d|`` of a central difference along random directions, at
steps of about a third of a pixel and a pixel (`difflight.geometry_fit.jacobian_check`),
averaged over --seeds directions.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys

import jax.numpy as jnp
import numpy as np

import difflight as dl
from difflight import fitting
from difflight import geometry_fit as GF

NAMES = ("translate", "rotate", "camera_eye", "fovy")
# a step of 1 moves a 40x40 image by about a pixel, for each kind of parameter
UNIT = {"translate": 0.08, "rotate": 0.05, "camera_eye": 0.08, "fovy": 0.02}


def scene_of(model: str, interp: str, light: str, size: int) -> dl.Scene:
    return dl.Scene(
        mesh=dl.builtin("torus"),
        size=(size, size),
        rotate_deg=(60.0, 20.0, 0.0),
        translate=(0.1, 0.0, 0.0),
        light=dl.Light(kind=light),
        material=dl.Material(model=model, interp=interp),
    )


def mismatch(problem, init: dict, h: float, seeds: int) -> float:
    """The mean relative mismatch over ``seeds`` random directions at step ``h``."""
    theta = {n: jnp.asarray(v) for n, v in init.items()}
    out = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        d = {n: jnp.asarray(rng.normal(size=np.shape(v)) * UNIT[n], jnp.float32) for n, v in init.items()}
        out.append(GF.jacobian_check(problem, theta, d, h)[0])
    return float(np.mean(out))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.pose_jacobian", description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=40)
    ap.add_argument("--steps", default="0.3,1")
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args(argv)
    steps = [float(x) for x in args.steps.split(",")]
    cols = " | ".join(f"h={h:g} with | h={h:g} without" for h in steps)
    print(f"| model | interp | light | {cols} |")
    print("|---|---|---|" + "---|" * (2 * len(steps)))
    for model, interp, light in itertools.product(dl.MODELS, dl.INTERPS, dl.LIGHT_KINDS):
        scene = scene_of(model, interp, light, args.size)
        s = GF.setup(scene, dl.render(scene), list(NAMES), fitting.solver_of("lm"))
        cells = []
        for h in steps:
            cells.append(mismatch(s.problem, s.init, h, args.seeds))
            cells.append(mismatch(dataclasses.replace(s.problem, edges=False), s.init, h, args.seeds))
        print(f"| {model} | {interp} | {light} | " + " | ".join(f"{c:.3f}" for c in cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
