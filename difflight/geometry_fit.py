"""Fits that move the geometry: pose, camera and vertices, with the material and light.

The solver's residual is the continuous image (`difflight.continuous`): the GL rasterization at
the current geometry decides what each pixel shows (redone at every evaluation, by a host
callback, with no recompilation), and the image is differentiable in the vertex positions,
silhouette and occlusion edges included, so that its Jacobian and its change agree
(docs/geometry.md). The solve then ends on the GL-exact image (`refine_exact`: its residual,
the continuous image's Jacobian), whose residual is zero at the pose that drew a GL target.
Everything a user reads is the GL-exact render of the fitted scene: ``res.image`` is
`difflight.render` of ``res.scene``.

A rotation is solved on its tangent space about the start (`difflight.geometry.rotation_exp`)
and reported in the scene file's ``rotate_deg``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from . import geometry as geo
from .continuous import adjacency, continuous_image, visible_triangles, visible_triangles_views
from .errors import InputError
from .fp32 import normalize
from .image import read_png
from .memory import available_bytes
from .parameters import BOUNDS, from_unconstrained, to_unconstrained
from .pipeline import coverage, params_for, render_unorm8
from .scene import Scene, ShadingConfig


class GeometryParameter(NamedTuple):
    """One thing a geometry fit can move: name (in ``fit=``), shape, and the key and unit under
    which `difflight.FitResult.params` reports it (the scene file's name)."""

    name: str
    shape: tuple
    reported: str


GEOMETRY = (
    GeometryParameter("translate", (3,), "translate"),
    GeometryParameter("rotate", (3,), "rotate_deg"),
    GeometryParameter("scale", (), "scale"),
    GeometryParameter("camera_eye", (3,), "camera_eye"),
    GeometryParameter("camera_target", (3,), "camera_target"),
    GeometryParameter("fovy", (), "fovy_deg"),
    GeometryParameter("vertices", (None, 3), "vertices"),
)
GEOMETRY_NAMES = tuple(g.name for g in GEOMETRY)
GROUPS = {"pose": ("translate", "rotate", "scale")}  # a name that stands for several
CAMERA_NAMES = ("camera_eye", "camera_target", "fovy")  # a joint fit's per image by default
_FOVY_MAX = math.pi  # fovy in (0, pi) radians, kept by a sigmoid of fovy / pi


def expand(names) -> tuple[str, ...]:
    """``names`` with each group (``pose``) replaced by its members, without repeats."""
    out: list[str] = []
    for n in names:
        out += GROUPS.get(n, (n,))
    return tuple(dict.fromkeys(out))


def moves_geometry(names) -> bool:
    """Whether a fit of ``names`` moves any geometry (pose, camera or vertices)."""
    return any(n in GEOMETRY_NAMES for n in expand(names))


class GeometryProblem(eqx.Module):
    """One geometry fit: static fields (what a compiled solve is cached by) and arrays."""

    config: ShadingConfig = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)  # geometry names, then material and light
    solver: object = eqx.field(static=True)  # a `difflight.fitting.Solver`
    max_steps: int = eqx.field(static=True)
    size: tuple[int, int] = eqx.field(static=True)
    clip_range: tuple[float, float] = eqx.field(static=True)  # near, far
    vertices: jax.Array
    normals: jax.Array
    faces: jax.Array
    adj: jax.Array
    wf: jax.Array
    start: dict  # translate, rotation (3, 3), scale, eye, target, up, fovy: the scene's
    base: dict  # the material and light, as `difflight.params_of`
    background: jax.Array
    target: jax.Array  # (H, W, 3)
    mask: jax.Array  # (H, W) the colour term's pixels
    silhouette: jax.Array  # (H, W) the target's coverage in [0, 1]
    weights: jax.Array  # (3,) colour, silhouette, smoothness
    blur: jax.Array  # () the Gaussian blur of the residual images, in pixels (0: none)
    laplacian: jax.Array  # (V, V), or (0, 0) without a vertex fit
    nvdiffrast: jax.Array  # () bool: the nvdiffrast-style visibility term (the baseline), not the walk
    edges: bool = eqx.field(static=True, default=True)  # the visibility term (`continuous_image`)


def _geometry(problem: GeometryProblem, theta: dict):
    """The vertex stage at the natural values ``theta``: clip positions, eye-space positions and
    unit normals, the view matrix (the light's), and the vertex offsets (zeros if not fitted)."""
    st = problem.start
    rot = geo.rotation_exp(theta["rotate"]) @ st["rotation"] if "rotate" in theta else st["rotation"]
    model = geo.model_matrix(theta.get("translate", st["translate"]), rot, theta.get("scale", st["scale"]))
    view = geo.look_at(theta.get("camera_eye", st["eye"]), theta.get("camera_target", st["target"]), st["up"])
    w, h = problem.size
    near, far = problem.clip_range
    proj = geo.perspective(theta.get("fovy", st["fovy"]), w / h, near, far)
    offsets = theta.get("vertices", jnp.zeros_like(problem.vertices))
    v = problem.vertices + offsets
    mv = view @ model
    eye = v @ mv[:3, :3].T + mv[:3, 3]
    clip = jnp.concatenate([eye, jnp.ones_like(eye[:, :1])], axis=1) @ proj.T
    if "vertices" in theta:  # the lecture's normals of the moved vertices
        f = problem.faces
        p = v[f]
        fn = jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        n_obj = jnp.zeros_like(v).at[f.reshape(-1)].add(jnp.repeat(fn, 3, axis=0))
    else:
        n_obj = problem.normals
    nrm = normalize(n_obj @ jnp.linalg.inv(mv[:3, :3]))  # (M^-T n) as rows
    return clip, eye, nrm, view, offsets


def images(problem: GeometryProblem, theta: dict, ids=None):
    """The continuous image at the natural values ``theta``: (colour (H, W, 3), alpha (H, W)).
    ids: the visible triangles (`visible_triangles`), where already found."""
    clip, eye, nrm, view, _ = _geometry(problem, theta)
    w, h = problem.size
    ids = visible_triangles(clip, problem.faces, w, h) if ids is None else ids
    params = {**problem.base, **{n: v for n, v in theta.items() if n not in GEOMETRY_NAMES}}
    return continuous_image(
        problem.config,
        problem.faces,
        problem.adj,
        problem.wf,
        ids,
        clip,
        eye,
        nrm,
        view,
        params,
        problem.background,
        problem.edges,
        problem.nvdiffrast,
    )


def term_of(problem: GeometryProblem) -> str:
    """The problem's visibility term, one of `ANTIALIAS`."""
    return "nvdiffrast" if bool(problem.nvdiffrast) else "walk"


