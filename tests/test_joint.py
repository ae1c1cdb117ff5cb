"""Joint fits over several images: one material from targets under several lights, shared and
per-image parameters, what one image cannot tell apart, and the capture file."""

import dataclasses
import json
import os

import numpy as np
import pytest
from test_cli import assert_user_error, run

import difflight as dl
from difflight import capture

SIGMA = 2 / 255
# eight directional lights about the view axis, each lighting the side the camera sees
DIRECTIONS = [(np.cos(a), np.sin(a), -1.3) for a in np.linspace(0.0, 2 * np.pi, 8, endpoint=False)]


def views(model, **material):
    base = dl.Scene(
        mesh=dl.builtin("sphere"),
        size=(64, 64),
        camera=dl.Camera(eye=(0.0, 0.0, 3.0)),
        material=dl.Material(model=model, interp="phong", **material),
    )
    return [dataclasses.replace(base, light=dl.Light(direction=tuple(float(x) for x in d))) for d in DIRECTIONS]


def gl_targets(gl, scenes, seed):
    """The driver's float output with Gaussian noise (sigma 2/255), then quantized."""
    rng = np.random.default_rng(seed)
    out = []
    for s in scenes:
        f = gl.render_rgba(s, float32=True)[..., :3]
        out.append(np.clip(np.rint((f + rng.normal(0.0, SIGMA, f.shape)) * 255), 0, 255).astype(np.uint8))
    return out


@pytest.mark.parametrize(
    "model,material,names",
    [
        ("phong", {"color": (0.62, 0.38, 0.21), "shininess": 24.0}, ("color", "shininess")),
        ("minnaert", {"color": (0.55, 0.6, 0.3), "k": 0.45}, ("color", "k")),
    ],
)
def test_a_joint_fit_of_eight_driver_images_recovers_the_material(gl, model, material, names):
    """Eight llvmpipe targets under eight directional lights, noise sigma 2/255: colour within
    1/255, shininess within 1%, k within 0.01, every error within 3 reported standard errors;
    one image alone reports standard errors at least twice as large."""
    truth = views(model, **material)
    targets = gl_targets(gl, truth, seed=7)
    start = [s.with_overrides(color=(0.5, 0.5, 0.5), shininess=10.0, k=0.7) for s in truth]
    res = dl.fit(start, targets, fit=list(names))
    assert res.success and len(res.views) == 8 and res.warnings == ()
    assert all(v.params == {} for v in res.views)  # nothing per image: the lights are known
    tol = {"color": 1 / 255, "shininess": 0.01 * material.get("shininess", 1.0), "k": 0.01}
    single = dl.fit(start[0], targets[0], fit=list(names))
    for n in names:
        err = np.abs(np.asarray(res.params[n]) - np.asarray(material[n]))
        assert np.all(err <= tol[n]), (n, err)
        assert np.all(err <= 3 * res.stderr[n]), (n, err, res.stderr[n])
        assert np.all(single.stderr[n] >= 2 * res.stderr[n]), (n, single.stderr[n], res.stderr[n])


def sphere_views(intensities=(1.0, 0.7)):
    base = dl.Scene(
        mesh=dl.builtin("sphere"),
        size=(48, 48),
        camera=dl.Camera(eye=(0.0, 0.0, 3.0)),
        material=dl.Material(model="phong", color=(0.6, 0.35, 0.2), shininess=25.0),
    )
    dirs = [(1.0, -1.0, -1.0), (-1.0, -0.5, -1.0)]
    return [dataclasses.replace(base, light=dl.Light(direction=d, intensity=i)) for d, i in zip(dirs, intensities)]


def test_colour_and_light_intensity_from_one_image_are_reported_undetermined():
    (truth, _) = sphere_views()
    start = truth.with_overrides(color=(0.5, 0.5, 0.5))
    with pytest.warns(UserWarning, match="color, light_intensity: the Jacobian is rank-deficient"):
        res = dl.fit(start, dl.render_unorm8(truth), fit=["color", "light_intensity"])
    assert np.all(np.isinf(res.stderr["color"])) and np.isinf(res.stderr["light_intensity"])
    assert len(res.warnings) == 1
    # what is determined is the product, and the image is fitted
    np.testing.assert_allclose(
        res.params["color"] * res.params["light_intensity"], truth.material.color, rtol=2e-3, atol=1e-3
    )


