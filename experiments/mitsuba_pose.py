"""Mitsuba 3's pose fit, the peer that issue 20 compares with: its own tutorial, and one of ours.

    python -m experiments.mitsuba_pose [--bunny BUNNY.ply] [--meshes teapot] [--size 128]
        [--angle 25] [--shift 5] [--starts 3] [--iterations 100] [--spp 16] [--ref-spp 1024]

Two problems, each fitted the way Mitsuba's object pose estimation tutorial does it: the
``direct_projective`` integrator (projective sampling for the visibility term, the primal image
left as it is), a target rendered by Mitsuba itself at ``--ref-spp`` samples per pixel, then
``--iterations`` steps of Adam (learning rate 0.025) on the squared image difference rendered at
``--spp`` with a new seed each step, latent variables mapped onto the vertex positions.

- **The tutorial's problem** (with ``--bunny``: the tutorial data's ``meshes/bunny.ply``, not part
  of this repository): the bunny at 64x64 before a grey wall under a spherical area light, turned
  25 degrees about y and shifted by (0.1, -0.25); its latent angle (units of 100 degrees) and 2D
  translation, as the tutorial fits them. Its published result: 0.15 degrees, about 2e-3.
- **One of ours**: `experiments.pose`'s truth scene of a mesh (same camera, size, pose, colour,
  directional light), rendered by Mitsuba with a diffuse material, started from the same
  rotations about random axes and shifts as `experiments.pose` draws (same seeds). The latent
  variables are a rotation vector about the object's centre (units of 100 degrees, the
  tutorial's scale) and a 3D translation; the errors are `experiments.pose`'s.

Mitsuba is an optional extra (``pip install -e '.[mitsuba]'``); its ``llvm_ad_rgb`` variant
needs a libLLVM of version 17 or later (Debian 12: ``apt-get install libllvm19``), found here
when ``DRJIT_LIBLLVM_PATH`` is unset. Without them this says so in one line and exits 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import math
import os
import re
import statistics
import sys
import tempfile
import time

import numpy as np

TUTORIAL = {"size": 64, "angle_deg": 25.0, "trans": (0.1, -0.25), "published": (0.15, 2e-3)}
LR = 0.025  # the tutorial's Adam learning rate, on latents in its units
ITERATIONS, SPP, REF_SPP = 100, 16, 1024  # the tutorial's steps, samples per step and per target pixel
DEG_PER_UNIT = 100.0  # the tutorial's angle latent is in units of 100 degrees


class MitsubaMissing(RuntimeError):
    """Mitsuba (the optional extra) or the libLLVM its CPU variant needs is not here."""


def _libllvm() -> str | None:
    """The newest libLLVM of version >= 17 in the system's library folders, or None."""
    found = []
    for path in glob.glob("/usr/lib/*/libLLVM*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*"):
        m = re.search(r"libLLVM-?(\d+)", os.path.basename(path))
        if m and int(m.group(1)) >= 17:
            found.append((int(m.group(1)), path))
    return max(found)[1] if found else None


def load():
    """``(mi, dr)`` with the ``llvm_ad_rgb`` variant set; `MitsubaMissing` saying what is absent."""
    if not os.environ.get("DRJIT_LIBLLVM_PATH"):
        lib = _libllvm()
        if lib is None:
            raise MitsubaMissing(
                "Mitsuba's llvm_ad_rgb variant needs libLLVM 17 or later (Debian 12: apt-get install libllvm19), "
                "or DRJIT_LIBLLVM_PATH naming one; none was found"
            )
        os.environ["DRJIT_LIBLLVM_PATH"] = lib
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as e:
        raise MitsubaMissing(
            f"Mitsuba is not installed ({e}); install the extra: pip install -e '.[mitsuba]'"
        ) from None
    try:
        mi.set_variant("llvm_ad_rgb")
    except Exception as e:  # drjit raises a plain Exception when the LLVM backend will not start
        raise MitsubaMissing(f"Mitsuba's llvm_ad_rgb variant does not start: {e}") from None
    mi.set_log_level(mi.LogLevel.Error)  # the projective integrator warns of indirect silhouettes it need not sample
    return mi, dr


def _rotate(dr, mi, w_rad, p):
    """Points ``p`` (mi.Point3f) turned by the rotation vector ``w_rad`` (Rodrigues), with a norm
    that stays differentiable at w = 0 (where the fit starts)."""
    theta = dr.sqrt(dr.squared_norm(w_rad) + 1e-20)
    k = w_rad / theta
    c, s = dr.cos(theta), dr.sin(theta)
    return p * c + dr.cross(k, p) * s + k * dr.dot(k, p) * (1.0 - c)