def refinement_terms(problem: GeometryProblem) -> list[str]:
    """The exact refinement's Jacobians in the order it tries them: the problem's own visibility
    term, then `FALLBACK`'s others (`exact_lm`; `LAST_FALLBACK` comes at its last level)."""
    own = term_of(problem)
    return [own] + [t for t in FALLBACK if t != own]


def at_level(problem: GeometryProblem, sigma: float, term: str | None = None) -> GeometryProblem:
    """``problem`` with the residual blur ``sigma`` and the visibility term ``term`` (one of
    `ANTIALIAS`; None: its own), both arrays: every level and term runs one compiled program."""
    out = dataclasses.replace(problem, blur=jnp.float32(sigma))
    return out if term is None else dataclasses.replace(out, nvdiffrast=jnp.asarray(term == "nvdiffrast"))


ANTIALIAS = ("walk", "nvdiffrast")  # the visibility terms `setup` takes
BLUR_RADIUS = 8  # taps each side of the residual's Gaussian blur
BLURS = (4.0, 2.0)  # the continuous solve's levels: a wide basin first, then a sharper one
EXACT_BLURS = (4.0, 2.0, 1.0)  # then `refine_exact`'s, on the GL-exact image
# `refine_exact`'s other Jacobians, in order, where the fit's own finds no descent: the
# nvdiffrast-style term's, then central differences of the exact residual itself
FALLBACK = ("nvdiffrast", "differences")
LAST_FALLBACK = ("fine differences",)  # then at the last level only, for its last hundredths of a degree
FD_STEP = 2e-3  # the differences' step in natural units (a few tenths of a pixel of motion at 128x128)
FD_STEPS = {"differences": FD_STEP, "fine differences": FD_STEP / 4}


def gaussian_blur(img, sigma):
    """``img`` (H, W, C) convolved with a normalized Gaussian of ``sigma`` pixels (0: unchanged),
    separably, zero outside the image. One compiled program for every sigma."""
    x = jnp.arange(-BLUR_RADIUS, BLUR_RADIUS + 1, dtype=jnp.float32)
    s = jnp.maximum(sigma, 1e-3)
    k = jnp.exp(-0.5 * (x / s) ** 2)
    k = k / jnp.sum(k)
    r = BLUR_RADIUS
    for axis in (0, 1):
        pad = [(0, 0)] * img.ndim
        pad[axis] = (r, r)
        p = jnp.pad(img, pad)
        n = img.shape[axis]
        img = sum(k[i] * jax.lax.slice_in_dim(p, i, i + n, axis=axis) for i in range(2 * r + 1))
    return img


def image_residuals(problem: GeometryProblem, rgb, alpha):
    """The colour and silhouette residuals of the images ``rgb`` (H, W, 3) and ``alpha`` (H, W)
    against the problem's targets, blurred by ``problem.blur``, weighted, one vector."""
    wc, ws = jnp.sqrt(problem.weights[0]), jnp.sqrt(problem.weights[1])
    colour = (rgb - problem.target) * problem.mask[..., None]
    diff = jnp.concatenate([colour, (alpha - problem.silhouette)[..., None]], -1)
    diff = gaussian_blur(diff, problem.blur)
    return jnp.concatenate([(wc * diff[..., :3]).reshape(-1), (ws * diff[..., 3]).reshape(-1)])


def residuals(problem: GeometryProblem, theta: dict, ids=None):
    """Colour, silhouette and smoothness residuals of the continuous image, one vector; the
    images blurred by ``problem.blur`` (a wide basin for the first levels of the solve). ids: as
    `images`."""
    r = image_residuals(problem, *images(problem, theta, ids))
    if "vertices" not in theta:
        return r
    return jnp.concatenate([r, (jnp.sqrt(problem.weights[2]) * (problem.laplacian @ theta["vertices"])).reshape(-1)])


_exact_residuals = eqx.filter_jit(image_residuals)


def exact_residuals(problem: GeometryProblem, scene: Scene, rotation0, natural: dict):
    """`image_residuals` of the GL-exact image (`difflight.render_unorm8`, and its coverage where
    the silhouette counts) of ``scene`` at the natural values ``natural``: float64 (n,), or None
    where they leave the scene's domain (a scale or fovy out of range)."""
    if ("scale" in natural and not float(natural["scale"]) > 0) or (
        "fovy" in natural and not 0 < float(natural["fovy"]) < _FOVY_MAX
    ):
        return None
    fitted = fitted_scene(scene, _reported(scene, rotation0, natural))
    rgb = render_unorm8(fitted, any_pose=True).astype(np.float32) / 255.0  # one program for every step's pose
    counted = float(problem.weights[1]) > 0
    alpha = coverage(fitted).astype(np.float32) if counted else np.zeros(rgb.shape[:2], np.float32)
    return np.asarray(_exact_residuals(problem, jnp.asarray(rgb), jnp.asarray(alpha)), np.float64)


# geometry solved as it is: positions, offsets and the tangent rotation vector
_FREE = ("translate", "rotate", "camera_eye", "camera_target", "vertices")


def _natural(name: str, u):
    if name in _FREE:
        return u
    if name == "scale":
        return jnp.exp(u)
    if name == "fovy":
        return _FOVY_MAX * jax.nn.sigmoid(u)
    return from_unconstrained(name, u)


def _unconstrained(name: str, x):
    if name in _FREE:
        return x
    if name == "scale":
        return jnp.log(x)
    if name == "fovy":
        r = x / _FOVY_MAX
        return jnp.log(r) - jnp.log1p(-r)
    return to_unconstrained(name, x)


def _natural_all(names, u):
    return {n: _natural(n, u[n]) for n in names}


def _pinned(problem: GeometryProblem, u: dict):
    """The continuous solve's residuals at the unconstrained values ``u``: `residuals` at their
    natural values, then ``|u|^2 - 1`` for each direction, which keeps its length."""
    r = residuals(problem, _natural_all(problem.names, u))
    pins = [(jnp.sum(u[n] * u[n]) - 1.0)[None] for n in problem.names if BOUNDS.get(n) == "direction"]
    return jnp.concatenate([r, *pins]) if pins else r


@eqx.filter_jit
def _solve(problem: GeometryProblem, u0: dict):
    """One solve by the problem's optimistix solver: the natural values, optimistix's result and
    the steps."""
    sol = optx.least_squares(
        lambda u, _: _pinned(problem, u), problem.solver.optx, u0, max_steps=problem.max_steps, throw=False
    )
    return _natural_all(problem.names, sol.value), sol.result, sol.stats["num_steps"]


_trial_residuals = eqx.filter_jit(residuals)  # a trial step's residuals, without their Jacobian