def test_a_light_of_known_intensity_separates_colour_from_another_lights_intensity():
    """Two images: the first under a light of known intensity (held), the second under one of
    unknown intensity (fitted): colour and that intensity are both recovered. With neither held,
    only their ratio is determined, and the fit says so."""
    truth = sphere_views((1.0, 0.7))
    targets = [dl.render_unorm8(s) for s in truth]
    start = [s.with_overrides(color=(0.5, 0.5, 0.5)) for s in truth]
    start[1] = dataclasses.replace(start[1], light=dataclasses.replace(start[1].light, intensity=1.0))
    names = ["color", "shininess", "light_intensity"]
    res = dl.fit(start, targets, fit=names, hold=[["light_intensity"], []])
    assert res.warnings == ()
    np.testing.assert_allclose(res.params["color"], truth[0].material.color, atol=0.5 / 255)
    assert res.views[0].params == {}
    assert float(res.views[1].params["light_intensity"]) == pytest.approx(0.7, rel=2e-3)
    assert np.isfinite(res.views[1].stderr["light_intensity"])
    with pytest.warns(UserWarning, match="rank-deficient"):
        free = dl.fit(start, targets, fit=names)
    i1, i2 = (float(v.params["light_intensity"]) for v in free.views)
    assert i2 / i1 == pytest.approx(0.7, rel=2e-3)
    assert np.all(np.isinf(free.stderr["color"]))


def test_per_image_parameters_take_one_value_per_image():
    """Three images, the first and last of one geometry (shaded together) and the middle one
    turned: each image's own light comes back, in the images' order."""
    a, b = sphere_views()
    turned = dataclasses.replace(a, rotate_deg=(0.0, 40.0, 0.0), light=dl.Light(direction=(0.3, -1.0, -1.0)))
    truth = [a, turned, b]
    targets = [dl.render_unorm8(s) for s in truth]
    start = [dataclasses.replace(s, light=dataclasses.replace(s.light, direction=(0.5, -1.0, -1.0))) for s in truth]
    start = [s.with_overrides(color=(0.5, 0.5, 0.5)) for s in start]
    res = dl.fit(start, targets, fit=["color", "light_direction"])  # default: the light per image
    assert set(res.params) == {"color"}
    for v, s in zip(res.views, truth):
        d = np.asarray(s.light.direction) / np.linalg.norm(s.light.direction)
        angle = np.degrees(np.arccos(np.clip(np.dot(v.params["light_direction"], d), -1, 1)))
        assert angle < 0.1, angle
        np.testing.assert_array_equal(v.image, dl.render(v.scene))
    np.testing.assert_array_equal(res.image, res.views[0].image)


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"per_image": ["color"]}, "shared: expected at least one parameter the images share"),
        ({"shared": ["color"], "per_image": ["color"]}, "per_image: expected names not also shared"),
        ({"shared": ["shininess"]}, "shared: expected names among the fitted"),
        ({"hold": [["color"], []]}, "hold: expected names among the per-image ones"),
    ],
)
def test_bad_splits_are_refused(kw, match):
    truth = sphere_views()
    with pytest.raises(dl.InputError, match=match):
        dl.fit(truth, [np.zeros((48, 48, 3), np.uint8)] * 2, fit=["color"], **kw)


def test_a_joint_fit_refuses_a_mismatch_of_targets_and_of_shared_starts():
    truth = sphere_views()
    with pytest.raises(dl.InputError, match=r"target: expected one per scene \(2\), got 1"):
        dl.fit(truth, [np.zeros((48, 48, 3), np.uint8)], fit=["color"])
    moved = [truth[0], dataclasses.replace(truth[1], translate=(0.1, 0.0, 0.0))]
    with pytest.raises(dl.InputError, match=r"^shared: translate starts at another value in image 2 .* per image$"):
        dl.fit(moved, [np.zeros((48, 48, 3), np.uint8)] * 2, fit=["color", "pose"])
    with pytest.raises(dl.InputError, match=r"^fit: vertices: expected a fit of one image, got a joint fit of 2$"):
        dl.fit(truth, [np.zeros((48, 48, 3), np.uint8)] * 2, fit=["color", "vertices"])


