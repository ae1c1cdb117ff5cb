"""Recovery over a `data_gen` dataset, fitted in batches by `difflight fit-dataset`.

    python -m experiments.dataset_recovery [--n 40] [--noise SIGMA]
        # -> experiments/out/dataset_recovery/ (the dataset, results.json, recovery.png)

Per model and interpolation: the share of fits that converged, the median and worst errors of
the colour and of shininess / k, the steps, and the time of the whole batched run.
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np

from difflight.dataset import fit_dataset

from .common import make_dataset, out_path, pyplot, save_figure


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.dataset_recovery")
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--noise", type=float, default=0.0)
    args = ap.parse_args(argv)
    root = make_dataset("dataset_recovery", "--n", str(args.n), "--noise", str(args.noise))
    res = fit_dataset(root)
    with open(out_path("dataset_recovery", "results.json"), "w") as fh:
        json.dump(res, fh, indent=2, sort_keys=True)
    groups = collections.defaultdict(list)
    for s in res["samples"]:
        groups[(s["model"], s["interp"])].append(s)
    print(
        f"# {len(res['samples'])} samples, noise {args.noise:g}, {res['devices']} device(s), "
        f"{res['seconds']:.1f} s in all"
    )
    print(
        "| model | interp | samples | converged | colour err median / max (1/255) "
        "| shininess or k err median / max | steps median |"
    )
    print("|---|---|---|---|---|---|---|")
    plot = []
    for (model, interp), ss in sorted(groups.items()):
        ce = [255 * float(np.max(np.abs(np.subtract(s["params"]["color"], s["true"]["color"])))) for s in ss]
        other = [k for k in ("shininess", "k") if k in ss[0]["params"]]
        oe = (
            [
                abs(s["params"][other[0]] - s["true"][other[0]])
                / (s["true"][other[0]] if other[0] == "shininess" else 1.0)
                for s in ss
            ]
            if other
            else []
        )
        ok = sum(s["success"] for s in ss)
        oe_s = (
            f"{np.median(oe):.2e} / {np.max(oe):.2e} ({'relative' if other[0] == 'shininess' else 'absolute'})"
            if other
            else "-"
        )
        print(
            f"| {model} | {interp} | {len(ss)} | {ok}/{len(ss)} | {np.median(ce):.3f} / {np.max(ce):.3f} | {oe_s} | "
            f"{int(np.median([s['steps'] for s in ss]))} |"
        )
        plot.append((f"{model}\n{interp}", ce))
    plt = pyplot()
    fig, a = plt.subplots(figsize=(10, 4))
    a.boxplot([c for _, c in plot], tick_labels=[n for n, _ in plot])
    a.set_ylabel("colour error, worst channel (1/255)")
    a.set_title(f"recovery over a data_gen dataset ({len(res['samples'])} samples, noise {args.noise:g})")
    save_figure(fig, "dataset_recovery", "recovery.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
