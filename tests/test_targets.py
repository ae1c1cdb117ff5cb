"""Targets that a photograph gives: 16-bit PNG and JPEG files, sRGB-encoded bytes, clipped
highlights, and pixels that no model explains (a robust loss). Tolerances are issue 4's:
colour within 2/255, shininess within 2%."""

import numpy as np
import pytest

import difflight as dl
from difflight import image, target

COLOR_TOL, SHININESS_TOL = 2 / 255, 0.02


def sphere(color=(0.6, 0.35, 0.2), shininess=25.0, size=(64, 64)):
    return dl.Scene(
        mesh=dl.builtin("sphere"),
        size=size,
        camera=dl.Camera(eye=(0.0, 0.0, 3.0)),
        light=dl.Light(direction=(1.0, -1.0, -1.5)),
        material=dl.Material(model="phong", color=color, shininess=shininess),
    )


def start_of(scene):
    return scene.with_overrides(color=(0.5, 0.5, 0.5), shininess=12.0)


def errors(res, scene):
    c = float(np.max(np.abs(res.params["color"] - np.asarray(scene.material.color))))
    s = abs(float(res.params["shininess"]) / scene.material.shininess - 1.0)
    return c, s


def noisy(img, rng, sigma=2 / 255, top=255):
    """``img`` (float, linear) with Gaussian noise, quantized to ``top``."""
    return np.clip(np.rint((img + rng.normal(0.0, sigma, img.shape)) * top), 0, top)


# --- files ------------------------------------------------------------------------------------


def test_a_16_bit_png_is_read_at_16_bits_and_a_jpeg_is_read(tmp_path):
    rng = np.random.default_rng(0)
    deep = rng.integers(0, 65536, (5, 7, 3)).astype(np.uint16)
    image.write_png16(tmp_path / "deep.png", deep)
    got = image.read_image(tmp_path / "deep.png")
    assert got.dtype == np.uint16
    np.testing.assert_array_equal(got, deep)
    # read_png keeps its promise of 8 bits
    np.testing.assert_array_equal(dl.read_png(tmp_path / "deep.png"), np.rint(deep / 257.0).astype(np.uint8))
    import imageio.v3 as iio

    flat = np.full((8, 8, 3), (200, 100, 50), np.uint8)
    iio.imwrite(tmp_path / "photo.jpg", flat, quality=95)
    got = image.read_image(tmp_path / "photo.jpg")
    assert got.shape == (8, 8, 3) and got.dtype == np.uint8
    assert np.abs(got.astype(int) - flat).max() <= 3


def test_a_jpeg_that_is_not_one_is_refused_in_one_line(tmp_path):
    bad = tmp_path / "photo.jpg"
    bad.write_bytes(b"not a jpeg at all")
    with pytest.raises(dl.InputError, match=r"photo\.jpg: expected a JPEG file, got a file that is not one"):
        image.read_image(bad)


def test_the_srgb_curve_is_iec_61966_2_1():
    assert target.srgb_to_linear(0.5) == pytest.approx(0.21404114, rel=1e-7)
    assert target.srgb_to_linear(0.04045) == pytest.approx(0.04045 / 12.92)
    x = np.linspace(0.0, 1.0, 1001)
    np.testing.assert_allclose(target.srgb_to_linear(target.linear_to_srgb(x)), x, atol=1e-12)


# --- encodings --------------------------------------------------------------------------------


def test_an_srgb_target_fits_as_its_linear_original_and_a_wrong_encoding_is_off():
    """A render encoded to sRGB bytes, fitted with ``srgb``, gives the fit of the same render's
    linear bytes with ``linear`` (within 0.5/255); read as linear, it is measurably off."""
    truth = sphere()
    img = dl.render(truth)
    linear8 = dl.to_unorm8(img)
    srgb8 = np.rint(target.linear_to_srgb(img) * 255).astype(np.uint8)
    srgb16 = np.rint(target.linear_to_srgb(img) * 65535).astype(np.uint16)
    start = start_of(truth)
    fit = ["color", "shininess"]
    lin = dl.fit(start, linear8, fit=fit)
    srgb = dl.fit(start, srgb8, fit=fit, encoding="srgb")
    deep = dl.fit(start, srgb16, fit=fit, encoding="srgb")
    wrong = dl.fit(start, srgb8, fit=fit)
    for res in (srgb, deep):
        assert np.max(np.abs(res.params["color"] - lin.params["color"])) <= 0.5 / 255
        assert abs(float(res.params["shininess"]) / float(lin.params["shininess"]) - 1) < 0.005
    assert errors(lin, truth)[0] < COLOR_TOL
    c, _ = errors(wrong, truth)
    assert c > 20 / 255, f"sRGB bytes fitted as linear: colour off by {c * 255:.1f}/255"


