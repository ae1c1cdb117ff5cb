"""``difflight fit`` for fits that move geometry: ``--fit pose,color`` and the other geometry names
pass through to `difflight.fit`; ``--save-scene`` writes the fitted scene, which ``difflight
render`` renders to the fitted PNG byte for byte (a vertex fit's moved mesh beside it as PLY);
``--silhouette`` and ``--silhouette-weight`` (with TARGET ``none``: no colour target); ``--json``
reports the geometry under the scene file's names, strict JSON (an undetermined standard error,
inf, is null); bad input exits 2 with one line and writes nothing.

Tiny scenes (32x32, a 12x6 torus): each real fit is one compile of a few seconds' solve.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os

import imageio.v3 as iio
import numpy as np
import pytest

import difflight as dl
from difflight import cli

TRUE_TRANSLATE = (0.1, -0.05, 0.0)

SCENE = """\
size = [32, 32]
[mesh]
builtin = "torus"
resolution = { major = 12, minor = 6 }
rotate_deg = [40.0, 0.0, 0.0]
[camera]
eye = [0.0, 0.0, 3.0]
[material]
model = "lambert"
"""


def run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def run_quiet(*argv):
    """``cli.main`` outside a test's capsys (for module fixtures): (rc, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def read(path) -> np.ndarray:
    return np.asarray(iio.imread(path))


def strict_json(text: str):
    """JSON as a strict parser reads it: Infinity and NaN are refused."""

    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def assert_user_error(rc, err, out_dir, *names):
    """Exit 2, one stderr line `difflight: error: ...` naming each of `names`, ``out_dir`` empty."""
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("difflight: error:"), err
    for name in names:
        assert name in lines[0], (name, err)
    assert os.listdir(out_dir) == [], os.listdir(out_dir)  # no temporary or half-written file either


def write_inputs(folder):
    """The scene file (at the origin) and the target PNG (RGBA, translated by TRUE_TRANSLATE) and
    its coverage as a silhouette PNG; returns (scene file, target, silhouette)."""
    folder.mkdir(exist_ok=True)
    scene_file = folder / "scene.toml"
    scene_file.write_text(SCENE)
    true = dataclasses.replace(dl.load_scene(scene_file), translate=TRUE_TRANSLATE)
    target = folder / "target.png"
    dl.write_png(target, dl.to_unorm8(dl.render_rgba(true)))
    mask = folder / "mask.png"
    iio.imwrite(mask, np.where(dl.coverage(true), 255, 0).astype(np.uint8))
    return scene_file, target, mask


def render_file(scene_file, out) -> np.ndarray:
    rc, _, err = run_quiet("render", scene_file, "-o", out)
    assert rc == 0, err
    return read(out)


# --- a pose and colour fit: the table, --json and --save-scene ---------------------------------


@pytest.fixture(scope="module")
def pose_fit(tmp_path_factory):
    d = tmp_path_factory.mktemp("pose")
    scene_file, target, _ = write_inputs(d / "in")
    out = d / "out"
    out.mkdir()
    argv = ["fit", target, scene_file, "--fit", "pose,color", "--json", out / "r.json"]
    argv += ["--save-scene", out / "fitted.toml", "-o", out / "fitted.png"]
    rc, stdout, err = run_quiet(*argv)
    return rc, stdout, err, out


def test_pose_fit_table_and_files(pose_fit):
    rc, stdout, err, out = pose_fit
    assert rc == 0, err
    assert "error" not in err
    rows = {line.split()[0] for line in stdout.splitlines() if line.strip()}
    assert {"translate", "rotate_deg", "scale", "color"} <= rows, stdout
    assert sorted(os.listdir(out)) == ["fitted-residual.png", "fitted.png", "fitted.toml", "r.json"]
    assert [line for line in stdout.splitlines() if line.startswith(str(out))] == [
        str(out / n) for n in ("fitted.png", "fitted-residual.png", "r.json", "fitted.toml")
    ]


