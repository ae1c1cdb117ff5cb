"""Fitting: recover material and light parameters from an image, or from several, with optimistix.

Geometry and camera are fixed in a fit, so each image's scene is rasterized once
(`pipeline.fixed_of`), outside the solve; each solver step only re-shades. The whole solve is
one compiled function of one `Problem`, cached by its shapes and static fields, so a second fit
of the same shapes does not compile again. A joint fit of several images is one `Problem` of
several `View`s: their residuals are concatenated, the shared parameters' Jacobian columns
span all of them and each image's own parameters only its rows, so a step costs the sum of the
images' shadings.

A robust loss is a transform of the residuals (`robust`), so that the same least-squares solve
minimises it.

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
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .capture import Capture
from .errors import InputError, outside_stacklevel
from .geometry_fit import CAMERA_NAMES, expand, fit_geometry, fit_views, fitted_scene, moves_geometry
from .parameters import BOUNDS, BY_NAME, check_fit_names, from_unconstrained, spread_start, to_unconstrained
from .pipeline import Fixed, fixed_ahead, geometry_key, params_for, shade
from .scene import Scene, ShadingConfig
from .target import check_encoding, load_target, target_and_mask, target_to_device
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


LOSSES = ("l2", "huber", "cauchy")


def robust(loss: str, scale, r):
    """The residuals ``r`` transformed so that their squares are ``2 rho(r)`` for the robust
    loss ``rho`` at ``scale`` c (colour units): Levenberg-Marquardt then minimises the robust
    loss as a sum of squares, in the same solve as ``"l2"`` (B. Triggs et al., *Bundle
    adjustment: a modern synthesis*, 2000, 4.3: the "square-rooted" cost). Same as ``r`` where
    ``|r| <= c`` for ``huber``; ``cauchy`` (``rho = c^2/2 log(1 + (r/c)^2)``) flattens every
    large residual towards ``c sqrt(2 log(r/c))``. Finite derivatives everywhere (double ``where``)."""
    if loss == "l2":
        return r
    x = r / scale
    if loss == "huber":  # rho = c |r| - c^2/2 beyond c: psi = sign(r) c sqrt(2|x| - 1)
        big = jnp.abs(x) > 1.0
        a = jnp.where(big, jnp.abs(x), 1.0)
        return jnp.where(big, jnp.sign(x) * scale * jnp.sqrt(2.0 * a - 1.0), r)
    x2 = x * x
    ok = x2 > 1e-6
    xs = jnp.where(ok, x2, 1.0)
    return r * jnp.where(ok, jnp.sqrt(jnp.log1p(xs) / xs), 1.0 - 0.25 * x2)


class View(eqx.Module):
    """One image of a fit: its shading and geometry, its parameters and its target.

    config: the shading (`Scene.shading`). names: the fitted parameters its residuals are
    differentiated in (the shared ones, then its own). fixed: the geometry and view
    (`difflight.pipeline.fixed_of`). base: every parameter the shading reads, a dict as
    `difflight.params_of` returns; the fitted ones are replaced by the solve's. target: (H, W, 3)
    float32, linear, in [0, 1], top row first. mask: (H, W) float32, 1 where a pixel is fitted
    and 0 elsewhere (`difflight.target.target_to_device`). members: the indices of the images
    it stands for: one, or several that share the geometry and view (the same object under
    other lights), whose base, target and mask then carry a leading axis, one row per image, and
    which are shaded as one `jax.vmap`: one copy of the shading to compile, not one per image.
    """

    config: ShadingConfig = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    fixed: Fixed
    base: dict
    target: jax.Array
    mask: jax.Array
    members: tuple[int, ...] = eqx.field(static=True, default=(0,))


class Problem(eqx.Module):
    """One fit problem, the argument of the compiled solve: static fields (part of what a compiled
    solve is cached by) and arrays (its inputs).

    views: the images (`View`), one for a fit of one image. shared: the parameters all views
    share; own: per view, those it has its own value of (all checked,
    `difflight.parameters.check_fit_names`). solver: a `Solver` (`solver_of`). max_steps: the
    solver's step limit. loss: one of `LOSSES`; loss_scale: its scale c (float32, colour units).

    The unknowns (natural or unconstrained) are ``{"shared": {name: value}, "own": ({name:
    value}, ...)}``, one dict of ``own`` per view.
    """

    views: tuple[View, ...]
    shared: tuple[str, ...] = eqx.field(static=True)
    own: tuple[tuple[str, ...], ...] = eqx.field(static=True)
    solver: Solver = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    loss: str = eqx.field(static=True)
    loss_scale: jax.Array

    @classmethod
    def single(cls, config, names, solver, max_steps, fixed, base, target, mask, loss="l2", loss_scale=1.0):
        """The problem of one image, every fitted parameter its own (``shared``)."""
        view = View(config, tuple(names), fixed, base, target, mask)
        return cls((view,), tuple(names), ((),), solver, max_steps, loss, jnp.float32(loss_scale))


@functools.partial(jax.jit, static_argnames=("loss",))
def _value_and_jacobian(view: View, theta, loss: str, scale):
    """The view's (robust, `robust`) image residuals at the natural parameters ``theta`` (a
    dict over ``view.names``), their Jacobian by forward mode (a dict: (n_residuals, size) per
    name) and the image, in one shading and one batched tangent pass. A dict, not one (n, p)
    matrix: XLA would fuse the concatenation into the pass. A ``jax.jit`` of its own, inside the
    solve: optimistix traces the residuals twice (for their shapes, then for the step), and JAX
    traces this once."""

    def image_residual(theta):
        img = shade(view.config, view.fixed, {**view.base, **theta})
        r = ((img - view.target) * view.mask[..., None]).reshape(-1)
        return r, (r, img)

    jac, (r, img) = jax.jacfwd(image_residual, has_aux=True)(theta)
    psi, dpsi = jax.jvp(lambda x: robust(loss, scale, x), (r,), (jnp.ones_like(r),))  # elementwise: the diagonal
    return psi, {n: dpsi[:, None] * jac[n].reshape(r.shape[0], -1) for n in view.names}, img


def _view_value_and_jacobian(view: View, per: list[dict], loss: str, scale):
    """`_value_and_jacobian` of a `View`, at the parameters ``per`` of every image: of its
    images' rows (a leading axis) where it stands for several."""
    if len(view.members) == 1:
        return _value_and_jacobian(view, per[view.members[0]], loss, scale)
    theta = _stacked([per[i] for i in view.members])

    def one(base, target, mask, th):
        return _value_and_jacobian(dataclasses.replace(view, base=base, target=target, mask=mask), th, loss, scale)

    return jax.vmap(one)(view.base, view.target, view.mask, theta)


