"""`experiments.pbr`: Mitsuba 3's path tracer sees difflight's camera and mesh; its diffuse
sphere is the Lambert model of its diffuse reflectance once the point light's 1/r^2 is divided
out; a glossy plastic is a Phong or Blinn one by BIC, and the smooth plastic's delta coat is
invisible under a point light; renders are cached; a bad path or a missing Mitsuba is one line
and exit 2, with nothing written."""

import json

import numpy as np
import pytest

from experiments import mitsuba_pose, pbr

SIZE, SPP = 48, 64  # small: the whole file runs in well under a minute


def _quiet(*_):
    pass


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("pbr-cache"))


def _image(obj, bsdf, cache, max_depth=3):
    return pbr.image(obj, bsdf, SIZE, SPP, max_depth, cache, log=_quiet)


@pytest.mark.parametrize("obj", ["sphere", "teapot"])
def test_mitsubas_camera_and_mesh_are_difflights(mitsuba, cache, obj):
    """difflight's coverage and Mitsuba's alpha (> 1/2) differ only on pixels the silhouette
    cuts (Mitsuba's alpha strictly between 0 and 1), and on few of those: where an edge crosses
    a pixel, more than half of it is covered just where its centre is, but for the curvature
    and the alpha's sampling noise. Measured at 48x48: IoU 0.998 (sphere) and 0.986 (teapot),
    2 % and 5 % of the edge pixels differing; shifted by one pixel the IoU would be 0.94 and
    0.87, and the teapot mirrored left to right (its spout on the other side) 0.76."""
    img = _image(obj, "diffuse", cache)
    a = pbr.alignment(img)
    edge = int(((img.alpha > 0) & (img.alpha < 1)).sum())
    assert a["disagree_off_edge"] == 0, a
    assert a["disagree"] <= 0.1 * edge, (a, edge)
    assert a["iou"] > 0.98, a
    if obj == "teapot":
        cov, mirrored = pbr.dl.coverage(img.scene), img.alpha[:, ::-1] > 0.5
        assert (cov & mirrored).sum() / (cov | mirrored).sum() < 0.9


def test_a_lambert_fit_recovers_mitsubas_diffuse_reflectance(mitsuba, cache):
    """The point light's intensity is pi r0^2, so that with its 1/r^2 divided out of each pixel
    (from Mitsuba's own positions) a diffuse sphere is the lecture's Lambert model with C the
    diffuse reflectance. Both draw the same mesh with the same normals; what is left is the
    noise and Mitsuba's mean over a pixel against difflight's pixel centre: measured 0.0002 at
    48x48 (0.00008 at 128x128), so 0.005 (1.3/255) leaves room and catches a wrong convention
    (a factor pi, or the 1/r^2 left in, is off by 0.33 or more)."""
    img = _image("sphere", "diffuse", cache)
    flat = img.rgb * pbr.falloff(img)[..., None]
    fits = pbr.fit_models(img.scene, flat, pbr.fit_mask(img), ("lambert",))
    lam = fits["lambert"]
    np.testing.assert_allclose(lam["params"]["color"], pbr.REFLECTANCE, atol=0.005)
    assert max(lam["params"]["ambient"]) < 1 / 255
    assert lam["rmse"] < 1.0  # 1/255


def test_a_glossy_plastic_is_phong_or_blinn_and_a_smooth_one_shows_no_highlight(mitsuba, cache):
    """roughplastic (Beckmann, alpha 0.1): Phong and Blinn beat Lambert by BIC, by ten times
    the 10 that counts as strong evidence and more (measured at 48x48: by 3150 and 3190).
    plastic: its coat is a delta lobe, which reflects a point light in no direction the camera
    samples, so its image has no highlight, and a specular lobe gains less than 0.1/255 of RMSE
    (measured: 0.006/255 at 48x48, 0.002/255 at 128x128)."""
    models = ("lambert", "phong", "blinn")
    rough = _image("sphere", "roughplastic", cache)
    fits = pbr.fit_models(rough.scene, rough.rgb, pbr.fit_mask(rough), models)
    assert pbr.best(fits) in ("phong", "blinn"), {m: f["bic"] for m, f in fits.items()}
    for m in ("phong", "blinn"):
        assert fits["lambert"]["bic"] - fits[m]["bic"] > 10 * 10, {m: f["bic"] for m, f in fits.items()}
    smooth = _image("sphere", "plastic", cache)
    fits = pbr.fit_models(smooth.scene, smooth.rgb, pbr.fit_mask(smooth), models)
    for m in ("phong", "blinn"):
        assert fits["lambert"]["rmse"] - fits[m]["rmse"] < 0.1


def test_the_command_caches_its_renders_and_writes_its_numbers(mitsuba, tmp_path, capsys):
    argv = ["--objects", "sphere", "--bsdfs", "diffuse", "--models", "lambert", "--size", "32", "--spp", "16"]
    argv += ["--cache", str(tmp_path / "cache"), "--figure", str(tmp_path / "pbr.png")]
    assert pbr.main([*argv, "--json", str(tmp_path / "a.json")]) == 0
    assert "rendering diffuse sphere" in capsys.readouterr().out
    (folder,) = [p for p in (tmp_path / "cache").iterdir() if p.is_dir()]
    assert {"render.png", "render.npy", "params.json", "object.ply"} <= {p.name for p in folder.iterdir()}
    assert pbr.main([*argv, "--json", str(tmp_path / "b.json")]) == 0
    assert "rendering" not in capsys.readouterr().out  # the second run reads the cache
    a, b = (json.loads((tmp_path / f"{n}.json").read_text()) for n in "ab")
    assert a == b
    (row,) = a["images"]
    assert row["best"] == "lambert" and row["noise"]["target"] < 1 / 255 and (tmp_path / "pbr.png").is_file()


@pytest.mark.parametrize(
    "extra, option",
    [
        (["--json", "{tmp}/no-such-folder/out.json"], "--json"),
        (["--figure", "{tmp}"], "--figure"),
        (["--cache", "{tmp}/a-file"], "--cache"),
        (["--objects", "cube"], "--objects"),
        (["--spp", "0"], "--spp"),
    ],
)
def test_a_bad_input_is_one_line_and_exit_2_and_writes_nothing(extra, option, tmp_path, capsys):
    (tmp_path / "a-file").write_text("")
    argv = ["--cache", str(tmp_path / "cache")] + [x.format(tmp=tmp_path) for x in extra]
    assert pbr.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def _missing():
    raise mitsuba_pose.MitsubaMissing("Mitsuba is not installed (No module named 'mitsuba')")


def test_a_missing_mitsuba_is_one_line_and_exit_2(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(mitsuba_pose, "load", _missing)
    argv = ["--cache", str(tmp_path / "cache"), "--json", str(tmp_path / "out.json")]
    assert pbr.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Mitsuba is not installed" in err[0], err
    assert list(tmp_path.iterdir()) == []