def _dnatural(name: str, u, nat) -> np.ndarray:
    """(size, size) float64: how the natural value ``nat`` of ``name`` moves with its solved
    value ``u`` (`_natural`'s derivative), to carry a Jacobian in natural values to ``u``."""
    u, x = np.asarray(u, np.float64).reshape(-1), np.asarray(nat, np.float64).reshape(-1)
    kind = "free" if name in _FREE else "positive" if name == "scale" else "fovy" if name == "fovy" else BOUNDS[name]
    if kind == "positive":
        return np.diag(x)
    if kind == "fovy":
        return np.diag(x * (1.0 - x / _FOVY_MAX))
    if kind == "unit":
        return np.diag(x * (1.0 - x))
    if kind == "direction" and u @ u > 0:
        return (np.eye(len(x)) - np.outer(x, x)) / math.sqrt(u @ u)
    return np.eye(len(x))


def solve_continuous(problem: GeometryProblem, u0: dict, blurs, on_step=None):
    """The continuous levels of one image by `host_lm`: each step one Jacobian, by the program
    `refine_exact` and the standard errors use (`_jacobian`), each trial one residual
    (`_trial_residuals`). on_step(level, natural): called after each step taken, with level
    ("continuous", blur). Returns (natural values, steps, whether the steps ran out)."""

    return host_lm(
        lambda sigma, nat: _trial_residuals(at_level(problem, sigma), nat),
        lambda sigma, term, nat: _jacobian(at_level(problem, sigma, term), nat)[1],
        u0,
        lambda n: n,
        blurs,
        problem,
        on_step,
    )


def host_lm(residual_of, jacobian_of, u0: dict, name_of, blurs, problem: GeometryProblem, on_step=None):
    """The continuous levels by Levenberg-Marquardt on the host (`exact_lm`) over the
    unconstrained values ``u0`` (a dict; ``name_of(key)``: the parameter a key holds), for the
    solver's tolerances (optimistix's Cauchy test of the step and the residuals' change).
    residual_of(sigma, natural): the residuals at the natural values; jacobian_of(sigma, term,
    natural): their Jacobian, {key: (n, size)}; each direction's ``|u|^2 - 1`` is appended to
    both, to keep its length. Returns (natural values, steps, whether the steps ran out)."""
    keys = list(u0)
    dirs = [k for k in keys if BOUNDS.get(name_of(k)) == "direction"]
    rtol, atol = float(problem.solver.optx.rtol), float(problem.solver.optx.atol)

    def natural_of(u):
        return {k: _natural(name_of(k), u[k]) for k in keys}

    def pins(u):
        return np.array([float(np.sum(np.square(np.asarray(u[k], np.float64)))) - 1.0 for k in dirs])

    def residuals_at(sigma, u):
        r = np.concatenate([np.asarray(residual_of(sigma, natural_of(u)), np.float64), pins(u)])
        return r if np.isfinite(r).all() else None

    def jacobian_at(sigma, term, u):
        nat = natural_of(u)
        jac = jacobian_of(sigma, term, nat)
        out = {}
        for k in keys:
            j = np.asarray(jac[k], np.float64) @ _dnatural(name_of(k), u[k], nat[k])
            rows = np.zeros((len(dirs), j.shape[1]))
            if k in dirs:
                rows[dirs.index(k)] = 2.0 * np.asarray(u[k], np.float64).reshape(-1)
            out[k] = np.concatenate([j, rows])
        return out

    def done(u, v, r, rv):
        dy = max(float(np.max(np.abs(np.asarray(v[k], np.float64) - np.asarray(u[k], np.float64))
                            / (atol + rtol * np.abs(np.asarray(v[k], np.float64))))) for k in keys)  # fmt: skip
        return dy < 1 and float(np.max(np.abs(rv - r) / (atol + rtol * np.abs(r)))) < 1

    report = None if on_step is None else lambda sigma, u: on_step(("continuous", sigma), natural_of(u))
    terms, max_steps = [term_of(problem)], problem.max_steps
    u, steps = exact_lm(residuals_at, jacobian_at, u0, keys, terms, blurs, max_steps, report, done)
    return natural_of(u), steps, steps >= max_steps


def host_solves(problem: GeometryProblem) -> bool:
    """Whether the continuous levels run on the host (`solve_continuous`): for Levenberg-
    Marquardt, the default, except in a vertex fit (normal equations 3 V wide), which stays
    with optimistix's, as other solvers do."""
    return isinstance(problem.solver.optx, optx.LevenbergMarquardt) and "vertices" not in problem.names


def views_residuals(problems, thetas):
    """Several images' stacked residuals (`fit_views`), each at its own natural values."""
    clips = [_geometry(p, t)[0] for p, t in zip(problems, thetas)]
    ids = visible_triangles_views(clips, [p.faces for p in problems], [p.size for p in problems])
    return jnp.concatenate([residuals(p, t, i) for p, t, i in zip(problems, thetas, ids)])


def _trials_of_views(problems, thetas) -> np.ndarray:
    """A trial step's residuals of several images, without their Jacobian: each image's by the
    one-image program (`_trial_residuals`), one after another, so that images of one shape share
    it."""
    return np.concatenate([np.asarray(_trial_residuals(p, t), np.float64) for p, t in zip(problems, thetas)])


@eqx.filter_jit
def _solve_views(problems: tuple, u0: dict):
    """One solve of several images (`fit_views`): ``u0`` is {"shared": {...}, "own": ({...}, ...)},
    each view's residuals those of its own problem at the shared values and its own."""

    def fn(u, _):
        thetas = [_natural_all(p.names, {**u["shared"], **own}) for p, own in zip(problems, u["own"])]
        parts = [views_residuals(problems, thetas)]
        for part in (u["shared"], *u["own"]):
            parts += [(jnp.sum(part[n] * part[n]) - 1.0)[None] for n in part if BOUNDS.get(n) == "direction"]
        return jnp.concatenate(parts)

    head = problems[0]
    sol = optx.least_squares(fn, head.solver.optx, u0, max_steps=head.max_steps, throw=False)
    natural = {
        "shared": _natural_all(tuple(u0["shared"]), sol.value["shared"]),
        "own": tuple(_natural_all(tuple(o), v) for o, v in zip(u0["own"], sol.value["own"])),
    }
    return natural, sol.result, sol.stats["num_steps"]


@eqx.filter_jit
def _jacobian(problem: GeometryProblem, theta: dict):
    """The residuals and their Jacobian in the natural values (a dict of (n, size))."""

    def both(t):
        r = residuals(problem, t)
        return r, r

    jac, r = jax.jacfwd(both, has_aux=True)(theta)  # the residuals from the same primal pass
    return r, {n: jac[n].reshape(r.shape[0], -1) for n in problem.names}