def test_a_pose_per_image_with_a_shared_material():
    """Two images of the sphere, each moved its own way: each translation is its own, the
    colour theirs together."""
    base = dataclasses.replace(sphere_views()[0], size=(32, 32))
    truth = [dataclasses.replace(base, translate=t) for t in ((0.1, 0.0, 0.0), (0.0, -0.1, 0.1))]
    targets = [dl.render_unorm8(t) for t in truth]
    starts = [dataclasses.replace(t, translate=(0.0, 0.0, 0.0)).with_overrides(color=(0.5, 0.5, 0.5)) for t in truth]
    res = dl.fit(starts, targets, fit=["translate", "color"], per_image=["translate"])
    assert set(res.params) == {"color"} and [set(v.params) for v in res.views] == [{"translate"}] * 2
    for v, t in zip(res.views, truth):
        np.testing.assert_allclose(v.params["translate"], t.translate, atol=2e-3)
        assert v.scene.translate == pytest.approx(tuple(v.params["translate"]))
        np.testing.assert_array_equal(v.image, dl.render(v.scene))
    np.testing.assert_allclose(res.params["color"], base.material.color, atol=2 / 255)


# --- the capture file ---------------------------------------------------------------------------

CAPTURE = """
size = [48, 48]
[mesh]
builtin = "sphere"
[camera]
eye = [0.0, 0.0, 3.0]
[material]
model = "phong"
color = [0.5, 0.5, 0.5]
shininess = 10.0

[[view]]
target = "a.png"
[view.light]
direction = [1.0, -1.0, -1.0]

[[view]]
target = "b.png"
encoding = "srgb"
size = [40, 32]
[view.light]
direction = [-1.0, -0.5, -1.0]
[view.mesh]
rotate_deg = [0.0, 30.0, 0.0]
"""


@pytest.fixture
def capture_dir(tmp_path):
    """A capture of two images (one sRGB-encoded, of another size and pose) of a known material."""
    d = tmp_path / "capture"
    d.mkdir()
    (d / "capture.toml").write_text(CAPTURE)
    truth = dl.Material(model="phong", color=(0.6, 0.35, 0.2), shininess=25.0)
    a = dl.Scene(mesh=dl.builtin("sphere"), size=(48, 48), camera=dl.Camera(eye=(0.0, 0.0, 3.0)), material=truth)
    a = dataclasses.replace(a, light=dl.Light(direction=(1.0, -1.0, -1.0)))
    b = dataclasses.replace(a, size=(40, 32), rotate_deg=(0.0, 30.0, 0.0), light=dl.Light(direction=(-1.0, -0.5, -1.0)))
    from difflight.target import linear_to_srgb

    dl.write_png(d / "a.png", dl.render_unorm8(a))
    dl.write_png(d / "b.png", np.rint(linear_to_srgb(dl.render(b)) * 255).astype(np.uint8))
    return d


def test_a_capture_file_gives_each_view_its_scene_and_target(capture_dir):
    cap = capture.load_capture(capture_dir / "capture.toml")
    assert [s.size for s in cap.scenes] == [(48, 48), (40, 32)]
    assert cap.encodings == ("linear", "srgb")
    assert cap.scenes[1].rotate_deg == (0.0, 30.0, 0.0) and cap.scenes[0].rotate_deg == (0.0, 0.0, 0.0)
    assert cap.scenes[1].light.direction == (-1.0, -0.5, -1.0)
    assert cap.scenes[1].material.shininess == 10.0  # the top level's, where the view says nothing
    assert [t.shape for t in cap.targets] == [(48, 48, 3), (32, 40, 3)]


