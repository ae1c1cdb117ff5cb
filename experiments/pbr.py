"""Images nobody here rendered: the lecture's five models fitted to Mitsuba 3's path tracer.

    python -m experiments.pbr [--objects sphere,teapot] [--bsdfs diffuse,plastic,roughplastic]
        [--models lambert,phong,blinn,toon,minnaert] [--size 128] [--spp 2048] [--max-depth 6]
        [--starts 1] [--cache DIR] [--json OUT] [--figure PNG]

The lecture's ex11_01 set-up (camera at (0, 0, 3), fovy 45, the point light at (2, 2, 2); the
teapot turned (20, -30, 0), the unit sphere unturned) is rendered by Mitsuba 3 (``llvm_ad_rgb``,
the ``path`` integrator to ``--max-depth``) with each of three BSDFs of the same diffuse
reflectance `REFLECTANCE`: ``diffuse``, ``plastic`` (smooth: a delta specular coat, int_ior
1.49) and ``roughplastic`` (Beckmann, alpha 0.1). Mitsuba's camera is difflight's (same eye,
target, up, vertical fov, size; a box pixel filter), its mesh is difflight's own, posed by the
scene's model transform and written to a PLY with difflight's vertex normals, and its point
light has intensity ``pi r0^2`` (r0: the light's distance to the object's centre), so that a
white Lambertian surface facing the light at the object's centre has radiance 1, the lecture's
``C max(dot(N, -L), 0)`` with light colour 1 and no falloff.

Each image (the mean of two renders of different seeds; the noise is measured from their
difference) is fitted with all five models, their material parameters `FIT` (colour, ambient,
and shininess, k or the toon levels), the light known, under Phong (per-pixel) interpolation,
masked to difflight's coverage where Mitsuba's pixel is fully covered, from the linear image
clipped to [0, 1]. The model of lowest BIC (n log(RSS/n) + p log(n)) is chosen. Diagnostics:
the same fits with the 1/r^2 falloff divided out (from Mitsuba's own per-pixel positions), the
indirect light (the path image less a direct-only one, ``max_depth`` 2), the shadows the object
casts on itself (shadow rays from Mitsuba's positions), the grazing-angle ratio of image to
Lambert fit (Fresnel), and the highlight (its colour, error and the fitted shininess).

Renders are cached under ``--cache`` (default experiments/out/pbr), keyed by every parameter
that goes into them; each image is also written as an sRGB PNG and its linear float as .npy.
Needs the ``mitsuba`` extra and libLLVM 17 or later (`experiments.mitsuba_pose.load`); without
them, one line and exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import shutil
import sys
import tempfile
import warnings

import numpy as np

import difflight as dl
from difflight import camera as cam

from . import mitsuba_pose
from .common import OUT, pyplot, save_figure, write_json

OBJECTS = ("sphere", "teapot")
BSDFS = ("diffuse", "plastic", "roughplastic")
REFLECTANCE = (0.5, 0.3, 0.15)  # at the point nearest the light, 1/r^2 makes the diffuse sphere 1.98 times this
INT_IOR, ALPHA = 1.49, 0.1  # Mitsuba's defaults (polypropylene; roughplastic's Beckmann roughness), given explicitly
SIZE, SPP, MAX_DEPTH = 128, 2048, 6
SEEDS = (0, 1)  # two independent renders: their mean is the target, their difference the noise
AOV_SPP = 16
RECIPE = 2  # bump when the way an image is made changes: part of the cache key
# The parameters fitted, per model (the light is known): the lecture's five, whose highlight has
# the colour C, and (asked for by --models) Phong and Blinn with a highlight colour of its own
# (difflight's material.specular: a plastic's coat reflects white).
FIT = {
    "lambert": ("color", "ambient"),
    "phong": ("color", "ambient", "shininess"),
    "blinn": ("color", "ambient", "shininess"),
    "toon": ("color", "ambient", "toon_levels"),
    "minnaert": ("color", "ambient", "k"),
    "phong+specular": ("color", "ambient", "shininess", "specular"),
    "blinn+specular": ("color", "ambient", "shininess", "specular"),
}
LECTURE = ("lambert", "phong", "blinn", "toon", "minnaert")  # the default --models
# Directions in parameter space the image does not see: toon's colour times its levels is one
# scale shared by both, so it has one free parameter fewer than it has numbers.
DEGENERATE = {"toon": 1}
START = {"color": (0.5, 0.5, 0.5), "ambient": (0.02, 0.02, 0.02)}  # and the lecture's shininess, k, levels
STARTS = 1  # measured: 3 spread starts gave the same RMSE, to 1e-4/255, in all 40 fits of the plastic images


# --- the scene, as difflight and as Mitsuba see it -------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def scene_of(obj: str, size: int = SIZE) -> dl.Scene:
    """The lecture's ex11_01 (the teapot, its camera, the point light at (2, 2, 2)) at
    ``size`` x ``size``, Lambert at `REFLECTANCE` under Phong interpolation; for ``sphere`` the
    unit sphere in place of the teapot, unturned."""
    s = dl.preset("ex11_01").with_overrides(
        size=(size, size), model="lambert", interp="phong", color=REFLECTANCE, ambient=(0.0, 0.0, 0.0)
    )
    if obj == "sphere":
        s = dataclasses.replace(s, mesh=dl.builtin("sphere"), mesh_spec={"builtin": "sphere"}, rotate_deg=(0, 0, 0))
    return s


def world_mesh(scene: dl.Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scene's mesh in world space: vertices (V, 3), unit normals (V, 3) (by the inverse
    transpose of the model matrix) and faces (F, 3), as difflight draws them."""
    m = cam.model_matrix(scene.translate, scene.rotate_deg, scene.scale)
    v = np.asarray(scene.mesh.vertices, np.float64) @ m[:3, :3].T + m[:3, 3]
    n = np.asarray(scene.mesh.normals, np.float64) @ np.linalg.inv(m[:3, :3])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return v, n, np.asarray(scene.mesh.faces, np.int64)