def _stacked(dicts: list[dict]) -> dict:
    return {n: jnp.stack([d[n] for d in dicts]) for n in dicts[0]}


def _per_view(problem: Problem, theta) -> list[dict]:
    """The parameters of each image: the shared ones with the image's own."""
    return [{**theta["shared"], **own} for own in theta["own"]]


def _by_image(problem: Problem, groups) -> list:
    """A value per `View` of ``problem`` (``groups``: numpy, a leading axis where a view stands
    for several images) as one per image, in the images' order."""
    out = [None] * sum(len(v.members) for v in problem.views)
    for view, g in zip(problem.views, groups):
        for j, i in enumerate(view.members):
            out[i] = g if len(view.members) == 1 else jax.tree.map(lambda a, j=j: a[j], g)
    return out


def _residual_fn(problem: Problem):
    """``u -> (residuals, (sum of squares, per-view sums of squares, Jacobians, images))`` in
    the unconstrained parameters ``u``, for optimistix (``has_aux``): the auxiliary output is
    that of the views' image residuals, each view's Jacobian in the natural parameters
    (`_value_and_jacobian`). The views' residuals are concatenated in order.

    The derivative is a custom JVP: the Jacobian, computed with the residuals in one
    forward-mode pass, times the tangent. optimistix linearizes the residuals at every step and
    then applies the linearization (and, for its gradient, its transpose) several times; with
    the Jacobian materialized each of those is a small product, where the linearized and the
    transposed shading would each be one more copy of the shading in the compiled solve (which
    is what a process's first fit spends most of its time compiling).
    """
    shared = problem.shared

    def natural(u):
        return {
            "shared": {n: from_unconstrained(n, u["shared"][n]) for n in shared},
            "own": tuple({n: from_unconstrained(n, o[n]) for n in names} for o, names in zip(u["own"], problem.own)),
        }

    def summary(theta):
        per = _per_view(problem, theta)
        out = [_view_value_and_jacobian(view, per, problem.loss, problem.loss_scale) for view in problem.views]
        r = jnp.concatenate([o[0].reshape(-1) for o in out]) if len(out) > 1 else out[0][0].reshape(-1)
        rss_views = tuple(jnp.sum(o[0] * o[0], axis=-1) for o in out)  # per view: one, or one per image
        return r, (jnp.sum(r * r), rss_views, tuple(o[1] for o in out), tuple(o[2] for o in out))

    @jax.custom_jvp
    def image_residual(u):
        return summary(natural(u))

    @image_residual.defjvp
    def _image_residual_jvp(primals, tangents):
        (u,), (du,) = primals, tangents
        theta, dtheta = jax.jvp(natural, (u,), (du,))
        r, aux = summary(theta)
        per = _per_view(problem, dtheta)
        drs = []
        for view, jac in zip(problem.views, aux[2]):
            if len(view.members) == 1:
                d = per[view.members[0]]
                drs.append(sum(jac[n] @ d[n].reshape(-1) for n in view.names))
            else:
                d = _stacked([per[i] for i in view.members])
                k = len(view.members)
                drs.append(sum(jnp.einsum("kip,kp->ki", jac[n], d[n].reshape(k, -1)) for n in view.names).reshape(-1))
        dr = jnp.concatenate(drs) if len(drs) > 1 else drs[0]
        return (r, aux), (dr, jax.tree.map(jnp.zeros_like, aux))

    def residual(u, _=None):
        r, aux = image_residual(u)
        pins = [(jnp.sum(u["shared"][n] ** 2) - 1.0)[None] for n in shared if BOUNDS[n] == "direction"]
        pins += [
            (jnp.sum(o[n] ** 2) - 1.0)[None]
            for o, names in zip(u["own"], problem.own)
            for n in names
            if BOUNDS[n] == "direction"
        ]
        return (jnp.concatenate([r, *pins]) if pins else r), aux

    return residual, natural


