"""Fitting: recover material and light parameters from an image, with optimistix.

Geometry and camera are fixed in a fit, so the scene is rasterized once (`pipeline.fixed_of`),
outside the solve; each solver step only re-shades. The whole solve is one compiled function of
one `Problem`, cached by its shapes and static fields, so a second fit of the same shapes does
not compile again.

Bounds are kept by reparametrization, each parameter by its bound in the table
(`difflight.parameters`).

Standard errors come from the Gauss-Newton covariance at the solution,
``s^2 (J^T J)^+`` with ``J`` the Jacobian of the residuals in the natural parameters and
``s^2 = RSS / (n - p)`` (J. Nocedal and S. Wright, *Numerical Optimization*, 10.3).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .errors import InputError
from .geometry_fit import fit_geometry, fitted_scene, moves_geometry
from .image import read_png
from .parameters import BOUNDS, check_fit_names, from_unconstrained, spread_start, to_unconstrained
from .pipeline import Fixed, fixed_ahead, params_of, shade
from .scene import Scene, ShadingConfig
from .xla import ahead, jit

SOLVERS = ("lm", "gauss-newton", "dogleg", "bfgs")


def _static_key(leaf):
    """A hashable stand-in for one leaf of a solver: an array by its bytes, anything else itself
    where hashable, by identity where not."""
    if isinstance(leaf, (jax.Array, np.ndarray)):
        a = np.asarray(leaf)
        return ("array", a.shape, a.dtype.str, a.tobytes())
    try:
        hash(leaf)
    except TypeError:
        return ("id", id(leaf))
    return leaf


class Solver:
    """An optimistix solver held as a static value of a `Problem`: equal (and of equal hash) to
    another holding an equal configuration, so that equal solvers share one compiled solve.
    (An optimistix solver is not hashable itself where it holds an array, as
    ``optx.GaussNewton``'s step size.)

    solver: an ``optx.AbstractLeastSquaresSolver`` or ``optx.AbstractMinimiser`` instance.
    """

    __slots__ = ("optx", "_key", "_hash")

    def __init__(self, solver):
        self.optx = solver
        leaves, treedef = jax.tree.flatten(solver)
        self._key = (treedef, tuple(_static_key(x) for x in leaves))
        self._hash = hash(self._key)

    @property
    def minimiser(self) -> bool:
        """Whether it minimises a scalar loss (BFGS ...) rather than a sum of squares."""
        return isinstance(self.optx, optx.AbstractMinimiser)

    def __eq__(self, other) -> bool:
        return isinstance(other, Solver) and self._key == other._key

    def __hash__(self) -> int:
        return self._hash

    def __repr__(self) -> str:
        return f"Solver({self.optx!r})"


@functools.cache
def _named(name: str, rtol: float, atol: float) -> Solver:
    # Gauss-Newton and Dogleg solve the (rectangular, possibly rank-deficient) normal step by
    # least squares; LM's damping makes its own QR solve well posed.
    lsq = lx.AutoLinearSolver(well_posed=False)
    if name == "lm":
        return Solver(optx.LevenbergMarquardt(rtol=rtol, atol=atol))
    if name == "gauss-newton":
        return Solver(optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lsq))
    if name == "dogleg":
        return Solver(optx.Dogleg(rtol=rtol, atol=atol, linear_solver=lsq))
    return Solver(optx.BFGS(rtol=rtol, atol=atol))


def solver_of(solver, rtol: float = 1e-4, atol: float = 1e-6) -> Solver:
    """The `Solver` for `fit`'s ``solver``: a name of `SOLVERS` (made with ``rtol`` and
    ``atol``), or an optimistix least-squares solver or minimiser instance (which brings its own
    tolerances; ``rtol`` and ``atol`` are then unused). Raises `InputError` for anything else."""
    if isinstance(solver, str) and solver in SOLVERS:
        return _named(solver, float(rtol), float(atol))
    if isinstance(solver, (optx.AbstractLeastSquaresSolver, optx.AbstractMinimiser)):
        return Solver(solver)
    raise InputError(
        f"solver: expected one of {', '.join(SOLVERS)} or an optimistix least-squares solver or "
        f"minimiser instance, got {solver!r}"
    )


class Problem(eqx.Module):
    """One fit problem, the argument of the compiled solve: static fields (part of what a compiled
    solve is cached by) and arrays (its inputs).

    config: the shading (`Scene.shading`). names: the fitted parameters, checked
    (`difflight.parameters.check_fit_names`). solver: a `Solver` (`solver_of`). max_steps: the
    solver's step limit. fixed: the geometry and view (`difflight.pipeline.fixed_of`). base: every
    parameter the shading reads, a dict as `difflight.params_of` returns; the fitted ones are
    replaced by the solve's. target: (H, W, 3) float32 in [0, 1], top row first. mask: (H, W)
    float32, 1 where a pixel is fitted and 0 elsewhere (`target_to_device`). For `solve_batch`,
    base, target and mask carry a leading batch axis.
    """

    config: ShadingConfig = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    solver: Solver = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    fixed: Fixed
    base: dict
    target: jax.Array
    mask: jax.Array


@jax.jit
def _value_and_jacobian(problem: Problem, theta):
    """The image residuals at the natural parameters ``theta`` (a dict), their Jacobian by
    forward mode (a dict: (n_residuals, size) per name) and the image, in one shading and one
    batched tangent pass. A dict, not one (n, p) matrix: XLA would fuse the concatenation into
    the pass. A ``jax.jit`` of its own, inside the solve: optimistix traces the residuals twice
    (for their shapes, then for the step), and JAX traces this once."""

    def image_residual(theta):
        img = shade(problem.config, problem.fixed, {**problem.base, **theta})
        r = ((img - problem.target) * problem.mask[..., None]).reshape(-1)
        return r, (r, img)

    jac, (r, img) = jax.jacfwd(image_residual, has_aux=True)(theta)
    return r, {n: jac[n].reshape(r.shape[0], -1) for n in problem.names}, img


def _residual_fn(problem: Problem):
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
    names = problem.names

    def natural(u):
        return {n: from_unconstrained(n, u[n]) for n in names}

    def summary(theta):
        r, jac, img = _value_and_jacobian(problem, theta)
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


def _solve_one(problem: Problem, u0):
    """One solve from the unconstrained ``u0``: the fitted natural values, optimistix's result,
    the steps, and the image residuals' sum of squares, their Jacobian and the image at the
    solution (`_residual_fn`)."""
    # An explicit (empty) abstract mesh: JAX keys its trace cache on that context, and inside
    # optimistix the residuals are traced both with none set (for their shape) and with the
    # empty one (in the linearization), which would trace the shading twice.
    with jax.sharding.use_abstract_mesh(jax.sharding.AbstractMesh((), ())):
        return _solve_in_context(problem, u0)


def _solve_in_context(problem: Problem, u0):
    residual = _residual_fn(problem)
    solver = problem.solver
    if solver.minimiser:

        def loss(u, a):  # the mean keeps BFGS's first (identity-Hessian) step small
            r, aux = residual(u)
            return 0.5 * jnp.mean(r**2), aux

        sol = optx.minimise(loss, solver.optx, u0, has_aux=True, max_steps=problem.max_steps, throw=False)
    else:
        sol = optx.least_squares(residual, solver.optx, u0, has_aux=True, max_steps=problem.max_steps, throw=False)
    natural = {n: from_unconstrained(n, sol.value[n]) for n in problem.names}
    # optimistix's ``sol.aux`` is that of the accepted point before the last; its solvers keep
    # the last one's in their state (checked by tests/test_fit.py). Without that state, evaluate
    # it again (one more copy of the shading to compile).
    aux = getattr(sol.state, "aux", None)
    if aux is None:
        aux = residual(sol.value)[1]
    return natural, sol.result, sol.stats["num_steps"], aux


@jit(quick=True)
def _solve(problem: Problem, init):
    """One fit from the natural initial values ``init`` (a dict over ``problem.names``): the
    fitted values, optimistix's result, whether it succeeded, the steps, and at the solution the
    sum of squares of the image residuals, their Jacobian (for the standard errors) and the
    image. One compiled function, where each of these as an operation of its own would be one
    more program to compile on a process's first fit. `difflight.xla.jit` (without YNNPACK,
    whose reductions slow this solve) and ``quick``: XLA's older loop emitters save a process's
    first fit (the one ``difflight fit`` makes) more compile time than they add run time."""
    u0 = {n: to_unconstrained(n, v) for n, v in init.items()}
    natural, result, steps, (rss, jac, image) = _solve_one(problem, u0)
    return natural, result, result == optx.RESULTS.successful, steps, rss, jac, image


@jit
def solve_batch(problem: Problem, u0):
    """`_solve_one` vmapped over a batch: ``problem.base``, ``problem.target``, ``problem.mask``
    and the unconstrained initial values ``u0`` (a dict over ``problem.names``,
    `difflight.parameters.to_unconstrained`) each carry a leading batch axis; the geometry
    (``problem.fixed``) is shared. Returns the fitted natural values, optimistix's results, the
    steps and each fit's sum of squares of its image residuals, each with the batch axis.
    Sharded inputs give a sharded (data-parallel) solve. Not ``quick``: a dataset's solve runs
    longer than it compiles, and the newer loop emitters run it faster."""

    def one(base, target, mask, u0):
        natural, result, steps, (rss, _, _) = _solve_one(
            dataclasses.replace(problem, base=base, target=target, mask=mask), u0
        )
        return natural, result, steps, rss

    return jax.vmap(one)(problem.base, problem.target, problem.mask, u0)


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
        T[r : r + b.shape[0], c : c + b.shape[1]] = b
        r, c = r + b.shape[0], c + b.shape[1]
    s2 = rss / max(n_obs - cols, 1)
    cov = T @ (s2 * np.linalg.pinv(T.T @ jtj @ T)) @ T.T
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    out, k = {}, 0
    for n, size in zip(names, sizes):
        out[n] = se[k : k + size].reshape(np.shape(natural[n])).astype(np.float32)
        k += size
    return out


@dataclasses.dataclass
class FitResult:
    """The outcome of `fit`.

    params: the fitted values (natural units; colours and directions as (3,) arrays).
    initial: the values the fit started from. stderr: per-parameter standard errors (same
    shapes). loss: mean squared error per masked channel, in [0, 1] units. steps: solver steps
    (of the best start). success and message: optimistix's verdict. seconds: wall time.
    image: the fitted render, (H, W, 3) float32, top row first. starts: how many starts ran.
    scene: the fitted scene, every fitted value in place (``difflight.render(res.scene)`` is
    ``image``; `difflight.save_scene` writes it).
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
    scene: Scene | None = None

    def to_json(self) -> dict:
        """The result as JSON-ready values (what ``difflight fit --json`` writes), without the image."""
        conv = lambda v: np.asarray(v).tolist()  # noqa: E731
        return {
            "params": {k: conv(v) for k, v in self.params.items()},
            "initial": {k: conv(v) for k, v in self.initial.items()},
            "stderr": {k: conv(v) for k, v in self.stderr.items()},
            "loss": float(self.loss),
            "steps": int(self.steps),
            "success": bool(self.success),
            "message": self.message,
            "seconds": float(self.seconds),
            "starts": int(self.starts),
        }


