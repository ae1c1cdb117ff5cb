"""Shininess landscapes: Phong against Blinn, Gouraud against Phong interpolation.

    python -m experiments.landscapes      # -> experiments/out/landscapes/

The target is each configuration's own render at shininess 30 (everything else equal); the
loss (MSE) and its derivative are swept over shininess 1..200 (log spacing) in one batched
render per configuration. Prints where each minimum is and how sharp it is (the curvature of
the loss in log-shininess at the minimum).
"""

from __future__ import annotations

import numpy as np

import difflight as dl
from difflight import landscape as ls

from .common import pyplot, save_figure, torus

TRUE = 30.0
CONFIGS = [("phong", "phong"), ("blinn", "phong"), ("phong", "gouraud"), ("blinn", "gouraud")]


def main() -> int:
    s = np.geomspace(1.0, 200.0, 241)
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    print("| model | interpolation | argmin shininess | loss curvature d2L/d(log s)^2 at 30 | loss at s=200 / at s=1 |")
    print("|---|---|---|---|---|")
    for model, interp in CONFIGS:
        scene = torus(model, interp)
        target = dl.to_unorm8(dl.render_rgba(scene.with_overrides(shininess=TRUE)))
        loss, grad = ls.landscape(scene, target, ["shininess"], s)
        k = int(np.argmin(np.abs(s - TRUE)))
        logs = np.log(s)
        curv = np.gradient(np.gradient(loss, logs), logs)[k]
        print(f"| {model} | {interp} | {s[np.argmin(loss)]:.2f} | {curv:.3g} | {loss[-1] / loss[0]:.3g} |")
        a1.plot(s, loss, label=f"{model} / {interp}")
        a2.plot(s, grad, label=f"{model} / {interp}")
    for a in (a1, a2):
        a.axvline(TRUE, color="0.5", ls="--", lw=1)
        a.set_xscale("log")
    a1.set_yscale("log")
    a1.set_ylabel("loss (MSE)")
    a2.set_ylabel("d loss / d shininess")
    a2.set_xlabel("shininess")
    a1.legend()
    a1.set_title("torus (ex11_02), target at shininess 30")
    save_figure(fig, "landscapes", "shininess.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