def test_pose_fit_json_has_the_scene_files_names_and_is_strict(pose_fit):
    rc, _, err, out = pose_fit
    text = (out / "r.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    doc = strict_json(text)
    for part in ("params", "initial", "stderr"):
        assert set(doc[part]) == {"translate", "rotate_deg", "scale", "color"}, doc[part]
    assert len(doc["params"]["translate"]) == 3 and len(doc["params"]["rotate_deg"]) == 3
    assert isinstance(doc["params"]["scale"], float)
    np.testing.assert_allclose(doc["params"]["translate"][:2], TRUE_TRANSLATE[:2], atol=0.01)
    np.testing.assert_allclose(doc["initial"]["rotate_deg"], [40.0, 0.0, 0.0], atol=1e-4)
    # a standard error is a number >= 0, or null where the fit does not determine it (inf)
    for v in (x for vals in doc["stderr"].values() for x in np.atleast_1d(np.array(vals, dtype=object))):
        assert v is None or (isinstance(v, float) and v >= 0), doc["stderr"]


def test_saved_scene_renders_the_fitted_png_byte_for_byte(pose_fit, tmp_path):
    rc, _, err, out = pose_fit
    fitted = dl.load_scene(out / "fitted.toml")
    doc = json.loads((out / "r.json").read_text())
    np.testing.assert_array_equal(np.float32(fitted.translate), np.float32(doc["params"]["translate"]))
    np.testing.assert_array_equal(np.float32(fitted.rotate_deg), np.float32(doc["params"]["rotate_deg"]))
    np.testing.assert_array_equal(np.float32(fitted.material.color), np.float32(doc["params"]["color"]))
    assert fitted.mesh_spec["builtin"] == "torus" and fitted.mesh_spec["resolution"] == {"major": 12, "minor": 6}
    np.testing.assert_array_equal(render_file(out / "fitted.toml", tmp_path / "again.png"), read(out / "fitted.png"))


def test_json_ready_writes_null_for_inf_and_nan():
    doc = {"stderr": {"scale": float("inf"), "translate": [1.0, float("-inf"), float("nan")]}, "loss": 0.5}
    assert cli._json_ready(doc) == {"stderr": {"scale": None, "translate": [1.0, None, None]}, "loss": 0.5}


# --- a silhouette alone, and a vertex fit --------------------------------------------------------


def test_translate_from_the_silhouette_alone(capsys, tmp_path):
    scene_file, _, mask = write_inputs(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    argv = ["fit", "none", scene_file, "--fit", "translate", "--silhouette", mask, "--silhouette-weight", "2"]
    rc, stdout, err = run(capsys, *argv, "--save-scene", out / "s.toml", "-o", out / "f.png")
    assert rc == 0, err
    assert sorted(os.listdir(out)) == ["f.png", "s.toml"]  # no colour target: no residual image
    fitted = dl.load_scene(out / "s.toml")
    np.testing.assert_allclose(fitted.translate[:2], TRUE_TRANSLATE[:2], atol=0.01)
    np.testing.assert_array_equal(render_file(out / "s.toml", tmp_path / "again.png"), read(out / "f.png"))


def test_vertex_fit_saves_the_moved_mesh_beside_the_scene(capsys, tmp_path):
    scene_file, target, _ = write_inputs(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    argv = ["fit", target, scene_file, "--fit", "vertices", "--smoothness", "0.5", "--max-steps", "2"]
    rc, stdout, err = run(capsys, *argv, "--save-scene", out / "fitted.toml", "-o", out / "f.png")
    assert rc in (0, 1), err  # two steps need not converge; the files are written either way
    assert "error" not in err
    assert sorted(os.listdir(out)) == ["f-residual.png", "f.png", "fitted.ply", "fitted.toml"]
    assert "72x3" in stdout  # the table gives the vertices' shape, not 216 numbers
    fitted = dl.load_scene(out / "fitted.toml")
    assert fitted.mesh_spec == {"path": str(out / "fitted.ply")}
    original = dl.load_scene(scene_file).mesh
    assert fitted.mesh.vertices.shape == original.vertices.shape
    assert not np.array_equal(fitted.mesh.vertices, original.vertices)  # the moved mesh, not the built-in
    np.testing.assert_array_equal(fitted.mesh.faces, original.faces)
    np.testing.assert_array_equal(render_file(out / "fitted.toml", tmp_path / "again.png"), read(out / "f.png"))


# --- bad input: exit 2, one line, nothing written ------------------------------------------------


@pytest.fixture
def inputs(tmp_path):
    scene_file, target, mask = write_inputs(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    return scene_file, target, mask, out


def fit_argv(target, scene_file, out, *extra):
    return ["fit", target, scene_file, *extra, "--json", out / "r.json", "--save-scene", out / "s.toml"] + [
        "-o",
        out / "f.png",
    ]


def test_vertex_fit_beyond_memory(capsys, inputs, monkeypatch):
    import difflight.geometry_fit as gf

    monkeypatch.setattr(gf, "available_bytes", lambda: 1 << 10)
    scene_file, target, _, out = inputs
    rc, stdout, err = run(capsys, *fit_argv(target, scene_file, out, "--fit", "vertices,color"))
    assert_user_error(rc, err, out, "fit: vertices", "72 vertices", "32x32", "Jacobian")
    assert stdout == ""


def test_empty_silhouette(capsys, inputs):
    scene_file, target, _, out = inputs
    empty = scene_file.parent / "empty.png"
    iio.imwrite(empty, np.zeros((32, 32), np.uint8))
    rc, _, err = run(capsys, *fit_argv(target, scene_file, out, "--fit", "pose", "--silhouette", empty))
    assert_user_error(rc, err, out, f"--silhouette {empty}", "empty")


def test_target_whose_alpha_is_empty(capsys, inputs):
    scene_file, _, _, out = inputs
    clear = scene_file.parent / "clear.png"
    dl.write_png(clear, np.zeros((32, 32, 4), np.uint8))
    rc, _, err = run(capsys, *fit_argv(clear, scene_file, out, "--fit", "translate"))
    assert_user_error(rc, err, out, "expected")


BAD_ARGS = [
    (["--fit", "pose", "--silhouette", "{small}"], ["--silhouette", "32x32"]),
    (["--fit", "pose", "--silhouette", "{missing}"], ["missing.png"]),
    (["--fit", "color", "--silhouette", "{mask}"], ["--silhouette", "expected a fit that moves geometry"]),
    (["--fit", "color", "--silhouette-weight", "2"], ["--silhouette-weight", "moves geometry"]),
    (["--fit", "pose", "--silhouette-weight", "-1"], ["--silhouette-weight", ">= 0", "-1"]),
    (["--fit", "pose", "--silhouette-weight", "nan"], ["--silhouette-weight"]),
    (["--fit", "vertices", "--smoothness", "-2"], ["--smoothness"]),
    (["--fit", "pose", "--starts", "3"], ["--starts", "3"]),
    (["--fit", "pose", "--solver", "bfgs"], ["solver", "least-squares"]),
    (["--fit", "pose,colour"], ["colour"]),
    (["--fit", "posture"], ["posture"]),
    (["--fit", ","], ["--fit"]),
]


@pytest.mark.parametrize("extra,names", BAD_ARGS, ids=[" ".join(a) for a, _ in BAD_ARGS])
def test_bad_geometry_options(capsys, inputs, extra, names):
    scene_file, target, mask, out = inputs
    small = scene_file.parent / "small.png"
    iio.imwrite(small, np.full((16, 16), 255, np.uint8))
    paths = {"small": small, "mask": mask, "missing": scene_file.parent / "missing.png"}
    extra = [str(a).format(**paths) for a in extra]
    rc, stdout, err = run(capsys, *fit_argv(target, scene_file, out, *extra))
    assert_user_error(rc, err, out, *names)
    assert stdout == ""


def test_no_target_needs_a_silhouette(capsys, inputs):
    scene_file, _, _, out = inputs
    rc, _, err = run(capsys, *fit_argv("none", scene_file, out, "--fit", "translate"))
    assert_user_error(rc, err, out, "TARGET none", "--silhouette")
    rc, _, err = run(capsys, *fit_argv("none", scene_file, out, "--fit", "color", "--silhouette", "x.png"))
    assert_user_error(rc, err, out, "moves geometry")


@pytest.mark.parametrize(
    "line,names",
    [
        ("fovy_deg = 180.0", ["bad.toml", "camera.fovy_deg", "180"]),
        ("fovy_deg = 0.0", ["bad.toml", "camera.fovy_deg"]),
        ("fovy_deg = -30.0", ["bad.toml", "camera.fovy_deg"]),
        ('fovy_deg = "wide"', ["bad.toml", "camera.fovy_deg", "wide"]),
    ],
    ids=["180", "0", "negative", "string"],
)
def test_scene_file_with_bad_fovy(capsys, inputs, line, names):
    scene_file, target, _, out = inputs
    bad = scene_file.parent / "bad.toml"
    bad.write_text(SCENE.replace("[camera]", f"[camera]\n{line}"))
    rc, _, err = run(capsys, *fit_argv(target, bad, out, "--fit", "pose,fovy"))
    assert_user_error(rc, err, out, *names)


@pytest.mark.parametrize(
    "value,names",
    [
        ("[10.0, 20.0]", ["bad.toml", "mesh.rotate_deg", "3 finite numbers", "(10.0, 20.0)"]),
        ('"30"', ["bad.toml", "mesh.rotate_deg", "3 finite numbers", "'30'"]),
        ("30.0", ["bad.toml", "mesh.rotate_deg"]),
        ('[10.0, "a", 0.0]', ["bad.toml", "mesh.rotate_deg"]),
        ("[10.0, 0.0, 0.0, 1.0]", ["bad.toml", "mesh.rotate_deg"]),
        ("[nan, 0.0, 0.0]", ["bad.toml", "mesh.rotate_deg"]),
    ],
    ids=["two-numbers", "string", "one-number", "a-string-inside", "four-numbers", "nan"],
)
def test_scene_file_with_bad_rotation(capsys, inputs, value, names):
    scene_file, target, _, out = inputs
    bad = scene_file.parent / "bad.toml"
    bad.write_text(SCENE.replace("rotate_deg = [40.0, 0.0, 0.0]", f"rotate_deg = {value}"))
    rc, _, err = run(capsys, *fit_argv(target, bad, out, "--fit", "rotate"))
    assert_user_error(rc, err, out, *names)


def test_save_scene_folder_does_not_exist(capsys, inputs):
    scene_file, target, _, out = inputs
    argv = ["fit", target, scene_file, "--fit", "translate", "--save-scene", out / "no" / "s.toml", "-o", out / "f.png"]
    rc, _, err = run(capsys, *argv)
    assert_user_error(rc, err, out, "--save-scene", str(out / "no"))


def test_save_scene_of_a_material_fit(capsys, inputs, tmp_path):
    scene_file, target, _, out = inputs
    argv = ["fit", target, scene_file, "--fit", "color", "--save-scene", out / "s.toml", "-o", out / "f.png"]
    rc, _, err = run(capsys, *argv)
    assert rc == 0, err
    assert sorted(os.listdir(out)) == ["f-residual.png", "f.png", "s.toml"]
    np.testing.assert_array_equal(render_file(out / "s.toml", tmp_path / "again.png"), read(out / "f.png"))
