"""Shared set-up for the experiments: output folder and the lecture's torus scene."""

from __future__ import annotations

import os

import difflight as dl

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "out")


def out_path(*parts: str) -> str:
    path = os.path.join(OUT, *parts)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return path


def torus(model: str = "phong", interp: str = "phong", size: int = 128) -> dl.Scene:
    """The lecture's ex11_02 torus (directional light (2, -1, -1), ambient 0) at a given size."""
    return dl.preset("ex11_02").with_overrides(model=model, interp=interp, size=(size, size))


def without_compilation_cache(env=None) -> dict:
    """``env`` (the process's environment by default) without JAX's persistent-cache variables:
    for a command measured cold, or one that keeps its own cache (``~/.cache/difflight/jax``)."""
    env = os.environ if env is None else env
    return {k: v for k, v in env.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE"))}


def write_json(path: str, doc, indent: int = 2) -> str:
    """Write ``doc`` as JSON to ``path``, print the path, and return it."""
    import json

    with open(path, "w") as fh:
        json.dump(doc, fh, indent=indent)
    print(path)
    return path


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, *parts: str) -> str:
    """Lay out, save under experiments/out/ at 110 dpi, print the path, and return it."""
    fig.tight_layout()
    path = out_path(*parts)
    fig.savefig(path, dpi=110)
    print(path)
    return path


def make_dataset(name: str, *flags: str) -> str:
    """Write a `data_gen` dataset to experiments/out/NAME/dataset (replacing one there); its path."""
    from data_gen.make import main as make

    root = os.path.join(OUT, name, "dataset")
    os.makedirs(os.path.dirname(root), exist_ok=True)
    if make(["--out", root, "--quiet", "--force", *flags]) != 0:
        raise SystemExit(f"data_gen.make failed for {root}")
    return root
