"""fit-dataset: the fits of a data_gen dataset, the same on one device and on two, and one
compiled solve for all its models."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from difflight.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, gl):
    """24 samples: groups of up to 3, so that two devices share a group's fits and each compiles
    its solve, and groups of one."""
    d = tmp_path_factory.mktemp("ds") / "ds"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "data_gen.make",
            "--out",
            str(d),
            "--n",
            "24",
            "--size",
            "48x48",
            "--seed",
            "5",
            "--quiet",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    return d


def _run(dataset, out, devices):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}
    r = subprocess.run(
        [sys.executable, "-m", "difflight.cli", "fit-dataset", str(dataset), "--json", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )  # a hang fails
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"on {devices} device(s)" in r.stdout
    return json.loads(out.read_text())


def test_two_devices_give_the_same_fits_as_one(dataset, tmp_path):
    one = _run(dataset, tmp_path / "one.json", 1)
    two = _run(dataset, tmp_path / "two.json", 2)
    assert one["devices"] == 1 and two["devices"] == 2
    assert [s["id"] for s in one["samples"]] == [s["id"] for s in two["samples"]]
    # one compiled solve per interpolation, whatever the models (five here) and light kinds (two)
    assert len({s["model"] for s in one["samples"]}) == 5 and len({s["light"] for s in one["samples"]}) == 2
    assert one["solves"] == len({s["interp"] for s in one["samples"]}), one["solves"]
    for a, b in zip(one["samples"], two["samples"]):
        assert a["success"] and b["success"], (a, b)
        assert (a["params"], a["steps"], a["loss"]) == (b["params"], b["steps"], b["loss"]), (a, b)
        for k in a["params"]:
            np.testing.assert_allclose(
                a["params"][k],
                a["true"][k],
                atol=2 / 255 if k == "color" else 0.02 * max(1.0, abs(np.max(a["true"][k]))),
            )


def test_fit_dataset_bad_folder_exit_2(tmp_path, capsys):
    assert main(["fit-dataset", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "manifest.json" in err[0]
