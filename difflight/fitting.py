"""Fitting: recover material and light parameters from an image, with optimistix.

Geometry and camera are fixed in a fit, so the scene is rasterized once (`render.fixed_of`),
outside the solve; each solver step only re-shades. The whole solve is one compiled function,
cached by shape, so a second fit of the same shapes does not compile again.

Bounds are kept by reparametrization: colours, ambient, k and toon levels through a sigmoid
(in (0, 1)), shininess through exp (> 0), a light direction as a unit vector (``u / |u|``, with
a residual ``|u|^2 - 1`` that pins the free scale), a light position free.

Standard errors come from the Gauss-Newton covariance at the solution,
``s^2 (J^T J)^+`` with ``J`` the Jacobian of the residuals in the natural parameters and
``s^2 = RSS / (n - p)`` (J. Nocedal and S. Wright, *Numerical Optimization*, 10.3).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .errors import InputError
from .xla import ahead, jit
from .image import read_png
from .pipeline import Fixed, fixed_ahead, params_of, shade
from .scene import Scene

FITTABLE = ("color", "ambient", "shininess", "k", "toon_levels", "light_direction", "light_position")
BOUNDS = {
    "color": "unit", "ambient": "unit", "k": "unit", "toon_levels": "unit",
    "shininess": "positive", "light_direction": "direction", "light_position": "free",
}
USES = {
    "lambert": {"color", "ambient"},
    "phong": {"color", "ambient", "shininess"},
    "blinn": {"color", "ambient", "shininess"},
    "toon": {"color", "ambient", "toon_levels"},
    "minnaert": {"color", "ambient", "k"},
}
SOLVERS = ("lm", "gauss-newton", "dogleg", "bfgs")
_EPS = 1e-4


def used_parameters(scene: Scene) -> set[str]:
    """The fittable parameters the scene's model and light use."""
    light = "light_direction" if scene.light.kind == "directional" else "light_position"
    return USES[scene.material.model] | {light}


def _to_u(name, x):
    kind = BOUNDS[name]
    if kind == "unit":
        x = jnp.clip(x, _EPS, 1 - _EPS)
        return jnp.log(x) - jnp.log1p(-x)
    if kind == "positive":
        return jnp.log(jnp.maximum(x, _EPS))
    if kind == "direction":
        return x / jnp.linalg.norm(x)
    return x


def _from_u(name, u):
    kind = BOUNDS[name]
    if kind == "unit":
        return jax.nn.sigmoid(u)
    if kind == "positive":
        return jnp.exp(u)
    if kind == "direction":
        n2 = jnp.sum(u * u)
        ok = n2 > 0
        return jnp.where(ok, u * jax.lax.rsqrt(jnp.where(ok, n2, 1.0)), u)
    return u


def _solver(name: str, rtol: float, atol: float):
    # Gauss-Newton and Dogleg solve the (rectangular, possibly rank-deficient) normal step by
    # least squares; LM's damping makes its own QR solve well posed.
    lsq = lx.AutoLinearSolver(well_posed=False)
    if name == "lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "gauss-newton":
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lsq)
    if name == "dogleg":
        return optx.Dogleg(rtol=rtol, atol=atol, linear_solver=lsq)
    return optx.BFGS(rtol=rtol, atol=atol)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _value_and_jacobian(cfg, names, fixed, base, target, mask, theta):
    """The image residuals at the natural parameters ``theta`` (a dict), their Jacobian by
    forward mode (a dict: (n_residuals, size) per name) and the image, in one shading and one
    batched tangent pass. (One (n, p) matrix instead of the dict would cost more than the pass:
    XLA fuses the concatenation into it.) A ``jax.jit`` of its own, inside the solve: optimistix
    traces the residuals twice (for their shapes, then for the step), and JAX traces this once."""

    def image_residual(theta):
        img = shade(*cfg, fixed, {**base, **theta})
        r = ((img - target) * mask[..., None]).reshape(-1)
        return r, (r, img)

    jac, (r, img) = jax.jacfwd(image_residual, has_aux=True)(theta)
    return r, {n: jac[n].reshape(r.shape[0], -1) for n in names}, img