def test_an_unknown_encoding_is_refused():
    s = sphere(size=(8, 8))
    with pytest.raises(dl.InputError, match="encoding: expected one of linear, srgb, got 'gamma'"):
        dl.fit(s, np.zeros((8, 8, 3), np.uint8), fit=["color"], encoding="gamma")


# --- saturation -------------------------------------------------------------------------------


def test_clipped_pixels_are_left_out_counted_and_the_fit_holds():
    """A clipped highlight (shininess 10, colour near 1) under noise fits within issue 4's
    tolerances, as the same object half as bright (nothing clipped) does; the clipped pixels are
    the ones counted."""
    rng = np.random.default_rng(3)
    for color, clipped in (((0.95, 0.9, 0.85), True), ((0.475, 0.45, 0.425), False)):
        truth = sphere(color=color, shininess=10.0)
        tgt = noisy(dl.render(truth), rng).astype(np.uint8)
        res = dl.fit(start_of(truth), tgt, fit=["color", "shininess"])
        c, s = errors(res, truth)
        assert c < COLOR_TOL and s < SHININESS_TOL, (color, c * 255, s)
        assert res.saturated == int(np.any(tgt == 255, axis=-1).sum())
        assert (res.saturated > 100) == clipped, res.saturated


def test_a_float_target_at_1_is_saturated_and_an_all_clipped_target_is_refused():
    s = sphere(size=(8, 8))
    t = target.load_target(s, np.ones((8, 8, 3), np.float32) * [1.0, 0.5, 0.5], None, saturation=False)
    assert t.saturated == 0 and t.mask.all()
    with pytest.raises(dl.InputError, match=r"empty mask \(64 saturated pixels were left out\)"):
        target.load_target(s, np.full((8, 8, 3), 255, np.uint8))


# --- robust losses ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def outliers():
    """A target of the sphere with 5% of its pixels replaced by random colours."""
    rng = np.random.default_rng(11)
    truth = sphere()
    tgt = noisy(dl.render(truth), rng).astype(np.uint8)
    flat = tgt.reshape(-1, 3)
    idx = rng.choice(len(flat), size=len(flat) // 20, replace=False)
    flat[idx] = rng.integers(0, 255, (len(idx), 3))  # 0..254: outliers, not clipped pixels
    return truth, tgt


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_a_robust_loss_fits_through_outliers(outliers, loss):
    truth, tgt = outliers
    res = dl.fit(start_of(truth), tgt, fit=["color", "shininess"], loss=loss, loss_scale=0.05)
    c, s = errors(res, truth)
    assert res.success and c < COLOR_TOL and s < SHININESS_TOL, (loss, c * 255, s)


def test_least_squares_is_pulled_by_the_same_outliers(outliers):
    truth, tgt = outliers
    res = dl.fit(start_of(truth), tgt, fit=["color", "shininess"])
    c, s = errors(res, truth)
    assert c > COLOR_TOL or s > SHININESS_TOL, (c * 255, s)


def test_the_robust_residual_is_the_loss_and_its_derivative_is_finite():
    import jax
    import jax.numpy as jnp

    from difflight.fitting import robust

    r = jnp.asarray([-1.0, -0.2, -0.05, 0.0, 1e-8, 0.03, 0.05, 0.3, 2.0], jnp.float32)
    c = 0.05
    rho = {
        "huber": np.where(np.abs(r) <= c, 0.5 * r**2, c * np.abs(r) - 0.5 * c * c),
        "cauchy": 0.5 * c * c * np.log1p((np.asarray(r) / c) ** 2),
        "l2": 0.5 * np.asarray(r) ** 2,
    }
    for loss, want in rho.items():
        psi = np.asarray(robust(loss, jnp.float32(c), r))
        np.testing.assert_allclose(0.5 * psi**2, want, rtol=2e-5, atol=1e-12, err_msg=loss)
        assert np.all(np.sign(psi) == np.sign(r)), loss
        d = np.asarray(jax.vmap(jax.grad(lambda x, loss=loss: robust(loss, jnp.float32(c), x)))(r))
        assert np.all(np.isfinite(d)) and np.all(d > 0) and np.all(d <= 1 + 1e-6), (loss, d)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan")])
def test_a_loss_scale_that_is_not_positive_is_refused(scale):
    s = sphere(size=(8, 8))
    with pytest.raises(dl.InputError, match="loss_scale: expected a number > 0"):
        dl.fit(s, np.zeros((8, 8, 3), np.uint8), fit=["color"], loss="huber", loss_scale=scale)
