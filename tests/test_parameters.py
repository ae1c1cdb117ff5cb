"""The table of parameters: every list of names derives from it, and it says truly which models
and lights read each parameter and where a scene keeps it."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import difflight as dl
from difflight import landscape, parameters, pipeline
from difflight.parameters import PARAMETERS
from difflight.reflect import LIGHT_KINDS, MODELS, REFLECTION

# a value of each parameter other than the scene's below, that moves some pixel of a sphere
OTHER = {
    "color": (0.2, 0.7, 0.5),
    "ambient": (0.3, 0.2, 0.1),
    "shininess": 5.0,
    "k": 0.2,
    "toon_levels": (0.8, 0.5, 0.3, 0.1),
    "toon_thresholds": (0.9, 0.45, 0.15),
    "light_direction": (-1.0, -1.0, -2.0),
    "light_position": (-1.0, 2.0, 3.0),
    "specular": (0.9, 0.95, 1.0),
    "light_intensity": 0.6,
}


def test_the_lists_of_names_are_the_tables():
    names = tuple(p.name for p in PARAMETERS)
    assert len(set(names)) == len(names)
    assert set(OTHER) == set(names)  # a new row needs a value here, so that the test below reads it
    assert parameters.PARAM_NAMES == pipeline.PARAM_NAMES == dl.ops.PARAM_NAMES == names
    fittable = tuple(p.name for p in PARAMETERS if p.fittable)
    assert parameters.FITTABLE == dl.FITTABLE == fittable
    assert parameters.BOUNDS == {p.name: p.bound for p in PARAMETERS if p.fittable}
    assert set(landscape.SCALARS) == {p.name for p in PARAMETERS if p.shape == ()}
    assert set(landscape.VECTORS) == {p.name for p in PARAMETERS if p.shape != ()}
    for p in PARAMETERS:
        assert p.bound in parameters.BOUND_KINDS, p
        assert p.models and set(p.models) <= set(MODELS) and set(MODELS) <= set(REFLECTION), p
        assert p.lights and set(p.lights) <= set(LIGHT_KINDS), p
        assert p.section in ("material", "light"), p
    for model in MODELS:
        for light in LIGHT_KINDS:
            scene = dl.Scene(
                mesh=dl.builtin("sphere", stacks=4, slices=4),
                light=dl.Light(kind=light),
                material=dl.Material(model=model),
            )
            read = {p.name for p in PARAMETERS if model in p.models and light in p.lights}
            assert set(parameters.read_by(model, light)) == read
            assert parameters.used_parameters(scene) == {n for n in read if parameters.BY_NAME[n].fittable}


@pytest.mark.parametrize("light", LIGHT_KINDS)
def test_params_of_reads_each_parameter_from_its_scene_field(light):
    scene = dl.Scene(
        mesh=dl.builtin("sphere", stacks=4, slices=4), light=dl.Light(kind=light), material=dl.Material(model="phong")
    )
    got = dl.params_of(scene)
    # a tied parameter the scene leaves None is left out: the shading follows the one it is tied to
    assert set(got) == {p.name for p in PARAMETERS if light in p.lights and not p.tied}
    for p in PARAMETERS:
        if light not in p.lights:
            continue
        if p.tied:
            np.testing.assert_array_equal(p.value(scene), got[p.tied], err_msg=p.name)
        else:
            assert got[p.name].shape == p.shape and got[p.name].dtype == np.float32, p
        section = getattr(scene, p.section)
        moved = dataclasses.replace(scene, **{p.section: dataclasses.replace(section, **{p.field: OTHER[p.name]})})
        np.testing.assert_array_equal(
            dl.params_of(moved)[p.name], np.asarray(OTHER[p.name], np.float32), err_msg=p.name
        )
        assert parameters.with_defaults(moved, [p.name]).light == dl.Light(kind=light)
        assert parameters.with_defaults(moved, [p.name]).material == dl.Material(model="phong")


def test_each_parameter_is_read_by_the_models_and_lights_that_claim_it_and_no_other():
    """Perturbing one parameter changes the render under exactly the models and light kinds its
    row names (the render's shading, every model in one compiled program)."""
    results = {}
    for light in LIGHT_KINDS:
        scene = dl.Scene(
            mesh=dl.builtin("sphere"),
            size=(32, 32),
            camera=dl.Camera(eye=(0.0, 0.0, 3.0)),
            light=dl.Light(kind=light),
            material=dl.Material(model="phong", interp="phong"),
        )
        fixed = pipeline.fixed_of(scene)
        base = {p.name: p.value(scene) for p in PARAMETERS}  # the other light's too: it must go unread
        rows = [base] + [{**base, p.name: np.asarray(OTHER[p.name], np.float32)} for p in PARAMETERS]
        batch = jax.tree.map(lambda *xs: jnp.stack(xs), *rows)
        configs = [dataclasses.replace(scene, material=dl.Material(model=m, interp="phong")).shading for m in MODELS]
        images = jax.jit(lambda b: [jax.vmap(lambda q, c=c: pipeline.shade(c, fixed, q))(b) for c in configs])(batch)
        for model, img in zip(MODELS, images):
            img = np.asarray(img)
            for k, p in enumerate(PARAMETERS, start=1):
                results[(p.name, model, light)] = not np.array_equal(img[k], img[0])
    for p in PARAMETERS:
        for model in MODELS:
            for light in LIGHT_KINDS:
                claimed = model in p.models and light in p.lights
                assert results[(p.name, model, light)] == claimed, (p.name, model, light, claimed)


@pytest.mark.parametrize("name", parameters.FITTABLE)
def test_the_bound_maps_invert_each_other_within_the_bound(name):
    p = parameters.BY_NAME[name]
    rng = np.random.default_rng(1)
    for _ in range(5):
        if p.bound == "unit":
            x = rng.uniform(0.01, 0.99, p.shape)
        elif p.bound == "positive":
            x = np.exp(rng.uniform(-3, 5, p.shape))
        elif p.bound == "direction":
            x = rng.normal(size=p.shape)
            x /= np.linalg.norm(x)
        else:
            x = rng.normal(scale=3.0, size=p.shape)
        x = jnp.asarray(x, jnp.float32)
        y = parameters.from_unconstrained(name, parameters.to_unconstrained(name, x))
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=2e-5, atol=2e-6, err_msg=name)
        u = jnp.asarray(rng.normal(scale=4.0, size=p.shape), jnp.float32)
        v = np.asarray(parameters.from_unconstrained(name, u))
        if p.bound == "unit":
            assert np.all((v >= 0) & (v <= 1))
        elif p.bound == "positive":
            assert np.all(v > 0)
        elif p.bound == "direction":
            assert np.linalg.norm(v) == pytest.approx(1.0, rel=1e-5)


def test_a_parameter_that_is_not_fittable_is_refused():
    scene = dl.Scene(mesh=dl.builtin("sphere", stacks=4, slices=4), material=dl.Material(model="toon"))
    assert "toon_thresholds" in parameters.read_by("toon", "directional")
    with pytest.raises(dl.InputError, match="expected parameters among"):
        parameters.check_fit_names(scene, ["toon_thresholds"])
    assert parameters.check_fit_names(scene, ["color", "toon_levels", "color"]) == ("color", "toon_levels")
