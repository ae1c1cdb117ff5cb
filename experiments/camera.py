"""Camera benchmark: the eye and the field of view recovered from a GL target, from an offset.

    python -m experiments.camera [--meshes teapot,mallet] [--sizes 64,128] [--offset 10]
        [--starts 3] [--seed 0] [--json OUT]

For each mesh and size, the target is the GL driver's image (`difflight.reference.render`) of
the pose benchmark's true scene (`experiments.pose.truth_scene`); each of ``--starts`` seeded
starts moves the eye by ``--offset`` % of its distance from the origin in a random direction
and scales the field of view by 1 + or - ``--offset`` %, then `difflight.fit` fits
``camera_eye`` and ``fovy``. Prints a markdown table per (mesh, size): the median and worst
eye error (% of the eye's distance) and field-of-view error (%), the median steps and warm
seconds, the cold seconds of the first fit, and how many starts land within issue 20's 0.1 %
on both.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time

import numpy as np

import difflight as dl

from .pose import MESHES, gl_targets

TARGET_PCT = 0.1  # issue 20: eye and fovy to 0.1 %


def start_scene(truth: dl.Scene, offset_pct: float, rng) -> dl.Scene:
    """``truth`` with its eye moved by ``offset_pct`` % of its distance in a random direction and
    its field of view scaled by 1 + or - ``offset_pct`` %."""
    c = truth.camera
    eye = np.asarray(c.eye, np.float64)
    d = rng.normal(size=3)
    d *= offset_pct / 100.0 * np.linalg.norm(eye) / np.linalg.norm(d)
    fovy = c.fovy_deg * (1.0 + rng.choice((-1.0, 1.0)) * offset_pct / 100.0)
    camera = dataclasses.replace(c, eye=tuple(float(x) for x in eye + d), fovy_deg=float(fovy))
    return dataclasses.replace(truth, camera=camera)


def errors_pct(eye, fovy_deg, truth: dl.Scene) -> tuple[float, float]:
    """(eye error, % of the true eye's distance; field-of-view error, %)."""
    c = truth.camera
    eye_err = np.linalg.norm(np.asarray(eye, np.float64) - c.eye) / np.linalg.norm(c.eye) * 100.0
    return float(eye_err), abs(float(fovy_deg) / c.fovy_deg - 1.0) * 100.0


def main(argv=None) -> int:
    from difflight import reference

    ap = argparse.ArgumentParser(prog="python -m experiments.camera", description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", default="teapot,mallet", help=f"among {', '.join(MESHES)}")
    ap.add_argument("--sizes", default="64,128")
    ap.add_argument("--offset", type=float, default=10.0, help="start offset of eye and fovy, %%")
    ap.add_argument("--starts", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="also write every start's errors as JSON here")
    args = ap.parse_args(argv)
    meshes = [m for m in args.meshes.split(",") if m]
    bad = [m for m in meshes if m not in MESHES]
    if bad or args.starts < 1 or not args.offset > 0:
        ap.error(f"--meshes: expected among {', '.join(MESHES)}, got {bad[0]}" if bad else "--starts, --offset: > 0")
    sizes = [int(s) for s in args.sizes.split(",") if s]
    print(
        f"# camera, {time.strftime('%Y-%m-%d')}, driver {reference.driver()}, fit camera_eye,fovy, "
        f"start offset {args.offset:g} %, {args.starts} starts per case, seed {args.seed}"
    )
    print(
        "| mesh | size | eye err med / worst (%) | fovy err med / worst (%) | steps med | warm s med | cold s "
        f"| within {TARGET_PCT:g} % |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for mesh_name, size, truth, target in gl_targets(meshes, sizes):
        runs = []
        for i in range(args.starts):
            start = start_scene(truth, args.offset, np.random.default_rng((args.seed, i, size)))
            res = dl.fit(start, target, fit=["camera_eye", "fovy"])
            eye, fovy = errors_pct(res.params["camera_eye"], res.params["fovy_deg"], truth)
            runs.append({"eye": eye, "fovy": fovy, "steps": res.steps, "seconds": res.seconds})
        eyes, fovys, steps = ([r[k] for r in runs] for k in ("eye", "fovy", "steps"))
        warm = [r["seconds"] for r in runs[1:]] or [runs[0]["seconds"]]
        within = sum(r["eye"] < TARGET_PCT and r["fovy"] < TARGET_PCT for r in runs)
        print(
            f"| {mesh_name} | {size} | {statistics.median(eyes):.3f} / {max(eyes):.3f} "
            f"| {statistics.median(fovys):.3f} / {max(fovys):.3f} | {statistics.median(steps):g} "
            f"| {statistics.median(warm):.1f} | {runs[0]['seconds']:.1f} | {within}/{len(runs)} |",
            flush=True,
        )
        rows.append({"mesh": mesh_name, "size": size, "offset_pct": args.offset, "runs": runs})
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