def _adam_fit(mi, dr, scene, key, apply, latents: dict, iterations: int, spp: int, img_ref, lr: float = LR):
    """The tutorial's loop: Adam on ``latents``, ``apply(params, opt)`` mapping them onto the
    vertex positions of ``key`` each step; the wall seconds of the loop and the optimizer."""
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=lr)
    for name, value in latents.items():
        opt[name] = value
    t0 = time.perf_counter()
    for it in range(iterations):
        apply(params, opt)
        img = mi.render(scene, params, seed=it, spp=spp)
        loss = dr.sum(dr.square(img - img_ref)) / len(img.array)
        dr.backward(loss)
        opt.step()
    apply(params, opt)
    dr.eval(params[key])
    return time.perf_counter() - t0, opt


def tutorial(bunny: str, iterations: int, spp: int, ref_spp: int) -> dict:
    """The object pose estimation tutorial as published, on the tutorial's ``bunny.ply``."""
    mi, dr = load()
    T = mi.ScalarTransform4f
    size = TUTORIAL["size"]
    scene = mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "direct_projective"},
            "sensor": {
                "type": "perspective",
                "to_world": T().look_at(origin=(0, 0, 2), target=(0, 0, 0), up=(0, 1, 0)),
                "fov": 60,
                "film": {
                    "type": "hdrfilm",
                    "width": size,
                    "height": size,
                    "rfilter": {"type": "gaussian"},
                    "sample_border": True,
                },
            },
            "wall": {
                "type": "rectangle",
                "to_world": T().translate([0, 0, -2]).scale(2.0),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": (0.5, 0.5, 0.5)}},
            },
            "bunny": {
                "type": "ply",
                "filename": os.path.abspath(bunny),
                "to_world": T().scale(6.5),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": (0.3, 0.3, 0.75)}},
            },
            "light": {
                "type": "sphere",
                "to_world": T().translate([2.5, 2.5, 7.0]).scale(0.25),
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1e3, 1e3, 1e3]}},
            },
        }
    )
    img_ref = mi.render(scene, seed=0, spp=ref_spp)
    params = mi.traverse(scene)
    v0 = dr.unravel(mi.Point3f, params["bunny.vertex_positions"])

    def apply(params, opt):
        opt["trans"] = dr.clip(opt["trans"], -0.5, 0.5)
        opt["angle"] = dr.clip(opt["angle"], -0.5, 0.5)
        trafo = (
            mi.Transform4f()
            .translate([opt["trans"].x, opt["trans"].y, 0.0])
            .rotate([0, 1, 0], opt["angle"] * DEG_PER_UNIT)
        )
        params["bunny.vertex_positions"] = dr.ravel(trafo @ v0)
        params.update()

    start = {
        "angle": mi.Float(TUTORIAL["angle_deg"] / DEG_PER_UNIT),
        "trans": mi.Point2f(*TUTORIAL["trans"]),
    }
    seconds, opt = _adam_fit(mi, dr, scene, "bunny.vertex_positions", apply, start, iterations, spp, img_ref)
    angle = abs(float(opt["angle"][0])) * DEG_PER_UNIT
    trans = math.hypot(float(opt["trans"].x[0]), float(opt["trans"].y[0]))
    return {"rot": angle, "trans": trans, "seconds": seconds, "iterations": iterations, "spp": spp}


def scene_dict(mi, scene, ply: str) -> dict:
    """A Mitsuba scene of a difflight `Scene`: its camera (vertical field of view, near and
    far), film size, the mesh at ``ply`` (already in world space) with a diffuse material of
    the scene's colour, and its light (directional or point); no environment, so that the
    background is black as difflight's."""
    T = mi.ScalarTransform4f
    cam, light, mat = scene.camera, scene.light, scene.material
    d = {
        "type": "scene",
        "integrator": {"type": "direct_projective"},
        "sensor": {
            "type": "perspective",
            "to_world": T().look_at(origin=cam.eye, target=cam.target, up=cam.up),
            "fov": cam.fovy_deg,
            "fov_axis": "y",
            "near_clip": cam.near,
            "far_clip": cam.far,
            "film": {
                "type": "hdrfilm",
                "width": scene.width,
                "height": scene.height,
                "rfilter": {"type": "gaussian"},
                "sample_border": True,
            },
        },
        "object": {
            "type": "ply",
            "filename": ply,
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": tuple(mat.color)}},
        },
    }
    if light.kind == "point":
        d["light"] = {"type": "point", "position": tuple(light.position), "intensity": 10.0}
    else:
        d["light"] = {"type": "directional", "direction": tuple(light.direction), "irradiance": 3.0}
    return d


@dataclasses.dataclass
class Target:
    """Mitsuba's scene of a difflight truth scene and its reference image (rendered once per
    truth: the fits reset the vertex positions from their own starts)."""

    truth: object
    scene: object
    image: object
    obj: np.ndarray  # (V, 3) object-space vertices, times the scene's scale


