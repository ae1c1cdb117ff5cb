"""Fitting a whole dataset (``data_gen``'s layout) in batches, over the JAX devices present.

Samples that share a mesh, size, camera, model, interpolation and light kind form a group: the
group is rasterized once and all its targets are fitted by one compiled solve
(`difflight.fitting.solve_batch` over the devices, one fit per device at a time: `_solve_rows`).
Its device axis is sharded over the devices present (``jax.sharding``), so on a machine with
several devices (or several CPU devices through
``XLA_FLAGS=--xla_force_host_platform_device_count=N``) each device fits its share. On several
hosts, call ``jax.distributed.initialize()`` first in each process; ``jax.devices()`` then
lists every host's devices and the same code shards over all of them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import numpy as np
import optimistix as optx
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .errors import InputError
from .fitting import Problem, solve_batch, solver_of
from .image import read_png
from .parameters import DEFAULT_FIT, check_fit_names, to_unconstrained, with_defaults
from .pipeline import fixed_of, geometry_key, params_for
from .scene import load_scene
from .target import target_and_mask
from .xla import jit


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


def _group_key(scene, names):
    return (scene.shading, tuple(names), *geometry_key(scene))


@jit
def _solve_rows(problem: Problem, u0):
    """`solve_batch` on each row of (rows, devices, ...) arrays in turn (the one view's ``base``,
    ``target``, ``mask`` and ``u0``), so that each device solves one fit at a time: given
    several, LAPACK's batched QR (jaxlib 0.10.2, in each Levenberg-Marquardt step) splits them into
    tasks for XLA's CPU thread pool and waits for them on a thread of that pool; with every device
    waiting so, no thread is left to run the tasks."""

    (view,) = problem.views

    def row(r):
        base, target, mask, u = r
        return solve_batch(
            dataclasses.replace(problem, views=(dataclasses.replace(view, base=base, target=target, mask=mask),)), u
        )

    return jax.lax.map(row, (view.base, view.target, view.mask, u0))


def _stack(items: list, shard: NamedSharding):
    """The samples ``items`` (pytrees of one shape) as (rows, devices, ...) arrays on ``shard``:
    sample k in row k // devices, column k % devices; the last sample fills the last row."""
    d = shard.mesh.size
    rows = -(-len(items) // d)
    idx = [min(k, len(items) - 1) for k in range(rows * d)]
    return jax.tree_util.tree_map(
        lambda *xs: jax.device_put(
            np.stack([np.asarray(xs[i]) for i in idx]).reshape(rows, d, *np.shape(xs[0])), shard
        ),
        *items,
    )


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
    driver's, or ``target_difflight``). devices: the JAX devices to shard the fits over (default:
    all). Each sample starts from the lecture's defaults for what is fitted; the rest (light,
    geometry) is the sample's own. Per sample: id, model, interp, params, true, loss, steps,
    success.
    """
    t0 = time.perf_counter()
    doc = _load_manifest(root)
    devices = list(devices if devices is not None else jax.devices())
    chosen = solver_of(solver, rtol, atol)  # a bad solver is refused before any work
    groups: dict = {}
    for entry in doc["samples"]:
        true = load_scene(os.path.join(root, entry["scene"]))
        names = check_fit_names(true, fit or DEFAULT_FIT[true.material.model])
        groups.setdefault(_group_key(true, names), []).append((entry, true, names))
    mesh = Mesh(np.array(devices), ("batch",))
    shard = NamedSharding(mesh, PartitionSpec(None, "batch"))  # (rows, devices, ...): one column a device
    out = []
    for members in groups.values():
        entries, trues, names = [m[0] for m in members], [m[1] for m in members], members[0][2]
        starts = [with_defaults(t, names) for t in trues]  # the fitted ones at the lecture's
        first = starts[0]
        fixed = fixed_of(first)
        cfg = first.shading
        bases, tgts, masks, u0s = [], [], [], []
        for e, s in zip(entries, starts):
            tf, m = target_and_mask(s, read_png(os.path.join(root, e[target])), None)
            base = params_for(s, names)
            bases.append(base)
            tgts.append(tf)
            masks.append(m.astype(np.float32))
            u0s.append({n: to_unconstrained(n, base[n]) for n in names})
        base, tgt, mask = (_stack(x, shard) for x in (bases, tgts, masks))
        problem = Problem.single(cfg, names, chosen, max_steps, fixed, base, tgt, mask)
        natural, result, steps, rss = _solve_rows(problem, _stack(u0s, shard))
        ok = result == optx.RESULTS.successful
        if jax.process_count() > 1:  # several hosts: gather every host's shards (untested here: one host)
            from jax.experimental import multihost_utils

            natural, steps, rss, ok = multihost_utils.process_allgather((natural, steps, rss, ok), tiled=True)
        natural, steps, rss, ok = jax.tree_util.tree_map(
            lambda x: np.asarray(x).reshape(-1, *np.shape(x)[2:]), jax.device_get((natural, steps, rss, ok))
        )
        for k, e in enumerate(entries):
            nobs = float(masks[k].sum()) * 3
            out.append(
                {
                    "id": e["id"],
                    "model": cfg.model,
                    "interp": cfg.interp,
                    "light": cfg.light,
                    "params": {nm: np.asarray(natural[nm][k]).tolist() for nm in names},
                    "true": {nm: e["params"].get(nm) for nm in names},
                    "loss": float(rss[k]) / nobs,
                    "steps": int(steps[k]),
                    "success": bool(ok[k]),
                }
            )
    out.sort(key=lambda x: x["id"])
    return {
        "samples": out,
        "devices": len(devices),
        "seconds": time.perf_counter() - t0,
        "root": os.path.basename(os.path.abspath(root)),
    }


__all__ = ["DEFAULT_FIT", "fit_dataset"]
