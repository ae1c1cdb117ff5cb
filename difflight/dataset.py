"""Fitting a whole dataset (``data_gen``'s layout): one compiled solve per shape class, over the
JAX devices present.

Samples that share a mesh, size, camera and interpolation form a group, which is rasterized once.
Each sample is then one solve of `difflight.fit`'s (`difflight.fitting._solve`), and samples whose
problems have the same static fields and shapes (a *shape class*: the same interpolation, image
size and fragment count, whatever their model, light or camera) share one compiled solve. The
model and the light kind are data there (`difflight.reflect.by_index`, `ANY_LIGHT`), and every
solve fits the parameters that any sample fits: a model leaves those it does not read where they
are, and a sample reports its own. Each class's solve is traced here and compiled on
`difflight.xla.ahead`'s worker while the next is traced.

The samples are dealt to the devices present in turn (sample k to device k mod n), each device
solving its share one after another while the others do theirs: on a machine with several
devices (or several CPU devices through ``XLA_FLAGS=--xla_force_host_platform_device_count=N``)
each class compiles once per device. On several hosts, run one ``fit-dataset`` per host on its
share of the samples; there is no job scheduler of difflight's own.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import SingleDeviceSharding

from .errors import InputError
from .fitting import Problem, _solve, solver_of
from .image import read_png
from .parameters import DEFAULT_FIT, PARAM_NAMES, check_fit_names, start_values, with_defaults
from .pipeline import fixed_ahead, geometry_key, params_for
from .reflect import ANY_LIGHT, ANY_MODEL, LIGHT_KINDS, MODELS
from .scene import ShadingConfig, load_scene
from .target import target_and_mask
from .xla import ahead


def _load_manifest(root: str) -> dict:
    path = os.path.join(root, "manifest.json")
    if not os.path.isfile(path):
        raise InputError(f"dataset {root}: expected a folder with manifest.json (python -m data_gen.make), got none")
    try:
        with open(path) as fh:
            doc = json.load(fh)
        samples = doc["samples"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise InputError(f"dataset {root}: expected a data_gen manifest.json, got {exc}") from None
    if not samples:
        raise InputError(f"dataset {root}: expected at least one sample, got none")
    return doc


def _group_key(scene):
    """What a group's rasterization depends on: the interpolation and the geometry."""
    return (scene.material.interp, *geometry_key(scene))


def _solved_names(samples) -> tuple:
    """The parameters any sample fits, in `PARAM_NAMES`' order: what every solve fits."""
    fitted = {n for _, _, names in samples for n in names}
    return tuple(n for n in PARAM_NAMES if n in fitted)


def _base(start, names) -> dict:
    """The parameters a shading of any model and light kind reads, at the scene's values, with
    the indices that choose its model and light (`difflight.reflect.by_index`, `ANY_LIGHT`)."""
    return {
        **start_values(start, ("light_direction", "light_position")),
        **params_for(start, names),
        "model_index": np.int32(MODELS.index(start.material.model)),
        "light_index": np.int32(LIGHT_KINDS.index(start.light.kind)),
    }


def _shapes(tree, device):
    """``tree``'s arrays as ``jax.ShapeDtypeStruct`` s (on ``device`` where given), for `ahead`."""
    sharding = None if device is None else SingleDeviceSharding(device)
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), jnp.result_type(x), sharding=sharding), tree)


def _class_key(args, device) -> tuple:
    """What a compiled solve is specific to: the static fields of its arguments and the shapes and
    types of their arrays (a sample's shape class), and its device."""
    leaves, tree = jax.tree.flatten(args)
    return (tree, tuple((np.shape(x), jnp.result_type(x)) for x in leaves), device)


class _Job(NamedTuple):
    """One sample's fit: its manifest entry, start scene and fitted names, its group's `Fixed`
    (made on first call), its problem (traced against the `Fixed`'s shapes) and initial values,
    its device, its shape class and its number of fitted pixels."""

    entry: dict
    start: object
    names: tuple
    fixed: Callable
    problem: Problem
    init: dict
    device: object
    key: tuple
    pixels: float


