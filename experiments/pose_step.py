"""What one solver step of a pose fit costs, beside one of a material fit, on the same scene.

    python -m experiments.pose_step [--sizes 128,256] [--triangles 10000] [--rounds 20]

A step's evaluation: the residuals and their Jacobian, which every Levenberg-Marquardt step
computes (optimistix's trial points and linear solve come on top, the same for both). Pose:
`difflight.geometry_fit`'s continuous image with the GL rasterization redone, and its Jacobian
in translate and rotate (6 columns). Material: `difflight.fitting`'s shading of the fixed
rasterization and its Jacobian in color and shininess (4 columns). Median over --rounds calls
each, after one call to compile; the ratio is pose over material. The first calls' seconds
(compilation, the rasterization's programs included at the first size) are what a cold pose fit
pays for its Jacobian and its trial residuals.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import jax
import numpy as np

import difflight as dl
from difflight import fitting
from difflight import geometry_fit as GF
from difflight.pipeline import fixed_of


def _first_s(f) -> float:
    """Seconds of ``f``'s first call: its compilation, in a new process."""
    t = time.perf_counter()
    jax.block_until_ready(f())
    return time.perf_counter() - t


def _median_ms(f, rounds: int) -> float:
    jax.block_until_ready(f())
    times = []
    for _ in range(rounds):
        t = time.perf_counter()
        jax.block_until_ready(f())
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def torus_of(triangles: int) -> dl.Mesh:
    """The built-in torus with about ``triangles`` triangles (2 major x minor)."""
    minor = max(3, int(round(np.sqrt(triangles / 4))))
    return dl.builtin("torus", major=2 * minor, minor=minor)


def step_costs(scene: dl.Scene, rounds: int) -> tuple[float, float, float, float]:
    """(pose step ms, material step ms, pose Jacobian's and trial residuals' first call s) on
    ``scene``."""
    target = dl.render(scene)
    solver = fitting.solver_of("lm")
    s = GF.setup(scene, target, ["translate", "rotate"], solver)
    theta = {n: jax.numpy.asarray(v) for n, v in s.init.items()}
    first_jac = _first_s(lambda: GF._jacobian(s.problem, theta))
    first_trial = _first_s(lambda: GF._trial_residuals(s.problem, theta))
    pose = _median_ms(lambda: GF._jacobian(s.problem, theta), rounds)
    names = ("color", "shininess")
    tj, mj = fitting.target_to_device(*fitting.target_and_mask(scene, target))
    base = dl.params_of(scene)
    problem = fitting.Problem.single(scene.shading, names, solver, 256, fixed_of(scene), base, tj, mj)
    mat = {n: base[n] for n in names}
    material = _median_ms(lambda: fitting._value_and_jacobian(problem.views[0], mat, "l2", 1.0), rounds)
    return pose, material, first_jac, first_trial


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.pose_step", description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="128,256")
    ap.add_argument("--triangles", type=int, default=10000, help="the torus' triangle count (about)")
    ap.add_argument("--rounds", type=int, default=20)
    args = ap.parse_args(argv)
    mesh = torus_of(args.triangles)
    print(f"torus of {len(mesh.faces)} triangles, jax {jax.__version__}")
    print("| size | pose step ms | material step ms | ratio | Jacobian first call s | trial first call s |")
    print("|---|---|---|---|---|---|")
    for size in (int(x) for x in args.sizes.split(",")):
        scene = dl.Scene(mesh=mesh, size=(size, size), rotate_deg=(60.0, 20.0, 0.0))
        pose, material, first_jac, first_trial = step_costs(scene, args.rounds)
        print(f"| {size} | {pose:.1f} | {material:.2f} | {pose / material:.1f} | {first_jac:.1f} | {first_trial:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
