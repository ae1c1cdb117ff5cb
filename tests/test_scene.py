"""Scene files: the documented format loads (builtin or a path relative to the scene file), the
presets load, every bad value raises `InputError` naming the key and what was expected, unknown
keys warn but load, and the ambient default depends on the model.
"""

from __future__ import annotations

import os
import re
import textwrap

import numpy as np
import pytest
import trimesh

import difflight as dl
import difflight.scene as scene_mod

# --- helpers ---------------------------------------------------------------------------------


def docstring_example() -> str:
    """The TOML example in difflight/scene.py's docstring, verbatim."""
    doc = scene_mod.__doc__
    body = doc.split("::", 1)[1]
    return textwrap.dedent(body).strip() + "\n"


def write(tmp_path, text: str, name: str = "scene.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def scene_text(
    top: str = "", mesh: str = 'builtin = "sphere"', camera: str = "", light: str = "", material: str = ""
) -> str:
    """A small valid scene, with extra lines per section."""
    return f"size = [48, 32]\n{top}\n[mesh]\n{mesh}\n[camera]\n{camera}\n[light]\n{light}\n[material]\n{material}\n"


def load_text(tmp_path, text: str):
    return dl.load_scene(write(tmp_path, text))


# --- the documented example -------------------------------------------------------------------


def check_docstring_values(s: dl.Scene):
    assert s.size == (320, 200) and (s.width, s.height) == (320, 200)
    assert tuple(s.background) == (0.0, 0.0, 0.0)
    assert tuple(s.translate) == (0.0, 0.0, 0.0) and tuple(s.rotate_deg) == (0.0, 0.0, 0.0) and s.scale == 1.0
    c = s.camera
    assert tuple(c.eye) == (0.0, 0.0, 4.0) and tuple(c.target) == (0.0, 0.0, 0.0) and tuple(c.up) == (0.0, 1.0, 0.0)
    assert (c.fovy_deg, c.near, c.far) == (45.0, 0.1, 100.0)
    li = s.light
    assert li.kind == "directional"
    assert tuple(li.direction) == (2.0, -1.0, -1.0) and tuple(li.position) == (2.0, 2.0, 2.0)
    m = s.material
    assert (m.model, m.interp) == ("phong", "phong")
    assert tuple(m.color) == (0.8, 0.3, 0.2)
    assert tuple(m.ambient_rgb) == (0.1, 0.1, 0.1)
    assert (m.shininess, m.k) == (30.0, 0.7)
    assert tuple(m.toon_thresholds) == (0.95, 0.5, 0.2)
    assert tuple(m.toon_levels) == (1.0, 0.7, 0.2, 0.05)
    # the matrices come out finite and of the right shape
    for mat in (s.view_matrix, s.model_matrix, s.mv_matrix, s.projection, s.normal_matrix):
        assert mat.shape in ((4, 4), (3, 3)) and np.all(np.isfinite(mat))


def test_docstring_example_is_complete():
    text = docstring_example()
    for key in ("size", "background", "[mesh]", "[camera]", "[light]", "[material]", 'path = "teapot.obj"'):
        assert key in text


def test_docstring_example_with_builtin(tmp_path):
    text = docstring_example().replace('path = "teapot.obj"', 'builtin = "teapot"')
    s = load_text(tmp_path, text)
    check_docstring_values(s)
    teapot = dl.builtin("teapot")
    np.testing.assert_array_equal(s.mesh.vertices, teapot.vertices)
    np.testing.assert_array_equal(s.mesh.faces, teapot.faces)


def test_docstring_example_loads_without_warnings(tmp_path, recwarn):
    load_text(tmp_path, docstring_example().replace('path = "teapot.obj"', 'builtin = "teapot"'))
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]


def test_docstring_example_with_path_relative_to_the_scene_file(tmp_path, monkeypatch):
    scene_dir = tmp_path / "scenes"
    scene_dir.mkdir()
    ico = trimesh.creation.icosphere(1)
    (scene_dir / "teapot.obj").write_text(trimesh.exchange.obj.export_obj(ico, include_normals=False))
    path = write(scene_dir, docstring_example())
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # relative to the scene file, not to the working directory
    s = dl.load_scene(path)
    check_docstring_values(s)
    np.testing.assert_allclose(s.mesh.vertices, ico.vertices, atol=1e-6)
    np.testing.assert_array_equal(s.mesh.faces, ico.faces)
    # and through a relative path to the scene file itself
    s2 = dl.load_scene(os.path.relpath(path, elsewhere))
    np.testing.assert_array_equal(s2.mesh.vertices, s.mesh.vertices)