def _solve_one(problem: Problem, u0):
    """One solve from the unconstrained ``u0``: the fitted natural values, optimistix's result,
    the steps, and the residuals' summary at the solution (`_residual_fn`)."""
    # An explicit (empty) abstract mesh: JAX keys its trace cache on that context, and inside
    # optimistix the residuals are traced both with none set (for their shape) and with the
    # empty one (in the linearization), which would trace the shading twice.
    with jax.sharding.use_abstract_mesh(jax.sharding.AbstractMesh((), ())):
        return _solve_in_context(problem, u0)


def _solve_in_context(problem: Problem, u0):
    residual, natural = _residual_fn(problem)
    solver = problem.solver
    if solver.minimiser:

        def loss(u, a):  # the mean keeps BFGS's first (identity-Hessian) step small
            r, aux = residual(u)
            return 0.5 * jnp.mean(r**2), aux

        sol = optx.minimise(loss, solver.optx, u0, has_aux=True, max_steps=problem.max_steps, throw=False)
    else:
        sol = optx.least_squares(residual, solver.optx, u0, has_aux=True, max_steps=problem.max_steps, throw=False)
    # optimistix's ``sol.aux`` is that of the accepted point before the last; its solvers keep
    # the last one's in their state (checked by tests/test_fit.py). Without that state, evaluate
    # it again (one more copy of the shading to compile).
    aux = getattr(sol.state, "aux", None)
    if aux is None:
        aux = residual(sol.value)[1]
    return natural(sol.value), sol.result, sol.stats["num_steps"], aux


def _unconstrained(problem: Problem, init):
    return {
        "shared": {n: to_unconstrained(n, v) for n, v in init["shared"].items()},
        "own": tuple({n: to_unconstrained(n, v) for n, v in o.items()} for o in init["own"]),
    }


@jit(quick=True)
def _solve(problem: Problem, init):
    """One fit from the natural initial values ``init`` (as `Problem`'s unknowns): the fitted
    values, optimistix's result, whether it succeeded, the steps, and at the solution the sum of
    squares of the residuals, each view's, their Jacobians (for the standard errors) and the
    images. One compiled function, where each of these as an operation of its own would be one
    more program to compile on a process's first fit. `difflight.xla.jit` (without YNNPACK,
    whose reductions slow this solve) and ``quick``: XLA's older loop emitters save a process's
    first fit (the one ``difflight fit`` makes) more compile time than they add run time."""
    natural, result, steps, (rss, rss_views, jacs, images) = _solve_one(problem, _unconstrained(problem, init))
    return natural, result, result == optx.RESULTS.successful, steps, rss, rss_views, jacs, images


