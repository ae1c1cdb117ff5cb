"""Recovery error against noise, beside the standard errors the fit reports.

    python -m experiments.noise [--seeds 4]      # -> experiments/out/noise.png and a table

A Phong sphere (random true colour, shininess, light direction; `experiments.recovery`),
targets from the GL driver's float output plus Gaussian noise of sigma 0..16/255, quantized to
8 bits; the fit starts from the lecture's defaults. For each sigma: the mean absolute error of
shininess and of the colour, and the mean standard error reported for them.
"""

from __future__ import annotations

import argparse

import numpy as np

import difflight as dl

from .common import pyplot, save_figure
from .recovery import noisy_target, true_and_start

SIGMAS = (0.0, 1 / 255, 2 / 255, 4 / 255, 8 / 255, 16 / 255)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.noise")
    ap.add_argument("--seeds", type=int, default=4)
    args = ap.parse_args(argv)
    rows = []
    print(
        "| sigma (1/255) | shininess error | shininess std. error | colour error (1/255) "
        "| colour std. error (1/255) | converged |"
    )
    print("|---|---|---|---|---|---|")
    for sigma in SIGMAS:
        es, ss, ec, sc, ok = [], [], [], [], 0
        for seed in range(args.seeds):
            true, start, names = true_and_start("phong", "phong", seed)
            target = noisy_target(true, sigma, seed=100 + seed) if sigma else noisy_target(true, 0.0)
            res = dl.fit(start, target, fit=names)
            ok += res.success
            es.append(abs(float(res.params["shininess"]) - true.material.shininess))
            ss.append(float(res.stderr["shininess"]))
            ec.append(float(np.abs(res.params["color"] - np.asarray(true.material.color)).mean()))
            sc.append(float(np.mean(res.stderr["color"])))
        rows.append((sigma, np.mean(es), np.mean(ss), np.mean(ec), np.mean(sc)))
        print(
            f"| {sigma * 255:.0f} | {np.mean(es):.4f} | {np.mean(ss):.4f} | {np.mean(ec) * 255:.4f} "
            f"| {np.mean(sc) * 255:.4f} | "
            f"{ok}/{args.seeds} |",
            flush=True,
        )
    r = np.array(rows)
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for a, e, s, title in ((a1, r[:, 1], r[:, 2], "shininess"), (a2, r[:, 3] * 255, r[:, 4] * 255, "colour (1/255)")):
        a.plot(r[:, 0] * 255, e, "o-", label="mean |error|")
        a.plot(r[:, 0] * 255, s, "s--", label="mean reported std. error")
        a.set_xlabel("noise sigma (1/255)")
        a.set_title(title)
        a.legend()
    save_figure(fig, "noise.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