def target(truth, ref_spp: int, sppi: int | None = 0) -> Target:
    """Mitsuba's scene of ``truth`` (`scene_dict`, the mesh posed in world space) and its
    render at ``ref_spp``. ``sppi``: the integrator's samples for indirect visibility edges
    (shadow outlines), 0 by default as its own warning advises for a scene with no other
    object: with its default an iteration at 128x128 took 5 s in place of 0.2 s."""
    import trimesh

    from difflight import geometry as geo

    mi, _ = load()
    obj = np.asarray(truth.mesh.vertices, np.float64) * truth.scale
    world = obj @ geo.euler_matrix(truth.rotate_deg).T + np.asarray(truth.translate, np.float64)
    with tempfile.TemporaryDirectory() as tmp:
        ply = os.path.join(tmp, "object.ply")
        trimesh.Trimesh(world, np.asarray(truth.mesh.faces), process=False).export(ply)
        d = scene_dict(mi, truth, ply)
        if sppi is not None:
            d["integrator"]["sppi"] = sppi
        scene = mi.load_dict(d)
    return Target(truth, scene, mi.render(scene, seed=0, spp=ref_spp), obj)


def ours(tgt: Target, start, iterations: int, spp: int, lr: float = LR) -> dict:
    """Mitsuba's fit of one of `experiments.pose`'s problems from ``start``'s pose to
    ``tgt``'s image; errors (and the wall seconds) as `experiments.pose.errors` reports them."""
    from difflight import geometry as geo
    from difflight.geometry_fit import _rotation

    from .pose import SYMMETRY_AXIS, axis_error_deg, object_size

    mi, dr = load()
    truth = tgt.truth
    r_true, r_start = geo.euler_matrix(truth.rotate_deg), geo.euler_matrix(start.rotate_deg)
    t_true, t_start = np.asarray(truth.translate, np.float64), np.asarray(start.translate, np.float64)
    # the start pose, about the object's centre (its translate), as difflight's M = T R S
    v_start = dr.unravel(mi.Point3f, mi.Float((tgt.obj @ r_start.T).ravel().astype(np.float32)))
    centre = mi.Point3f(*(float(x) for x in t_start))

    def apply(params, opt):
        w = opt["rot"] * (DEG_PER_UNIT * math.pi / 180.0)
        params["object.vertex_positions"] = dr.ravel(_rotate(dr, mi, w, v_start) + centre + opt["trans"])
        params.update()

    latents = {"rot": mi.Vector3f(0.0, 0.0, 0.0), "trans": mi.Vector3f(0.0, 0.0, 0.0)}
    seconds, opt = _adam_fit(
        mi, dr, tgt.scene, "object.vertex_positions", apply, latents, iterations, spp, tgt.image, lr
    )
    w = np.array([float(opt["rot"][i][0]) for i in range(3)]) * math.radians(DEG_PER_UNIT)
    dt = np.array([float(opt["trans"][i][0]) for i in range(3)])
    r_fit = _rotation(w, r_start)
    e = {
        "rot": geo.rotation_angle_deg(r_fit, r_true),
        "tr": float(np.linalg.norm(t_start + dt - t_true) / object_size(truth) * 100.0),
        "seconds": seconds,
    }
    if truth.mesh.name in SYMMETRY_AXIS:
        e["axis"] = axis_error_deg(r_fit, r_true, SYMMETRY_AXIS[truth.mesh.name])
    return e


def ours_rows(
    meshes,
    sizes,
    angles,
    shifts,
    starts,
    seed,
    iterations=ITERATIONS,
    spp=SPP,
    ref_spp=REF_SPP,
    lr=LR,
    rot_tol=1.0,
    tr_tol=1.0,
    out=print,
) -> list[dict]:
    """Mitsuba on `experiments.pose`'s cases from the same seeded starts; prints a markdown
    table (converged: rotation, or the torus's axis, below ``rot_tol`` degrees and translation
    below ``tr_tol`` %) and returns the rows."""
    from .pose import mesh_of, start_scene, truth_scene

    mi, _ = load()
    out(
        f"Mitsuba {mi.__version__} (llvm_ad_rgb, direct_projective, Adam lr {lr:g}, {iterations} iterations at "
        f"{spp} spp; its target rendered by itself at {ref_spp} spp), from the same starts:"
    )
    out(
        "| mesh | size | start rot (deg) | start shift (%) | rot err med / max (deg) | axis err med / max (deg) "
        "| tr err med / max (%) | s med | converged |"
    )
    out("|---|---|---|---|---|---|---|---|---|")
    rows = []
    for mesh_name in meshes:
        mesh = mesh_of(mesh_name)
        for size in sizes:
            truth = truth_scene(mesh, size)
            tgt = target(truth, ref_spp)
            for angle in angles:
                for shift in shifts:
                    runs = []
                    for i in range(starts):
                        rng = np.random.default_rng((seed, i, int(angle * 100), int(shift * 100)))
                        runs.append(ours(tgt, start_scene(truth, angle, shift, rng, False), iterations, spp, lr))

                    def col(key, spec, runs=runs):
                        xs = [r[key] for r in runs if key in r]
                        return f"{statistics.median(xs):{spec}} / {max(xs):{spec}}" if xs else "-"

                    rot = [r.get("axis", r["rot"]) for r in runs]
                    conv = sum(a < rot_tol and r["tr"] < tr_tol for a, r in zip(rot, runs))
                    secs = statistics.median(r["seconds"] for r in runs)
                    out(
                        f"| {mesh_name} | {size} | {angle:g} | {shift:g} | {col('rot', '.3f')} | {col('axis', '.3f')} "
                        f"| {col('tr', '.3f')} | {secs:.1f} | {conv}/{starts} |"
                    )
                    rows.append({"mesh": mesh_name, "size": size, "angle_deg": angle, "shift_pct": shift, "runs": runs})
    return rows