@eqx.filter_jit
def _jvp(problem: GeometryProblem, theta: dict, direction: dict):
    """The residuals at the natural values ``theta`` and their derivative along ``direction``:
    one compiled program for `jacobian_check`'s three points, and for every problem of a shape."""
    return jax.jvp(lambda t: residuals(problem, t), (theta,), (direction,))


def jacobian_check(problem: GeometryProblem, theta: dict, direction: dict, h: float) -> tuple[float, float]:
    """How well the residuals' change follows their Jacobian along ``direction`` (a dict like
    the natural values ``theta``): ``|J d - (r(theta + h d) - r(theta - h d)) / 2h| / |J d|``,
    and ``|J d|`` (the relative mismatch is inf where ``J d`` is 0)."""
    step = lambda sign: {n: theta[n] + sign * h * direction[n] for n in theta}  # noqa: E731
    at = lambda sign: np.asarray(_jvp(problem, step(sign), direction)[0], np.float64)  # noqa: E731
    fd = (at(1.0) - at(-1.0)) / (2 * h)
    jd = np.asarray(_jvp(problem, theta, direction)[1], np.float64)
    norm = float(np.linalg.norm(jd))
    return (float(np.linalg.norm(jd - fd)) / norm if norm > 0 else math.inf), norm


def refine_exact(problem: GeometryProblem, scene: Scene, rotation0, natural: dict, blurs, max_steps: int, on_step=None):
    """Levenberg-Marquardt on the GL-exact image's residuals (`exact_residuals`) with the
    continuous image's Jacobian, over the geometry names other than vertices, at each residual
    blur of ``blurs`` (`exact_lm`). At the pose that drew a GL target the residual is zero, so
    the continuous image's own errors do not move the optimum. on_step(level, natural): called
    after each step taken, with level ("exact", blur). Returns (natural, steps: the Jacobians
    computed)."""
    free = [n for n in problem.names if n in GEOMETRY_NAMES and n != "vertices"]

    def residual_of(sigma, nat):
        return exact_residuals(at_level(problem, sigma), scene, rotation0, nat)

    def jacobian_of(sigma, term, nat):
        if term in FD_STEPS:
            return differences(lambda x: residual_of(sigma, x), nat, free, FD_STEPS[term])
        return _jacobian(at_level(problem, sigma, term), nat)[1]

    terms = refinement_terms(problem)
    report = None if on_step is None else lambda sigma, nat: on_step(("exact", sigma), nat)
    return exact_lm(residual_of, jacobian_of, natural, free, terms, blurs, max_steps, report, last=LAST_FALLBACK)


def differences(residual_of, natural: dict, free, h: float) -> dict:
    """{key: (n, size)} central differences of ``residual_of(natural)`` (float64 (n,), or None
    outside the domain) in each entry of ``free``, by ``h`` times max(1, |value|): the Jacobian
    of a residual that is piecewise constant below that scale, such as the GL-exact image's
    (one-sided where one side leaves the domain, zero where both do)."""
    r0 = residual_of(natural)
    out = {}
    for n in free:
        x = np.asarray(natural[n], np.float32)
        cols = []
        for i in range(x.size):
            step = np.float32(h * max(1.0, abs(float(x.flat[i]))))
            hi, lo = (residual_of({**natural, n: jnp.asarray(_moved(x, i, sign * step))}) for sign in (1.0, -1.0))
            if hi is not None and lo is not None:
                cols.append((hi - lo) / (2.0 * float(step)))
            elif hi is not None or lo is not None:  # one-sided from the value itself
                cols.append((hi - r0) / float(step) if hi is not None else (r0 - lo) / float(step))
            else:
                cols.append(np.zeros_like(r0))
        out[n] = np.stack(cols, 1)
    return out


def _moved(x: np.ndarray, i: int, by) -> np.ndarray:
    """A copy of ``x`` with its flat entry ``i`` moved by ``by``."""
    y = x.copy()
    y.flat[i] += by
    return y


def exact_lm(residual_of, jacobian_of, natural: dict, free, terms, blurs, max_steps: int, on_step=None, done=None,
             last=()):  # fmt: skip
    """Levenberg-Marquardt on the host, over the entries ``free`` of ``natural`` (a dict of
    arrays), at each residual blur of ``blurs``: a step is taken where the residual's loss goes
    down. residual_of(sigma, natural): float64 (n,), or None outside the domain;
    jacobian_of(sigma, term, natural): {key: (n, size)} for each key of ``free``, with the
    visibility term ``term``. Where no damping of a step along the first of ``terms`` lowers the
    loss (or a step changes no residual, so that no shorter one will), the next is tried
    (`FALLBACK`), and kept while it leads down; a level ends when none does, or where
    ``done(natural, new natural, residual, new residual)`` says so after a step (by default:
    where it lowered the loss by at most 1e-7 of it). on_step(sigma, natural):
    called after each step taken. last: more Jacobians for the last level's list of ``terms``
    (`LAST_FALLBACK`). Returns (natural, steps: the Jacobians computed)."""
    natural = {n: jnp.asarray(v) for n, v in natural.items()}
    sizes = np.cumsum([0] + [int(np.size(natural[n])) for n in free])  # each entry's slice of a step
    steps = 0
    for level, sigma in enumerate(blurs):
        r = residual_of(sigma, natural)
        f, lam = float(r @ r), 1e-3
        failed = set()
        term = terms[0]
        level_terms = list(terms) + (list(last) if level == len(blurs) - 1 else [])
        while steps < max_steps and f > 0:  # 0: the target's own pose
            jac = jacobian_of(sigma, term, natural)
            steps += 1
            J = np.concatenate([np.asarray(jac[n], np.float64) for n in free], 1)
            a, g = J.T @ J, J.T @ r
            damp = np.diag(np.maximum(np.diag(a), 1e-12 * max(float(np.max(np.diag(a))), 1e-30)))
            taken = small = False
            while lam <= 1e6 and not taken:
                d = -np.linalg.solve(a + lam * damp, g)
                cand = dict(natural)
                for n, i, j in zip(free, sizes[:-1], sizes[1:]):
                    cand[n] = natural[n] + jnp.asarray(d[i:j].reshape(np.shape(natural[n])), jnp.float32)
                rc = residual_of(sigma, cand)
                fc = float(rc @ rc) if rc is not None else math.inf
                if fc == f:  # the step changed no residual: no shorter one will
                    break
                if fc < f:
                    taken = True
                    small = f - fc <= 1e-7 * f if done is None else done(natural, cand, r, rc)
                    natural, r, f, lam = cand, rc, fc, max(lam / 3.0, 1e-7)
                    failed.clear()
                    if on_step is not None:
                        on_step(sigma, natural)
                else:
                    lam *= 4.0
            if not taken:  # this Jacobian points nowhere down: the other visibility term's, once
                failed.add(term)
                untried = [t for t in level_terms if t not in failed]
                if not untried:
                    break
                term, lam = untried[0], 1e-3
            elif small:
                break
    return natural, steps


