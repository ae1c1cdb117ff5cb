"""`difflight fit-dataset` in a new process with an empty compilation cache, as a user's first run.

    python -m experiments.dataset_speed [--n 24] [--size 128x128] [--seed 5] [--rounds 2]
        [--rev REV] [--json OUT]

Writes the dataset once (``data_gen.make``), then per round runs ``difflight fit-dataset`` in a
new process whose home (where difflight keeps JAX's persistent compilation cache) is a new empty
folder: its wall seconds, the seconds ``fit_dataset`` reports, and the process's CPU seconds
(user and system, of it and its children); then once more with that cache warm. ``--rev``: the
same, in the same rounds, for another revision of this repository (checked out with ``git
worktree`` into a temporary folder), so that the two are measured on the machine's same state;
and how far its fits are from this one's.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from .common import without_compilation_cache, write_json

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(code_root: str, dataset: str, home: str, out: str) -> dict:
    """One ``difflight fit-dataset`` of ``code_root``'s code in a new process with ``home``."""
    env = {**without_compilation_cache(), "HOME": home, "PYTHONPATH": code_root, "JAX_PLATFORMS": "cpu"}  # HOME's cache
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "difflight.cli", "fit-dataset", dataset, "--json", out],
        cwd=code_root,
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"fit-dataset failed ({code_root}):\n{r.stdout}{r.stderr}")
    with open(out) as fh:
        doc = json.load(fh)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    ok = sum(s["success"] for s in doc["samples"])
    return {"wall_s": wall, "fit_s": doc["seconds"], "cpu_s": cpu, "converged": ok, "doc": doc}


def _differences(a: dict, b: dict) -> dict:
    """The largest difference of two runs' fitted values: colour (absolute) and the others
    (relative), and how many samples' step counts differ."""
    colour, other, steps = 0.0, 0.0, 0
    for x, y in zip(a["samples"], b["samples"]):
        for k, v in x["params"].items():
            d = np.abs(np.asarray(v) - np.asarray(y["params"][k]))
            if k == "color":
                colour = max(colour, float(np.max(d)))
            else:
                other = max(other, float(np.max(d / np.maximum(np.abs(np.asarray(v)), 1e-12))))
        steps += x["steps"] != y["steps"]
    return {"colour_abs": colour, "other_rel": other, "steps_differ": steps}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.dataset_speed", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--size", default="128x128")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--rev", help="another revision to measure beside this one, in the same rounds")
    ap.add_argument("--json", help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix="difflight-dataset-speed-")
    try:
        dataset = os.path.join(tmp, "dataset")
        from data_gen.make import main as make

        if make(["--out", dataset, "--n", str(args.n), "--size", args.size, "--seed", str(args.seed), "--quiet"]):
            raise SystemExit("data_gen.make failed")
        codes = {"this": ROOT}
        if args.rev:
            other = os.path.join(tmp, "rev")
            subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", other, args.rev], check=True,
                           capture_output=True)  # fmt: skip
            codes[args.rev] = other
        rows = []
        last = {}
        for k in range(args.rounds):
            for label, code in codes.items():
                home = os.path.join(tmp, f"home-{label}-{k}")
                os.makedirs(home)
                cold = _run(code, dataset, home, os.path.join(tmp, "out.json"))
                warm = _run(code, dataset, home, os.path.join(tmp, "out.json"))
                last[label] = cold["doc"]
                rows.append({"code": label, "round": k, **{f"cold_{n}": cold[n] for n in ("wall_s", "fit_s", "cpu_s")},
                             "warm_wall_s": warm["wall_s"], "warm_fit_s": warm["fit_s"],
                             "converged": f"{cold['converged']}/{args.n}"})  # fmt: skip
        print(f"{args.n} samples at {args.size} (seed {args.seed}), a new process each; fit s: fit_dataset's own")
        print("| code | round | cold wall s | cold fit s | cold CPU s | warm wall s | warm fit s | converged |")
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            cold = f"{r['cold_wall_s']:.1f} | {r['cold_fit_s']:.1f} | {r['cold_cpu_s']:.1f}"
            warm = f"{r['warm_wall_s']:.1f} | {r['warm_fit_s']:.2f}"
            print(f"| {r['code']} | {r['round']} | {cold} | {warm} | {r['converged']} |")
        doc = {"rows": rows}
        if args.rev:
            doc["differences"] = _differences(last[args.rev], last["this"])
            print(f"fits, this against {args.rev}: {doc['differences']}")
        if args.json:
            write_json(args.json, doc)
    finally:
        if args.rev:
            subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", os.path.join(tmp, "rev")],
                           capture_output=True)  # fmt: skip
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
