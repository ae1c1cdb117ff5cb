"""Loss landscapes: the image loss, and its derivative, along one parameter or over a pair.

``difflight landscape SCENE.toml --target TARGET.png --param shininess --range 1:200`` shows a
student what a fit sees: how sharply the loss dips at the true shininess, where it goes flat,
where the derivative changes sign. The whole sweep is one batched render (`jax.vmap`, in
chunks by `jax.lax.map`), not a Python loop; geometry is rasterized once.

A parameter is a name of `difflight.params_of` (``shininess``, ``k``, ...) or one component
of a vector, ``color.r``, ``ambient.g``, ``light_direction.x`` (``r g b`` or ``x y z``).
"""

from __future__ import annotations

import csv
import os

import jax
import jax.numpy as jnp
import numpy as np

from .errors import InputError
from .parameters import BY_NAME, SCALARS, VECTORS, read_by
from .pipeline import fixed_of, params_of, shade
from .scene import Scene
from .target import target_and_mask, target_to_device
from .xla import jit

_COMPONENT = {"r": 0, "g": 1, "b": 2, "x": 0, "y": 1, "z": 2}


def parse_param(scene: Scene, spec: str) -> tuple[str, int | None]:
    """A ``--param`` spec as (name, component index or None): ``"shininess"`` gives
    ("shininess", None), ``"color.r"`` ("color", 0), ``"toon_levels.3"`` ("toon_levels", 3).

    scene: the `Scene` whose model and light kind must read the parameter. spec: a scalar's name
    (`difflight.parameters.SCALARS`) or a vector's (`VECTORS`) with ``.r .g .b``, ``.x .y .z`` or
    an index. Raises `InputError` otherwise.
    """
    name, _, comp = spec.strip().partition(".")
    used = read_by(scene.material.model, scene.light.kind)
    if name in SCALARS and not comp:
        index = None
    elif name in VECTORS and (comp in _COMPONENT or comp.isdigit()):
        index = _COMPONENT[comp] if comp in _COMPONENT else int(comp)
        size = BY_NAME[name].shape[0]
        if index >= size:
            raise InputError(f"--param: expected a component of {name} from 0 to {size - 1}, got {spec!r}")
    else:
        raise InputError(
            f"--param: expected one of {', '.join(SCALARS)}, or a component of {', '.join(VECTORS)} "
            f"(such as color.r, light_direction.x or toon_levels.3), got {spec!r}"
        )
    if name not in used:
        raise InputError(
            f"--param: {name} is not used by the {scene.material.model} model with a {scene.light.kind} light; "
            f"expected one of {', '.join(sorted(used))}"
        )
    return name, index


def _set(p: dict, name: str, index: int | None, v):
    return {**p, name: v if index is None else p[name].at[index].set(v)}


def landscape(scene: Scene, target, params: list[str], values: np.ndarray, mask=None, chunk: int = 16):
    """Loss and gradient at each row of ``values``, the other parameters at the scene's values.

    scene: the `Scene` (geometry, camera, the parameters not swept). target: as `difflight.fit`
    takes it ((H, W, 3) or RGBA image, or a PNG path; `difflight.fitting.target_and_mask`).
    params: one or two specs for `parse_param` (``["shininess"]``, ``["color.r", "k"]``).
    values: (S,) for one parameter, (S, 2) for a pair, float. mask: (H, W) bool, the pixels
    counted; None: all (with an RGBA target's alpha). chunk: rows rendered at once (`jax.lax.map`'s
    batch size; memory grows with it).

    Returns (loss (S,), grad (S,) or (S, 2)), float32; the loss is the mean squared error per
    masked channel, in [0, 1] units, as `difflight.fit` minimizes.
    """
    specs = tuple(parse_param(scene, s) for s in params)
    tf, m = target_and_mask(scene, target, mask)
    vals = (
        np.asarray(values, np.float32).reshape(len(values), -1)
        if len(specs) > 1
        else np.asarray(values, np.float32).reshape(-1)
    )
    lv, gv = _sweep(
        scene.shading, specs, chunk, fixed_of(scene), params_of(scene), *target_to_device(tf, m), jax.device_put(vals)
    )
    return np.asarray(lv), np.asarray(gv)