def test_fit_capture_writes_shared_and_per_view_results(capsys, capture_dir):
    out = capture_dir / "out"
    out.mkdir()
    rc, stdout, err = run(
        capsys, "fit", "--capture", capture_dir / "capture.toml", "--fit", "color,shininess",
        "--json", out / "fit.json", "-o", out / "fitted.png",
    )  # fmt: skip
    assert rc == 0, err
    doc = json.loads((out / "fit.json").read_text())
    np.testing.assert_allclose(doc["params"]["color"], (0.6, 0.35, 0.2), atol=1 / 255)
    assert doc["params"]["shininess"] == pytest.approx(25.0, rel=0.01)
    assert [set(v) for v in doc["views"]] == [{"params", "initial", "stderr", "loss", "saturated"}] * 2
    assert sorted(os.listdir(out)) == [
        "fit.json", "fitted-1-residual.png", "fitted-1.png", "fitted-2-residual.png", "fitted-2.png",
    ]  # fmt: skip
    assert dl.read_png(out / "fitted-2.png").shape == (32, 40, 3)


def test_save_scene_with_a_capture_writes_the_fitted_capture(capsys, capture_dir):
    """The fitted capture file holds the fit's values (shared at the top, each light in its
    view), the same targets, and scenes whose renders are the fitted images written."""
    from difflight.target import linear_to_srgb

    out = capture_dir / "out"
    out.mkdir()
    rc, _, err = run(
        capsys, "fit", "--capture", capture_dir / "capture.toml", "--fit", "color,shininess,light_direction",
        "--json", out / "fit.json", "--save-scene", out / "fitted.toml", "-o", out / "fitted.png",
    )  # fmt: skip
    assert rc == 0, err
    doc = json.loads((out / "fit.json").read_text())
    original = capture.load_capture(capture_dir / "capture.toml")
    fitted = capture.load_capture(out / "fitted.toml")
    assert fitted.encodings == original.encodings and fitted.holds == original.holds
    for mine, theirs in zip(fitted.targets, original.targets):
        np.testing.assert_array_equal(mine, theirs)
    for scene, start, view in zip(fitted.scenes, original.scenes, doc["views"]):
        assert scene.material.color == pytest.approx(doc["params"]["color"], rel=1e-6)
        assert scene.material.shininess == pytest.approx(doc["params"]["shininess"], rel=1e-6)
        assert scene.light.direction == pytest.approx(view["params"]["light_direction"], rel=1e-6)
        assert (scene.size, scene.rotate_deg) == (start.size, start.rotate_deg)
    assert scene.light.direction != fitted.scenes[0].light.direction  # each view keeps its own light
    np.testing.assert_array_equal(dl.render_unorm8(fitted.scenes[0]), dl.read_png(out / "fitted-1.png"))
    srgb = dl.to_unorm8(linear_to_srgb(dl.render(fitted.scenes[1])))
    np.testing.assert_array_equal(srgb, dl.read_png(out / "fitted-2.png"))


def test_save_capture_round_trips_views_that_share_little(capture_dir, tmp_path):
    """Views of other meshes, backgrounds and materials: each comes back as it was saved."""
    cap = capture.load_capture(capture_dir / "capture.toml")
    a, b = cap.scenes
    b = dataclasses.replace(b, mesh=dl.builtin("torus"), mesh_spec={"builtin": "torus"}, background=(0.1, 0.2, 0.3))
    b = b.with_overrides(color=(0.9, 0.1, 0.1))
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    dl.save_capture(cap, [a, b], folder / "saved.toml")
    back = dl.load_capture(folder / "saved.toml")
    assert [dl.scene_to_dict(s) for s in back.scenes] == [dl.scene_to_dict(s) for s in (a, b)]
    assert back.paths == cap.paths and back.encodings == cap.encodings
    with pytest.raises(dl.InputError, match=r"expected one scene per view \(2\), got 1"):
        dl.save_capture(cap, [a], folder / "other.toml")
    assert sorted(os.listdir(folder)) == ["saved.toml"]


POSE_CAMERAS = (("front.png", (0.0, 1.0, 4.0)), ("right.png", (3.0, 1.5, 2.0)), ("left.png", (-3.0, 0.5, 2.5)))
POSE_CAPTURE = """
size = [64, 64]
[mesh]
builtin = "teapot"
rotate_deg = [5.0, 28.0, -4.0]
translate = [0.05, -0.04, 0.03]
[material]
model = "phong"
color = [0.5, 0.5, 0.5]
shininess = 20.0
""" + "".join(f'\n[[view]]\ntarget = "{name}"\n[view.camera]\neye = {list(eye)}\n' for name, eye in POSE_CAMERAS)