def write_ply(path: str, v: np.ndarray, n: np.ndarray, f: np.ndarray) -> None:
    """A binary PLY of vertices, vertex normals (``nx ny nz``, which Mitsuba interpolates as
    its shading normals) and triangles."""
    head = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(v)}\n"
        + "".join(f"property float {c}\n" for c in ("x", "y", "z", "nx", "ny", "nz"))
        + f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    faces = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, f
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        fh.write(np.concatenate([v, n], axis=1).astype("<f4").tobytes())
        fh.write(faces.tobytes())


def centre(scene: dl.Scene) -> np.ndarray:
    """The object's centre: the model transform of its bounding box's centre (world space)."""
    v = np.asarray(scene.mesh.vertices, np.float64)
    m = cam.model_matrix(scene.translate, scene.rotate_deg, scene.scale)
    return m[:3, :3] @ ((v.min(0) + v.max(0)) / 2) + m[:3, 3]


def intensity(scene: dl.Scene) -> float:
    """Mitsuba's point light intensity for difflight's light colour 1: ``pi r0^2``, so that a
    white Lambertian surface (BRDF 1/pi) facing the light at the object's centre, r0 away,
    has radiance (1/pi) (I / r0^2) = 1."""
    return math.pi * float(np.sum((np.asarray(scene.light.position) - centre(scene)) ** 2))


def bsdf_dict(bsdf: str, reflectance=REFLECTANCE) -> dict:
    """Mitsuba's BSDF ``bsdf`` (one of `BSDFS`) with diffuse reflectance ``reflectance``."""
    rgb = {"type": "rgb", "value": tuple(float(x) for x in reflectance)}
    if bsdf == "diffuse":
        return {"type": "diffuse", "reflectance": rgb}
    if bsdf == "plastic":
        return {"type": "plastic", "diffuse_reflectance": rgb, "int_ior": INT_IOR}
    if bsdf == "roughplastic":
        d = {"type": "roughplastic", "diffuse_reflectance": rgb, "int_ior": INT_IOR}
        return {**d, "distribution": "beckmann", "alpha": ALPHA}
    raise ValueError(bsdf)


def mitsuba_dict(mi, scene: dl.Scene, ply: str, bsdf: str, integrator: dict) -> dict:
    """Mitsuba's scene of difflight's ``scene``: its perspective camera (eye, target, up, the
    vertical field of view, near and far, the size, a box filter: each pixel its own square),
    the mesh at ``ply`` (world space) with the BSDF ``bsdf``, the point light of `intensity`,
    and nothing else, so the background is black."""
    T = mi.ScalarTransform4f
    c = scene.camera
    return {
        "type": "scene",
        "integrator": integrator,
        "sensor": {
            "type": "perspective",
            "to_world": T().look_at(origin=c.eye, target=c.target, up=c.up),
            "fov": c.fovy_deg,
            "fov_axis": "y",
            "near_clip": c.near,
            "far_clip": c.far,
            "film": {
                "type": "hdrfilm",
                "width": scene.width,
                "height": scene.height,
                "rfilter": {"type": "box"},
                "pixel_format": "rgba",
            },
        },
        "object": {"type": "ply", "filename": ply, "bsdf": bsdf_dict(bsdf)},
        "light": {"type": "point", "position": tuple(scene.light.position), "intensity": intensity(scene)},
    }


def diffuse_albedo(bsdf: str) -> np.ndarray:
    """(3,) Mitsuba's BSDF's diffuse part times pi, light and view along the normal: the colour
    a Lambert fit would find at normal incidence (for a plastic, the diffuse reflectance times
    its coat's Fresnel transmittances and internal scattering)."""
    mi, dr = mitsuba_pose.load()
    b = mi.load_dict(bsdf_dict(bsdf))
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(0.0, 0.0, 1.0)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0.0, 0.0, 1.0))
    ctx = mi.BSDFContext()
    if bsdf == "roughplastic":
        ctx.component = 1  # its diffuse lobe (0 is the glossy coat)
    return np.asarray(b.eval(ctx, si, mi.Vector3f(0.0, 0.0, 1.0)), np.float64).ravel() * math.pi


