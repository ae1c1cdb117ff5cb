"""Loss landscapes: the sweep finds the true value, its derivative is the loss's slope."""

import csv

import numpy as np
import pytest

import difflight as dl
from difflight import landscape as ls
from difflight.cli import main


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("land")
    scene = dl.preset("ex11_02").with_overrides(size=(48, 48), model="phong", interp="phong")
    true = scene.with_overrides(shininess=30.0, color=(0.25, 0.6, 0.9))
    dl.write_png(d / "t.png", dl.to_unorm8(dl.render_rgba(true)))
    return scene, true, d


def _rows(path):
    with open(path) as fh:
        return list(csv.reader(fh))


def test_shininess_landscape_minimum_and_derivative(setup, capsys):
    scene, true, d = setup
    scene = scene.with_overrides(color=true.material.color)
    rc = main(
        [
            "landscape",
            "ex11_02",
            "--model",
            "phong",
            "--interp",
            "phong",
            "--size",
            "48x48",
            "--color",
            "0.25,0.6,0.9",
            "--target",
            str(d / "t.png"),
            "--param",
            "shininess",
            "--range",
            "1:200",
            "--steps",
            "120",
            "--log",
            "--true",
            "30",
            "-o",
            str(d / "out"),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    rows = _rows(d / "out" / "landscape.csv")
    assert rows[0] == ["shininess", "loss", "dloss_dshininess"] and len(rows) == 121
    v, loss, g = (np.array([float(r[k]) for r in rows[1:]]) for k in range(3))
    best = v[np.argmin(loss)]
    assert abs(best / 30.0 - 1) < 0.05, best
    assert np.all(g[v < 20] < 0) and np.all(g[(v > 45) & (v < 200)] > 0)  # falls, then rises
    slope = np.gradient(loss, v)  # the derivative column is the slope of the loss column
    far = (v < 15) | (v > 60)
    np.testing.assert_allclose(g[far], slope[far], rtol=0.1, atol=1e-6)
    assert (d / "out" / "landscape.png").stat().st_size > 1000


def test_pair_heat_map_and_one_colour_channel(setup):
    scene, true, d = setup
    target = dl.read_png(d / "t.png")
    s = scene.with_overrides(color=true.material.color)
    a, b = np.meshgrid(np.linspace(0.0, 0.5, 11), np.geomspace(5, 120, 11), indexing="xy")
    values = np.stack([a.ravel(), b.ravel()], 1)
    loss, grad = ls.landscape(s, target, ["color.r", "shininess"], values)
    assert loss.shape == (121,) and grad.shape == (121, 2)
    r, sh = values[np.argmin(loss)]
    assert abs(r - 0.25) <= 0.05 and abs(np.log(sh / 30.0)) < 0.35
    paths = ls.write_outputs(str(d / "pair"), ["color.r", "shininess"], values, loss, grad, true=(0.25, 30.0), log=True)
    assert all((d / "pair" / p.split("/")[-1]).exists() for p in paths)
    # one colour channel alone
    loss_g, _ = ls.landscape(s, target, ["color.g"], np.linspace(0, 1, 21))
    assert abs(np.linspace(0, 1, 21)[np.argmin(loss_g)] - 0.6) <= 0.05


def test_second_landscape_of_the_same_shapes_does_not_compile_again(setup, compiles):
    scene, true, d = setup
    target = dl.read_png(d / "t.png")
    first, _ = ls.landscape(scene, target, ["shininess"], np.geomspace(1, 200, 24))
    n = compiles["n"]
    assert n > 0
    other, _ = ls.landscape(
        scene.with_overrides(color=true.material.color), target, ["shininess"], np.geomspace(2, 100, 24)
    )
    assert compiles["n"] == n, f"{compiles['n'] - n} new compilations"
    assert not np.array_equal(first, other)


def test_minnaert_k_landscape():
    scene = dl.preset("ex11_02").with_overrides(size=(40, 40), model="minnaert", interp="phong")
    target = dl.to_unorm8(dl.render_rgba(scene.with_overrides(k=0.35)))
    ks = np.linspace(0.0, 1.0, 41)
    loss, grad = ls.landscape(scene, target, ["k"], ks)
    assert abs(ks[np.argmin(loss)] - 0.35) <= 0.026
    assert np.all(np.isfinite(grad))


@pytest.mark.parametrize(
    "bad",
    [
        ["--param", "k"],  # phong does not use k
        ["--param", "nope"],
        ["--param", "color.3"],  # colour has three components
        ["--param", "color.a"],
        ["--param", "shininess", "--range", "5"],
        ["--param", "shininess", "--range", "0:10", "--log"],
        ["--param", "color.r,shininess", "--range", "0:1"],  # one range for two parameters
    ],
)
def test_bad_landscape_input_exit_2(setup, capsys, bad):
    scene, true, d = setup
    argv = [
        "landscape",
        "ex11_02",
        "--model",
        "phong",
        "--size",
        "48x48",
        "--target",
        str(d / "t.png"),
        "--range",
        "1:100",
        "-o",
        str(d / "bad"),
        *bad,
    ]
    assert main(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("difflight: error:")
    assert not (d / "bad").exists()


def test_param_spec_takes_what_the_shading_reads_and_checks_components():
    """A landscape may sweep any parameter the scene's shading reads, a toon threshold too
    (a step of the loss, derivative 0: what a fit would see); a component past the vector's
    size is refused, not swept as a flat line."""
    toon = dl.preset("ex11_02").with_overrides(size=(32, 32), model="toon", interp="phong")
    assert ls.parse_param(toon, "toon_thresholds.0") == ("toon_thresholds", 0)
    target = dl.render_unorm8(toon)
    values = np.array([0.6, 0.8, 0.95, 0.99], np.float32)  # 0.95: the scene's own threshold
    loss, grad = ls.landscape(toon, target, ["toon_thresholds.0"], values)
    assert np.all(loss[[0, 1, 3]] > loss[2])  # the 8-bit target leaves a rounding residual at 0.95
    np.testing.assert_array_equal(grad, 0.0)
    with pytest.raises(dl.InputError, match="color from 0 to 2, got 'color.7'"):
        ls.parse_param(toon, "color.7")
    with pytest.raises(dl.InputError, match="shininess is not used by the toon model"):
        ls.parse_param(toon, "shininess")
