"""Model selection: fit all five reflection models to each target; how often does the right one win?

    python -m experiments.model_selection [--n 15]

Targets from a `data_gen` dataset (made here, in experiments/out/model_selection/), drawn by the
GL driver with noise sigma 2/255. Each target is fitted with every model (its material
parameters, from the lecture's defaults; the light is the sample's own) and the model with the
lowest loss is chosen, and, separately, the one with the lowest Bayesian information criterion
(Schwarz 1978), which charges log(n) per fitted parameter. Prints both confusion tables (true
model -> chosen model) and the share chosen correctly.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

import difflight as dl
from difflight.dataset import DEFAULT_FIT

from .common import make_dataset, pyplot, save_figure


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.model_selection")
    ap.add_argument("--n", type=int, default=15)
    ap.add_argument("--interp", default="phong")
    args = ap.parse_args(argv)
    root = make_dataset(
        "model_selection", "--n", str(args.n), "--interps", args.interp, "--noise", str(2 / 255), "--seed", "11"
    )
    with open(os.path.join(root, "manifest.json")) as fh:
        manifest = json.load(fh)
    models = list(dl.MODELS)
    by_loss = np.zeros((len(models), len(models)), int)
    by_bic = np.zeros((len(models), len(models)), int)
    for s in manifest["samples"]:
        true = dl.load_scene(os.path.join(root, s["scene"]))
        target = dl.read_png(os.path.join(root, s["target_gl"]))
        n_obs = int((target[..., 3] > 0).sum()) * 3
        losses, bics = [], []
        for m in models:
            start = true.with_overrides(model=m, **{n: getattr(dl.Material(model=m), n) for n in DEFAULT_FIT[m]})
            res = dl.fit(start, target, fit=DEFAULT_FIT[m])
            k = sum(int(np.size(v)) for v in res.params.values())
            losses.append(res.loss)
            bics.append(n_obs * np.log(res.loss) + k * np.log(n_obs))  # Schwarz's criterion
        i = models.index(s["model"])
        by_loss[i, int(np.argmin(losses))] += 1
        by_bic[i, int(np.argmin(bics))] += 1
    for title, conf in (("lowest loss", by_loss), ("lowest BIC (loss plus log(n) per parameter)", by_bic)):
        print(f"\nchosen by {title}:\n")
        print("| true \\ chosen | " + " | ".join(models) + " |")
        print("|---|" + "---|" * len(models))
        for i, m in enumerate(models):
            print(f"| {m} | " + " | ".join(str(x) for x in conf[i]) + " |")
        print(f"\nchosen correctly: {np.trace(conf)}/{conf.sum()} ({np.trace(conf) / conf.sum():.0%})")
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
    for a, (title, conf) in zip(axes, (("by lowest loss", by_loss), ("by lowest BIC", by_bic))):
        a.imshow(conf, cmap="Blues")
        for (r, c), v in np.ndenumerate(conf):
            a.text(c, r, str(v), ha="center", va="center", color="white" if v > conf.max() / 2 else "black")
        a.set_xticks(range(len(models)), models, rotation=30)
        a.set_yticks(range(len(models)), models)
        a.set_xlabel("chosen")
        a.set_ylabel("true")
        a.set_title(f"{title}: {np.trace(conf)}/{conf.sum()} right")
    save_figure(fig, "model_selection", "confusion.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