def fresnel_transmittance(cos_theta: np.ndarray) -> np.ndarray:
    """1 - F(cos theta) of the plastics' coat (Mitsuba's unpolarized dielectric Fresnel)."""
    mi, _ = mitsuba_pose.load()
    return 1.0 - np.asarray(mi.fresnel(mi.Float(np.asarray(cos_theta, np.float32).ravel()), INT_IOR)[0])


# --- rendering, cached ----------------------------------------------------------------------


@dataclasses.dataclass
class Image:
    """One of Mitsuba's images and what the analysis reads of it; arrays top row first."""

    obj: str
    bsdf: str
    scene: dl.Scene
    rgb: np.ndarray  # (H, W, 3) linear float32: the mean of the two seeds' renders
    alpha: np.ndarray  # (H, W) the share of a pixel's samples that hit the object (the seeds' mean)
    renders: np.ndarray  # (2, H, W, 3) the two seeds' renders
    direct: np.ndarray  # (H, W, 3) direct light only (max_depth 2)
    position: np.ndarray  # (H, W, 3) world-space position (pixel mean, AOV)
    normal: np.ndarray  # (H, W, 3) shading normal (pixel mean, AOV)
    shadow: np.ndarray  # (H, W) bool: the object hides the light from the pixel's point
    key: dict
    folder: str

    @property
    def name(self) -> str:
        return f"{self.bsdf} {self.obj}"


def srgb(linear: np.ndarray) -> np.ndarray:
    """uint8 sRGB of a linear image (clipped to [0, 1]), as a PNG holds it."""
    x = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return np.rint(s * 255.0).astype(np.uint8)


def cache_key(mi, scene: dl.Scene, obj: str, bsdf: str, spp: int, max_depth: int) -> dict:
    """Everything an image depends on, as JSON; its hash names the cache folder."""
    v, n, f = world_mesh(scene)
    c = scene.camera
    return {
        "recipe": RECIPE,
        "mitsuba": mi.__version__,
        "variant": mi.variant(),
        "object": obj,
        "bsdf": bsdf_dict(bsdf),
        "size": list(scene.size),
        "spp": spp,
        "seeds": list(SEEDS),
        "aov_spp": AOV_SPP,
        "max_depth": max_depth,
        "camera": {"eye": c.eye, "target": c.target, "up": c.up, "fovy_deg": c.fovy_deg, "near": c.near, "far": c.far},
        "light_position": list(scene.light.position),
        "intensity": intensity(scene),
        "mesh_sha1": hashlib.sha1(b"".join(np.ascontiguousarray(a).tobytes() for a in (v, n, f))).hexdigest(),
    }


def _folder(cache: str, key: dict) -> str:
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    return os.path.join(cache, f"{key['object']}-{key['bsdf']['type']}-{key['size'][0]}px-{key['spp']}spp-{digest}")