def test_fit_capture_shares_a_pose_between_three_cameras(capsys, tmp_path, gl):
    """The teapot seen by three cameras, drawn by the GL driver: one pose and one colour for all,
    from 10 degrees and 0.07 off, and the fitted capture's views are the driver's images."""
    from difflight import geometry as geo

    (tmp_path / "capture.toml").write_text(POSE_CAPTURE)
    mat = dl.Material(model="phong", color=(0.7, 0.4, 0.2), shininess=20.0)
    for name, eye in POSE_CAMERAS:
        truth = dl.Scene(mesh=dl.builtin("teapot"), size=(64, 64), camera=dl.Camera(eye=eye), material=mat,
                         rotate_deg=(0.0, 20.0, 0.0))  # fmt: skip
        dl.write_png(tmp_path / name, gl.render(truth))
    out = tmp_path / "out"
    out.mkdir()
    rc, _, err = run(
        capsys, "fit", "--capture", tmp_path / "capture.toml", "--fit", "pose,color", "--json", out / "fit.json",
        "--save-scene", out / "fitted.toml", "-o", out / "fitted.png",
    )  # fmt: skip
    assert rc == 0, err
    doc = json.loads((out / "fit.json").read_text())
    assert set(doc["params"]) == {"translate", "rotate_deg", "scale", "color"}
    assert [v["params"] for v in doc["views"]] == [{}] * 3  # nothing of its own: the cameras are known
    r = geo.euler_matrix(doc["params"]["rotate_deg"]).T @ geo.euler_matrix((0.0, 20.0, 0.0))
    assert np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))) < 0.3
    np.testing.assert_allclose(doc["params"]["translate"], 0.0, atol=0.005)
    assert doc["params"]["scale"] == pytest.approx(1.0, rel=0.002)
    np.testing.assert_allclose(doc["params"]["color"], mat.color, atol=2 / 255)
    assert all(np.isfinite(doc["stderr"]["rotate_deg"]))
    fitted = capture.load_capture(out / "fitted.toml")
    for i, scene in enumerate(fitted.scenes, start=1):
        assert scene.rotate_deg == pytest.approx(tuple(doc["params"]["rotate_deg"]), rel=1e-6)
        np.testing.assert_array_equal(dl.read_png(out / f"fitted-{i}.png"), gl.render(scene))


@pytest.mark.parametrize(
    "edit,names",
    [
        (lambda t: t.replace('target = "a.png"', ""), ("view 1", "target", "expected the image's path")),
        (lambda t: t.replace('"a.png"', '"missing.png"'), ("view 1", "missing.png", "expected an existing image")),
        (lambda t: t.replace("size = [40, 32]", "size = [40, 40]"), ("view 2", "b.png", "expected an image of 40x40")),
        (lambda t: t.replace('encoding = "srgb"', 'encoding = "gamma"'), ("view 2", "encoding", "gamma")),
        (lambda t: t.replace('"a.png"', '"photo.jpg"'), ("view 1", "photo.jpg", "expected a JPEG file")),
    ],
)
def test_a_bad_capture_file_is_one_line_exit_2_and_nothing_written(capsys, capture_dir, edit, names):
    (capture_dir / "capture.toml").write_text(edit(CAPTURE))
    (capture_dir / "photo.jpg").write_bytes(b"not a jpeg")
    out = capture_dir / "out"
    out.mkdir()
    rc, _, err = run(
        capsys, "fit", "--capture", capture_dir / "capture.toml", "--fit", "color", "--json", out / "f.json",
        "-o", out / "fitted.png",
    )  # fmt: skip
    assert_user_error(rc, err, out / "fitted.png", *names)


@pytest.mark.parametrize(
    "extra,names",
    [
        (["--per-image", "color,shininess"], ("shared", "share")),
        (["--loss", "huber", "--loss-scale", "0"], ("--loss-scale", "expected a number > 0")),
        (["--loss", "l1"], ("--loss", "expected one of l2, huber, cauchy")),
        (["--encoding", "srgb"], ("--encoding", "--capture")),
    ],
)
def test_bad_capture_options_are_one_line_exit_2_and_nothing_written(capsys, capture_dir, extra, names):
    out = capture_dir / "out"
    out.mkdir()
    rc, _, err = run(
        capsys, "fit", "--capture", capture_dir / "capture.toml", "--fit", "color,shininess",
        "-o", out / "fitted.png", *extra,
    )  # fmt: skip
    assert_user_error(rc, err, out / "fitted.png", *names)


