"""Pose benchmark: how far from the truth a pose fit starts and still lands, against the GL driver.

    python -m experiments.pose [--quick] [--sizes 128,256] [--angles 5,15,30,45] [--shifts 5,10]
        [--starts 20] [--fit translate,rotate | --fit pose,color,shininess] [--json OUT]
        [--figure PNG] [--antialias nvdiffrast]

For the teapot, the torus and a mesh of this experiment's own (an asymmetric "mallet": a box
head on an off-centre cylinder handle, built with trimesh), draws the target with the GL driver
(`difflight.reference.render`) at a fixed true pose, then fits `difflight.fit` (Levenberg-
Marquardt, the coarse-to-fine blur levels of `difflight.geometry_fit.BLURS`, then the exact
refinement `refine_exact`) from starts turned
by ``--angles`` degrees about random axes and shifted by ``--shifts`` percent of the object's
size (its bounding-box diagonal in world units) in random directions, ``--starts`` seeded
starts per case. Prints a markdown table per (mesh, size, angle, shift): median and 90th
percentile rotation error (degrees) and translation error (% of the object's size), for the
torus also the error of its symmetry axis (the rotation about the axis is not determined by any
image), the median steps and warm seconds, the cold seconds of the first fit of the (mesh,
size), and the share of starts that converge (``--rot-tol`` degrees and ``--tr-tol`` percent;
for the torus the axis error stands for the rotation error). ``--antialias nvdiffrast`` runs
the same fits with the nvdiffrast-style visibility term (`difflight.geometry_fit.setup`), the
baseline the walk over the mesh is measured against.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import sys
import time

import numpy as np

import difflight as dl
from difflight import geometry as geo
from difflight.geometry_fit import _rotation

MESHES = ("teapot", "torus", "mallet")
TRUE_ROTATE = (20.0, 30.0, 0.0)  # degrees about x, y, z (the scene file's rotate_deg)
TRUE_TRANSLATE = (0.1, -0.05, 0.0)
TRUE_COLOR = (0.8, 0.3, 0.2)
TRUE_SHININESS = 30.0
# the object-space axis of rotational symmetry, where a mesh has one (the built-in torus is
# made about y: difflight.mesh.torus)
SYMMETRY_AXIS = {"torus": (0.0, 1.0, 0.0)}


def mallet() -> dl.Mesh:
    """An asymmetric mallet: a box head (0.9 x 0.32 x 0.42) on a cylinder handle (radius 0.08,
    length 1.1, along y) that meets the head off its centre, so no proper rotation maps it onto
    itself; centred on its bounding box. Built with trimesh, welded."""
    import trimesh

    head = trimesh.creation.box(extents=(0.9, 0.32, 0.42))
    head.apply_translation((0.2, 0.55, 0.0))
    handle = trimesh.creation.cylinder(radius=0.08, height=1.1, sections=24)
    handle.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, (1.0, 0.0, 0.0)))
    handle.apply_translation((0.0, -0.05, 0.0))
    m = trimesh.util.concatenate([head, handle])
    v = np.asarray(m.vertices, np.float64) * 1.3
    v -= (v.min(0) + v.max(0)) / 2.0
    return dl.make_mesh(v, np.asarray(m.faces), name="mallet")


def mesh_of(name: str) -> dl.Mesh:
    return mallet() if name == "mallet" else dl.builtin(name)


def object_size(scene: dl.Scene) -> float:
    """The bounding-box diagonal of the mesh in world units (times the scene's scale)."""
    v = np.asarray(scene.mesh.vertices, np.float64)
    return float(np.linalg.norm(v.max(0) - v.min(0)) * scene.scale)


def truth_scene(mesh: dl.Mesh, size: int) -> dl.Scene:
    return dl.Scene(mesh=mesh, size=(size, size), rotate_deg=TRUE_ROTATE, translate=TRUE_TRANSLATE).with_overrides(
        color=TRUE_COLOR, shininess=TRUE_SHININESS
    )


def gl_targets(meshes, sizes):
    """Yield (mesh name, size, true scene, its GL driver image) for each mesh and size."""
    from difflight import reference

    for mesh_name in meshes:
        mesh = mesh_of(mesh_name)
        for size in sizes:
            truth = truth_scene(mesh, size)
            yield mesh_name, size, truth, reference.render(truth)


def start_scene(truth: dl.Scene, angle_deg: float, shift_pct: float, rng, materials: bool) -> dl.Scene:
    """``truth`` turned by ``angle_deg`` about a random axis and shifted by ``shift_pct`` % of the
    object's size in a random direction (and, with ``materials``, a perturbed colour and
    shininess)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    r = _rotation(math.radians(angle_deg) * axis, geo.euler_matrix(truth.rotate_deg))
    d = rng.normal(size=3)
    d *= shift_pct / 100.0 * object_size(truth) / np.linalg.norm(d)
    start = dataclasses.replace(
        truth, rotate_deg=tuple(float(x) for x in geo.euler_deg(r)), translate=tuple(np.asarray(truth.translate) + d)
    )
    if materials:
        c = np.clip(np.asarray(truth.material.color) + rng.uniform(-0.15, 0.15, 3), 0.05, 0.95)
        s = truth.material.shininess * math.exp(rng.uniform(-0.5, 0.5))
        start = start.with_overrides(color=tuple(float(x) for x in c), shininess=float(s))
    return start


def axis_error_deg(r_fit, r_true, axis) -> float:
    """The angle between the symmetry axis's world directions under the two rotations, unsigned
    (the torus is also symmetric under a half turn about any axis in its plane)."""
    a = np.asarray(axis, np.float64)
    c = abs(float((np.asarray(r_fit) @ a) @ (np.asarray(r_true) @ a)))
    return math.degrees(math.acos(min(c, 1.0)))


def errors(res: dl.FitResult, truth: dl.Scene) -> dict:
    """Rotation error (degrees), translation error (% of the object's size), the symmetry axis's
    error where the mesh has one, and the material errors where fitted."""
    p = res.params
    r_true = geo.euler_matrix(truth.rotate_deg)
    r_fit = geo.euler_matrix(p["rotate_deg"]) if "rotate_deg" in p else geo.euler_matrix(res.scene.rotate_deg)
    t_fit = np.asarray(p.get("translate", res.scene.translate), np.float64)
    e = {
        "rot": geo.rotation_angle_deg(r_fit, r_true),
        "tr": float(np.linalg.norm(t_fit - np.asarray(truth.translate)) / object_size(truth) * 100.0),
    }
    if truth.mesh.name in SYMMETRY_AXIS:
        e["axis"] = axis_error_deg(r_fit, r_true, SYMMETRY_AXIS[truth.mesh.name])
    if "color" in p:
        e["color"] = float(np.abs(np.asarray(p["color"]) - np.asarray(truth.material.color)).max() * 255.0)
    if "shininess" in p:
        e["shininess"] = abs(float(p["shininess"]) / truth.material.shininess - 1.0)
    return e


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def pose_history(scene: dl.Scene, target, fit, truth: dl.Scene):
    """One fit (`difflight.fit`'s solver): the result and the rotation error (degrees) at the
    start and after each solver step, over the continuous blur levels and then the exact
    refinement (`difflight.geometry_fit.refine_exact`), with the step where each level starts."""
    from difflight.fitting import solver_of
    from difflight.geometry_fit import fit_geometry

    rows: list = []
    res = fit_geometry(
        scene, target, fit, solver_of("lm"), on_step=lambda level, nat: rows.append((level, np.asarray(nat["rotate"])))
    )
    r0, r_true = geo.euler_matrix(scene.rotate_deg), geo.euler_matrix(truth.rotate_deg)
    errs, level_starts, last = [geo.rotation_angle_deg(r0, r_true)], [], None
    for level, w in rows:
        if level != last:
            level_starts.append(len(errs) - 1)
        last = level
        errs.append(geo.rotation_angle_deg(_rotation(w, r0), r_true))
    return res, errs, level_starts


def figure(path: str, mesh_name: str, size: int, angle: float, shift: float, fit, seed: int) -> None:
    """Start render, fitted render, GL target, and rotation error against solver steps."""
    from difflight import reference

    from .common import pyplot

    truth = truth_scene(mesh_of(mesh_name), size)
    target = reference.render(truth)
    start = start_scene(
        truth, angle, shift, np.random.default_rng((seed, 0, int(angle * 100), int(shift * 100))), False
    )
    res, errs, level_starts = pose_history(start, target, fit, truth)
    plt = pyplot()
    fig = plt.figure(figsize=(9.0, 2.6))
    gs = fig.add_gridspec(1, 5)
    for k, (img, title) in enumerate(
        [
            (dl.render(start), f"start ({angle:g} deg, {shift:g} %)"),
            (dl.render(res.scene), "fitted"),
            (target, "target (GL)"),
        ]
    ):
        ax = fig.add_subplot(gs[0, k])
        ax.imshow(img)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    ax = fig.add_subplot(gs[0, 3:])
    ax.semilogy(np.arange(len(errs)), np.maximum(errs, 1e-4), lw=1.2)
    for s in level_starts[1:]:
        ax.axvline(s, color="0.7", lw=0.8, ls="--")
    ax.set_xlabel("solver step (dashed: next level: blurred, then exact image)", fontsize=8)
    ax.set_ylabel("rotation error (deg)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title(f"{mesh_name} {size}x{size}: {errs[0]:.1f} -> {errs[-1]:.3f} deg", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"figure: {path} ({len(errs) - 1} steps, final rotation error {errs[-1]:.4f} deg)")


def run_fit(start: dl.Scene, target, fit, antialias: str) -> dl.FitResult:
    """`difflight.fit`, or with ``antialias="nvdiffrast"`` the same fit (`fit_geometry`, with
    `difflight.fit`'s solver) with the nvdiffrast-style visibility term."""
    if antialias == "walk":
        return dl.fit(start, target, fit=fit)
    from difflight.fitting import solver_of
    from difflight.geometry_fit import fit_geometry

    return fit_geometry(start, target, fit, solver_of("lm"), antialias=antialias)


def _med(xs):
    return statistics.median(xs) if xs else float("nan")


def _p90(xs):
    return float(np.percentile(xs, 90)) if xs else float("nan")


def main(argv=None) -> int:
    from difflight import reference

    ap = argparse.ArgumentParser(prog="python -m experiments.pose", description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", default=",".join(MESHES), help=f"among {', '.join(MESHES)}")
    ap.add_argument("--sizes", default="128,256")
    ap.add_argument("--angles", default="5,15,30,45", help="start rotations, degrees about random axes")
    ap.add_argument("--shifts", default="5,10", help="start translations, %% of the object's size")
    ap.add_argument("--starts", type=int, default=20, help="random starts per case")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fit", default="translate,rotate", help="what to fit, e.g. pose,color,shininess")
    ap.add_argument("--rot-tol", type=float, default=1.0, help="converged: rotation error below this (degrees)")
    ap.add_argument("--tr-tol", type=float, default=1.0, help="converged: translation error below this (%%)")
    ap.add_argument(
        "--antialias",
        choices=("walk", "nvdiffrast"),
        default="walk",
        help="the visibility term: difflight's, or the nvdiffrast-style baseline (geometry_fit.setup)",
    )
    ap.add_argument(
        "--mitsuba",
        action="store_true",
        help="also fit the first --mitsuba-starts starts of each case with Mitsuba 3 (experiments.mitsuba_pose)",
    )
    ap.add_argument("--mitsuba-starts", type=int, default=3)
    ap.add_argument("--bunny", help="with --mitsuba: the tutorial data's bunny.ply, to rerun Mitsuba's own tutorial")
    ap.add_argument("--quick", action="store_true", help="one mesh, 128x128, 2 angles, one shift, 3 starts")
    ap.add_argument("--json", help="also write the rows (and every start's errors) as JSON here")
    ap.add_argument("--figure", help="write a PNG: start, fitted and target renders, rotation error per step")
    args = ap.parse_args(argv)
    meshes = [m for m in args.meshes.split(",") if m]
    sizes = [int(s) for s in args.sizes.split(",") if s]
    angles, shifts, starts = _floats(args.angles), _floats(args.shifts), args.starts
    if args.quick:
        meshes, sizes, angles, shifts, starts = meshes[:1], [128], angles[:1] + angles[-1:], shifts[:1], 3
    fit = [n for n in args.fit.split(",") if n]
    if args.bunny is not None and not args.mitsuba:
        print(f"{ap.prog}: --bunny: expected with --mitsuba (it reruns Mitsuba's tutorial)", file=sys.stderr)
        return 2
    if args.mitsuba:
        from .mitsuba_pose import unavailable

        problem = unavailable(args.bunny)
        if problem:
            print(f"{ap.prog}: --mitsuba: {problem}", file=sys.stderr)
            return 2
    materials = any(n in ("color", "shininess") for n in fit)
    print(
        f"# pose, {time.strftime('%Y-%m-%d')}, driver {reference.driver()}, fit {','.join(fit)}, "
        f"visibility term {args.antialias}, "
        f"{starts} starts per case, seed {args.seed}; truth rotate_deg {TRUE_ROTATE}, translate {TRUE_TRANSLATE}; "
        f"converged: rotation < {args.rot_tol:g} deg and translation < {args.tr_tol:g} %"
    )
    head = (
        "| mesh | size | start rot (deg) | start shift (%) | rot err med / p90 (deg) | axis err med / p90 (deg) "
        "| tr err med / p90 (%) | steps med | warm s med | cold s | converged |"
    )
    sep = "|---|---|---|---|---|---|---|---|---|---|---|"
    if materials:
        head += " colour err med / max (1/255) | shininess err med / max |"
        sep += "---|---|"
    print(head)
    print(sep)
    rows = []
    for mesh_name, size, truth, target in gl_targets(meshes, sizes):
        cold = None
        for angle in angles:
            for shift in shifts:
                runs = []
                for i in range(starts):
                    rng = np.random.default_rng((args.seed, i, int(angle * 100), int(shift * 100)))
                    start = start_scene(truth, angle, shift, rng, materials)
                    res = run_fit(start, target, fit, args.antialias)
                    e = errors(res, truth)
                    if cold is None:
                        cold = res.seconds
                        e["cold"] = True
                    runs.append({**e, "steps": res.steps, "seconds": res.seconds, "success": res.success})
                rot = [r["axis" if "axis" in r else "rot"] for r in runs]
                conv = sum(a < args.rot_tol and r["tr"] < args.tr_tol for a, r in zip(rot, runs))
                warm = [r["seconds"] for r in runs if not r.get("cold")]

                def col(key, spec, agg2=_p90, runs=runs):
                    xs = [r[key] for r in runs if key in r]
                    return f"{format(_med(xs), spec)} / {format(agg2(xs), spec)}" if xs else "-"

                line = (
                    f"| {mesh_name} | {size} | {angle:g} | {shift:g} | {col('rot', '.3f')} | {col('axis', '.3f')} "
                    f"| {col('tr', '.3f')} | {_med([r['steps'] for r in runs]):g} | {_med(warm):.1f} "
                    f"| {cold:.1f} | {conv}/{starts} |"
                )
                if materials:
                    line += f" {col('color', '.2f', max)} | {col('shininess', '.2%', max)} |"
                print(line, flush=True)
                rows.append(
                    {
                        "mesh": mesh_name,
                        "size": size,
                        "angle_deg": angle,
                        "shift_pct": shift,
                        "cold_seconds": cold,
                        "converged": conv,
                        "starts": starts,
                        "runs": runs,
                    }
                )
    mitsuba = {}
    if args.mitsuba:
        from . import mitsuba_pose

        mitsuba["tutorial"] = mitsuba_pose.tutorial_line(args.bunny)
        mitsuba["rows"] = mitsuba_pose.ours_rows(
            meshes,
            sizes,
            angles,
            shifts,
            min(starts, args.mitsuba_starts),
            args.seed,
            rot_tol=args.rot_tol,
            tr_tol=args.tr_tol,
        )
    else:
        from .mitsuba_pose import published

        print(f"Mitsuba 3 beside these: --mitsuba (experiments.mitsuba_pose). {published()}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(
                {"fit": fit, "seed": args.seed, "rows": rows, **({"mitsuba": mitsuba} if mitsuba else {})}, fh, indent=1
            )
    if args.figure:
        angle = 30.0 if 30.0 in angles else max(angles)
        figure(args.figure, meshes[0], sizes[0], angle, shifts[0], fit, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