def shadowed(mi, mscene, scene: dl.Scene, position: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(H, W) bool: whether the object itself hides the light from each pixel's point (a
    shadow ray from Mitsuba's mean position of the pixel, lifted 1e-3 along its normal)."""
    nrm = _unit(normal.reshape(-1, 3).astype(np.float64))
    o = position.reshape(-1, 3).astype(np.float64) + 1e-3 * nrm
    d = np.asarray(scene.light.position, np.float64) - o
    dist = np.linalg.norm(d, axis=1)
    d /= dist[:, None]
    ray = mi.Ray3f(
        mi.Point3f(*(mi.Float(o[:, i]) for i in range(3))), mi.Vector3f(*(mi.Float(d[:, i]) for i in range(3)))
    )
    ray.maxt = mi.Float(dist * (1.0 - 1e-4))
    hit = np.asarray(mscene.ray_test(ray), bool)
    return (hit & (np.linalg.norm(normal.reshape(-1, 3), axis=1) > 0)).reshape(position.shape[:2])


def _render_into(mi, scene: dl.Scene, bsdf: str, spp: int, max_depth: int, tmp: str) -> None:
    """Mitsuba's renders of one image into the folder ``tmp``."""
    v, n, f = world_mesh(scene)
    ply = os.path.join(tmp, "object.ply")
    write_ply(ply, v, n, f)
    path = mi.load_dict(mitsuba_dict(mi, scene, ply, bsdf, {"type": "path", "max_depth": max_depth}))
    for s in SEEDS:
        np.save(os.path.join(tmp, f"path_seed{s}.npy"), np.asarray(mi.render(path, seed=s, spp=spp), np.float32))
    direct = mi.load_dict(mitsuba_dict(mi, scene, ply, bsdf, {"type": "path", "max_depth": 2}))
    np.save(os.path.join(tmp, "direct.npy"), np.asarray(mi.render(direct, seed=len(SEEDS), spp=spp), np.float32))
    aov = mi.load_dict(mitsuba_dict(mi, scene, ply, bsdf, {"type": "aov", "aovs": "pos:position,nn:sh_normal"}))
    aov = np.asarray(mi.render(aov, seed=0, spp=AOV_SPP), np.float32)
    np.save(os.path.join(tmp, "aov.npy"), aov)
    np.save(os.path.join(tmp, "shadow.npy"), shadowed(mi, direct, scene, aov[..., 0:3], aov[..., 3:6]))
    rgb = np.mean([np.load(os.path.join(tmp, f"path_seed{s}.npy"))[..., :3] for s in SEEDS], axis=0)
    np.save(os.path.join(tmp, "render.npy"), rgb)
    dl.write_png(os.path.join(tmp, "render.png"), srgb(rgb))


def image(
    obj: str,
    bsdf: str,
    size: int = SIZE,
    spp: int = SPP,
    max_depth: int = MAX_DEPTH,
    cache: str = os.path.join(OUT, "pbr"),
    log=print,
) -> Image:
    """Mitsuba's image of ``obj`` in ``bsdf`` (rendered, or read from ``cache`` where an
    earlier run with the same parameters left it)."""
    mi, _ = mitsuba_pose.load()
    scene = scene_of(obj, size)
    key = cache_key(mi, scene, obj, bsdf, spp, max_depth)
    folder = _folder(cache, key)
    if not os.path.isfile(os.path.join(folder, "params.json")):  # written last: a folder without it is not done
        os.makedirs(cache, exist_ok=True)
        log(f"rendering {bsdf} {obj} ({size}x{size}, {spp} spp x {len(SEEDS)} seeds, max_depth {max_depth})")
        tmp = tempfile.mkdtemp(prefix=".partial-", dir=cache)
        try:
            _render_into(mi, scene, bsdf, spp, max_depth, tmp)
            with open(os.path.join(tmp, "params.json"), "w") as fh:
                json.dump(key, fh, indent=1)
            if os.path.isdir(folder):
                shutil.rmtree(folder)
            os.replace(tmp, folder)
        finally:
            if os.path.isdir(tmp):
                shutil.rmtree(tmp)
    seeds = np.stack([np.load(os.path.join(folder, f"path_seed{s}.npy")) for s in SEEDS])
    aov = np.load(os.path.join(folder, "aov.npy"))
    return Image(
        obj=obj,
        bsdf=bsdf,
        scene=scene,
        rgb=np.load(os.path.join(folder, "render.npy")),
        alpha=seeds[..., 3].mean(axis=0),
        renders=seeds[..., :3],
        direct=np.load(os.path.join(folder, "direct.npy"))[..., :3],
        position=aov[..., 0:3],
        normal=aov[..., 3:6],
        shadow=np.load(os.path.join(folder, "shadow.npy")),
        key=key,
        folder=folder,
    )


# --- measuring ------------------------------------------------------------------------------


def alignment(img: Image) -> dict:
    """difflight's coverage against Mitsuba's alpha (> 1/2: covered): their IoU, the pixels on
    which they disagree, and how many of those are not edge pixels (Mitsuba's alpha 0 or 1,
    where a disagreement would be a misplaced camera or mesh rather than a pixel the edge cuts)."""
    cov = dl.coverage(img.scene)
    mit = img.alpha > 0.5
    differ = cov != mit
    edge = (img.alpha > 0.0) & (img.alpha < 1.0)
    return {
        "iou": float((cov & mit).sum() / (cov | mit).sum()),
        "covered": int(cov.sum()),
        "disagree": int(differ.sum()),
        "disagree_off_edge": int((differ & ~edge).sum()),
    }


def fit_mask(img: Image) -> np.ndarray:
    """(H, W) bool: the pixels fitted, difflight's coverage where Mitsuba's pixel is fully
    covered (its edge pixels mix object and background; difflight shades pixel centres)."""
    return dl.coverage(img.scene) & (img.alpha >= 1.0 - 1e-6)


def noise(img: Image, mask: np.ndarray) -> dict:
    """The renders' noise over ``mask``, in [0, 1] units: one seed's, std(a - b) / sqrt(2), and
    the target's (their mean), half the variance."""
    d = (img.renders[0] - img.renders[1])[mask]
    one = float(np.std(d) / math.sqrt(2.0))
    return {"one_render": one, "target": one / math.sqrt(2.0)}


def falloff(img: Image) -> np.ndarray:
    """(H, W) (r / r0)^2 per pixel: what dividing out the point light's 1/r^2 multiplies by
    (r: from Mitsuba's own position of the pixel to the light; r0: to the object's centre)."""
    light = np.asarray(img.scene.light.position, np.float64)
    r2 = np.sum((img.position - light) ** 2, axis=-1)
    return r2 / float(np.sum((light - centre(img.scene)) ** 2))


def n_params(model: str, res) -> int:
    """The free parameters of a fit: the numbers fitted, less `DEGENERATE`'s."""
    return sum(int(np.size(v)) for v in res.params.values()) - DEGENERATE.get(model, 0)


def fit_models(scene: dl.Scene, target: np.ndarray, mask: np.ndarray, models=LECTURE, starts=None) -> dict:
    """Each of ``models`` fitted to ``target`` (linear, clipped to [0, 1] here) on ``mask``,
    from `START` and ``starts`` starts in all (default `STARTS`): {model: {params, loss, rmse
    (1/255), bic, p, steps, success, image}}."""
    t = np.clip(target, 0.0, 1.0).astype(np.float32)
    out = {}
    for m in models:
        start = scene.with_overrides(model=m.split("+")[0], **{k: v for k, v in START.items() if k in FIT[m]})
        with warnings.catch_warnings():  # toon's C times its levels, counted in `DEGENERATE`: not printed
            warnings.simplefilter("ignore", UserWarning)
            res = dl.fit(start, t, fit=list(FIT[m]), mask=mask, starts=starts or STARTS, progress=False)
        n = (int(mask.sum()) - res.saturated) * 3  # a clipped pixel (1.0 in a channel) is left out
        p = n_params(m, res)
        out[m] = {
            "params": {k: np.asarray(v).tolist() for k, v in res.params.items()},
            "loss": float(res.loss),
            "rmse": math.sqrt(res.loss) * 255.0,
            "bic": n * math.log(res.loss) + p * math.log(n),  # Schwarz's criterion, as experiments.model_selection
            "p": p,
            "steps": int(res.steps),
            "success": bool(res.success),
            "image": res.image,
        }
    return out


def best(fits: dict) -> str:
    return min(fits, key=lambda m: fits[m]["bic"])


def margin(fits: dict) -> float:
    """The BIC of the second best model less the best's (> 10: strong evidence, Kass and Raftery)."""
    b = sorted(f["bic"] for f in fits.values())
    return b[1] - b[0] if len(b) > 1 else float("nan")


def geometry(img: Image) -> dict:
    """Per pixel, from Mitsuba's positions and normals: cos of the angle to the light
    (``cos_i``) and to the eye (``cos_o``), and the angle between the normal and the half
    vector in radians (``theta_h``)."""
    nrm = _unit(img.normal)
    to_light = _unit(np.asarray(img.scene.light.position) - img.position)
    to_eye = _unit(np.asarray(img.scene.camera.eye) - img.position)
    cos_h = np.clip(np.sum(nrm * _unit(to_light + to_eye), axis=-1), -1.0, 1.0)
    return {
        "cos_i": np.sum(nrm * to_light, axis=-1),
        "cos_o": np.sum(nrm * to_eye, axis=-1),
        "theta_h": np.arccos(cos_h),
    }


GRAZING = 0.3  # cos of the angle to the eye below which a pixel is "grazing"
MIXED = 0.99  # a pixel's mean shading normal shorter than this mixes surfaces (16 degrees apart, half and half)


def near(m: np.ndarray) -> np.ndarray:
    """(H, W) bool: ``m`` and its 4-neighbours."""
    out = m.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    out[:, 1:] |= m[:, :-1]
    out[:, :-1] |= m[:, 1:]
    return out


def analyse(img: Image, models=LECTURE, starts=None) -> dict:
    """Everything the tables print for one image (arrays for the figure under ``_``)."""
    mask = fit_mask(img)
    n = int(mask.sum())
    fits = fit_models(img.scene, img.rgb, mask, models, starts)
    b = best(fits)
    fo = falloff(img)
    flat = img.rgb * fo[..., None]  # the 1/r^2 divided out: exact for direct light
    fits_flat = fit_models(img.scene, flat, mask, models, starts)
    g = geometry(img)
    indirect = (img.rgb - img.direct)[mask]
    # the grazing pixels, lit and away from the highlight, against the falloff-free Lambert fit
    lam = fits_flat["lambert"]["image"]
    lit = mask & (g["cos_i"] > 0.3) & (g["theta_h"] > 4 * ALPHA)
    band = {"grazing": lit & (g["cos_o"] < GRAZING), "facing": lit & (g["cos_o"] > 0.8)}
    ratio = {
        k: (float(np.clip(flat[v], 0, 1).sum() / lam[v].sum()) if v.any() else float("nan")) for k, v in band.items()
    }
    spec = mask & (g["theta_h"] < 2 * ALPHA) & (g["cos_i"] > 0)
    highlight = {
        "pixels": int(spec.sum()),
        "peak": float(img.rgb[spec].max()) if spec.any() else float("nan"),
        "mean_rgb": np.clip(img.rgb[spec], 0, 1).mean(axis=0).tolist() if spec.any() else None,
        "fit_rgb": {m: fits[m]["image"][spec].mean(axis=0).tolist() for m in fits} if spec.any() else None,
        "rmse": {
            m: (float(np.sqrt(np.mean((np.clip(img.rgb[spec], 0, 1) - fits[m]["image"][spec]) ** 2))) * 255.0)
            if spec.any()
            else float("nan")
            for m in fits
        },
    }
    shade = mask & img.shadow & (g["cos_i"] > 0.05)  # lit by the lecture's models: facing the light
    off = mask & ~shade

    def rmse_on(f, target, where):
        return float(np.sqrt(np.mean((np.clip(target[where], 0, 1) - f["image"][where]) ** 2))) * 255.0

    shadows = {
        "pixels": int(shade.sum()),
        "rmse_off": rmse_on(fits[b], img.rgb, off),
        "rmse_off_falloff_divided": rmse_on(fits_flat[best(fits_flat)], flat, off),
    }
    # what is left off the shadows (1/r^2 divided out), by where it is: pixels that mix surfaces
    # (occlusion edges, creases: Mitsuba averages them, difflight shades the pixel centre),
    # pixels next to a shadowed one (the shadow map is per pixel), the rest
    sq = ((np.clip(flat, 0, 1) - fits_flat[best(fits_flat)]["image"]) ** 2).sum(axis=-1)
    mixed = (np.linalg.norm(img.normal, axis=-1) < MIXED) & off
    by_shadow = near(shade) & off
    by_shadow &= ~mixed
    rest = off & ~mixed & ~by_shadow
    total = float(sq[off].sum())
    split = {
        "mixed_px": int(mixed.sum()),
        "mixed_share": float(sq[mixed].sum()) / total,
        "by_shadow_px": int(by_shadow.sum()),
        "by_shadow_share": float(sq[by_shadow].sum()) / total,
        "rest_px": int(rest.sum()),
        "rest_rmse": math.sqrt(float(sq[rest].sum()) / (3 * max(int(rest.sum()), 1))) * 255.0,
    }
    # Lambert again, 1/r^2 divided out, on the pixels the lecture's models can describe: off the
    # shadows, their neighbours and the mixed pixels
    clean = fit_models(img.scene, flat, mask & ~near(shade) & ~mixed, ("lambert",), starts)["lambert"]
    return {
        "image": img.name,
        "object": img.obj,
        "bsdf": img.bsdf,
        "folder": img.folder,
        "alignment": alignment(img),
        "noise": noise(img, mask),
        "pixels": n,
        "saturated": int((img.rgb[mask] > 1.0).any(axis=-1).sum()),
        "max": float(img.rgb[mask].max()),
        "reflectance": list(REFLECTANCE),
        "diffuse_albedo": diffuse_albedo(img.bsdf).tolist(),
        "best": b,
        "fits": fits,
        "best_falloff_divided": best(fits_flat),
        "fits_falloff_divided": fits_flat,
        "falloff_range": [float(fo[mask].min()), float(fo[mask].max())],
        "indirect": {
            "mean": float(indirect.mean()) * 255.0,
            "rms": float(np.sqrt(np.mean(indirect**2))) * 255.0,
            "max": float(indirect.max()) * 255.0,
            "share": float(indirect.sum() / img.rgb[mask].sum()),
        },
        "grazing_ratio": ratio,
        "fresnel_grazing": float(np.mean(fresnel_transmittance(g["cos_o"][band["grazing"]])))
        / float(np.mean(fresnel_transmittance(g["cos_o"][band["facing"]])))
        if band["grazing"].any() and band["facing"].any()
        else float("nan"),
        "highlight": highlight,
        "shadows": shadows,
        "residual_split": split,
        "lambert_clean": {k: v for k, v in clean.items() if k != "image"},
        "_mask": mask,
    }


# --- printing -------------------------------------------------------------------------------


def _rgb(v) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"


def _shininess(f: dict) -> str:
    s = f["params"]["shininess"]
    return f"{s:.0f}" if s < 1e4 else "> 10^4 (no lobe)"


def tables(rows: list[dict], models, out=print) -> None:
    """The markdown tables of a run."""
    for key, title in (
        ("fits", "the images as rendered"),
        ("fits_falloff_divided", "the point light's 1/r^2 divided out of each pixel"),
    ):
        bkey = "best" if key == "fits" else "best_falloff_divided"
        out(f"\nRMSE (1/255) of each model's fit, {title}; the lowest BIC in bold:\n")
        out("| image | best by BIC | BIC margin | " + " | ".join(models) + " |")
        out("|---|---|---|" + "---|" * len(models))
        for r in rows:
            f = r[key]
            cells = [f"**{f[m]['rmse']:.2f}**" if m == r[bkey] else f"{f[m]['rmse']:.2f}" for m in models]
            out(f"| {r['image']} | {r[bkey]} | {margin(f):.1f} | " + " | ".join(cells) + " |")
    out("\nThe colour recovered (C), beside Mitsuba's:\n")
    out(
        "| image | diffuse_reflectance | Mitsuba's diffuse albedo, normal incidence | Lambert's C | best model's C "
        "| Lambert's C, 1/r^2 divided out | the same, off shadows and mixed pixels: C, ambient A (RMSE) |"
    )
    out("|---|---|---|---|---|---|---|")
    for r in rows:
        c = r["lambert_clean"]
        out(
            f"| {r['image']} | {_rgb(r['reflectance'])} | {_rgb(r['diffuse_albedo'])} "
            f"| {_rgb(r['fits']['lambert']['params']['color'])} | {_rgb(r['fits'][r['best']]['params']['color'])} "
            f"({r['best']}) | {_rgb(r['fits_falloff_divided']['lambert']['params']['color'])} "
            f"| {_rgb(c['params']['color'])}, A {_rgb(c['params']['ambient'])} ({c['rmse']:.2f}) |"
        )
    out(
        "\nThe images: fitted pixels, saturated (any channel > 1, clipped), brightest value, noise of the target, "
        "alignment, the falloff's range over the object, and the indirect light (path less direct):\n"
    )
    out(
        "| image | pixels | saturated | max | noise (1/255) | coverage IoU | disagree (off edge) | (r/r0)^2 "
        "| indirect mean / RMS / max (1/255) | indirect share | shadowed px | best RMSE off them (1/r^2 divided out) |"
    )
    out("|---|---|---|---|---|---|---|---|---|---|---|---|")
    split_rows = []
    for r in rows:
        a, ind, sd = r["alignment"], r["indirect"], r["shadows"]
        out(
            f"| {r['image']} | {r['pixels']} | {r['saturated']} | {r['max']:.2f} | {r['noise']['target'] * 255:.2f} "
            f"| {a['iou']:.4f} | {a['disagree']} ({a['disagree_off_edge']}) "
            f"| {r['falloff_range'][0]:.2f}-{r['falloff_range'][1]:.2f} "
            f"| {ind['mean']:.2f} / {ind['rms']:.2f} / {ind['max']:.1f} | {max(ind['share'], 0.0):.1%} "
            f"| {sd['pixels']} | {sd['rmse_off']:.2f} ({sd['rmse_off_falloff_divided']:.2f}) |"
        )
        sp = r["residual_split"]
        split_rows.append(
            f"| {r['image']} | {sp['mixed_px']}, {sp['mixed_share']:.0%} "
            f"| {sp['by_shadow_px']}, {sp['by_shadow_share']:.0%} | {sp['rest_px']}, {sp['rest_rmse']:.2f} |"
        )
    out(
        "\nWhere the best fit's squared residual off the shadows is (1/r^2 divided out): on pixels that mix "
        f"surfaces (occlusion edges, creases: the mean of the pixel's normals shorter than {MIXED:g}), next to a "
        "shadowed pixel, and the RMSE (1/255) on the rest:\n"
    )
    out("| image | mixed pixels: px, share | next to a shadow: px, share | rest: px, RMSE |")
    out("|---|---|---|---|")
    for line in split_rows:
        out(line)
    out(
        f"\nGrazing (cos to the eye < {GRAZING}) against facing (> 0.8) pixels, lit and off the highlight: the "
        "image over Lambert's fit, 1/r^2 divided out (Fresnel's 1 - F predicts for a plastic); the highlight "
        f"(normal within {2 * ALPHA:g} rad of the half vector) and the fitted shininess (a Beckmann lobe of alpha "
        f"{ALPHA:g} matches Blinn's near {2 / ALPHA**2:.0f} and Phong's near {1 / (2 * ALPHA**2):.0f}):\n"
    )
    out(
        "| image | grazing / facing | Fresnel predicts | highlight px | highlight mean RGB: image / best fit "
        "| highlight RMSE phong / blinn (1/255) | shininess phong / blinn | 1/r^2 divided out |"
    )
    out("|---|---|---|---|---|---|---|---|")
    for r in rows:
        gr, h = r["grazing_ratio"], r["highlight"]

        def sh(f):
            return " / ".join(_shininess(f[m]) if m in f else "-" for m in ("phong", "blinn"))

        hr = " / ".join(f"{h['rmse'][m]:.1f}" if m in h["rmse"] else "-" for m in ("phong", "blinn"))
        pred = f"{r['fresnel_grazing']:.3f}" if r["bsdf"] != "diffuse" else "-"
        rgb = f"{_rgb(h['mean_rgb'])} / {_rgb(h['fit_rgb'][r['best']])}" if h["mean_rgb"] else "-"
        out(
            f"| {r['image']} | {gr['grazing'] / gr['facing']:.3f} | {pred} | {h['pixels']} | {rgb} | {hr} "
            f"| {sh(r['fits'])} | {sh(r['fits_falloff_divided'])} |"
        )


def figure(rows: list[dict], images: dict, path: str) -> str:
    """Per image: Mitsuba's render, the best fit and the residual (image less fit, mean of the
    channels, in 1/255, on the fitted pixels), rows by BSDF, columns by object."""
    plt = pyplot()
    objs = list(dict.fromkeys(r["object"] for r in rows))
    bsdfs = list(dict.fromkeys(r["bsdf"] for r in rows))
    fig, axes = plt.subplots(len(bsdfs), 3 * len(objs), figsize=(2.1 * 3 * len(objs), 2.3 * len(bsdfs)), squeeze=False)
    res = {}
    for r in rows:
        fit = r["fits"][r["best"]]["image"]
        d = (np.clip(images[r["image"]].rgb, 0, 1) - fit).mean(axis=-1) * 255.0
        res[r["image"]] = np.where(r["_mask"], d, np.nan)
    lim = max(5.0, float(np.ceil(max(np.nanpercentile(np.abs(v), 99) for v in res.values()))))
    cmap = plt.get_cmap("RdBu_r").with_extremes(bad="black")
    for r in rows:
        i, j = bsdfs.index(r["bsdf"]), 3 * objs.index(r["object"])
        ax = axes[i, j : j + 3]
        ax[0].imshow(srgb(images[r["image"]].rgb))
        ax[0].set_title(f"Mitsuba: {r['image']}", fontsize=8)
        ax[1].imshow(srgb(r["fits"][r["best"]]["image"]))
        ax[1].set_title(f"best: {r['best']}, {r['fits'][r['best']]['rmse']:.1f}/255", fontsize=8)
        im = ax[2].imshow(res[r["image"]], cmap=cmap, vmin=-lim, vmax=lim)
        ax[2].set_title("image - fit (1/255)", fontsize=8)
        fig.colorbar(im, ax=ax[2], fraction=0.046, pad=0.03).ax.tick_params(labelsize=6)
    for a in axes.ravel():
        a.set_xticks([])
        a.set_yticks([])
    return save_figure(fig, os.path.abspath(path))  # an absolute path: os.path.join keeps it as it is


# --- the command ----------------------------------------------------------------------------


def _names(value: str, allowed, what: str) -> list[str]:
    got = [x for x in value.split(",") if x]
    for x in got:
        if x not in allowed:
            raise ValueError(f"{what}: expected among {', '.join(allowed)}, got '{x}'")
    if not got:
        raise ValueError(f"{what}: expected among {', '.join(allowed)}, got none")
    return got


def _output(path: str | None, what: str) -> None:
    if path is None:
        return
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d) or os.path.isdir(path):
        raise ValueError(f"{what}: expected a file in an existing folder, got '{path}'")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.pbr", description=__doc__.splitlines()[0])
    ap.add_argument("--objects", default=",".join(OBJECTS), help=f"among {', '.join(OBJECTS)}")
    ap.add_argument("--bsdfs", default=",".join(BSDFS), help=f"among {', '.join(BSDFS)}")
    ap.add_argument(
        "--models",
        default=",".join(LECTURE),
        help=f"the models to fit, among {', '.join(FIT)} (lambert is always one)",
    )
    ap.add_argument("--size", type=int, default=SIZE)
    ap.add_argument("--spp", type=int, default=SPP, help="samples per pixel of each of the two renders")
    ap.add_argument("--starts", type=int, default=STARTS, help="starts per fit (difflight.fit's multi-start)")
    ap.add_argument("--max-depth", type=int, default=MAX_DEPTH, help="the path integrator's (3: one bounce)")
    ap.add_argument("--cache", default=os.path.join(OUT, "pbr"), help="the folder renders are cached in")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--figure", help="the figure (PNG; default: pbr.png in the cache folder)")
    args = ap.parse_args(argv)
    try:
        objects = _names(args.objects, OBJECTS, "--objects")
        bsdfs = _names(args.bsdfs, BSDFS, "--bsdfs")
        models = _names(args.models, tuple(FIT), "--models")
        if "lambert" not in models:
            models.insert(0, "lambert")
        for name, v, lo in (
            ("--size", args.size, 8),
            ("--spp", args.spp, 1),
            ("--starts", args.starts, 1),
            ("--max-depth", args.max_depth, 2),
        ):
            if v < lo:
                raise ValueError(f"{name}: expected an integer >= {lo}, got {v}")
        if os.path.exists(args.cache) and not os.path.isdir(args.cache):
            raise ValueError(f"--cache: expected a folder, got the file '{args.cache}'")
        _output(args.json, "--json")
        _output(args.figure, "--figure")
    except ValueError as e:
        print(f"{ap.prog}: {e}", file=sys.stderr)
        return 2
    problem = mitsuba_pose.unavailable(None)
    if problem:
        print(f"{ap.prog}: {problem}", file=sys.stderr)
        return 2
    mi, _ = mitsuba_pose.load()
    images, rows = {}, []
    for obj in objects:
        for bsdf in bsdfs:
            img = image(obj, bsdf, args.size, args.spp, args.max_depth, args.cache)
            images[img.name] = img
            rows.append(analyse(img, models, args.starts))
    worst = max(r["noise"]["target"] for r in rows)
    worst_one = max(r["noise"]["one_render"] for r in rows)
    print(
        f"Mitsuba {mi.__version__} ({mi.variant()}, path to max_depth {args.max_depth}), {args.size}x{args.size}, "
        f"{args.spp} spp x {len(SEEDS)} seeds; point light at {scene_of(objects[0]).light.position}, intensity "
        f"pi r0^2; diffuse reflectance {REFLECTANCE}. Noise over the fitted pixels, at most: {worst_one * 255:.2f}/255 "
        f"in one render (std(a - b) / sqrt 2), {worst * 255:.2f}/255 in the target (their mean)"
        + (" (OVER 1/255: raise --spp)" if worst_one * 255 >= 1 else "")
    )
    tables(rows, models)
    figure(rows, images, args.figure or os.path.join(args.cache, "pbr.png"))
    if args.json:

        def clean(r):
            out = {k: v for k, v in r.items() if not k.startswith("_")}
            for k in ("fits", "fits_falloff_divided"):
                out[k] = {m: {a: b for a, b in f.items() if a != "image"} for m, f in r[k].items()}
            return out

        doc = {
            "mitsuba": mi.__version__,
            "size": args.size,
            "spp": args.spp,
            "seeds": list(SEEDS),
            "max_depth": args.max_depth,
            "fit": {m: list(FIT[m]) for m in models},
            "starts": args.starts,
            "images": [clean(r) for r in rows],
        }
        write_json(args.json, doc, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