def test_mesh_path_in_a_subfolder(tmp_path):
    (tmp_path / "meshes").mkdir()
    ico = trimesh.creation.icosphere(1)
    (tmp_path / "meshes" / "ico.ply").write_bytes(trimesh.exchange.ply.export_ply(ico, vertex_normal=False))
    s = load_text(tmp_path, scene_text(mesh='path = "meshes/ico.ply"'))
    assert len(s.mesh.vertices) == len(ico.vertices)


def test_missing_mesh_path_names_the_file(tmp_path):
    with pytest.raises(dl.InputError, match="gone.obj"):
        load_text(tmp_path, scene_text(mesh='path = "gone.obj"'))


def test_minimal_scene_takes_the_defaults(tmp_path):
    s = load_text(tmp_path, '[mesh]\nbuiltin = "torus"\n')
    assert s.size == (320, 200)
    assert s.camera == dl.Camera() and s.light == dl.Light() and s.material == dl.Material()


def test_mesh_resolution(tmp_path):
    s = load_text(tmp_path, scene_text(mesh='builtin = "sphere"\nresolution = { stacks = 4, slices = 6 }'))
    assert len(s.mesh.faces) == 2 * 6 * (4 - 1)
    with pytest.raises(dl.InputError, match="mesh.resolution"):
        load_text(tmp_path, scene_text(mesh='builtin = "sphere"\nresolution = { stacks = 2 }'))
    with pytest.raises(dl.InputError, match="mesh.resolution"):
        load_text(tmp_path, scene_text(mesh='builtin = "sphere"\nresolution = { major = 8 }'))


# --- presets ---------------------------------------------------------------------------------


def test_preset_ex11_01():
    s = dl.load_scene("ex11_01")
    assert isinstance(s, dl.Scene)
    np.testing.assert_array_equal(s.mesh.vertices, dl.builtin("teapot").vertices)
    assert s.light.kind == "point"
    assert s.size[0] > 0 and s.size[1] > 0


def test_preset_ex11_02():
    s = dl.load_scene("ex11_02")
    torus = dl.builtin("torus")
    np.testing.assert_array_equal(s.mesh.vertices, torus.vertices)
    np.testing.assert_array_equal(s.mesh.faces, torus.faces)
    assert s.light.kind == "directional"
    assert tuple(s.light.direction) == (2.0, -1.0, -1.0)
    assert tuple(s.material.ambient_rgb) == (0.0, 0.0, 0.0)
    assert s.material.shininess == 20.0
    assert dl.preset("ex11_02").material == s.material


def test_unknown_preset():
    with pytest.raises(dl.InputError, match="ex11_99"):
        dl.preset("ex11_99")
    with pytest.raises(dl.InputError, match="ex11_99"):
        dl.load_scene("ex11_99")  # neither a file nor a preset


# --- bad values: InputError naming the key and what was expected ------------------------------