def fit_dataset(
    root: str,
    fit: list[str] | None = None,
    solver: str = "lm",
    max_steps: int = 256,
    rtol: float = 1e-4,
    atol: float = 1e-6,
    target: str = "target_gl",
    devices=None,
) -> dict:
    """Fit every sample of a dataset; returns {"samples": [...], "devices": n, "seconds": t}.

    root: the dataset's folder (`python -m data_gen.make`, with its manifest.json). fit: the
    parameters to fit (default: the model's material parameters, `DEFAULT_FIT`). solver: a
    solver name or an optimistix instance, as `difflight.fit` takes; max_steps, rtol, atol: its
    step limit and tolerances. target: which image of each sample to fit (``target_gl``, the
    driver's, or ``target_difflight``). devices: the JAX devices to deal the fits to (default:
    this process's, ``jax.local_devices()``). Each sample starts from the lecture's defaults for
    what is fitted; the rest (light, geometry) is the sample's own. Per sample: id, model,
    interp, light, params, true, loss, steps, success. "solves": how many solves it compiled (its
    shape classes, on each device).
    """
    t0 = time.perf_counter()
    doc = _load_manifest(root)
    devices = list(devices if devices is not None else jax.local_devices())
    # one device, the default: arrays left uncommitted, as `difflight.fit` leaves them
    placed = devices if len(devices) > 1 or devices[0] != jax.devices()[0] else [None]
    chosen = solver_of(solver, rtol, atol)  # a bad solver is refused before any work
    samples = []
    for entry in doc["samples"]:
        true = load_scene(os.path.join(root, entry["scene"]))
        names = tuple(check_fit_names(true, fit or DEFAULT_FIT[true.material.model]))
        samples.append((entry, with_defaults(true, names), names))  # the fitted ones at the lecture's
    solved = _solved_names(samples)
    groups: dict = {}
    for sample in samples:
        groups.setdefault(_group_key(sample[1]), []).append(sample)
    # each group rasterized (its per-pixel geometry compiling meanwhile), each sample's problem
    # made against its shapes and dealt to a device
    jobs, classes = [], {}
    for members in groups.values():
        info, fixed = fixed_ahead(members[0][1])
        fixed = functools.cache(fixed)
        for entry, start, names in members:
            tf, m = target_and_mask(start, read_png(os.path.join(root, entry[target])), None)
            base = _base(start, solved)
            config = ShadingConfig(ANY_MODEL, start.material.interp, ANY_LIGHT)
            problem = Problem.single(config, solved, chosen, max_steps, info, base, tf, m.astype(np.float32))
            init = {"shared": {n: np.asarray(base[n], np.float32) for n in solved}, "own": ({},)}
            device = placed[len(jobs) % len(placed)]
            key = _class_key((problem, init), device)
            classes.setdefault(key, []).append(len(jobs))
            jobs.append(_Job(entry, start, names, fixed, problem, init, device, key, float(m.sum())))
    # each class's solve traced here and compiled on the worker while the next is traced
    compiled = {}
    for key, idx in classes.items():
        job = jobs[idx[0]]
        compiled[key] = ahead(_solve, *_shapes((job.problem, job.init), job.device))[1]
    pending = []
    for job in jobs:
        (view,) = job.problem.views
        problem = dataclasses.replace(job.problem, views=(dataclasses.replace(view, fixed=job.fixed()),))
        solve = compiled[job.key].result()
        natural, _, ok, steps, rss, *_ = solve(*jax.device_put((problem, job.init), job.device))  # devices at once
        pending.append((natural["shared"], ok, steps, rss))
    out = []
    for job, (natural, ok, steps, rss) in zip(jobs, jax.device_get(pending)):
        out.append(
            {
                "id": job.entry["id"],
                "model": job.start.shading.model,
                "interp": job.start.shading.interp,
                "light": job.start.shading.light,
                "params": {n: np.asarray(natural[n]).tolist() for n in job.names},
                "true": {n: job.entry["params"].get(n) for n in job.names},
                "loss": float(rss) / (job.pixels * 3),
                "steps": int(steps),
                "success": bool(ok),
            }
        )
    out.sort(key=lambda x: x["id"])
    return {
        "samples": out,
        "devices": len(devices),
        "solves": len(compiled),
        "seconds": time.perf_counter() - t0,
        "root": os.path.basename(os.path.abspath(root)),
    }


__all__ = ["DEFAULT_FIT", "fit_dataset"]