def check_vertices_memory(scene: Scene, n_residuals: int) -> None:
    """Refuse a vertex fit whose Jacobian (residuals x 3 V float32, a few copies) would not fit."""
    need = 4 * n_residuals * 3 * len(scene.mesh.vertices) * 4
    have = available_bytes()
    if need > have:
        raise InputError(
            f"fit: vertices of a mesh of {len(scene.mesh.vertices)} vertices at {scene.width}x{scene.height} needs "
            f"about {need / 2**30:.1f} GiB for its Jacobian, more than the {have / 2**30:.1f} GiB available; "
            "expected a smaller mesh or image, or a pose fit"
        )


def silhouette_of(scene: Scene, target_rgba: np.ndarray | None, silhouette) -> np.ndarray | None:
    """The silhouette target (H, W) float32 in [0, 1], top row first: ``silhouette`` (an image or
    PNG path; nonzero or its grey level is coverage), else an RGBA target's alpha, else None."""
    if silhouette is None:
        if target_rgba is not None and target_rgba.ndim == 3 and target_rgba.shape[-1] == 4:
            a = target_rgba[..., 3]
            return (a.astype(np.float32) / (255.0 if a.dtype == np.uint8 else 1.0)).astype(np.float32)
        return None
    s = read_png(silhouette) if isinstance(silhouette, str) else np.asarray(silhouette)
    if s.ndim == 3:
        s = s[..., 3] if s.shape[-1] == 4 else s[..., :3].mean(-1)
    w, h = scene.size
    if s.shape != (h, w):
        raise InputError(f"silhouette: expected an image of {w}x{h} (the scene's size), got shape {s.shape}")
    if s.dtype == np.uint8:
        s = s.astype(np.float32) / 255.0
    elif s.dtype == np.uint16:
        s = s.astype(np.float32) / 65535.0
    s = np.asarray(s, np.float32)
    if not np.all(np.isfinite(s)):
        raise InputError("silhouette: expected finite values, got NaN or infinity")
    return np.clip(s, 0.0, 1.0)


def fitted_scene(scene: Scene, params: dict) -> Scene:
    """``scene`` with every fitted value in place: pose as translate, rotate_deg and scale, the
    camera's eye, target and fovy_deg, the vertices moved, the material and light (`fit`'s
    reported ``params``)."""
    from .mesh import make_mesh
    from .parameters import BY_NAME

    kw: dict = {}
    for key in ("translate", "rotate_deg"):
        if key in params:
            kw[key] = tuple(float(x) for x in params[key])
    if "scale" in params:
        kw["scale"] = float(params["scale"])
    cam = {}
    if "camera_eye" in params:
        cam["eye"] = tuple(float(x) for x in params["camera_eye"])
    if "camera_target" in params:
        cam["target"] = tuple(float(x) for x in params["camera_target"])
    if "fovy_deg" in params:
        cam["fovy_deg"] = float(params["fovy_deg"])
    if cam:
        kw["camera"] = dataclasses.replace(scene.camera, **cam)
    if "vertices" in params:
        m = scene.mesh
        kw["mesh"] = make_mesh(np.asarray(params["vertices"], np.float32), m.faces, name=m.name)
    sections: dict = {}
    for n, v in params.items():
        if n in BY_NAME:
            p = BY_NAME[n]
            val = float(v) if np.ndim(v) == 0 else tuple(float(x) for x in np.asarray(v).reshape(-1))
            sections.setdefault(p.section, {})[p.field] = val
    for s, fields in sections.items():
        kw[s] = dataclasses.replace(getattr(scene, s), **fields)
    return dataclasses.replace(scene, **kw)


def _reported(scene: Scene, rotation0: np.ndarray, natural: dict) -> dict:
    """The fitted values under the scene file's names and units."""
    out = {}
    for n, v in natural.items():
        v = np.asarray(v, np.float64)
        if n == "rotate":
            out["rotate_deg"] = geo.euler_deg(_rotation(v, rotation0)).astype(np.float32)
        elif n == "fovy":
            out["fovy_deg"] = np.float32(math.degrees(float(v)))
        elif n == "vertices":
            out["vertices"] = (np.asarray(scene.mesh.vertices, np.float64) + v).astype(np.float32)
        else:
            out[n] = v.astype(np.float32)
    return out


def _rotation(w: np.ndarray, rotation0: np.ndarray) -> np.ndarray:
    """``exp([w]) R0`` in float64 (numpy)."""
    t = float(np.linalg.norm(w))
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]], np.float64)
    a = math.sin(t) / t if t > 1e-12 else 1.0
    b = (1 - math.cos(t)) / t**2 if t > 1e-12 else 0.5
    return (np.eye(3) + a * k + b * k @ k) @ rotation0


def _standard_errors(names, natural, jac: dict, rss: float, n_obs: int, rotation0) -> dict:
    """Gauss-Newton standard errors ``sqrt(diag(s^2 (J^T J)^-1))`` under the reported names
    (`standard_errors`)."""
    J = np.concatenate([np.asarray(jac[n], np.float64) for n in names], axis=1)
    return dict(standard_errors([(n, natural[n], rotation0) for n in names], J, rss, n_obs))


def standard_errors(entries, J: np.ndarray, rss: float, n_obs: int) -> list[tuple[str, np.ndarray]]:
    """Gauss-Newton standard errors ``sqrt(diag(s^2 (J^T J)^-1))`` of ``entries`` ((name, natural
    value, start rotation) each, the columns of ``J`` in order), as (reported name, error) in
    that order; a direction the residuals do not determine (a symmetry: J^T J singular there)
    gives inf for every value it moves."""
    jtj = J.T @ J
    p = jtj.shape[0]
    s2 = rss / max(n_obs - p, 1)
    evals, evecs = np.linalg.eigh(jtj)
    free = evals <= max(evals.max(), 1e-300) * 1e-9
    inv = np.where(free, 0.0, 1.0 / np.where(free, 1.0, evals))
    cov = s2 * (evecs * inv) @ evecs.T
    var = np.diag(cov).copy()
    undetermined = (np.abs(evecs[:, free]) > 1e-3).any(axis=1) if free.any() else np.zeros(p, bool)
    var[undetermined] = np.inf
    out, k = [], 0
    for n, value, rotation0 in entries:
        size = int(np.prod(np.shape(value))) or 1
        cols = slice(k, k + size)
        se = np.sqrt(np.clip(var[cols], 0, None))
        if n == "rotate":
            # the tangent rotation's covariance mapped to the Euler angles (numerical Jacobian)
            w = np.asarray(value, np.float64)
            e0 = geo.euler_deg(_rotation(w, rotation0))
            d = np.stack(
                [(geo.euler_deg(_rotation(w + 1e-6 * np.eye(3)[i], rotation0)) - e0) / 1e-6 for i in range(3)], 1
            )
            c = cov[cols, cols]
            if undetermined[cols].any():
                out.append(("rotate_deg", np.full(3, np.inf, np.float32)))
            else:
                out.append(("rotate_deg", np.sqrt(np.clip(np.diag(d @ c @ d.T), 0, None)).astype(np.float32)))
        elif n == "fovy":
            out.append(("fovy_deg", np.float32(math.degrees(float(se[0])))))
        else:
            out.append((n, se.reshape(np.shape(value)).astype(np.float32)))
        k += size
    return out


