"""Parity with the real GL driver on the whole matrix of docs/parity.md.

5 models x Gouraud, Phong and flat x directional and point light x teapot, torus and sphere,
each from four cameras (front, oblique, one whose near plane cuts the mesh, grazing light),
at 64x64, 256x256 and 320x200. Thresholds on every scene: mask_mismatch at most 0.01% of the
pixels (0 on at least 95% of the scenes), max_lsb at most 1 (toon: at most 0.2% of the pixels
over 1), exact_frac at least 0.97.
"""

import numpy as np
import pytest

import difflight as dl
from difflight import glsl, parity


def test_compare_metrics_on_constructed_images():
    """The metrics themselves: known differences give known numbers."""
    a = np.zeros((4, 5, 4), np.uint8)
    a[..., 3] = 255
    b = a.copy()
    b[0, 0, 3] = 0  # one pixel covered in `a` only
    b[1, 1, 0] = 2  # one pixel 2 LSB off
    b[2, 2, 1] = 1  # one pixel 1 LSB off
    m = parity.compare(a, b)
    assert m.mask_mismatch == 1 and m.pixels == 20 and m.covered == 19
    assert m.max_lsb == 2
    assert m.exact_frac == pytest.approx(17 / 19)
    assert m.over1_frac == pytest.approx(1 / 19)
    assert parity.failures(m, "phong")  # 2 LSB and 5% mask mismatch both fail
    assert parity.failures(parity.compare(a, a), "phong") == []


@pytest.mark.parametrize("name", ["ex11_01", "ex11_02"])
@pytest.mark.parametrize("interp", ["gouraud", "phong", "flat"])
def test_presets_match_the_driver_exactly(gl, name, interp):
    """The lecture's two pages, every model: the same bytes as the driver."""
    for model in dl.MODELS:
        scene = dl.preset(name).with_overrides(model=model, interp=interp, size=(160, 120))
        ours, ref = parity.pair(scene)
        m = parity.compare(ours, ref)
        assert m.mask_mismatch == 0 and m.max_lsb == 0, (gl.driver(), model, m)


def test_matrix_is_exact_on_llvmpipe_and_meets_the_thresholds(gl):
    cases = parity.matrix()
    assert len(cases) == 5 * 3 * 2 * 3 * len(parity.CAMERAS)
    assert {c.scene.size for c in cases} == set(parity.SIZES)
    rows, summary = parity.run_matrix(cases)
    failed = [(c.name, m, f) for c, m, f in rows if f]
    assert not failed, f"driver {gl.driver()}: {len(failed)} scenes miss a threshold, e.g. {failed[:3]}"
    assert summary["mask_zero_ok"], summary
    if "llvmpipe" in gl.driver():  # the driver difflight follows: every byte of every scene
        assert summary["min_exact_frac"] == 1.0 and summary["max_lsb_non_toon"] == 0, summary
        assert summary["max_mask_frac"] == 0.0 and summary["max_toon_over1"] == 0.0, summary
    print(f"\nparity matrix on {gl.driver()}: {summary}")


@pytest.mark.parametrize("quick", [False, True])
def test_matrix_draws_the_light_intensity_and_highlight_colour_off_their_defaults(quick):
    """The uniforms the lecture leaves at their defaults (uLightIntensity 1, uSpecular = uColor)
    are drawn at other values too, in the full matrix and in the quick one."""
    cases = parity.matrix(quick=quick)
    u = [glsl.uniforms(c.scene) for c in cases]
    assert {round(float(x["uLightIntensity"]), 6) for x in u} >= {0.7, 1.0, 1.25}
    tinted = [c for c, x in zip(cases, u) if c.model in ("phong", "blinn") and (x["uSpecular"] != x["uColor"]).any()]
    assert {c.scene.light.kind for c in tinted} == set(parity.LIGHTS)
    assert {c.scene.material.interp for c in tinted} == set(dl.INTERPS)


def test_near_cut_camera_really_cuts_the_mesh():
    """The matrix's near-cut camera clips triangles at the near plane (so the case is real)."""
    case = next(c for c in parity.matrix() if "near-cut" in c.name and c.scene.mesh.name == "sphere")
    s = case.scene
    eye = (s.mv_matrix @ np.c_[s.mesh.vertices, np.ones(len(s.mesh.vertices))].T).T
    assert (-eye[:, 2] < s.camera.near).any() and (-eye[:, 2] > s.camera.near).any()
