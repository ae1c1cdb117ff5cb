"""The dataset generator (``python -m data_gen.make``): the layout and the manifest point at
existing files; each scene.toml loads back to the manifest's parameters; target_difflight.png is
difflight's render of the scene and, without noise, equals the GL driver's target_gl.png byte for
byte; the same seed gives a byte-identical tree and another seed another dataset; noise changes
the covered pixels only; a reused folder keeps no stale samples; bad input exits 2 with one
``data_gen: error:`` line and writes nothing.

Small datasets (4 samples, 32x32) so the file runs in well under a minute.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import difflight as dl
from data_gen import make

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = ["--n", "4", "--size", "32x32", "--quiet"]
# 2 models x 2 interps: 4 samples cover every pair (sample i: models[i % 2], interps[i // 2 % 2])
PAIRS = ["--models", "lambert,phong", "--interps", "gouraud,phong"]


def run(out, *extra, seed=1):
    return make.main(["--out", str(out), "--seed", str(seed), *SMALL, *extra])


def tree(root) -> dict:
    """{relative path: bytes} of every file under root."""
    files = {}
    for dirpath, _, names in os.walk(root):
        for name in names:
            p = os.path.join(dirpath, name)
            files[os.path.relpath(p, root)] = open(p, "rb").read()
    return files


@pytest.fixture(scope="module")
def dataset(gl, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "a"
    assert run(out, *PAIRS) == 0
    with open(out / "manifest.json") as fh:
        return out, json.load(fh)


def test_layout_and_manifest(dataset, gl):
    out, man = dataset
    assert man["version"] == 1 and man["seed"] == 1 and man["n"] == 4 and man["noise"] == 0.0
    assert man["driver"] == gl.driver()
    assert len(man["samples"]) == 4
    assert sorted(os.listdir(out)) == ["manifest.json"] + [f"sample_{i:05d}" for i in range(4)]
    pairs = set()
    for i, s in enumerate(man["samples"]):
        sid = f"sample_{i:05d}"
        assert s["id"] == sid
        for key, name in (
            ("scene", "scene.toml"),
            ("target_gl", "target_gl.png"),
            ("target_difflight", "target_difflight.png"),
        ):
            assert s[key] == f"{sid}/{name}"
            assert os.path.isfile(out / s[key])
        assert sorted(os.listdir(out / sid)) == ["scene.toml", "target_difflight.png", "target_gl.png"]
        assert s["model"] in dl.MODELS and s["interp"] in ("gouraud", "phong")
        assert s["light"] in ("directional", "point")
        lk = "light_direction" if s["light"] == "directional" else "light_position"
        assert set(s["params"]) == {"color", "shininess", "k", "ambient", lk}
        pairs.add((s["model"], s["interp"]))
    assert pairs == {(m, i) for m in ("lambert", "phong") for i in ("gouraud", "phong")}
    text = (out / "manifest.json").read_text()
    assert str(out) not in text and os.path.basename(str(out.parent)) not in text


def test_scene_files_hold_the_manifest_params(dataset):
    out, man = dataset
    for s in man["samples"]:
        sc = dl.load_scene(out / s["scene"])
        m, li, p = sc.material, sc.light, s["params"]
        assert (m.model, m.interp, li.kind) == (s["model"], s["interp"], s["light"])
        assert list(m.color) == p["color"] and list(m.ambient_rgb) == p["ambient"]
        assert m.shininess == p["shininess"] and m.k == p["k"]
        if li.kind == "directional":
            assert list(li.direction) == p["light_direction"]
        else:
            assert list(li.position) == p["light_position"]
        assert sc.size == (32, 32) and sc.camera.eye == (0.0, 0.0, 3.2)
        assert sc.mesh_spec == {"builtin": "sphere"}


def test_targets_are_the_renders(dataset):
    out, man = dataset
    for s in man["samples"]:
        want = dl.to_unorm8(dl.render_rgba(dl.load_scene(out / s["scene"])))
        got = dl.read_png(out / s["target_difflight"])
        gl_img = dl.read_png(out / s["target_gl"])
        assert got.shape == (32, 32, 4) and got.dtype == np.uint8
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(gl_img, got)  # noise 0: difflight is bit-exact with llvmpipe
        assert 0 < (got[..., 3] == 255).sum() < 32 * 32 and set(np.unique(got[..., 3])) <= {0, 255}


def test_same_seed_same_bytes_other_seed_differs(dataset, tmp_path):
    out, _ = dataset
    assert run(tmp_path / "b", *PAIRS) == 0
    a, b = tree(out), tree(tmp_path / "b")
    assert sorted(a) == sorted(b) and all(a[k] == b[k] for k in a)
    assert run(tmp_path / "c", *PAIRS, seed=2) == 0
    c = tree(tmp_path / "c")
    assert sorted(c) == sorted(a)
    assert c["manifest.json"] != a["manifest.json"]
    assert all(c[k] != a[k] for k in a if k.endswith("scene.toml"))


def test_noise_changes_covered_pixels_only(dataset, tmp_path):
    out, man = dataset
    assert run(tmp_path / "noisy", *PAIRS, "--noise", "0.02") == 0
    with open(tmp_path / "noisy" / "manifest.json") as fh:
        noisy = json.load(fh)
    assert noisy["noise"] == 0.02
    for s, t in zip(man["samples"], noisy["samples"]):
        assert s["params"] == t["params"]  # the parameters do not depend on --noise
        clean = dl.read_png(tmp_path / "noisy" / t["target_difflight"])
        np.testing.assert_array_equal(clean, dl.read_png(out / s["target_difflight"]))
        gl_img = dl.read_png(tmp_path / "noisy" / t["target_gl"])
        cov = clean[..., 3] == 255
        np.testing.assert_array_equal(gl_img[..., 3], clean[..., 3])
        np.testing.assert_array_equal(gl_img[~cov], clean[~cov])
        diff = np.abs(gl_img[cov, :3].astype(int) - clean[cov, :3].astype(int))
        assert (diff > 0).mean() > 0.5  # sigma 0.02 is about 5 LSB
        assert 2.0 < diff.mean() < 8.0


def test_draws_follow_the_spec():
    rng = np.random.default_rng(0)
    samples = make.draw_params(rng, 300, list(dl.MODELS), ["gouraud", "phong"])
    assert [s["model"] for s in samples[:10]] == list(dl.MODELS) * 2
    assert [s["interp"] for s in samples[:10]] == ["gouraud"] * 5 + ["phong"] * 5
    point = [s for s in samples if s["light"] == "point"]
    assert 0.25 < len(point) / 300 < 0.42
    for s in samples:
        p = s["params"]
        assert all(0.15 <= c <= 0.85 for c in p["color"])
        assert 5.0 <= p["shininess"] <= 120.0 and 0.2 <= p["k"] <= 0.9
        assert p["ambient"] == ([0.1] * 3 if s["model"] in ("phong", "blinn") else [0.0] * 3)
        if s["light"] == "directional":
            d = np.array(p["light_direction"])
            assert abs(np.linalg.norm(d) - 1.0) < 1e-5
            assert d @ np.array([2.0, -1.0, -1.0]) / np.sqrt(6.0) > 0.3  # near the lecture's light
    sh = np.log([s["params"]["shininess"] for s in samples])  # log-uniform: the log's median mid-range
    assert abs(np.median(sh) - (np.log(5) + np.log(120)) / 2) < 0.4


def test_reused_folder_keeps_no_stale_samples(gl, tmp_path):
    out = tmp_path / "ds"
    assert run(out, "--models", "lambert") == 0
    assert make.main(["--out", str(out), "--n", "2", "--size", "32x32", "--quiet", "--models", "lambert"]) == 0
    assert sorted(os.listdir(out)) == ["manifest.json", "sample_00000", "sample_00001"]
    # an interrupted run leaves sample folders without a manifest: still recognized as a dataset
    os.unlink(out / "manifest.json")
    assert make.main(["--out", str(out), "--n", "1", "--size", "32x32", "--quiet", "--models", "lambert"]) == 0
    assert sorted(os.listdir(out)) == ["manifest.json", "sample_00000"]
    # a foreign folder needs --force, and keeps its own files
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert make.main(["--out", str(foreign), "--n", "1", "--size", "32x32", "--quiet", "--force"]) == 0
    assert sorted(os.listdir(foreign)) == ["manifest.json", "notes.txt", "sample_00000"]


BAD = [
    (["--n", "0"], "--n"),
    (["--n", "abc"], "--n"),
    (["--models", "lambert,cook"], "--models"),
    (["--models", "lambert,lambert"], "--models"),
    (["--interps", "smooth"], "--interps"),
    (["--mesh", "cube"], "--mesh"),
    (["--size", "0x32"], "--size"),
    (["--size", "32"], "--size"),
    (["--size", "axb"], "--size"),
    (["--noise", "-0.1"], "--noise"),
    (["--noise", "nan"], "--noise"),
    (["--seed", "-1"], "--seed"),
    (["--bogus"], "--bogus"),
]


@pytest.mark.parametrize("extra,needle", BAD, ids=[" ".join(b[0]) for b in BAD])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, extra, needle):
    out = tmp_path / "out"
    argv = ["--out", str(out), "--n", "2", "--size", "32x32", "--quiet"]
    # the later occurrence of an option wins in argparse
    assert make.main(argv + extra) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("data_gen: error: ") and needle in lines[0], err
    assert not out.exists()


def test_bad_out_folders(tmp_path, capsys):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out in (foreign, a_file):
        assert make.main(["--out", str(out), "--n", "1", "--size", "32x32", "--quiet"]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("data_gen: error: --out"), lines
    assert sorted(os.listdir(foreign)) == ["notes.txt"] and a_file.read_text() == "x"
    assert make.main(["--n", "1"]) == 2  # --out is required
    assert capsys.readouterr().err.startswith("data_gen: error: ")


def test_command_line_module(tmp_path):
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "data_gen.make", "--out", str(out), "--n", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["data_gen: error: --n: expected an integer >= 1, got 0"]
    assert not out.exists()