def _residual_fn(cfg, names, fixed: Fixed, base, target, mask):
    """``u -> (residuals, (sum of squares, Jacobian, image))`` in the unconstrained parameters
    ``u``, for optimistix (``has_aux``): the auxiliary output is that of the image residuals, the
    Jacobian in the natural parameters (`_value_and_jacobian`).

    The derivative is a custom JVP: the Jacobian, computed with the residuals in one
    forward-mode pass, times the tangent. optimistix linearizes the residuals at every step and
    then applies the linearization (and, for its gradient, its transpose) several times; with
    the Jacobian materialized each of those is a small product, where the linearized and the
    transposed shading would each be one more copy of the shading in the compiled solve (which
    is what a process's first fit spends most of its time compiling).
    """

    def natural(u):
        return {n: _from_u(n, u[n]) for n in names}

    def summary(theta):
        r, jac, img = _value_and_jacobian(cfg, names, fixed, base, target, mask, theta)
        return r, (jnp.sum(r * r), jac, img)

    @jax.custom_jvp
    def image_residual(u):
        return summary(natural(u))

    @image_residual.defjvp
    def _image_residual_jvp(primals, tangents):
        (u,), (du,) = primals, tangents
        theta, dtheta = jax.jvp(natural, (u,), (du,))
        r, aux = summary(theta)
        # products and sums, not a matrix product: its transpose (for optimistix's gradient) would
        # be a matrix product along the residuals, which XLA's CPU backend computes slowly
        dr = sum(jnp.sum(aux[1][n] * dtheta[n].reshape(1, -1), axis=1) for n in names)
        return (r, aux), (dr, jax.tree.map(jnp.zeros_like, aux))

    def residual(u, _=None):
        r, aux = image_residual(u)
        pins = [(jnp.sum(u[n] * u[n]) - 1.0)[None] for n in names if BOUNDS[n] == "direction"]
        return (jnp.concatenate([r, *pins]) if pins else r), aux

    return residual


def _solve_one(cfg, names, solver, max_steps, rtol, atol, fixed, base, target, mask, u0):
    """One solve: the fitted natural values, optimistix's result, the steps, and the image
    residuals' sum of squares, their Jacobian and the image at the solution (`_residual_fn`)."""
    # An explicit (empty) abstract mesh: JAX keys its trace cache on that context, and inside
    # optimistix the residuals are traced both with none set (for their shape) and with the
    # empty one (in the linearization), which would trace the shading twice (0.07 s of a
    # process's first fit).
    with jax.sharding.use_abstract_mesh(jax.sharding.AbstractMesh((), ())):
        return _solve_in_context(cfg, names, solver, max_steps, rtol, atol, fixed, base, target, mask, u0)


def _solve_in_context(cfg, names, solver, max_steps, rtol, atol, fixed, base, target, mask, u0):
    residual = _residual_fn(cfg, names, fixed, base, target, mask)
    s = _solver(solver, rtol, atol)
    if solver == "bfgs":
        def loss(u, a):  # the mean keeps BFGS's first (identity-Hessian) step small
            r, aux = residual(u)
            return 0.5 * jnp.mean(r ** 2), aux

        sol = optx.minimise(loss, s, u0, has_aux=True, max_steps=max_steps, throw=False)
    else:
        sol = optx.least_squares(residual, s, u0, has_aux=True, max_steps=max_steps, throw=False)
    natural = {n: _from_u(n, sol.value[n]) for n in names}
    # optimistix's ``sol.aux`` is that of the accepted point before the last; its solvers keep
    # the last one's in their state (checked by tests/test_fit.py). Without that state, evaluate
    # it again (one more copy of the shading to compile).
    aux = getattr(sol.state, "aux", None)
    if aux is None:
        aux = residual(sol.value)[1]
    return natural, sol.result, sol.stats["num_steps"], aux


@jit(static_argnums=(0, 1, 2, 3, 4, 5), quick=True)
def _solve(cfg, names, solver, max_steps, rtol, atol, fixed, base, target, mask, init):
    """One fit from the natural initial values ``init``: the fitted values, optimistix's result,
    whether it succeeded, the steps, and at the solution the sum of squares of the image
    residuals, their Jacobian (for the standard errors) and the image. One compiled function,
    where each of these as an operation of its own would be one more program to compile on a
    process's first fit; `difflight.xla.jit`, without YNNPACK (whose reductions cost this solve
    2x) and ``quick``: XLA's older loop emitters compile it 0.3 s faster and run its steps about
    1.5 ms slower at 256x256 (a fit of 13 steps: 0.063 -> 0.086 s), which a process's first fit,
    the one a ``difflight fit`` makes, gains by."""
    u0 = {n: _to_u(n, v) for n, v in init.items()}
    natural, result, steps, (rss, jac, image) = _solve_one(cfg, names, solver, max_steps, rtol, atol, fixed, base,
                                                           target, mask, u0)
    return natural, result, result == optx.RESULTS.successful, steps, rss, jac, image


