"""The shading parameters in one table, `PARAMETERS`, from which every list of names derives.

Each `Parameter` says what it is (name, shape), how a fit keeps it in bounds, which reflection
models and light kinds read it, whether `difflight.fit` may move it, and which field of a
`difflight.Scene` it is read from. A new parameter is one row here (and the shader and model
that read it, and its field in `difflight.Material` or `difflight.Light`); `PARAM_NAMES`,
`FITTABLE`, `BOUNDS`, `difflight.params_of`, the scene's validation and TOML, the fit's checks
and start values and the landscape's names all follow.

Bounds are kept by reparametrization (`to_unconstrained`, `from_unconstrained`): ``unit`` in
(0, 1) through a sigmoid, ``positive`` through exp, ``direction`` as a unit vector ``u / |u|``
(a fit pins the free scale with a residual ``|u|^2 - 1``), ``free`` as it is.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .errors import InputError
from .reflect import LIGHT_KINDS, MODELS

BOUND_KINDS = ("unit", "positive", "direction", "free")


class Parameter(NamedTuple):
    """One row of `PARAMETERS`.

    name: the key in `difflight.params_of`'s dict. shape: the array's shape (``()`` a scalar).
    bound: one of `BOUND_KINDS`. models, lights: the reflection models and light kinds whose
    shading reads it. fittable: whether `difflight.fit` may move it. section, field: where a
    `Scene` keeps it (``scene.material.color``: ``"material"``, ``"color"``); read: the
    attribute of that section that gives its value, where not ``field`` itself. default_fit:
    whether `fit_dataset` fits it when told nothing (the material's own parameters). tied: the
    parameter whose value it takes where the scene leaves its field None; `difflight.params_of`
    then leaves it out, so that the shading follows that parameter (a fitted colour tints the
    highlight, as in the lecture's shaders).
    """

    name: str
    shape: tuple[int, ...]
    bound: str
    models: tuple[str, ...]
    lights: tuple[str, ...]
    fittable: bool
    section: str
    field: str
    read: str | None = None
    default_fit: bool = False
    tied: str | None = None

    def value(self, scene) -> np.ndarray:
        """The scene's value of this parameter: float32, of `shape`."""
        return np.asarray(getattr(getattr(scene, self.section), self.read or self.field), np.float32)


PARAMETERS = (
    Parameter("color", (3,), "unit", MODELS, LIGHT_KINDS, True, "material", "color", default_fit=True),
    # Material.ambient None stands for the model's lecture default, which ambient_rgb gives
    Parameter("ambient", (3,), "unit", MODELS, LIGHT_KINDS, True, "material", "ambient", "ambient_rgb"),
    Parameter(
        "shininess", (), "positive", ("phong", "blinn"), LIGHT_KINDS, True, "material", "shininess", default_fit=True
    ),
    Parameter("k", (), "unit", ("minnaert",), LIGHT_KINDS, True, "material", "k", default_fit=True),
    # None: the highlight has the material colour (the lecture's shaders), `tied` to it
    Parameter(
        "specular",
        (3,),
        "unit",
        ("phong", "blinn"),
        LIGHT_KINDS,
        True,
        "material",
        "specular",
        "specular_rgb",
        tied="color",
    ),
    Parameter("toon_levels", (4,), "unit", ("toon",), LIGHT_KINDS, True, "material", "toon_levels"),
    # a step function of the light: its derivative is zero wherever it is defined
    Parameter("toon_thresholds", (3,), "unit", ("toon",), LIGHT_KINDS, False, "material", "toon_thresholds"),
    Parameter("light_direction", (3,), "direction", MODELS, ("directional",), True, "light", "direction"),
    Parameter("light_position", (3,), "free", MODELS, ("point",), True, "light", "position"),
    # scales the light's diffuse and specular terms, not the ambient colour (a material's)
    Parameter("light_intensity", (), "positive", MODELS, LIGHT_KINDS, True, "light", "intensity"),
)
BY_NAME = {p.name: p for p in PARAMETERS}
PARAM_NAMES = tuple(p.name for p in PARAMETERS)
FITTABLE = tuple(p.name for p in PARAMETERS if p.fittable)
BOUNDS = {p.name: p.bound for p in PARAMETERS if p.fittable}
SCALARS = tuple(p.name for p in PARAMETERS if p.shape == ())
VECTORS = tuple(p.name for p in PARAMETERS if p.shape != ())
BY_FIELD = {(p.section, p.field): p for p in PARAMETERS}
DEFAULT_FIT = {m: [p.name for p in PARAMETERS if p.default_fit and m in p.models] for m in MODELS}
_EPS = 1e-4


def read_by(model: str, light: str) -> tuple[str, ...]:
    """The parameters the shading of ``model`` under a ``light`` light reads, fittable or not."""
    return tuple(p.name for p in PARAMETERS if model in p.models and light in p.lights)


def used_parameters(scene) -> set[str]:
    """The fittable parameters the scene's model and light kind read (a `difflight.Scene`)."""
    return {n for n in read_by(scene.material.model, scene.light.kind) if BY_NAME[n].fittable}


def scene_values(scene) -> dict[str, np.ndarray]:
    """Every parameter a scene's light kind admits, float32 numpy arrays by name:
    what `difflight.params_of` returns (``light_direction`` for a directional light,
    ``light_position`` for a point light; the material's for every model), less a `tied` one
    that the scene leaves None."""
    return {p.name: p.value(scene) for p in PARAMETERS if scene.light.kind in p.lights and not _follows(scene, p)}


def _follows(scene, p: Parameter) -> bool:
    """Whether the scene leaves the tied parameter ``p`` None: it follows its `Parameter.tied`."""
    return p.tied is not None and getattr(getattr(scene, p.section), p.field) is None


def start_values(scene, names) -> dict[str, np.ndarray]:
    """The scene's values of the parameters ``names`` (float32 numpy), a tied one that the scene
    leaves None included (at the value it follows): where a fit starts."""
    return {n: BY_NAME[n].value(scene) for n in names}


def with_defaults(scene, names):
    """A copy of ``scene`` (a `difflight.Scene`) with the parameters ``names`` at the defaults of
    `difflight.Material` and `difflight.Light` (the lecture's), the rest as it was."""
    changes: dict = {}
    for n in names:
        p = BY_NAME[n]
        section = getattr(scene, p.section)
        default = {f.name: f.default for f in dataclasses.fields(section)}[p.field]
        changes.setdefault(p.section, {})[p.field] = default
    return dataclasses.replace(scene, **{s: dataclasses.replace(getattr(scene, s), **kw) for s, kw in changes.items()})


def check_fit_names(scene, names) -> tuple[str, ...]:
    """``names`` (an iterable of str) without repeats, checked: each fittable (`FITTABLE`) and
    read by the scene's model and light kind. Raises `InputError` naming the first that is not."""
    names = tuple(dict.fromkeys(names))
    if not names:
        raise InputError("fit: expected at least one parameter to fit, got none")
    for n in names:
        if n not in FITTABLE:
            raise InputError(f"fit: expected parameters among {', '.join(FITTABLE)}, got {n!r}")
    used = used_parameters(scene)
    for n in names:
        if n not in used:
            raise InputError(
                f"fit: {n} is not used by the {scene.material.model} model with a {scene.light.kind} light; "
                f"expected one of {', '.join(sorted(used))}"
            )
    return names


def to_unconstrained(name: str, x):
    """The unconstrained value ``u`` (same shape) whose `from_unconstrained` is ``x``, a natural
    value of the fittable parameter ``name``; a value on a bound is moved just inside it."""
    kind = BOUNDS[name]
    if kind == "unit":
        x = jnp.clip(x, _EPS, 1 - _EPS)
        return jnp.log(x) - jnp.log1p(-x)
    if kind == "positive":
        return jnp.log(jnp.maximum(x, _EPS))
    if kind == "direction":
        return x / jnp.linalg.norm(x)
    return x


def from_unconstrained(name: str, u):
    """The natural value of the fittable parameter ``name`` at the unconstrained ``u`` (same
    shape), within its bound; differentiable, with finite gradients (a zero direction stays zero)."""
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


def spread_start(name: str, x0, rng: np.random.Generator) -> np.ndarray:
    """A random start for a multi-start fit of ``name``, spread over its bound: a colour-like
    value uniform in (0.05, 0.95), a positive one log-uniform in (1, 200), a direction uniform on
    the sphere, a free one about ``x0`` (its current value) by half its size."""
    kind = BY_NAME[name].bound
    shape = np.shape(x0)
    if kind == "unit":
        return rng.uniform(0.05, 0.95, shape).astype(np.float32)
    if kind == "positive":
        return np.float32(np.exp(rng.uniform(np.log(1.0), np.log(200.0))))
    if kind == "direction":
        v = rng.normal(size=3)
        return (v / np.linalg.norm(v)).astype(np.float32)
    return (np.asarray(x0) + rng.normal(scale=max(1.0, float(np.linalg.norm(x0))) * 0.5, size=shape)).astype(np.float32)


__all__ = [
    "spread_start",
    "start_values",
    "BOUNDS",
    "BOUND_KINDS",
    "FITTABLE",
    "PARAMETERS",
    "PARAM_NAMES",
    "Parameter",
    "check_fit_names",
    "from_unconstrained",
    "read_by",
    "scene_values",
    "to_unconstrained",
    "used_parameters",
    "with_defaults",
]
