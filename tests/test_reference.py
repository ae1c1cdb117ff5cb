"""The GL reference's prepared draw: the bytes of `reference.render` and of difflight, however often
it draws, with the material and light changed between draws, and its GL objects released."""

import dataclasses

import numpy as np
import pytest

import difflight as dl
from difflight.mesh import builtin
from difflight.scene import Camera, Light, Material, Scene

# (mesh, model, interp, light): every model, interpolation and light kind somewhere.
CASES = [
    ("torus", "phong", "phong", "directional"),
    ("teapot", "toon", "flat", "point"),
    ("sphere", "minnaert", "gouraud", "point"),
    ("torus", "blinn", "gouraud", "directional"),
    ("sphere", "lambert", "flat", "directional"),
]


def scene_of(mesh, model, interp, light, size=(64, 48)):
    return Scene(
        mesh=builtin(mesh),
        size=size,
        rotate_deg=(25.0, -35.0, 0.0),
        camera=Camera(eye=(0.0, 0.0, 3.5)),
        light=Light(kind=light),
        material=Material(model=model, interp=interp, color=(0.8, 0.45, 0.25)),
    )


def changed(scene):
    """The scene with every material and light parameter moved (the same mesh, view and programs)."""
    s = scene.with_overrides(
        color=(0.3, 0.6, 0.4),
        ambient=(0.05, 0.1, 0.02),
        shininess=45.0,
        k=0.4,
        toon_thresholds=(0.9, 0.6, 0.3),
        toon_levels=(0.9, 0.6, 0.3, 0.1),
    )
    return dataclasses.replace(
        s, light=dataclasses.replace(s.light, direction=(-1.0, -2.0, -0.5), position=(-1.5, 2.5, 3.0))
    )


@pytest.mark.parametrize("case", CASES, ids="/".join)
def test_prepared_draw_gives_the_bytes_of_render_and_of_difflight(gl, case):
    scene = scene_of(*case)
    want = gl.render(scene)
    assert want.any(), "the scene draws something"
    np.testing.assert_array_equal(dl.render_unorm8(scene), want)
    with gl.prepare(scene) as draw:
        first = draw()
        assert first.dtype == np.uint8 and first.shape == (48, 64, 3)
        np.testing.assert_array_equal(first, want)
        for _ in range(2):  # a draw leaves nothing behind for the next
            np.testing.assert_array_equal(draw(), want)
        np.testing.assert_array_equal(draw.rgba(), gl.render_rgba(scene))


@pytest.mark.parametrize("case", CASES, ids="/".join)
def test_changed_uniforms_between_draws_give_the_changed_scene(gl, case):
    scene = scene_of(*case)
    other = changed(scene)
    want, want_other = gl.render(scene), gl.render(other)
    assert (want != want_other).any(), "the change shows"
    np.testing.assert_array_equal(dl.render_unorm8(other), want_other)
    with gl.prepare(scene) as draw:
        np.testing.assert_array_equal(draw(dl.params_of(other)), want_other)
        np.testing.assert_array_equal(gl.render(scene, dl.params_of(other)), want_other)
        np.testing.assert_array_equal(draw(), want)  # the override was for that draw only


def test_draws_of_one_program_keep_their_own_uniforms(gl):
    """Prepared draws of the same model, interpolation and light share one program: each sets its
    own uniforms on every call."""
    a = scene_of("torus", "phong", "phong", "directional")
    b = changed(a)
    want_a, want_b = gl.render(a), gl.render(b)
    with gl.prepare(a) as da, gl.prepare(b) as db:
        for _ in range(2):
            np.testing.assert_array_equal(da(), want_a)
            np.testing.assert_array_equal(db(), want_b)


def test_prepared_float32_draw(gl):
    scene = scene_of("sphere", "phong", "phong", "point")
    want = gl.render_rgba(scene, float32=True)
    assert want.dtype == np.float32 and want.shape == (48, 64, 4)
    with gl.prepare(scene, float32=True) as draw:
        np.testing.assert_array_equal(draw.rgba(), want)
        np.testing.assert_array_equal(draw(), want[..., :3])
    np.testing.assert_array_equal(dl.to_unorm8(want), gl.render_rgba(scene))


def test_release(gl, monkeypatch):
    scene = scene_of("torus", "lambert", "gouraud", "directional")
    with gl.prepare(scene) as draw:
        assert not draw.released
    assert draw.released
    draw.release()  # again: nothing happens
    with pytest.raises(RuntimeError, match="released"):
        draw()

    made = []
    prepare = gl.prepare
    monkeypatch.setattr(gl, "prepare", lambda *a, **k: made.append(prepare(*a, **k)) or made[-1])
    gl.render(scene)
    gl.render_rgba(scene, float32=True)
    assert len(made) == 2 and all(d.released for d in made), "render releases what it made"