@jit(static_argnums=(0, 1, 2, 3, 4, 5))
def solve_batch(cfg, names, solver, max_steps, rtol, atol, fixed, base, target, mask, u0):
    """`_solve_one` vmapped over (base, target, mask, u0): one compiled solve for many targets
    that share the geometry (``fixed``), with each fit's sum of squares of its image residuals.
    Sharded inputs give a sharded (data-parallel) solve. Compiled without YNNPACK (24 fits at
    128x128 in 6 groups: 2.1 -> 0.78 s warm), not ``quick`` (3.5 s less to compile, but 30%
    longer to run: a large dataset runs longer than it compiles)."""
    def one(base, target, mask, u0):
        natural, result, steps, (rss, _, _) = _solve_one(cfg, names, solver, max_steps, rtol, atol, fixed, base, target,
                                                      mask, u0)
        return natural, result, steps, rss

    return jax.vmap(one)(base, target, mask, u0)


def _standard_errors(names, natural, jtj, rss, n_obs) -> dict:
    """Gauss-Newton standard errors ``sqrt(diag(s^2 (J^T J)^-1))`` in natural units, from
    ``jtj`` = J^T J (float64) of the image residuals in the natural parameters (in the order of
    ``names``) and their sum of squares ``rss``.

    A light direction moves on the unit sphere (the shader normalizes it), so its columns are
    reduced to the sphere's tangent plane first; the covariance is mapped back to the vector.
    """
    blocks, sizes = [], []
    for n in names:
        v = np.asarray(natural[n], np.float64).reshape(-1)
        sizes.append(v.size)
        if BOUNDS[n] == "direction":
            d = v / np.linalg.norm(v)
            basis = np.linalg.svd(np.eye(3) - np.outer(d, d))[0][:, :2]  # orthonormal tangent basis
            blocks.append(basis)
        else:
            blocks.append(np.eye(v.size))
    rows = sum(b.shape[0] for b in blocks)
    cols = sum(b.shape[1] for b in blocks)
    T = np.zeros((rows, cols))
    r = c = 0
    for b in blocks:
        T[r:r + b.shape[0], c:c + b.shape[1]] = b
        r, c = r + b.shape[0], c + b.shape[1]
    s2 = rss / max(n_obs - cols, 1)
    cov = T @ (s2 * np.linalg.pinv(T.T @ jtj @ T)) @ T.T
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    out, k = {}, 0
    for n, size in zip(names, sizes):
        out[n] = se[k:k + size].reshape(np.shape(natural[n])).astype(np.float32)
        k += size
    return out


@dataclasses.dataclass
class FitResult:
    """The outcome of `fit`.

    params: the fitted values (natural units; colours and directions as (3,) arrays).
    initial: the values the fit started from. stderr: per-parameter standard errors (same
    shapes). loss: mean squared error per masked channel, in [0, 1] units. steps: solver steps
    (of the best start). success and message: optimistix's verdict. seconds: wall time.
    image: the fitted render, (H, W, 3) float32, top row first.
    """

    params: dict
    initial: dict
    stderr: dict
    loss: float
    steps: int
    success: bool
    message: str
    seconds: float
    image: np.ndarray
    starts: int = 1

    def to_json(self) -> dict:
        conv = lambda v: np.asarray(v).tolist()  # noqa: E731
        return {
            "params": {k: conv(v) for k, v in self.params.items()},
            "initial": {k: conv(v) for k, v in self.initial.items()},
            "stderr": {k: conv(v) for k, v in self.stderr.items()},
            "loss": float(self.loss), "steps": int(self.steps), "success": bool(self.success),
            "message": self.message, "seconds": float(self.seconds), "starts": int(self.starts),
        }


def _target_and_mask(scene: Scene, target, mask):
    if isinstance(target, str):
        target = read_png(target)
    t = np.asarray(target)
    w, h = scene.size
    if t.ndim == 2:
        t = np.repeat(t[..., None], 3, axis=-1)
    if t.ndim != 3 or t.shape[-1] not in (3, 4):
        raise InputError(f"target: expected an (H, W, 3) or (H, W, 4) image, got shape {t.shape}")
    if t.shape[:2] != (h, w):
        raise InputError(f"target: expected an image of {w}x{h} (the scene's size), got {t.shape[1]}x{t.shape[0]}")
    if t.dtype == np.uint8:
        tf = t.astype(np.float32) / 255.0
    elif t.dtype == np.uint16:
        tf = t.astype(np.float32) / 65535.0
    elif np.issubdtype(t.dtype, np.floating):
        tf = t.astype(np.float32)
        if not np.all(np.isfinite(tf)):
            raise InputError("target: expected finite pixel values, got NaN or infinity")
    else:
        raise InputError(f"target: expected uint8, uint16 or float pixels, got {t.dtype}")
    m = np.ones((h, w), bool)
    if tf.shape[-1] == 4:
        m = tf[..., 3] > 0
        tf = tf[..., :3]
    if mask is not None:
        mk = np.asarray(mask)
        if mk.shape != (h, w):
            raise InputError(f"mask: expected shape ({h}, {w}), got {mk.shape}")
        m = m & mk.astype(bool)
    if not m.any():
        raise InputError("mask: expected at least one pixel to fit, got an empty mask")
    return tf, m