# a direction (of the tangent space, the columns scaled to unit length) along which J^T J's
# eigenvalue is below this share of its largest moves no pixel by more than float32 rounding: the
# image does not determine the parameters it combines
RANK_RTOL = 1e-9


def _standard_errors(entries, jtj, rss, n_obs) -> tuple[list, list[str]]:
    """Gauss-Newton standard errors ``sqrt(diag(s^2 (J^T J)^-1))`` in natural units, and the
    warnings of a rank-deficient Jacobian.

    entries: the fitted parameters in the order of ``jtj``'s columns, ``(label, name, value)``
    (label: how a warning names it). jtj: J^T J (float64) of the residuals in the natural
    parameters; rss: their sum of squares; n_obs: their number. Returns the standard errors (in
    ``entries``' order and shapes), inf for a parameter along a direction the image does not
    determine (`RANK_RTOL`), and one warning per such direction naming what it combines.

    A light direction moves on the unit sphere (the shader normalizes it), so its columns are
    reduced to the sphere's tangent plane first; the covariance is mapped back to the vector.
    """
    blocks, owner = [], []
    for i, (_, name, value) in enumerate(entries):
        v = np.asarray(value, np.float64).reshape(-1)
        if BOUNDS[name] == "direction":
            d = v / np.linalg.norm(v)
            blocks.append(np.linalg.svd(np.eye(3) - np.outer(d, d))[0][:, :2])  # orthonormal tangent basis
        else:
            blocks.append(np.eye(v.size))
        owner += [i] * blocks[-1].shape[1]
    rows, cols = sum(b.shape[0] for b in blocks), sum(b.shape[1] for b in blocks)
    T = np.zeros((rows, cols))
    r = c = 0
    for b in blocks:
        T[r : r + b.shape[0], c : c + b.shape[1]] = b
        r, c = r + b.shape[0], c + b.shape[1]
    M = T.T @ jtj @ T
    owner = np.asarray(owner)
    # the rank, on the columns scaled to unit length (a parameter's units do not count)
    scale = np.sqrt(np.clip(np.diag(M), 0.0, None))
    live = scale > 0
    unknown = set(owner[~live].tolist())  # a column that moves nothing
    warnings_ = [f"{entries[i][0]}: moves no fitted pixel; the targets do not determine it" for i in sorted(unknown)]
    w, vec = np.linalg.eigh(M[np.ix_(live, live)] / np.outer(scale[live], scale[live]))
    for k in np.flatnonzero(w < RANK_RTOL * max(w.max(initial=0.0), 1e-300)):
        u = np.zeros(cols)
        u[live] = vec[:, k]
        parts = sorted({int(owner[j]) for j in np.flatnonzero(np.abs(u) > 0.05)})
        unknown.update(parts)
        warnings_.append(
            f"{', '.join(entries[i][0] for i in parts)}: the Jacobian is rank-deficient; the targets do not "
            "determine these separately (one combination of them leaves every pixel as it is): their standard "
            "errors are inf; hold one, or add an image that tells them apart"
        )
    s2 = rss / max(n_obs - cols, 1)
    cov = T @ (s2 * np.linalg.pinv(M)) @ T.T
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    out, k = [], 0
    for i, (_, _, value) in enumerate(entries):
        size = np.size(value)
        e = se[k : k + size].reshape(np.shape(value)).astype(np.float32)
        out.append(np.full_like(e, np.inf) if i in unknown else e)
        k += size
    return out, warnings_


@dataclasses.dataclass
class ViewResult:
    """One image's part of a joint `fit`.

    params: its own fitted values (natural units); initial: where they started; stderr: their
    standard errors. loss: the mean of its squared (robust: transformed) residuals per masked
    channel. saturated: its pixels left out as clipped. image: its fitted render, (H, W, 3)
    float32, top row first. scene: its fitted scene, the shared values and its own in place.
    """

    params: dict
    initial: dict
    stderr: dict
    loss: float
    saturated: int
    image: np.ndarray
    scene: Scene

    def to_json(self) -> dict:
        """Its JSON-ready values, without the image."""
        return {
            "params": _json_values(self.params),
            "initial": _json_values(self.initial),
            "stderr": _json_values(self.stderr),
            "loss": float(self.loss),
            "saturated": int(self.saturated),
        }