def target_and_mask(scene: Scene, target, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """A fit's target and mask, checked against the scene: ((H, W, 3) float32 in [0, 1],
    (H, W) bool), top row first, at the scene's size.

    target: an (H, W, 3) or (H, W, 4) image, uint8, uint16 or float in [0, 1], or (H, W) grey,
    or a PNG path; an RGBA one fits only where alpha > 0. mask: None, or (H, W) bool (nonzero:
    fitted), combined with the alpha. Raises `InputError` for a wrong shape, dtype, a NaN or an
    empty mask.
    """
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


def target_to_device(target: np.ndarray, mask: np.ndarray) -> tuple[jax.Array, jax.Array]:
    """`target_and_mask`'s target ((H, W, 3) float32) and mask ((H, W) bool) as float32 device
    arrays: contiguous from the host, since a strided view or a conversion (``jnp.asarray``)
    would be a program to compile."""
    return jax.device_put(np.ascontiguousarray(target)), jax.device_put(mask.astype(np.float32))


def fit(
    scene: Scene,
    target,
    fit=("color", "shininess"),
    solver="lm",
    mask=None,
    starts: int = 1,
    max_steps: int = 256,
    rtol: float = 1e-4,
    atol: float = 1e-6,
    seed: int = 0,
    progress: bool = True,
    silhouette=None,
    silhouette_weight: float = 1.0,
    smoothness: float = 1.0,
) -> FitResult:
    """Fit material and light parameters of ``scene`` to ``target``.

    scene: a `Scene`; its geometry, camera and the parameters not fitted stay as they are, and
        its values of the fitted ones are the initial values.
    target: (H, W, 3) uint8, uint16 or float image in [0, 1] at the scene's size, top row first,
        or (H, W) grey, or a PNG path; an RGBA one (H, W, 4) uses alpha > 0 as the mask.
    fit: names among `difflight.FITTABLE` that the scene's model and light read
        (`difflight.parameters.used_parameters`).
    solver: ``"lm"`` (Levenberg-Marquardt, the default), ``"gauss-newton"``, ``"dogleg"`` or
        ``"bfgs"``, or a configured optimistix instance: an ``optx.AbstractLeastSquaresSolver``
        (``optx.LevenbergMarquardt(rtol=..., atol=...)``, ...) or an ``optx.AbstractMinimiser``
        (``optx.BFGS(...)``, which minimises half the mean of the squared residuals).
    mask: (H, W) bool, the pixels to fit (with an RGBA target's alpha); None: all.
    starts: how many starts; above 1, a multi-start from spread initial values (the first start
        is the scene's values), keeping the lowest loss (a fit that moves geometry: 1).
    max_steps: the solver's step limit per start.
    rtol, atol: the named solver's relative and absolute tolerances (optimistix's); unused with
        an instance, which has its own.
    seed: the random seed of the spread starts.
    progress: a progress bar over the starts (when ``starts > 1``).
    silhouette, silhouette_weight, smoothness: for a fit that moves geometry (``translate``,
        ``rotate``, ``scale``, ``pose``, ``camera_eye``, ``camera_target``, ``fovy``,
        ``vertices``; `difflight.geometry_fit.fit_geometry`): the coverage to fit (an (H, W)
        image or PNG path; None: an RGBA target's alpha), its weight, and the weight of a vertex
        fit's Laplacian term. ``target`` may then be None (a fit from the silhouette alone).

    Raises `InputError` for a bad target, mask, name, solver or ``starts``.
    """
    t0 = time.perf_counter()
    solver = solver_of(solver, rtol, atol)
    if not (isinstance(starts, int) and starts >= 1):
        raise InputError(f"starts: expected an integer >= 1, got {starts!r}")
    if isinstance(fit, str):
        fit = [fit]
    if moves_geometry(fit):
        if starts != 1:
            raise InputError(f"starts: a fit that moves geometry runs one start, from the scene's values; got {starts}")
        if solver.minimiser:
            raise InputError(  # the type's name: an optimistix solver's repr runs over several lines
                f"solver: a fit that moves geometry expects a least-squares solver, got {type(solver.optx).__name__}"
            )
        return fit_geometry(
            scene,
            target,
            fit,
            solver,
            mask=mask,
            silhouette=silhouette,
            silhouette_weight=silhouette_weight,
            smoothness=smoothness,
            max_steps=max_steps,
        )
    names = check_fit_names(scene, fit)
    tf, m = target_and_mask(scene, target, mask)
    base = params_of(scene)
    tj, mj = target_to_device(tf, m)
    rng = np.random.default_rng(seed)
    inits = [{n: np.asarray(base[n], np.float32) for n in names}]
    inits += [{n: spread_start(n, base[n], rng) for n in names} for _ in range(starts - 1)]
    # the solve is traced while the per-pixel geometry compiles
    fixed_info, fixed_now = fixed_ahead(scene)
    problem = Problem(scene.shading, names, solver, max_steps, fixed_info, base, tj, mj)
    _, solve_compiled = ahead(_solve, problem, inits[0])
    problem = dataclasses.replace(problem, fixed=fixed_now())
    solve_compiled.result()
    best = None
    it = inits
    if starts > 1 and progress:
        from tqdm import tqdm

        it = tqdm(inits, desc="fit starts", unit="start", leave=False)
    for init in it:
        natural, result, ok, steps, rss, jac, image = _solve(problem, init)  # float32 numpy: the spread starts are too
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
        params=params,
        initial={n: np.asarray(v) for n, v in init.items()},
        stderr=stderr,
        loss=rss / n_obs,
        steps=steps,
        success=success,
        message="" if success else str(optx.RESULTS[result]),
        seconds=time.perf_counter() - t0,
        image=image,
        starts=starts,
        scene=fitted_scene(scene, params),
    )


__all__ = [
    "FitResult",
    "Problem",
    "SOLVERS",
    "Solver",
    "fit",
    "solve_batch",
    "solver_of",
    "target_and_mask",
    "target_to_device",
]