@jit(static_argnums=(0, 1, 2))
def _sweep(config, specs, chunk, fixed, base, target, mask, vals):
    """`landscape`'s loss and gradient at each row of ``vals``, ``chunk`` rows at a time (one
    compiled function for all calls of the same shapes)."""
    n = jnp.sum(mask) * 3

    def loss(v):
        p = base
        for (name, index), x in zip(specs, jnp.atleast_1d(v)):
            p = _set(p, name, index, x)
        r = (shade(config, fixed, p) - target) * mask[..., None]
        return jnp.sum(r * r) / n

    return jax.lax.map(jax.value_and_grad(loss), vals, batch_size=chunk)


def parse_range(text: str, log: bool) -> tuple[float, float]:
    """``--range LO:HI`` as (lo, hi), finite with lo < hi (and lo > 0 where ``log``: a log
    scale). Raises `InputError` otherwise."""
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        raise InputError(f"--range: expected LO:HI such as 1:200, got {text!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo) or (log and lo <= 0):
        raise InputError(f"--range: expected finite LO < HI{' with LO > 0 for --log' if log else ''}, got {text!r}")
    return lo, hi


def grid(lo: float, hi: float, steps: int, log: bool) -> np.ndarray:
    """``steps`` values from ``lo`` to ``hi`` inclusive, (steps,) float64: evenly spaced, or
    geometrically where ``log``."""
    return np.geomspace(lo, hi, steps) if log else np.linspace(lo, hi, steps)


def write_outputs(
    out_dir: str,
    params: list[str],
    values: np.ndarray,
    loss: np.ndarray,
    grad: np.ndarray,
    true=None,
    log: bool = False,
) -> list[str]:
    """Write landscape.csv and landscape.png (matplotlib) into ``out_dir``
    (made if missing), each atomically; returns their paths.

    params: the specs swept (the column names). values, loss, grad: as `landscape` took and gave
    them ((S,) or (S, 2); a pair's S is a square, steps x steps, for the map). true: the true
    values, one per parameter, marked on the plot; None: none. log: a log scale on the
    parameter's axis (for a pair, the second's).
    """
    os.makedirs(out_dir, exist_ok=True)
    csv_path = os.path.join(out_dir, "landscape.csv")
    with open(csv_path + ".tmp", "w", newline="") as fh:
        w = csv.writer(fh)
        if len(params) == 1:
            w.writerow([params[0], "loss", f"dloss_d{params[0]}"])
            for v, lo, g in zip(values, loss, grad):
                w.writerow([f"{v:.9g}", f"{lo:.9g}", f"{g:.9g}"])
        else:
            w.writerow([*params, "loss", *(f"dloss_d{p}" for p in params)])
            for v, lo, g in zip(values, loss, grad):
                w.writerow([*(f"{x:.9g}" for x in v), f"{lo:.9g}", *(f"{x:.9g}" for x in g)])
    os.replace(csv_path + ".tmp", csv_path)
    png_path = os.path.join(out_dir, "landscape.png")
    _plot(png_path, params, values, loss, grad, true, log)
    return [csv_path, png_path]


def _plot(path, params, values, loss, grad, true, log):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if len(params) == 1:
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        a1.plot(values, loss, color="C0")
        a1.set_ylabel("loss (MSE)")
        a2.plot(values, grad, color="C1")
        a2.axhline(0.0, color="0.6", lw=0.8)
        a2.set_ylabel(f"d loss / d {params[0]}")
        a2.set_xlabel(params[0])
        for a in (a1, a2):
            if log:
                a.set_xscale("log")
            if true is not None:
                a.axvline(true[0], color="C3", ls="--", lw=1, label=f"true {params[0]} = {true[0]:g}")
        if true is not None:
            a1.legend()
    else:
        steps = int(round(np.sqrt(len(values))))
        fig, a = plt.subplots(figsize=(7, 6))
        x = values[:, 0].reshape(steps, steps)
        y = values[:, 1].reshape(steps, steps)
        im = a.pcolormesh(x, y, np.log10(np.maximum(loss.reshape(steps, steps), 1e-12)), shading="auto", cmap="viridis")
        fig.colorbar(im, ax=a, label="log10 loss")
        a.set_xlabel(params[0])
        a.set_ylabel(params[1])
        if log:
            a.set_yscale("log")
        if true is not None:
            a.plot([true[0]], [true[1]], "r+", ms=14, mew=2, label="true")
            a.legend()
    fig.tight_layout()
    fig.savefig(path + ".tmp.png", dpi=110)
    plt.close(fig)
    os.replace(path + ".tmp.png", path)
