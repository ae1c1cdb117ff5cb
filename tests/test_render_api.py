"""The public rendering API: `render`, `renderer`, `params_of`, `coverage` on small scenes.

Shapes and ranges, the row order, the parameter dict, jit / vmap / grad of the renderer,
finite (and, where they must be, nonzero) gradients for every model x interpolation x light,
and compilation once per shape.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import difflight as dl
from difflight import pipeline

W, H = 48, 32
MODELS = ("lambert", "phong", "blinn", "toon", "minnaert")
INTERPS = ("gouraud", "phong", "flat")
LIGHTS = ("directional", "point")
MATERIAL_KEYS = {"color", "ambient", "shininess", "k", "toon_levels", "toon_thresholds"}


def base_scene():
    return dl.preset("ex11_02").with_overrides(size=(W, H))


def with_light(scene, kind):
    return dataclasses.replace(scene, light=dataclasses.replace(scene.light, kind=kind))


def scene_for(model, interp, light="directional"):
    return with_light(base_scene().with_overrides(model=model, interp=interp), light)


@pytest.fixture(scope="module")
def scene():
    return base_scene()


# --- render: shape, range, background, row order -----------------------------------------------


@pytest.mark.parametrize("size", [(W, H), (20, 36)])
def test_render_shape_dtype_range(size):
    s = base_scene().with_overrides(size=size)
    img = dl.render(s)
    assert isinstance(img, np.ndarray)
    assert img.shape == (size[1], size[0], 3)
    assert img.dtype == np.float32
    assert np.all(np.isfinite(img))
    assert img.min() >= 0.0 and img.max() <= 1.0
    cov = dl.coverage(s)
    assert cov.shape == (size[1], size[0]) and cov.dtype == np.bool_
    assert 0 < cov.sum() < cov.size


@pytest.mark.parametrize(
    "model,interp,light",
    [
        ("phong", "phong", "directional"),
        ("blinn", "gouraud", "point"),
        ("toon", "flat", "directional"),
        ("minnaert", "phong", "point"),
    ],
)
def test_render_unorm8_is_the_bytes_of_render(model, interp, light, compiles):
    s = scene_for(model, interp, light)
    got = dl.render_unorm8(s)
    assert got.dtype == np.uint8 and got.shape == (H, W, 3) and got.flags.writeable
    np.testing.assert_array_equal(got, dl.to_unorm8(dl.render(s)))
    # padded for any pose (a geometry fit's renders): the same bytes, and one program for two poses
    np.testing.assert_array_equal(dl.render_unorm8(s, any_pose=True), got)
    turned = dataclasses.replace(s, rotate_deg=(35.0, -50.0, 10.0), translate=(0.3, 0.1, 0.0), scale=0.45)
    # its rasterization's depth tests compiled first: their padded counts may depend on the pose
    pipeline.rasterize_scene(turned, any_pose=True)
    n = compiles["n"]
    padded = dl.render_unorm8(turned, any_pose=True)
    assert compiles["n"] == n, f"{compiles['n'] - n} compilations for another pose"
    np.testing.assert_array_equal(padded, dl.render_unorm8(turned))


def test_render_clamps_to_unit_range():
    # a colour + ambient well over 1 would exceed 1 unclamped
    s = base_scene().with_overrides(color=(1.0, 1.0, 1.0), ambient=(0.9, 0.9, 0.9), model="phong", interp="phong")
    img = dl.render(s)
    assert img.min() >= 0.0 and img.max() <= 1.0
    assert np.any(img == 1.0)


def test_background_pixels_equal_scene_background():
    bg = (0.25, 0.5, 0.75)
    s = dataclasses.replace(base_scene(), background=bg)
    img = dl.render(s)
    cov = dl.coverage(s)
    assert (~cov).sum() > 0
    np.testing.assert_array_equal(img[~cov], np.broadcast_to(np.asarray(bg, np.float32), img[~cov].shape))
    # the covered pixels are shaded, not background (this colour cannot come out of this torus)
    is_bg = np.all(img == np.asarray(bg, np.float32), axis=-1)
    assert not np.any(is_bg & cov)


def test_top_row_first():
    bg = (0.25, 0.5, 0.75)
    s = dataclasses.replace(base_scene(), translate=(0.0, 0.8, 0.0), background=bg)
    cov = dl.coverage(s)
    top, bottom = cov[: H // 2].sum(), cov[H // 2 :].sum()
    assert top > bottom, (top, bottom)
    img = dl.render(s)
    shaded = ~np.all(img == np.asarray(bg, np.float32), axis=-1)
    np.testing.assert_array_equal(shaded, cov)
    assert shaded[: H // 2].sum() > shaded[H // 2 :].sum()
    # and down: the other way round
    s_down = dataclasses.replace(base_scene(), translate=(0.0, -0.8, 0.0))
    cov_down = dl.coverage(s_down)
    assert cov_down[H // 2 :].sum() > cov_down[: H // 2].sum()


# --- params_of ---------------------------------------------------------------------------------


def test_params_of_directional(scene):
    p = dl.params_of(scene)
    assert set(p) == MATERIAL_KEYS | {"light_direction", "light_intensity"}
    shapes = {
        "color": (3,),
        "ambient": (3,),
        "shininess": (),
        "k": (),
        "toon_levels": (4,),
        "toon_thresholds": (3,),
        "light_direction": (3,),
        "light_intensity": (),
    }
    for k, v in p.items():
        assert v.dtype == jnp.float32, k
        assert v.shape == shapes[k], k
    np.testing.assert_allclose(np.asarray(p["color"]), scene.material.color, rtol=1e-6)
    np.testing.assert_allclose(float(p["shininess"]), scene.material.shininess)
    np.testing.assert_allclose(np.asarray(p["light_direction"]), scene.light.direction, rtol=1e-6)


def test_params_of_point(scene):
    s = with_light(scene, "point")
    p = dl.params_of(s)
    assert set(p) == MATERIAL_KEYS | {"light_position", "light_intensity"}
    assert p["light_position"].shape == (3,) and p["light_position"].dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(p["light_position"]), s.light.position, rtol=1e-6)


# --- renderer: equals render, jit, vmap ----------------------------------------------------------


def test_renderer_equals_render(scene):
    f = dl.renderer(scene)
    np.testing.assert_array_equal(np.asarray(f(dl.params_of(scene))), dl.render(scene))
    np.testing.assert_array_equal(np.asarray(f({})), dl.render(scene))


def test_jit_of_renderer_same(scene):
    f = dl.renderer(scene)
    p = dl.params_of(scene)
    np.testing.assert_allclose(np.asarray(jax.jit(f)(p)), np.asarray(f(p)), atol=1e-6, rtol=0)


def test_vmap_of_renderer_gives_individual_images(scene):
    f = dl.renderer(scene)
    p0 = dl.params_of(scene)
    ps = [
        p0,
        {**p0, "shininess": jnp.float32(5.0), "color": jnp.asarray([0.9, 0.2, 0.1], jnp.float32)},
        {
            **p0,
            "light_direction": jnp.asarray([-1.0, -2.0, -1.0], jnp.float32),
            "ambient": jnp.full(3, 0.05, jnp.float32),
        },
    ]
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *ps)
    out = np.asarray(jax.vmap(f)(batch))
    assert out.shape == (3, H, W, 3)
    for i, p in enumerate(ps):
        np.testing.assert_allclose(out[i], np.asarray(f(p)), atol=1e-6, rtol=0, err_msg=f"batch element {i}")
    assert not np.allclose(out[0], out[1]) and not np.allclose(out[0], out[2])


# --- gradients for every model x interpolation x light ----------------------------------------------


@pytest.mark.parametrize("light", LIGHTS)
@pytest.mark.parametrize("interp", INTERPS)
@pytest.mark.parametrize("model", MODELS)
def test_gradients_finite_every_config(model, interp, light):
    s = scene_for(model, interp, light)
    f = dl.renderer(s)
    p = dl.params_of(s)
    g = jax.grad(lambda q: jnp.sum(f(q)))(p)
    assert set(g) == set(p)
    for k, v in g.items():
        v = np.asarray(v)
        assert v.shape == p[k].shape, k
        assert np.all(np.isfinite(v)), f"{model}/{interp}/{light}: d/d{k} = {v}"

    def nonzero(k):
        v = np.asarray(g[k])
        assert np.any(np.abs(v) > 1e-6), f"{model}/{interp}/{light}: d/d{k} = {v}, expected nonzero"

    if model == "lambert":
        nonzero("color")
        nonzero("light_direction" if light == "directional" else "light_position")
    if model in ("phong", "blinn"):
        nonzero("shininess")
    if model == "minnaert":
        nonzero("k")


# --- the image responds to the parameters and the interpolation ---------------------------------


def test_shininess_changes_phong_image():
    s = scene_for("phong", "phong")
    a = dl.render(s)
    b = dl.render(s.with_overrides(shininess=5.0))
    assert np.abs(a - b).max() > 1e-3


def test_interpolations_differ_for_phong_model():
    g = dl.render(scene_for("phong", "gouraud"))
    p = dl.render(scene_for("phong", "phong"))
    fl = dl.render(scene_for("phong", "flat"))
    assert np.abs(g - p).max() > 1e-3
    assert np.abs(fl - g).max() > 1e-3
    assert np.abs(fl - p).max() > 1e-3


# --- partial and bad parameter dicts ------------------------------------------------------------


def test_missing_keys_take_scene_values(scene):
    s = scene.with_overrides(model="phong", interp="phong")
    f = dl.renderer(s)
    img = np.asarray(f({"shininess": jnp.float32(10.0)}))
    assert img.shape == (H, W, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img, dl.render(s.with_overrides(shininess=10.0)), atol=1e-6, rtol=0)
    assert np.abs(img - np.asarray(f({}))).max() > 1e-4


@pytest.mark.parametrize("bad", [{"bogus": jnp.float32(1.0)}, {"shine": jnp.float32(10.0), "color": jnp.ones(3)}])
def test_unknown_key_raises_input_error(scene, bad):
    f = dl.renderer(scene)
    with pytest.raises(dl.InputError):
        f(bad)


# --- compiled once per shape --------------------------------------------------------------------


def test_compile_counter_sees_compiles_and_cache_loads(compiles):
    """The `compiles` counter (conftest) sees a fresh compile, and a program loaded from the run's
    persistent compilation cache once the in-memory one is dropped: the tests that count
    compiles cannot pass vacuously, whichever module compiled a program first."""
    f = jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0)
    x = np.arange(7, dtype=np.float32)
    hits = []
    hit = lambda event, **kw: hits.append(event) if event == "/jax/compilation_cache/cache_hits" else None  # noqa: E731
    jax.monitoring.register_event_listener(hit)
    before = compiles["n"]
    threshold = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # this tiny program is kept too
    try:
        f(x).block_until_ready()
        assert compiles["n"] == before + 1, "no compile event seen for a fresh jit"
        jax.clear_caches()
        f(x).block_until_ready()
        assert len(hits) == 1, "the run's persistent compilation cache (conftest) is not in use"
        assert compiles["n"] == before + 2, "a program loaded from the persistent cache was not counted once"
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", threshold)
        jax.monitoring.unregister_event_listener(hit)


def test_render_compiled_once_per_shape(compiles):
    s = base_scene().with_overrides(size=(40, 24), model="blinn", interp="phong")
    # the counter works in this jax version (so this test cannot pass vacuously)
    n0 = compiles["n"]
    jax.jit(lambda x: x * 5.0 - 2.0)(np.arange(5, dtype=np.float32)).block_until_ready()
    assert compiles["n"] > n0
    dl.render(s)
    n1 = compiles["n"]
    img = dl.render(s)
    assert compiles["n"] == n1, f"a second render compiled {compiles['n'] - n1} more XLA programs"
    assert img.shape == (24, 40, 3)
    dl.render_unorm8(s)
    n2 = compiles["n"]
    dl.render_unorm8(s)
    assert compiles["n"] == n2, f"a second 8-bit render compiled {compiles['n'] - n2} more XLA programs"


def test_new_material_values_same_shape_no_recompile(compiles):
    s = base_scene().with_overrides(size=(40, 24), model="blinn", interp="phong")
    dl.render(s)
    n1 = compiles["n"]
    dl.render(s.with_overrides(color=(0.5, 0.5, 0.1), shininess=7.0))
    assert compiles["n"] == n1, f"new material values at the same shape compiled {compiles['n'] - n1} programs"


def test_nothing_visible_is_a_warning_not_a_crash(tmp_path, capsys):
    """A camera looking away from the mesh: a one-line warning, the background image, exit 0."""
    import dataclasses as dc

    from difflight.cli import main

    scene = dl.preset("ex11_02").with_overrides(size=(24, 16), background=(0.2, 0.3, 0.4))
    away = dc.replace(scene, camera=dc.replace(scene.camera, target=(0.0, 0.0, 10.0)))
    with pytest.warns(UserWarning, match="nothing visible") as record:
        img = dl.render(away)
    with pytest.warns(UserWarning, match="nothing visible") as record8:
        img8 = dl.render_unorm8(away)
    assert [w.filename for w in [*record, *record8]] == [__file__, __file__]  # the caller's line, not difflight's
    np.testing.assert_allclose(img, np.broadcast_to(np.float32([0.2, 0.3, 0.4]), img.shape))
    np.testing.assert_array_equal(img8, dl.to_unorm8(img))
    f = tmp_path / "s.toml"
    f.write_text(
        'size = [24, 16]\n[mesh]\nbuiltin = "torus"\n[camera]\neye = [0.0, 0.0, 3.0]\ntarget = [0.0, 0.0, 10.0]\n'
    )
    out = tmp_path / "o.png"
    assert main(["render", str(f), "-o", str(out)]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("difflight: warning:") and "nothing visible" in err[0]
    assert out.exists()