def test_fit_cli_takes_an_srgb_16_bit_target_and_a_robust_loss(capsys, tmp_path):
    from difflight import image
    from difflight.target import linear_to_srgb

    truth = sphere_views()[0]
    scene = tmp_path / "scene.toml"
    dl.save_scene(truth.with_overrides(color=(0.5, 0.5, 0.5)), scene, mesh={"builtin": "sphere"})
    image.write_png16(tmp_path / "t.png", np.rint(linear_to_srgb(dl.render(truth)) * 65535).astype(np.uint16))
    rc, _, err = run(
        capsys, "fit", tmp_path / "t.png", scene, "--fit", "color,shininess", "--encoding", "srgb",
        "--loss", "cauchy", "--loss-scale", "0.1", "--json", tmp_path / "f.json", "-o", tmp_path / "f.png",
    )  # fmt: skip
    assert rc == 0, err
    doc = json.loads((tmp_path / "f.json").read_text())
    np.testing.assert_allclose(doc["params"]["color"], truth.material.color, atol=0.5 / 255)


def test_cli_loss_and_encoding_errors_name_the_option(capsys, tmp_path):
    truth = sphere_views()[0]
    scene = tmp_path / "scene.toml"
    dl.save_scene(truth, scene, mesh={"builtin": "sphere"})
    dl.write_png(tmp_path / "t.png", dl.render_unorm8(truth))
    out = tmp_path / "out"
    out.mkdir()
    for extra, names in (
        (["--encoding", "gamma"], ("--encoding", "gamma")),
        (["--loss-scale", "0.1"], ("--loss-scale", "--loss huber or cauchy")),
        (["--loss", "huber", "--loss-scale", "-1"], ("--loss-scale", "> 0")),
    ):
        rc, _, err = run(capsys, "fit", tmp_path / "t.png", scene, "--fit", "color", "-o", out / "f.png", *extra)
        assert_user_error(rc, err, out / "f.png", *names)


def test_the_documented_capture_example_loads_and_fits(tmp_path):
    """docs/examples/capture.toml (the one docs/scene-file.md shows) with its two targets made
    here, one a JPEG of sRGB bytes: it loads, and fits within issue 4's tolerances."""
    import shutil

    import imageio.v3 as iio

    from difflight.target import linear_to_srgb

    docs = os.path.join(os.path.dirname(__file__), "..", "docs")
    example = os.path.join(docs, "examples", "capture.toml")
    with open(os.path.join(docs, "scene-file.md")) as fh:
        page = fh.read()
    with open(example) as fh:
        text = fh.read()
    assert text.split("\n", 1)[1] in page  # the page shows the file as it is
    shutil.copy(example, tmp_path / "capture.toml")
    truth = dl.Material(model="phong", color=(0.6, 0.35, 0.2), shininess=25.0)
    doc_scenes = [capture.view_document(*d) for d in _views_of(tmp_path / "capture.toml")]
    scenes = [dl.scene.scene_from_dict(d, base_dir=str(tmp_path)) for d in doc_scenes]
    key, fill = (dataclasses.replace(s, material=truth) for s in scenes)
    dl.write_png(tmp_path / "key.png", dl.render_unorm8(key))
    iio.imwrite(tmp_path / "fill.jpg", np.rint(linear_to_srgb(dl.render(fill)) * 255).astype(np.uint8), quality=95)
    cap = capture.load_capture(tmp_path / "capture.toml")
    assert cap.encodings == ("linear", "srgb") and cap.targets[1].shape == (96, 128, 3)
    res = dl.fit(cap, fit=["color", "shininess"])
    assert np.max(np.abs(res.params["color"] - np.asarray(truth.color))) < 2 / 255
    assert abs(float(res.params["shininess"]) / 25.0 - 1) < 0.02


def _views_of(path):
    import tomllib

    with open(path, "rb") as fh:
        doc = tomllib.load(fh)
    return [(doc, v) for v in doc["view"]]