def _json_values(d: dict) -> dict:
    return {k: np.asarray(v).tolist() for k, v in d.items()}


@dataclasses.dataclass
class FitResult:
    """The outcome of `fit`.

    params: the fitted values (natural units; colours and directions as (3,) arrays); of a
    joint fit, the shared ones. initial: the values the fit started from. stderr: per-parameter
    standard errors (same shapes; inf where the images do not determine a parameter, as
    ``warnings`` says). loss: mean squared error per masked channel, in [0, 1] units (of the
    transformed residuals for a robust ``loss``). steps: solver steps (of the best start).
    success and message: optimistix's verdict. seconds: wall time. image: the fitted render,
    (H, W, 3) float32, top row first (of a joint fit, the first view's). starts: how many starts
    ran. scene: the fitted scene, every fitted value in place (``difflight.render(res.scene)`` is
    ``image``; `difflight.save_scene` writes it; of a joint fit, the first view's). saturated:
    pixels left out as clipped. warnings: what the fit could not determine. views: of a joint
    fit, one `ViewResult` per image, in order; None otherwise.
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
    saturated: int = 0
    warnings: tuple[str, ...] = ()
    views: list[ViewResult] | None = None

    def to_json(self) -> dict:
        """The result as JSON-ready values (what ``difflight fit --json`` writes), without the image."""
        doc = {
            "params": _json_values(self.params),
            "initial": _json_values(self.initial),
            "stderr": _json_values(self.stderr),
            "loss": float(self.loss),
            "steps": int(self.steps),
            "success": bool(self.success),
            "message": self.message,
            "seconds": float(self.seconds),
            "starts": int(self.starts),
            "saturated": int(self.saturated),
            "warnings": list(self.warnings),
        }
        if self.views is not None:
            doc["views"] = [v.to_json() for v in self.views]
        return doc


def check_loss(loss, loss_scale) -> tuple[str, float]:
    """``(loss, loss_scale)`` checked: one of `LOSSES`, a finite scale > 0. Raises `InputError`."""
    if loss not in LOSSES:
        raise InputError(f"loss: expected one of {', '.join(LOSSES)}, got {loss!r}")
    try:
        c = float(loss_scale)
    except (TypeError, ValueError):
        c = float("nan")
    if not (np.isfinite(c) and c > 0):
        raise InputError(f"loss_scale: expected a number > 0 (colour units, [0, 1]), got {loss_scale!r}")
    return loss, c


def _per_image_by_default(name: str) -> bool:
    """Whether a joint fit gives each image its own ``name`` unless told: a light's, a camera's."""
    return name in CAMERA_NAMES or (name in BY_NAME and BY_NAME[name].section == "light")


def _split(names, shared, per_image, several: bool) -> tuple[tuple, tuple]:
    """The fitted ``names`` as (shared, own per view): as given, or by default the material's
    and the pose shared, the light's and the camera's per image. Raises `InputError` for a name
    in neither or in both."""
    names = tuple(dict.fromkeys(names))
    if shared is None and per_image is None:
        per_image = [n for n in names if _per_image_by_default(n)] if several else []
    if isinstance(shared, str):
        shared = [shared]
    if isinstance(per_image, str):
        per_image = [per_image]
    if shared is None:
        shared = [n for n in names if n not in per_image]
    if per_image is None:
        per_image = [n for n in names if n not in shared]
    for label, group in (("shared", shared), ("per_image", per_image)):
        for n in group:
            if n not in names:
                raise InputError(f"{label}: expected names among the fitted ({', '.join(names)}), got {n!r}")
    both = sorted(set(shared) & set(per_image))
    if both:
        raise InputError(f"per_image: expected names not also shared, got {', '.join(both)}")
    missing = [n for n in names if n not in shared and n not in per_image]
    if missing:
        raise InputError(f"shared: expected every fitted name shared or per image, got none for {', '.join(missing)}")
    if several and not shared:
        raise InputError(
            "shared: expected at least one parameter the images share (images that share nothing are separate "
            f"fits), got every one per image ({', '.join(names)})"
        )
    return tuple(n for n in names if n in shared), tuple(n for n in names if n in per_image)


def _holds(hold, n: int, per_names) -> list[list[str]]:
    """``hold`` as one list of per-image names per scene, checked."""
    if hold is not None and not isinstance(hold, (list, tuple)):
        raise InputError(f"hold: expected one list of names per scene ({n}), got {hold!r}")
    holds = [[] for _ in range(n)] if hold is None else _as_list(hold, n, "hold")
    holds = [[h] if isinstance(h, str) else list(h or ()) for h in holds]
    for h in holds:
        for name in h:
            if name not in per_names:
                raise InputError(
                    f"hold: expected names among the per-image ones ({', '.join(per_names)}), got {name!r}"
                )
    return holds


def _as_list(value, n: int, label: str) -> list:
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise InputError(f"{label}: expected one per scene ({n}), got {len(value)}")
        return list(value)
    return [value] * n


def fit(
    scene,
    target=None,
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
    encoding="linear",
    loss: str = "l2",
    loss_scale: float = 0.05,
    shared=None,
    per_image=None,
    hold=None,
) -> FitResult:
    """Fit material and light parameters of ``scene`` to ``target``, or of several scenes to
    their targets jointly.

    scene: a `Scene`; its geometry, camera and the parameters not fitted stay as they are, and
        its values of the fitted ones are the initial values. A list of scenes (one per image,
        each with its own camera, light, pose and size), or a `difflight.capture.Capture` (its
        scenes, targets and encodings; ``target`` None): a joint fit, where the ``shared``
        parameters take one value for all and the ``per_image`` ones one per image.
    target: (H, W, 3) uint8, uint16 or float image in [0, 1] at the scene's size, top row first,
        or (H, W) grey, or a path (PNG of 8 or 16 bits, or JPEG); an RGBA one (H, W, 4) uses
        alpha > 0 as the mask. A pixel at the top code value in any channel is left out (and
        counted in ``saturated``). With several scenes, a list of as many.
    fit: names among `difflight.FITTABLE` that the scene's model and light read
        (`difflight.parameters.used_parameters`).
    solver: ``"lm"`` (Levenberg-Marquardt, the default), ``"gauss-newton"``, ``"dogleg"`` or
        ``"bfgs"``, or a configured optimistix instance: an ``optx.AbstractLeastSquaresSolver``
        (``optx.LevenbergMarquardt(rtol=..., atol=...)``, ...) or an ``optx.AbstractMinimiser``
        (``optx.BFGS(...)``, which minimises half the mean of the squared residuals).
    mask: (H, W) bool, the pixels to fit (with an RGBA target's alpha); None: all. With several
        scenes, None or a list.
    starts: how many starts; above 1, a multi-start from spread initial values of the shared
        parameters (the first start is the scene's values), keeping the lowest loss (a fit that
        moves geometry: 1).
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
    encoding: how the target's values are encoded, ``"linear"`` (the lecture's framebuffer:
        GL's and difflight's own images) or ``"srgb"`` (a photograph); a list: one per image.
    loss: ``"l2"`` (least squares), ``"huber"`` or ``"cauchy"`` (robust: a residual far beyond
        ``loss_scale`` pulls less, `robust`); loss_scale: their scale in colour units ([0, 1]).
    shared, per_image: of a joint fit, which fitted names take one value for all images and
        which one per image; by default the light's (``light_direction``, ``light_position``,
        ``light_intensity``) and the camera's (``camera_eye``, ``camera_target``, ``fovy``) per
        image and the rest (the material, the pose) shared. A joint fit that moves geometry
        (`difflight.geometry_fit.fit_views`) needs a shared geometry value to start equal in
        every image. hold: of a joint fit,
        None or one list per image of ``per_image`` names that image keeps at its scene's value
        (a light whose intensity is known, say).

    Raises `InputError` for a bad target, mask, name, solver, encoding, loss or ``starts``.
    """
    t0 = time.perf_counter()
    solver = solver_of(solver, rtol, atol)
    if not (isinstance(starts, int) and starts >= 1):
        raise InputError(f"starts: expected an integer >= 1, got {starts!r}")
    loss, loss_scale = check_loss(loss, loss_scale)
    if isinstance(fit, str):
        fit = [fit]
    if isinstance(scene, Capture):
        if target is not None:
            raise InputError(f"target: a capture brings its own targets; expected None, got a {type(target).__name__}")
        hold = list(scene.holds) if hold is None and any(scene.holds) else hold
        scene, target, encoding = list(scene.scenes), list(scene.targets), list(scene.encodings)
    several = isinstance(scene, (list, tuple))
    scenes = list(scene) if several else [scene]
    if several and not scenes:
        raise InputError("scene: expected at least one scene, got an empty list")
    if several and not isinstance(target, (list, tuple)):
        got = type(target).__name__
        raise InputError(f"target: expected a list of {len(scenes)} targets (one per scene), got a {got}")
    targets = _as_list(target, len(scenes), "target")
    masks = _as_list(mask, len(scenes), "mask")
    encodings = [check_encoding(e) for e in _as_list(encoding, len(scenes), "encoding")]
    if moves_geometry(fit):
        if starts != 1:
            raise InputError(f"starts: a fit that moves geometry runs one start, from the scene's values; got {starts}")
        if solver.minimiser:
            raise InputError(  # the type's name: an optimistix solver's repr runs over several lines
                f"solver: a fit that moves geometry expects a least-squares solver, got {type(solver.optx).__name__}"
            )
        odd = next((e for e in encodings if e != "linear"), "linear")
        if loss != "l2" or odd != "linear":
            raise InputError(
                f"loss, encoding: a fit that moves geometry fits a linear target by least squares; expected l2 and "
                f"linear, got {loss} and {odd}"
            )
        if several:
            if silhouette is not None:
                raise InputError("silhouette: a joint fit takes each image's silhouette from its alpha; expected None")
            if any(t is None for t in targets):
                raise InputError("target: expected an image (or a path) per scene to fit, got none for some")
            names = expand(fit)
            given = [None if g is None else expand([g] if isinstance(g, str) else g) for g in (shared, per_image)]
            shared_names, per_names = _split(names, *given, True)
            holds = _holds(hold, len(scenes), per_names)
            return fit_views(
                scenes, targets, shared_names, per_names, solver, masks=masks, holds=holds, max_steps=max_steps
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
    if any(t is None for t in targets):
        raise InputError("target: expected an image (or a path) to fit, got none")
    for s in scenes:
        check_fit_names(s, fit)
    shared_names, per_names = _split(fit, shared, per_image, several)
    holds = _holds(hold, len(scenes), per_names)
    own_names = tuple(tuple(n for n in per_names if n not in h) for h in holds)
    loaded = [load_target(s, t, m, e) for s, t, m, e in zip(scenes, targets, masks, encodings)]
    bases = [params_for(s, fit) for s in scenes]
    rng = np.random.default_rng(seed)
    own0 = tuple({n: np.asarray(b[n], np.float32) for n in names} for b, names in zip(bases, own_names))
    inits = [{n: np.asarray(bases[0][n], np.float32) for n in shared_names}]
    inits += [{n: spread_start(n, bases[0][n], rng) for n in shared_names} for _ in range(starts - 1)]
    inits = [{"shared": i, "own": own0} for i in inits]
    # images of one geometry and view (the object under other lights) are one View, shaded as
    # one vmap; the solve is traced while the per-pixel geometry compiles, once per View
    groups: dict = {}
    for i, s in enumerate(scenes):
        key = (s.shading, own_names[i], geometry_key(s)) if several else i
        groups.setdefault(key, []).append(i)
    ahead_fixed = [fixed_ahead(scenes[idx[0]]) for idx in groups.values()]
    views = tuple(
        _view(scenes[idx[0]].shading, shared_names + own_names[idx[0]], info, [bases[i] for i in idx],
              [loaded[i] for i in idx], tuple(idx))
        for idx, (info, _) in zip(groups.values(), ahead_fixed)
    )  # fmt: skip
    problem = Problem(views, shared_names, own_names, solver, max_steps, loss, jnp.float32(loss_scale))
    _, solve_compiled = ahead(_solve, problem, inits[0])
    problem = dataclasses.replace(
        problem, views=tuple(dataclasses.replace(v, fixed=now()) for v, (_, now) in zip(problem.views, ahead_fixed))
    )
    solve_compiled.result()
    best = None
    it = inits
    if starts > 1 and progress:
        from tqdm import tqdm

        it = tqdm(inits, desc="fit starts", unit="start", leave=False)
    for init in it:  # float32 numpy: the spread starts are too
        natural, result, ok, steps, rss, rss_views, jacs, images = _solve(problem, init)
        rss = float(rss)
        if best is None or rss < best[0]:
            best = (rss, init, natural, result, bool(ok), int(steps), rss_views, jacs, images)
    rss, init, natural, result, success, steps, rss_views, jacs, images = best
    rss_views, jacs, images = (_by_image(problem, jax.device_get(x)) for x in (rss_views, jacs, images))
    n_views = [int(t.mask.sum()) * 3 for t in loaded]
    stderr, warns = _joint_errors(shared_names, natural, jacs, rss, sum(n_views), several)
    for w in warns:
        warnings.warn(w, UserWarning, stacklevel=outside_stacklevel())
    params = {n: np.asarray(v) for n, v in natural["shared"].items()}
    own = [{n: np.asarray(v) for n, v in o.items()} for o in natural["own"]]
    fitted = [fitted_scene(s, {**params, **o}) for s, o in zip(scenes, own)]
    view_results = None
    if several:
        view_results = [
            ViewResult(
                params=own[i],
                initial={n: np.asarray(v) for n, v in own0[i].items()},
                stderr=stderr[1][i],
                loss=float(rss_views[i]) / n_views[i],
                saturated=loaded[i].saturated,
                image=np.asarray(images[i]),
                scene=fitted[i],
            )
            for i in range(len(scenes))
        ]
    return FitResult(
        params=params if several else {**params, **own[0]},
        initial={n: np.asarray(v) for n, v in init["shared"].items()},
        stderr=stderr[0],
        loss=rss / sum(n_views),
        steps=steps,
        success=success,
        message="" if success else str(optx.RESULTS[result]),
        seconds=time.perf_counter() - t0,
        image=np.asarray(images[0]),
        starts=starts,
        scene=fitted[0],
        saturated=sum(t.saturated for t in loaded),
        warnings=tuple(warns),
        views=view_results,
    )


def _view(config, names, fixed, bases, targets, members) -> View:
    """The `View` of the images ``members`` (their parameters ``bases`` and `Target` s), which
    share ``fixed``: rows stacked on the host where there are several."""
    if len(members) == 1:
        return View(config, names, fixed, bases[0], *target_to_device(targets[0].image, targets[0].mask), members)
    base = {n: jax.device_put(np.stack([np.asarray(b[n]) for b in bases])) for n in bases[0]}
    target, mask = target_to_device(np.stack([t.image for t in targets]), np.stack([t.mask for t in targets]))
    return View(config, names, fixed, base, target, mask, members)


def _joint_errors(shared, natural, jacs, rss, n_obs, several) -> tuple[tuple[dict, list[dict]], list[str]]:
    """The standard errors of a fit's shared parameters and of each view's own (`_standard_errors`),
    from each view's Jacobian (a dict per view, `_value_and_jacobian`): J^T J by blocks, the
    shared columns summed over the views and each view's own columns only in its rows."""
    entries = [(n, n, natural["shared"][n]) for n in shared]
    index = []  # per view: the entries of its columns, shared then its own
    for i, o in enumerate(natural["own"]):
        index.append(list(range(len(shared))) + list(range(len(entries), len(entries) + len(o))))
        entries += [(f"{n} (image {i + 1})" if several else n, n, v) for n, v in o.items()]
    offsets = np.concatenate([[0], np.cumsum([int(np.size(e[2])) for e in entries])]).astype(int)
    jtj = np.zeros((offsets[-1], offsets[-1]))
    for idx, jac, o in zip(index, jacs, natural["own"]):
        cols = np.concatenate([np.arange(offsets[j], offsets[j + 1]) for j in idx])
        J = np.concatenate([np.asarray(jac[n], np.float64) for n in (*shared, *o)], axis=1)
        jtj[np.ix_(cols, cols)] += J.T @ J
    se, warns = _standard_errors(entries, jtj, rss, n_obs)
    shared_se = {n: se[k] for k, n in enumerate(shared)}
    own_se = [{n: se[j] for n, j in zip(o, idx[len(shared) :])} for idx, o in zip(index, natural["own"])]
    if not several:
        shared_se.update(own_se[0])
    return (shared_se, own_se), warns


__all__ = [
    "LOSSES",
    "FitResult",
    "Problem",
    "SOLVERS",
    "Solver",
    "View",
    "ViewResult",
    "check_loss",
    "fit",
    "robust",
    "solver_of",
    "target_and_mask",
    "target_to_device",
]