BAD = [
    # (id, scene text, key named, what was expected (a regex))
    (
        "model",
        scene_text(material='model = "glossy"'),
        "material.model",
        r"one of lambert \| phong \| blinn \| toon \| minnaert",
    ),
    ("model-type", scene_text(material="model = 3"), "material.model", r"one of lambert"),
    ("interp", scene_text(material='interp = "smooth"'), "material.interp", r"one of gouraud \| phong \| flat"),
    ("light-kind", scene_text(light='kind = "spot"'), "light.kind", r"one of directional \| point"),
    ("shininess-negative", scene_text(material="shininess = -1.0"), "material.shininess", r">= 0"),
    ("shininess-text", scene_text(material='shininess = "high"'), "material.shininess", r"finite number"),
    ("shininess-nan", scene_text(material="shininess = nan"), "material.shininess", r"finite number"),
    ("shininess-inf", scene_text(material="shininess = inf"), "material.shininess", r"finite number"),
    ("k-over", scene_text(material="k = 1.5"), "material.k", r"\[0, 1\]"),
    ("k-under", scene_text(material="k = -0.1"), "material.k", r"\[0, 1\]"),
    ("size-zero", scene_text().replace("size = [48, 32]", "size = [0, 32]"), "size", r"integers in \[1, 8192\]"),
    ("size-over", scene_text().replace("size = [48, 32]", "size = [8193, 32]"), "size", r"integers in \[1, 8192\]"),
    ("size-negative", scene_text().replace("size = [48, 32]", "size = [48, -2]"), "size", r"integers"),
    ("size-one", scene_text().replace("size = [48, 32]", "size = [48]"), "size", r"\[width, height\]"),
    ("size-three", scene_text().replace("size = [48, 32]", "size = [48, 32, 3]"), "size", r"\[width, height\]"),
    ("size-float", scene_text().replace("size = [48, 32]", "size = [48.5, 32]"), "size", r"integers"),
    ("size-text", scene_text().replace("size = [48, 32]", 'size = "48x32"'), "size", r"\[width, height\]"),
    ("size-bool", scene_text().replace("size = [48, 32]", "size = [true, 32]"), "size", r"integers"),
    (
        "mesh-both",
        scene_text(mesh='builtin = "sphere"\npath = "x.obj"'),
        "mesh",
        r"exactly one of mesh.path or mesh.builtin",
    ),
    ("mesh-neither", scene_text(mesh="scale = 1.0"), "mesh", r"exactly one of mesh.path or mesh.builtin"),
    ("mesh-no-section", "size = [48, 32]\n", "mesh", r"exactly one of mesh.path or mesh.builtin"),
    ("mesh-builtin", scene_text(mesh='builtin = "kettle"'), "mesh.builtin", r"one of teapot \| torus \| sphere"),
    ("mesh-path-type", scene_text(mesh="path = 3"), "mesh.path", r"file name"),
    ("mesh-scale", scene_text(mesh='builtin = "sphere"\nscale = 0.0'), "mesh.scale", r"> 0"),
    ("near-zero", scene_text(camera="near = 0.0"), "camera.near", r"> 0"),
    ("near-negative", scene_text(camera="near = -1.0"), "camera.near", r"> 0"),
    ("far-equal", scene_text(camera="near = 1.0\nfar = 1.0"), "camera.far", r"greater than camera.near"),
    ("far-less", scene_text(camera="near = 1.0\nfar = 0.5"), "camera.far", r"greater than camera.near"),
    (
        "eye-is-target",
        scene_text(camera="eye = [1.0, 2.0, 3.0]\ntarget = [1.0, 2.0, 3.0]"),
        "camera.target",
        r"other than camera.eye",
    ),
    ("up-parallel", scene_text(camera="up = [0.0, 0.0, 1.0]"), "camera.up", r"not parallel"),
    ("fovy", scene_text(camera="fovy_deg = 180.0"), "camera.fovy_deg", r"\(0, 180\)|\[0, 180\]"),
    ("color-over", scene_text(material="color = [1.5, 0.0, 0.0]"), "material.color", r"3 finite numbers in \[0, 1\]"),
    ("color-under", scene_text(material="color = [0.5, -0.1, 0.0]"), "material.color", r"3 finite numbers in \[0, 1\]"),
    ("color-short", scene_text(material="color = [1.0, 0.0]"), "material.color", r"a list of 3"),
    ("color-long", scene_text(material="color = [1.0, 0.0, 0.0, 1.0]"), "material.color", r"a list of 3"),
    ("color-text", scene_text(material='color = "red"'), "material.color", r"a list of 3"),
    ("color-nan", scene_text(material="color = [nan, 0.0, 0.0]"), "material.color", r"finite"),
    ("ambient-over", scene_text(material="ambient = [0.1, 2.0, 0.1]"), "material.ambient", r"\[0, 1\]"),
    ("background-over", scene_text(top="background = [0.0, 0.0, 1.1]"), "background", r"\[0, 1\]"),
    ("toon-levels-short", scene_text(material="toon_levels = [1.0, 0.5]"), "material.toon_levels", r"a list of 4"),
    ("eye-nan", scene_text(camera="eye = [nan, 0.0, 4.0]"), "camera.eye", r"finite"),
    ("target-inf", scene_text(camera="target = [0.0, inf, 0.0]"), "camera.target", r"finite"),
    ("direction-nan", scene_text(light="direction = [2.0, nan, -1.0]"), "light.direction", r"finite"),
    ("direction-zero", scene_text(light="direction = [0.0, 0.0, 0.0]"), "light.direction", r"non-zero"),
    ("position-nan", scene_text(light="position = [nan, 2.0, 2.0]"), "light.position", r"finite"),
    ("translate-nan", scene_text(mesh='builtin = "sphere"\ntranslate = [0.0, nan, 0.0]'), "mesh.translate", r"finite"),
    ("rotate-short", scene_text(mesh='builtin = "sphere"\nrotate_deg = [0.0, 1.0]'), "mesh.rotate_deg", r"a list of 3"),
    ("section-not-table", 'size = [48, 32]\nmaterial = 3\n[mesh]\nbuiltin = "sphere"\n', "material", r"\[table\]"),
]