class Setup(NamedTuple):
    """What a geometry fit solves (`setup`): the problem, the natural initial values, the
    colour target and mask as arrays, the start's rotation, the material and light names,
    and the silhouette term's weight (0 without a silhouette)."""

    problem: GeometryProblem
    init: dict
    target: np.ndarray
    colour_mask: np.ndarray
    rotation0: np.ndarray
    material_names: tuple
    silhouette_weight: float


def setup(
    scene: Scene,
    target,
    names,
    solver,
    mask=None,
    silhouette=None,
    silhouette_weight: float = 1.0,
    smoothness: float = 1.0,
    max_steps: int = 256,
    antialias: str = "walk",
) -> Setup:
    """The checked `Setup` of a geometry fit (`fit_geometry`'s arguments); raises `InputError`.
    antialias: the visibility term, ``"walk"`` (`difflight.continuous`), or ``"nvdiffrast"``,
    the baseline of nvdiffrast's ``antialias`` that `experiments.pose` measures it against."""
    if antialias not in ANTIALIAS:
        raise InputError(f"antialias: expected one of {', '.join(ANTIALIAS)}, got {antialias!r}")
    from .parameters import check_fit_names
    from .target import target_and_mask

    names = expand(names)
    geo_names = tuple(n for n in names if n in GEOMETRY_NAMES)
    mat_names = tuple(n for n in names if n not in GEOMETRY_NAMES)
    if mat_names:
        check_fit_names(scene, mat_names)
    w, h = scene.size
    raw = None
    if target is not None:
        raw = read_png(target) if isinstance(target, str) else np.asarray(target)  # read once
        tf, _ = target_and_mask(scene, raw, None)
        if mask is not None:
            mk = np.asarray(mask)
            if mk.shape != (h, w):
                raise InputError(f"mask: expected shape ({h}, {w}), got {mk.shape}")
            colour_mask = mk.astype(np.float32)
        else:
            colour_mask = np.ones((h, w), np.float32)  # the background is part of the fit
    else:
        tf, colour_mask = np.zeros((h, w, 3), np.float32), np.zeros((h, w), np.float32)
    sil = silhouette_of(scene, raw, silhouette)
    if sil is None and target is None:
        raise InputError("target: expected a colour target or a silhouette, got neither")
    if sil is not None and not (sil > 0).any():
        raise InputError("silhouette: expected a mask that covers some pixel, got an empty one")
    if sil is None:
        sil = np.zeros((h, w), np.float32)
        silhouette_weight = 0.0
    n_res = h * w * 4
    if "vertices" in geo_names:
        check_vertices_memory(scene, n_res)
    c = scene.camera
    rotation0 = geo.euler_matrix(scene.rotate_deg)
    start = {
        "translate": np.asarray(scene.translate, np.float32),
        "rotation": rotation0.astype(np.float32),
        "scale": np.float32(scene.scale),
        "eye": np.asarray(c.eye, np.float32),
        "target": np.asarray(c.target, np.float32),
        "up": np.asarray(c.up, np.float32),
        "fovy": np.float32(math.radians(c.fovy_deg)),
    }
    init_natural = {
        "translate": start["translate"],
        "rotate": np.zeros(3, np.float32),
        "scale": start["scale"],
        "camera_eye": start["eye"],
        "camera_target": start["target"],
        "fovy": start["fovy"],
        "vertices": np.zeros((len(scene.mesh.vertices), 3), np.float32),
    }
    base = params_for(scene, mat_names)
    adj, wf = adjacency(scene.mesh.vertices, scene.mesh.faces)
    lap = (
        geo.laplacian(scene.mesh.faces, len(scene.mesh.vertices))
        if "vertices" in geo_names
        else np.zeros((0, 0), np.float32)
    )
    m = scene.mesh.device
    problem = GeometryProblem(
        scene.shading,
        geo_names + mat_names,
        solver,
        max_steps,
        (w, h),
        (float(c.near), float(c.far)),
        m["vertices"],
        m["normals"],
        m["faces"],
        jnp.asarray(adj),
        jnp.asarray(wf),
        jax.device_put(start),
        base,
        jnp.asarray(scene.background, jnp.float32),
        jnp.asarray(tf),
        jnp.asarray(colour_mask),
        jnp.asarray(sil),
        weights=jnp.asarray([1.0, silhouette_weight, smoothness], jnp.float32),
        blur=jnp.float32(0.0),
        laplacian=jnp.asarray(lap),
        nvdiffrast=jnp.asarray(antialias == "nvdiffrast"),
    )
    init = {n: init_natural[n] for n in geo_names}
    init.update({n: np.asarray(base[n], np.float32) for n in mat_names})
    return Setup(problem, init, tf, colour_mask, rotation0, mat_names, silhouette_weight)