def unavailable(bunny: str | None) -> str | None:
    """Why a Mitsuba run cannot start (a ``--bunny`` that is not a file, the extra or its
    libLLVM missing), in one line; None where it can."""
    if bunny is not None and not os.path.isfile(bunny):
        return f"--bunny: expected the tutorial's bunny.ply, got '{bunny}' (no such file)"
    try:
        load()
    except MitsubaMissing as e:
        return str(e)
    return None


def published() -> str:
    """The tutorial's published result, in a sentence."""
    rot, tr = TUTORIAL["published"]
    return f"Its tutorial's published result: {rot:g} deg, translation about {tr:g}."


def tutorial_line(
    bunny: str | None, iterations: int = ITERATIONS, spp: int = SPP, ref_spp: int = REF_SPP, out=print
) -> dict | None:
    """Rerun the tutorial on ``bunny`` and print its errors beside the published ones (without
    a bunny, print the published ones); the rerun's errors, or None."""
    pub_rot, pub_tr = TUTORIAL["published"]
    if bunny is None:
        out(
            f"Mitsuba's tutorial (bunny at 64x64, 25 deg about y, shift (0.1, -0.25)) not rerun here (give --bunny, "
            f"the tutorial data's meshes/bunny.ply). {published()}"
        )
        return None
    r = tutorial(bunny, iterations, spp, ref_spp)
    out(
        f"Mitsuba's tutorial, rerun ({r['iterations']} iterations, {r['spp']} spp, target {ref_spp} spp): "
        f"{r['rot']:.3f} deg, translation {r['trans']:.2e}, {r['seconds']:.1f} s "
        f"(published: {pub_rot:g} deg, about {pub_tr:g})"
    )
    return r


def main(argv=None) -> int:
    from .pose import MESHES

    ap = argparse.ArgumentParser(prog="python -m experiments.mitsuba_pose", description=__doc__.splitlines()[0])
    ap.add_argument("--bunny", help="the tutorial data's meshes/bunny.ply: rerun the tutorial's own problem")
    ap.add_argument("--meshes", default="teapot", help=f"among {', '.join(MESHES)} (empty: none)")
    ap.add_argument("--sizes", default="128")
    ap.add_argument("--angles", default="25", help="start rotations, degrees about random axes")
    ap.add_argument("--shifts", default="5", help="start translations, %% of the object's size")
    ap.add_argument("--starts", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iterations", type=int, default=ITERATIONS)
    ap.add_argument("--spp", type=int, default=SPP)
    ap.add_argument("--ref-spp", type=int, default=REF_SPP)
    ap.add_argument("--lr", type=float, default=LR, help="Adam's learning rate on our problems (the tutorial's: 0.025)")
    args = ap.parse_args(argv)
    meshes = [m for m in args.meshes.split(",") if m]
    for m in meshes:
        if m not in MESHES:
            print(f"{ap.prog}: --meshes: expected among {', '.join(MESHES)}, got '{m}'", file=sys.stderr)
            return 2
    problem = unavailable(args.bunny)
    if problem:
        print(f"{ap.prog}: {problem}", file=sys.stderr)
        return 2
    tutorial_line(args.bunny, args.iterations, args.spp, args.ref_spp)
    if meshes:
        floats = lambda s: [float(x) for x in s.split(",") if x]  # noqa: E731
        ours_rows(
            meshes,
            [int(s) for s in args.sizes.split(",") if s],
            floats(args.angles),
            floats(args.shifts),
            args.starts,
            args.seed,
            args.iterations,
            args.spp,
            args.ref_spp,
            args.lr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
