"""The Mitsuba 3 baseline of the pose benchmark (`experiments.mitsuba_pose`): its pose mapping,
a fit that lands, and one line, exit 2, where the extra or its libLLVM is missing."""

import math

import numpy as np
import pytest

import difflight as dl
from difflight import geometry as geo
from difflight.geometry_fit import _rotation
from experiments import mitsuba_pose, pose


def test_mitsuba_rotation_vector_turns_points_as_the_pose_fit_does(mitsuba):
    mi, dr = mitsuba
    rng = np.random.default_rng(3)
    p = rng.normal(size=(5, 3))
    for w in (np.array([0.3, -0.2, 0.5]), np.zeros(3), np.array([0.0, 1e-7, 0.0])):
        got = mitsuba_pose._rotate(dr, mi, mi.Vector3f(*w.tolist()), mi.Point3f(*(p[:, i].tolist() for i in range(3))))
        got = np.stack([np.asarray(got[i]) for i in range(3)], axis=1)
        np.testing.assert_allclose(got, p @ _rotation(w, np.eye(3)).T, atol=1e-6)


def test_mitsuba_rotation_has_a_finite_gradient_at_zero(mitsuba):
    """The fit starts at w = 0, where |w| has no derivative: the safe norm keeps it finite."""
    mi, dr = mitsuba
    w = mi.Vector3f(0.0, 0.0, 0.0)
    dr.enable_grad(w)
    q = mitsuba_pose._rotate(dr, mi, w, mi.Point3f(1.0, 2.0, 3.0))
    dr.backward(dr.sum(q.z))
    g = np.array([float(dr.grad(w)[i][0]) for i in range(3)])
    # at w = 0, q = p + w x p: d(c . q)/dw = p x c, with p = (1, 2, 3) and c = (0, 0, 1)
    np.testing.assert_allclose(g, np.cross([1.0, 2.0, 3.0], [0.0, 0.0, 1.0]), atol=1e-6)


def test_mitsuba_fits_a_small_pose_offset_of_one_of_ours(mitsuba):
    """Mitsuba's own render of the teapot at 64x64, a start 5 degrees and 2 % off: its
    tutorial's loop (at a smaller learning rate) lands within the benchmark's convergence
    bound, 1 degree and 1 % (measured 0.44 degrees, 0.30 %)."""
    truth = pose.truth_scene(dl.builtin("teapot"), 64)
    start = pose.start_scene(truth, 5.0, 2.0, np.random.default_rng(0), False)
    e0_rot = geo.rotation_angle_deg(geo.euler_matrix(start.rotate_deg), geo.euler_matrix(truth.rotate_deg))
    assert math.isclose(e0_rot, 5.0, rel_tol=1e-6)
    tgt = mitsuba_pose.target(truth, 128)
    e = mitsuba_pose.ours(tgt, start, iterations=60, spp=8, lr=0.005)
    assert e["rot"] < 1.0 and e["tr"] < 1.0, e


def test_missing_libllvm_is_named(monkeypatch):
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(mitsuba_pose, "_libllvm", lambda: None)
    with pytest.raises(mitsuba_pose.MitsubaMissing, match="libLLVM 17 or later"):
        mitsuba_pose.load()


def _missing():
    raise mitsuba_pose.MitsubaMissing("Mitsuba is not installed (No module named 'mitsuba')")


@pytest.mark.parametrize(
    "main, argv",
    [(mitsuba_pose.main, ["--meshes", "teapot"]), (pose.main, ["--mitsuba", "--meshes", "teapot", "--starts", "1"])],
)
def test_a_missing_mitsuba_is_one_line_and_exit_2(main, argv, monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(mitsuba_pose, "load", _missing)
    out = tmp_path / "pose.json"
    assert main([*argv, *(["--json", str(out)] if main is pose.main else [])]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Mitsuba is not installed" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("main", [mitsuba_pose.main, pose.main])
def test_a_missing_bunny_file_is_one_line_and_exit_2(main, capsys, tmp_path):
    argv = ["--bunny", str(tmp_path / "bunny.ply")] + (["--mitsuba"] if main is pose.main else [])
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--bunny" in err[0] and "no such file" in err[0], err


def test_bunny_without_mitsuba_is_one_line_and_exit_2(capsys, tmp_path):
    bunny = tmp_path / "bunny.ply"
    bunny.write_bytes(b"ply\n")
    assert pose.main(["--bunny", str(bunny), "--meshes", "teapot"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--bunny" in err[0] and "--mitsuba" in err[0], err