def fit_geometry(scene: Scene, target, names, solver, *, blurs=BLURS, exact_blurs=EXACT_BLURS, on_step=None, **options):
    """`difflight.fit` for a fit that moves geometry (`moves_geometry`); its arguments as there
    (``options``: `setup`'s mask, silhouette, silhouette_weight, smoothness, max_steps and
    antialias).

    target: the colour target, or None for a fit from the silhouette alone. silhouette: the
    coverage to fit ((H, W) image or PNG path); None: an RGBA target's alpha, if any.
    silhouette_weight: the silhouette term's weight against the colour's. Material and light
    names are fitted with the geometry, then once more at the fitted geometry on the GL-exact
    shading (`difflight.fitting.fit`). ``loss`` is the mean squared error of ``image``, the
    render of the fitted scene, over the fitted pixels (of the continuous silhouette residual
    for a fit from a silhouette alone). smoothness: the weight
    of the Laplacian term of a vertex fit. blurs: the continuous solve's levels, the residual's
    Gaussian blur in pixels at each (`BLURS`); exact_blurs: `refine_exact`'s levels after it
    (`EXACT_BLURS`; not for a vertex fit; () leaves it out); on_step(level, natural): called
    after each step of `solve_continuous` and `refine_exact`, with their levels.
    """
    from .fitting import FitResult
    from .fitting import fit as material_fit
    from .pipeline import render

    t0 = time.perf_counter()
    problem, init, tf, colour_mask, rotation0, mat_names, silhouette_weight = setup(
        scene, target, names, solver, **options
    )
    max_steps = problem.max_steps
    w, h = scene.size
    u0 = {n: _unconstrained(n, jnp.asarray(v)) for n, v in init.items()}
    steps, result = 0, optx.RESULTS.successful
    if host_solves(problem):
        natural, steps, ran_out = solve_continuous(problem, u0, blurs, on_step)
        result = optx.RESULTS.nonlinear_max_steps_reached if ran_out else result
    else:
        for sigma in blurs:  # one compiled solve for every level
            problem = dataclasses.replace(problem, blur=jnp.float32(sigma))
            natural, result, level_steps = _solve(problem, u0)
            u0 = {n: _unconstrained(n, v) for n, v in natural.items()}
            steps += int(level_steps)
    if exact_blurs and "vertices" not in problem.names:
        natural, exact_steps = refine_exact(problem, scene, rotation0, natural, exact_blurs, max_steps, on_step)
        steps += exact_steps
    natural = {n: np.asarray(v) for n, v in natural.items()}
    # the standard errors: the continuous image's Jacobian, the exact image's residuals, unblurred
    problem = dataclasses.replace(problem, blur=jnp.float32(0.0))
    r, jac = _jacobian(problem, {n: jnp.asarray(v) for n, v in natural.items()})
    exact = exact_residuals(problem, scene, rotation0, natural) if "vertices" not in problem.names else None
    r = np.asarray(r, np.float64) if exact is None else exact
    rss = float(r @ r)
    n_obs = int(colour_mask.sum()) * 3 + (h * w if silhouette_weight > 0 else 0)
    stderr = _standard_errors(problem.names, natural, jac, rss, n_obs, rotation0)
    params = _reported(scene, rotation0, natural)
    initial = _reported(scene, rotation0, init)
    fitted = fitted_scene(scene, params)
    success = bool(result == optx.RESULTS.successful)
    message = "" if success else str(optx.RESULTS[result])
    if mat_names and target is not None:
        # the material and light once more, at the fitted geometry, on the GL-exact shading
        # (`difflight.fitting`): the continuous image's colours are the render's only inside
        # the outline, and its optimum's pose error would bias them
        polish = material_fit(fitted, tf, fit=mat_names, solver=solver.optx, mask=colour_mask > 0, max_steps=max_steps)
        params.update(polish.params)
        stderr.update(polish.stderr)
        steps += polish.steps
        fitted = polish.scene
        success, message = success and polish.success, message or polish.message
    image = render(fitted)
    m3 = colour_mask[..., None] > 0
    loss = float(np.sum(((image - tf) * m3) ** 2) / max(int(m3.sum()) * 3, 1)) if target is not None else rss / n_obs
    return FitResult(
        params=params,
        initial=initial,
        stderr=stderr,
        loss=loss,
        steps=steps,
        success=success,
        message=message,
        seconds=time.perf_counter() - t0,
        image=image,
        scene=fitted,
    )


def _views_jacobian(problems, natural_of, keys, term=None):
    """The Jacobian of several images' stacked residuals in the entries ``keys`` ((None, name):
    shared, (i, name): image i's own), each a (rows, size) float64 array, zero in the rows of the
    images an entry does not move; and the residuals' counts per image."""
    jacs = []
    for i, p in enumerate(problems):
        r, jac = _jacobian(at_level(p, p.blur, term), natural_of(i))
        jacs.append((int(r.shape[0]), jac))
    out = {}
    for slot, n in keys:
        blocks = [
            np.asarray(jac[n], np.float64)
            if slot is None or slot == i
            else np.zeros((rows, int(np.size(natural_of(slot)[n]))), np.float64)
            for i, (rows, jac) in enumerate(jacs)
        ]
        out[(slot, n)] = np.concatenate(blocks, 0)
    return out