def _to_device(tf, m):
    """`_target_and_mask`'s target and mask as float32 device arrays: contiguous from the host,
    since a strided view or a conversion (``jnp.asarray``) would be a program to compile."""
    return jax.device_put(np.ascontiguousarray(tf)), jax.device_put(m.astype(np.float32))


def _check_names(scene: Scene, fit_names) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(fit_names))
    if not names:
        raise InputError("fit: expected at least one parameter to fit, got none")
    for n in names:
        if n not in FITTABLE:
            raise InputError(f"fit: expected parameters among {', '.join(FITTABLE)}, got {n!r}")
    used = used_parameters(scene)
    for n in names:
        if n not in used:
            raise InputError(f"fit: {n} is not used by the {scene.material.model} model with a {scene.light.kind} light; "
                             f"expected one of {', '.join(sorted(used))}")
    return names


def _spread(name, x0, rng):
    kind = BOUNDS[name]
    shape = np.shape(x0)
    if kind == "unit":
        return rng.uniform(0.05, 0.95, shape).astype(np.float32)
    if kind == "positive":
        return np.float32(np.exp(rng.uniform(np.log(1.0), np.log(200.0))))
    if kind == "direction":
        v = rng.normal(size=3)
        return (v / np.linalg.norm(v)).astype(np.float32)
    return (np.asarray(x0) + rng.normal(scale=max(1.0, float(np.linalg.norm(x0))) * 0.5, size=shape)).astype(np.float32)


def fit(scene: Scene, target, fit=("color", "shininess"), solver: str = "lm", mask=None, starts: int = 1,
        max_steps: int = 256, rtol: float = 1e-4, atol: float = 1e-6, seed: int = 0, progress: bool = True) -> FitResult:
    """Fit material and light parameters of ``scene`` to ``target``.

    target: (H, W, 3) uint8 or float image in [0, 1] (or a PNG path); an RGBA one uses alpha > 0
    as the mask. fit: names among `FITTABLE`; the rest stays as the scene gives it, and the
    scene's values are the initial values. solver: ``lm`` (Levenberg-Marquardt, the default),
    ``gauss-newton``, ``dogleg`` or ``bfgs``. mask: (H, W) bool, the pixels to fit.
    starts > 1: a multi-start from spread initial values (the first start is the scene's
    values), keeping the lowest loss.
    """
    t0 = time.perf_counter()
    if solver not in SOLVERS:
        raise InputError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")
    if not (isinstance(starts, int) and starts >= 1):
        raise InputError(f"starts: expected an integer >= 1, got {starts!r}")
    names = _check_names(scene, fit)
    tf, m = _target_and_mask(scene, target, mask)
    base = params_of(scene)
    cfg = (scene.material.model, scene.material.interp, scene.light.kind)
    tj, mj = _to_device(tf, m)
    rng = np.random.default_rng(seed)
    inits = [{n: np.asarray(base[n], np.float32) for n in names}]
    inits += [{n: _spread(n, base[n], rng) for n in names} for _ in range(starts - 1)]
    # the solve is traced while the per-pixel geometry compiles (a process's first fit: -0.17 s)
    fixed_info, fixed_now = fixed_ahead(scene)
    _, solve_compiled = ahead(_solve, cfg, names, solver, max_steps, rtol, atol, fixed_info, base, tj, mj, inits[0])
    fixed = fixed_now()
    solve_compiled.result()
    best = None
    it = inits
    if starts > 1 and progress:
        from tqdm import tqdm

        it = tqdm(inits, desc="fit starts", unit="start", leave=False)
    for init in it:
        natural, result, ok, steps, rss, jac, image = _solve(cfg, names, solver, max_steps, rtol, atol, fixed, base, tj,
                                                             mj, init)  # float32 numpy: the spread starts are too
        rss = float(rss)
        if best is None or rss < best[0]:
            best = (rss, init, natural, result, bool(ok), int(steps), jac, image)
    rss, init, natural, result, success, steps, jac, image = best
    n_obs = int(m.sum()) * 3
    jac = np.concatenate([np.asarray(jac[n], np.float64) for n in names], axis=1)
    stderr = _standard_errors(names, natural, jac.T @ jac, rss, n_obs)
    params = {n: np.asarray(v) for n, v in natural.items()}
    image = np.asarray(image)
    return FitResult(
        params=params, initial={n: np.asarray(v) for n, v in init.items()}, stderr=stderr,
        loss=rss / n_obs, steps=steps, success=success,
        message="" if success else str(optx.RESULTS[result]), seconds=time.perf_counter() - t0, image=image,
        starts=starts,
    )


__all__ = ["FITTABLE", "FitResult", "SOLVERS", "fit", "used_parameters"]