@pytest.mark.parametrize("text,key,expected", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_value_names_key_and_expectation(tmp_path, text, key, expected):
    with pytest.raises(dl.InputError) as exc:
        load_text(tmp_path, text)
    msg = str(exc.value)
    assert "\n" not in msg
    assert "scene.toml" in msg  # the file
    assert re.search(rf"(^|[\s:]){re.escape(key)}:", msg), msg  # the key
    assert "expected" in msg and re.search(expected, msg), msg  # what was expected


@pytest.mark.parametrize(
    "content",
    [b"this is = = not toml [[\n", "size = [48, 32\n[mesh]\n", b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe garbage"],
    ids=["garbage-text", "unclosed-array", "binary"],
)
def test_not_toml(tmp_path, content):
    path = tmp_path / "broken.toml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(dl.InputError) as exc:
        dl.load_scene(path)
    assert "broken.toml" in str(exc.value) and "expected TOML" in str(exc.value)


def test_missing_scene_file(tmp_path):
    with pytest.raises(dl.InputError) as exc:
        dl.load_scene(tmp_path / "nope.toml")
    assert "nope.toml" in str(exc.value) and "expected" in str(exc.value)


def test_scene_path_is_a_folder(tmp_path):
    with pytest.raises(dl.InputError, match="expected"):
        dl.load_scene(tmp_path)


def test_bad_mesh_file_in_scene_names_the_mesh_file(tmp_path):
    (tmp_path / "junk.glb").write_bytes(np.random.default_rng(0).bytes(1000))
    with pytest.raises(dl.InputError, match="junk.glb"):
        load_text(tmp_path, scene_text(mesh='path = "junk.glb"'))


def test_overrides_are_validated(tmp_path):
    s = load_text(tmp_path, scene_text())
    with pytest.raises(dl.InputError, match="material.model"):
        s.with_overrides(model="glossy")
    with pytest.raises(dl.InputError, match="size"):
        s.with_overrides(size=(0, 10))
    t = s.with_overrides(model="toon", size=(40, 30), k=0.3)
    assert (t.material.model, t.size, t.material.k) == ("toon", (40, 30), 0.3)


# --- unknown keys warn but load ----------------------------------------------------------------


def test_unknown_keys_warn_and_load(tmp_path):
    text = scene_text(
        top="colour = 1", camera="zoom = 2.0", light="strength = 3.0", material='glossiness = 3\nmodel = "lambert"'
    )
    with pytest.warns(UserWarning) as record:
        s = load_text(tmp_path, text)
    msgs = " ".join(str(w.message) for w in record)
    for key in ("colour", "camera.zoom", "light.strength", "material.glossiness"):
        assert key in msgs
    assert "scene.toml" in msgs
    assert {w.filename for w in record} == {__file__}  # the caller's line, not difflight's
    assert s.material.model == "lambert" and s.size == (48, 32)


def test_known_keys_do_not_warn(tmp_path, recwarn):
    load_text(tmp_path, scene_text(material='model = "blinn"\nshininess = 10.0', camera="fovy_deg = 30.0"))
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]


# --- ambient defaults ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "model,ambient",
    [("phong", 0.1), ("blinn", 0.1), ("lambert", 0.0), ("toon", 0.0), ("minnaert", 0.0)],
)
def test_default_ambient(tmp_path, model, ambient):
    s = load_text(tmp_path, scene_text(material=f'model = "{model}"'))
    assert s.material.ambient is None
    assert tuple(s.material.ambient_rgb) == (ambient,) * 3


def test_explicit_ambient_wins(tmp_path):
    s = load_text(tmp_path, scene_text(material='model = "phong"\nambient = [0.0, 0.2, 0.3]'))
    assert tuple(s.material.ambient_rgb) == (0.0, 0.2, 0.3)
    s = load_text(tmp_path, scene_text(material='model = "lambert"\nambient = [0.4, 0.4, 0.4]'))
    assert tuple(s.material.ambient_rgb) == (0.4, 0.4, 0.4)


def test_default_ambient_follows_a_model_override(tmp_path):
    s = load_text(tmp_path, scene_text(material='model = "lambert"'))
    assert tuple(s.with_overrides(model="blinn").material.ambient_rgb) == (0.1, 0.1, 0.1)