def fit_views(scenes, targets, shared, own, solver, *, masks=None, holds=None, max_steps: int = 256,
              blurs=BLURS, exact_blurs=EXACT_BLURS):  # fmt: skip
    """`difflight.fit` of several images for a fit that moves geometry: the ``shared`` names
    (pose, material, ...) take one value for all images, the ``own`` ones (their cameras and
    lights, or a pose per image) one per image, less those of ``holds`` (per image). The
    continuous solve and the GL-exact refinement of `fit_geometry` run on the images' stacked
    residuals; then the material and light once more at the fitted geometry (`difflight.fit`'s
    joint fit). A shared geometry value must start equal in every image (one object seen by
    several cameras). Returns a `FitResult` with ``views``; raises `InputError`."""
    from .fitting import FitResult, ViewResult
    from .fitting import fit as material_fit
    from .pipeline import render

    t0 = time.perf_counter()
    n_img = len(scenes)
    if "vertices" in shared + own:
        raise InputError(f"fit: vertices: expected a fit of one image, got a joint fit of {n_img}")
    holds = [tuple(h) for h in (holds or [()] * n_img)]
    masks = masks or [None] * n_img
    owns = [tuple(n for n in own if n not in h) for h in holds]
    setups = [
        setup(sc, t, shared + o, solver, mask=m, max_steps=max_steps)
        for sc, t, m, o in zip(scenes, targets, masks, owns)
    ]
    for n in (n for n in shared if n in GEOMETRY_NAMES):
        starts = [su.rotation0 if n == "rotate" else su.init[n] for su in setups]
        differ = [i + 1 for i, v in enumerate(starts) if not np.allclose(v, starts[0], rtol=0, atol=1e-6)]
        if differ:
            raise InputError(
                f"shared: {n} starts at another value in image {differ[0]} than in image 1; expected one start for "
                f"a shared {n} (one object seen by several cameras), or {n} per image"
            )
    problems = tuple(su.problem for su in setups)
    u0 = {
        "shared": {n: _unconstrained(n, jnp.asarray(setups[0].init[n])) for n in shared},
        "own": tuple({n: _unconstrained(n, jnp.asarray(su.init[n])) for n in o} for su, o in zip(setups, owns)),
    }

    def view_natural(nat, i):
        return {**{n: nat[(None, n)] for n in shared}, **{n: nat[(i, n)] for n in owns[i]}}

    def blurred(sigma, term=None):
        return tuple(at_level(p, sigma, term) for p in problems)

    steps, result = 0, optx.RESULTS.successful
    if host_solves(problems[0]):  # on flat keys (None, name): shared, (i, name): image i's own
        u_flat = {(None, n): v for n, v in u0["shared"].items()}
        for i, o in enumerate(u0["own"]):
            u_flat.update({(i, n): v for n, v in o.items()})
        flat, steps, ran_out = host_lm(
            lambda sigma, nat: _trials_of_views(blurred(sigma), tuple(view_natural(nat, i) for i in range(n_img))),
            lambda sigma, term, nat: _views_jacobian(blurred(sigma), lambda i: view_natural(nat, i), list(nat), term),
            u_flat,
            lambda k: k[1],
            blurs,
            problems[0],
        )
        result = optx.RESULTS.nonlinear_max_steps_reached if ran_out else result
    else:
        for sigma in blurs:  # one compiled solve for every level
            natural, result, level_steps = _solve_views(blurred(sigma), u0)
            u0 = {
                "shared": {n: _unconstrained(n, v) for n, v in natural["shared"].items()},
                "own": tuple({n: _unconstrained(n, v) for n, v in o.items()} for o in natural["own"]),
            }
            steps += int(level_steps)
        flat = {(None, n): v for n, v in natural["shared"].items()}
        for i, o in enumerate(natural["own"]):
            flat.update({(i, n): v for n, v in o.items()})

    def exact(ps, nat):
        parts = [exact_residuals(p, sc, su.rotation0, view_natural(nat, i))
                 for i, (p, sc, su) in enumerate(zip(ps, scenes, setups))]  # fmt: skip
        return None if any(x is None for x in parts) else np.concatenate(parts)

    free = [k for k in flat if k[1] in GEOMETRY_NAMES]

    def exact_jacobian(sigma, term, nat):
        if term in FD_STEPS:
            return differences(lambda x: exact(blurred(sigma), x), nat, free, FD_STEPS[term])
        return _views_jacobian(blurred(sigma), lambda i: view_natural(nat, i), free, term)

    if exact_blurs:
        terms = refinement_terms(problems[0])
        flat, exact_steps = exact_lm(
            lambda sigma, nat: exact(blurred(sigma), nat),
            exact_jacobian,
            flat,
            free,
            terms,
            exact_blurs,
            max_steps,
            last=LAST_FALLBACK,
        )
        steps += exact_steps
    flat = {k: np.asarray(v) for k, v in flat.items()}
    # the standard errors: the continuous image's Jacobian, the exact image's residuals, unblurred
    sharp = blurred(0.0)
    keys = list(flat)
    jac = _views_jacobian(sharp, lambda i: view_natural(flat, i), keys)
    r = exact(sharp, flat)
    rss = float(r @ r)
    n_obs = sum(int(su.colour_mask.sum()) * 3 + (int(su.colour_mask.size) if su.silhouette_weight > 0 else 0)
                for su in setups)  # fmt: skip
    rot = {None: setups[0].rotation0, **{i: su.rotation0 for i, su in enumerate(setups)}}
    J = np.concatenate([jac[k] for k in keys], 1)
    errors = standard_errors([(k[1], flat[k], rot[k[0]]) for k in keys], J, rss, n_obs)
    stderr = [{} for _ in range(n_img + 1)]  # shared, then each image's
    for (slot, _), (name, se) in zip(keys, errors):
        stderr[0 if slot is None else slot + 1][name] = se
    params = _reported(scenes[0], setups[0].rotation0, {k[1]: v for k, v in flat.items() if k[0] is None})
    own_params = [_reported(sc, su.rotation0, {k[1]: v for k, v in flat.items() if k[0] == i})
                  for i, (sc, su) in enumerate(zip(scenes, setups))]  # fmt: skip
    initial = _reported(scenes[0], setups[0].rotation0, {n: setups[0].init[n] for n in shared})
    own_initial = [_reported(sc, su.rotation0, {n: su.init[n] for n in o})
                   for sc, su, o in zip(scenes, setups, owns)]  # fmt: skip
    fitted = [fitted_scene(sc, {**params, **o}) for sc, o in zip(scenes, own_params)]
    success = bool(result == optx.RESULTS.successful)
    message = "" if success else str(optx.RESULTS[result])
    mat_shared = tuple(n for n in shared if n not in GEOMETRY_NAMES)
    mat_per = tuple(n for n in own if n not in GEOMETRY_NAMES)  # held ones included: `hold` keeps them
    mat_own = [tuple(n for n in o if n not in GEOMETRY_NAMES) for o in owns]
    tfs = [su.target for su in setups]
    colour_masks = [su.colour_mask > 0 for su in setups]
    polished = []
    if mat_shared:  # the material and light once more on the GL-exact shading, as `fit_geometry` does
        polish = material_fit(fitted, tfs, fit=mat_shared + mat_per,
                              solver=solver.optx, mask=colour_masks, max_steps=max_steps, shared=mat_shared,
                              per_image=mat_per,
                              hold=[[n for n in h if n not in GEOMETRY_NAMES] for h in holds])  # fmt: skip
        params.update(polish.params)
        stderr[0].update(polish.stderr)
        polished = [(v.params, v.stderr, v.scene) for v in polish.views]
        steps += polish.steps
        success, message = success and polish.success, message or polish.message
    else:
        for sc, tf, m, names in zip(fitted, tfs, colour_masks, mat_own):
            if not names:
                polished.append(({}, {}, sc))
                continue
            one = material_fit(sc, tf, fit=list(names), solver=solver.optx, mask=m, max_steps=max_steps)
            polished.append((one.params, one.stderr, one.scene))
            steps += one.steps
            success, message = success and one.success, message or one.message
    views = []
    for i, ((p_own, se_own, sc), tf, m) in enumerate(zip(polished, tfs, colour_masks)):
        own_params[i].update(p_own)
        stderr[i + 1].update(se_own)
        image = render(sc)
        m3 = m[..., None]
        loss = float(np.sum(((image - tf) * m3) ** 2) / max(int(m3.sum()) * 3, 1))
        views.append(ViewResult(own_params[i], own_initial[i], stderr[i + 1], loss, 0, image, sc))
    return FitResult(
        params=params,
        initial=initial,
        stderr=stderr[0],
        loss=sum(v.loss * int(m.sum()) for v, m in zip(views, colour_masks))
        / max(sum(int(m.sum()) for m in colour_masks), 1),
        steps=steps,
        success=success,
        message=message,
        seconds=time.perf_counter() - t0,
        image=views[0].image,
        scene=views[0].scene,
        views=views,
    )


__all__ = [
    "GEOMETRY",
    "GEOMETRY_NAMES",
    "GROUPS",
    "Setup",
    "expand",
    "fit_geometry",
    "fit_views",
    "fitted_scene",
    "moves_geometry",
    "setup",
]
