"""Geometry in the fit: the differentiable transforms, the continuous image and its Jacobian,
and pose, camera and silhouette fits whose images stay the GL-exact render."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import difflight as dl
from difflight import camera as cam
from difflight import continuous as C
from difflight import geometry as geo
from difflight import geometry_fit as GF
from difflight.errors import InputError


def rot(deg_axis, angle_deg):
    a = np.asarray(deg_axis, np.float64)
    return GF._rotation(np.radians(angle_deg) * a / np.linalg.norm(a), np.eye(3))


# --- transforms ------------------------------------------------------------------------------


def test_euler_angles_round_trip_in_the_scene_files_convention():
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.uniform([-179, -89, -179], [179, 89, 179])
        np.testing.assert_allclose(geo.euler_deg(geo.euler_matrix(a)), a, atol=1e-9)
        # M = T Rz Ry Rx S, as difflight.camera.model_matrix
        np.testing.assert_allclose(geo.euler_matrix(a), cam.model_matrix(rotate_deg=a)[:3, :3], atol=1e-12)


def test_rotation_vector_is_rodrigues_with_finite_gradients_at_zero():
    w = np.array([0.3, -0.2, 0.5])
    r = np.asarray(geo.rotation_exp(jnp.asarray(w)))
    np.testing.assert_allclose(r, GF._rotation(w, np.eye(3)), atol=1e-6)
    assert geo.rotation_angle_deg(np.eye(3), r) == pytest.approx(np.degrees(np.linalg.norm(w)), abs=1e-4)
    g = jax.jacfwd(geo.rotation_exp)(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g)))
    # d/dw exp([w]) at 0 is the cross-product matrix of w's unit vectors
    np.testing.assert_allclose(np.asarray(g)[..., 2], [[0, -1, 0], [1, 0, 0], [0, 0, 0]], atol=1e-6)


def test_matrices_in_jax_are_the_camera_modules():
    eye, target, up = np.array([1.0, 2.0, 4.0]), np.array([0.1, -0.2, 0.3]), np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(
        geo.look_at(*(jnp.asarray(a) for a in (eye, target, up))), cam.look_at(eye, target, up), atol=1e-6
    )
    np.testing.assert_allclose(
        geo.perspective(jnp.float32(0.7), 1.5, 0.1, 100.0), cam.perspective(0.7, 1.5, 0.1, 100.0), rtol=1e-6
    )
    m = geo.model_matrix(jnp.asarray([1.0, 2, 3]), jnp.asarray(geo.euler_matrix((10, 20, 30))), jnp.float32(2.0))
    np.testing.assert_allclose(m, cam.model_matrix((1, 2, 3), (10, 20, 30), 2.0), atol=1e-6)


def test_adjacency_pairs_every_edge_of_a_closed_mesh():
    m = dl.builtin("torus")
    adj, wf = C.adjacency(m.vertices, m.faces)
    assert (adj >= 0).all()
    f = np.asarray(m.faces)
    for t in (0, 17, 500):
        for k in range(3):
            n = adj[t, k]
            edge = {f[t, (k + 1) % 3], f[t, (k + 2) % 3]}
            assert edge <= set(f[n]) and n != t


# --- the continuous image ----------------------------------------------------------------------


def _problem(scene, names, target=None, silhouette=None):
    """The GeometryProblem `fit_geometry` solves, with no blur."""
    return GF.setup(
        scene, dl.render(scene) if target is None else target, names, dl.fitting.solver_of("lm"), silhouette=silhouette
    ).problem


def _theta(problem, names):
    st = problem.start
    values = {
        "translate": st["translate"],
        "rotate": jnp.zeros(3, jnp.float32),
        "scale": st["scale"],
        "camera_eye": st["eye"],
        "camera_target": st["target"],
        "fovy": st["fovy"],
        "vertices": jnp.zeros_like(problem.vertices),
    }
    out = {n: values[n] for n in names if n in values}
    out.update({n: problem.base[n] for n in names if n not in values})
    return out


CONFIGS = [
    ("lambert", "phong", "directional"),
    ("phong", "phong", "directional"),
    ("blinn", "gouraud", "directional"),
    ("minnaert", "flat", "directional"),
    ("toon", "phong", "directional"),
    ("phong", "gouraud", "point"),
    ("blinn", "flat", "point"),
    ("phong", "phong", "point"),
]


def _scene(model, interp, light, mesh="torus", size=(40, 40)):
    return dl.Scene(
        mesh=dl.builtin(mesh),
        size=size,
        rotate_deg=(60.0, 20.0, 0.0),  # the torus' inner rim in front of its far side: an occlusion edge
        translate=(0.1, 0.0, 0.0),
        light=dl.Light(kind=light),
        material=dl.Material(model=model, interp=interp),
    )


@pytest.mark.parametrize("config", CONFIGS, ids=["-".join(c) for c in CONFIGS])
def test_continuous_image_is_the_render_where_no_edge_is_near(config):
    scene = _scene(*config)
    p = _problem(scene, ["translate"])
    rgb, alpha = jax.jit(GF.images)(p, _theta(p, ["translate"]))
    exact = dl.render(scene)
    cov = dl.coverage(scene)
    inner = cov & (np.asarray(alpha) == 1.0)
    # away from visibility edges only the continuous barycentrics differ from the driver's planes
    far = inner.copy()
    for axis in (0, 1):
        for shift in (1, -1):
            far &= np.roll(inner, shift, axis)
    assert far.sum() > 100
    err = np.abs(np.asarray(rgb) - exact).max(-1)[far]
    assert np.quantile(err, 0.99) < 2e-3, config
    # the silhouette: alpha is the coverage except along the outline, within one pixel of it
    assert np.mean(np.abs(np.asarray(alpha) - cov)) < 0.1


def _directional_check(problem, names, h, seed=0):
    """`geometry_fit.jacobian_check` along a random direction of the natural values."""
    theta = _theta(problem, names)
    rng = np.random.default_rng(seed)
    d = {n: jnp.asarray(rng.normal(size=np.shape(v)) * _unit(n), jnp.float32) for n, v in theta.items()}
    return GF.jacobian_check(problem, theta, d, h)


def _unit(name):
    # a step of h = 1 moves the image by about a pixel at 40x40 for each kind of parameter
    return {"translate": 0.08, "rotate": 0.05, "camera_eye": 0.08, "camera_target": 0.08, "fovy": 0.02}.get(name, 0.05)


@pytest.mark.parametrize("config", CONFIGS, ids=["-".join(c) for c in CONFIGS])
def test_jacobian_follows_finite_differences_of_the_residual(config):
    """Pose and camera at once, a step of about a pixel: the visibility edge term is what makes
    the residual's change follow its Jacobian. Measured by experiments.pose_jacobian
    (docs/geometry.md): a relative mismatch of 0.61-0.75 with it and 0.83-1.43 without it where
    the shading is smooth (Phong, Gouraud); flat and toon shading are discontinuous inside the
    silhouette too, which the edge term does not cover."""
    scene = _scene(*config)
    names = ["translate", "rotate", "camera_eye", "fovy"]
    p = _problem(scene, names)
    rel_with, norm = _directional_check(p, names, 1.0)
    rel_without, _ = _directional_check(dataclasses.replace(p, edges=False), names, 1.0)
    assert norm > 0
    assert rel_with < rel_without, (rel_with, rel_without)
    if config[1] != "flat" and config[0] != "toon":
        assert rel_with < 0.8 and rel_with < 0.8 * rel_without, (rel_with, rel_without)


def test_the_walk_follows_finite_differences_better_than_the_nvdiffrast_baseline():
    """The visibility term's walk over the mesh against the baseline of nvdiffrast's antialias
    (the edge one of the pixel's own triangle's): the residual's change follows the Jacobian
    more closely with the walk; an unknown term is refused."""
    scene = _scene("phong", "phong", "directional")
    names = ["translate", "rotate", "camera_eye", "fovy"]
    p = _problem(scene, names)
    rel_walk, _ = _directional_check(p, names, 1.0)
    rel_nv, _ = _directional_check(GF.at_level(p, p.blur, "nvdiffrast"), names, 1.0)
    assert rel_walk < rel_nv, (rel_walk, rel_nv)
    with pytest.raises(InputError, match="antialias: expected one of walk, nvdiffrast, got 'soft'"):
        GF.setup(scene, dl.render(scene), names, dl.fitting.solver_of("lm"), antialias="soft")


def test_vertex_jacobian_agrees_with_finite_differences():
    scene = _scene("phong", "phong", "directional", size=(32, 32))
    p = _problem(scene, ["vertices"])
    rel, norm = _directional_check(p, ["vertices"], 1.0)
    assert norm > 0 and rel < 0.8, rel


def test_exact_refinements_differences_are_the_derivative_one_sided_at_the_domain_edge():
    """`refine_exact`'s last fallback Jacobian: central differences of the residual, one-sided
    where a side leaves the domain (a scale at 0), zero where both do."""

    def residual(nat):
        s, t = float(nat["scale"]), np.asarray(nat["translate"], np.float64)
        return None if s <= 0 else np.array([s * s, np.sin(t[0]) + t[1] * t[2], math.log(s)])

    nat = {"scale": jnp.float32(0.5), "translate": jnp.asarray([0.3, -0.2, 0.4], jnp.float32)}
    jac = GF.differences(residual, nat, ["translate", "scale"], 1e-3)
    assert jac["translate"].shape == (3, 3) and jac["scale"].shape == (3, 1)
    np.testing.assert_allclose(jac["translate"][1], [math.cos(0.3), 0.4, -0.2], atol=1e-4)  # float32 steps
    np.testing.assert_allclose(jac["scale"][:, 0], [1.0, 0.0, 2.0], rtol=1e-3)
    edge = GF.differences(residual, {**nat, "scale": jnp.float32(5e-4)}, ["scale"], 1e-3)["scale"][:, 0]
    assert np.isfinite(edge).all() and edge[0] == pytest.approx(2 * 5e-4 + 1e-3, rel=1e-2)  # forward only
    only_here = GF.differences(lambda n: None if float(n["scale"]) != 0.5 else np.ones(2), nat, ["scale"], 1e-3)
    assert only_here["scale"].shape == (2, 1) and not only_here["scale"].any()


def test_gradients_finite_for_degenerate_edge_on_and_near_plane_triangles():
    # a degenerate triangle (repeated vertex), one edge-on to the camera, one crossing the near plane
    v = np.array(
        [
            [-0.5, -0.5, 0.0],
            [0.5, -0.5, 0.0],
            [0.0, 0.5, 0.0],  # an ordinary triangle
            [0.2, 0.2, 0.1],
            [0.2, 0.2, 0.1],
            [0.4, 0.3, 0.1],  # degenerate
            [-0.3, 0.0, 0.5],
            [-0.3, 0.0, -0.5],
            [-0.3, 0.4, 0.0],  # edge-on (in the plane x = -0.3 ...)
            [0.0, -0.3, 0.5],
            [0.3, -0.3, 3.95],
            [0.1, 0.1, 3.9],  # a corner at / behind the near plane
        ],
        np.float32,
    )
    f = np.arange(12, dtype=np.int32).reshape(4, 3)
    mesh = dl.make_mesh(v, f)
    scene = dl.Scene(mesh=mesh, size=(24, 24), camera=dl.Camera(eye=(0.0, 0.0, 4.0), near=0.1))
    names = ["translate", "rotate", "camera_eye", "fovy", "vertices"]
    p = _problem(scene, names)
    jac = jax.jit(jax.jacfwd(lambda t: GF.residuals(p, t)))(_theta(p, names))
    for n in names:
        assert np.all(np.isfinite(np.asarray(jac[n]))), n


# --- fits ------------------------------------------------------------------------------------


def _offset_scene(truth, angle_deg, shift, seed=0):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    r = GF._rotation(np.radians(angle_deg) * axis / np.linalg.norm(axis), geo.euler_matrix(truth.rotate_deg))
    d = rng.normal(size=3)
    d *= shift / np.linalg.norm(d)
    return dataclasses.replace(truth, rotate_deg=tuple(geo.euler_deg(r)), translate=tuple(np.add(truth.translate, d)))


def _errors(res, truth, size):
    rot_err = geo.rotation_angle_deg(geo.euler_matrix(res.params["rotate_deg"]), geo.euler_matrix(truth.rotate_deg))
    tr_err = np.linalg.norm(np.asarray(res.params["translate"]) - truth.translate) / size
    return rot_err, tr_err


@pytest.fixture(scope="module")
def teapot_fit():
    truth = dl.Scene(
        mesh=dl.builtin("teapot"), size=(64, 64), rotate_deg=(20.0, 30.0, 0.0), translate=(0.1, -0.05, 0.0)
    )
    target = dl.to_unorm8(dl.render(truth))
    start = _offset_scene(truth, 25.0, 0.05 * _size(truth))
    res = dl.fit(start, target, fit=["translate", "rotate"])
    return truth, target, start, res


def _size(scene):
    v = np.asarray(scene.mesh.vertices, np.float64) * scene.scale
    return float(np.linalg.norm(v.max(0) - v.min(0)))


def test_pose_fit_from_25_degrees_and_5_percent(teapot_fit):
    truth, _, start, res = teapot_fit
    rot0, tr0 = _errors(
        dataclasses.replace(res, params={"rotate_deg": start.rotate_deg, "translate": start.translate}),
        truth,
        _size(truth),
    )
    rot, tr = _errors(res, truth, _size(truth))
    assert rot0 > 24.9 and tr0 > 0.049
    assert rot < 1.0 and tr < 0.01, (rot, tr)


def test_joint_pose_and_material_within_the_material_tolerances():
    """Pose, colour and shininess at once, from 25 degrees, 5 % and a grey start, at issue 20's
    128x128: the pose to a tenth of a degree and 0.1 % of the object's size, the material within
    issue 4's tolerances (2/255 in colour, 2 % in shininess)."""
    truth = dl.Scene(
        mesh=dl.builtin("teapot"),
        size=(128, 128),
        rotate_deg=(20.0, 30.0, 0.0),
        translate=(0.1, -0.05, 0.0),
        material=dl.Material(color=(0.7, 0.4, 0.3), shininess=40.0),
    )
    target = dl.to_unorm8(dl.render(truth))
    start = _offset_scene(truth, 25.0, 0.05 * _size(truth))
    start = dataclasses.replace(
        start, material=dataclasses.replace(start.material, color=(0.5, 0.5, 0.5), shininess=20.0)
    )
    res = dl.fit(start, target, fit=["translate", "rotate", "color", "shininess"])
    rot, tr = _errors(res, truth, _size(truth))
    assert rot < 0.1 and tr < 0.001, (rot, tr)  # measured 0.048 degrees and 0.016 %
    assert np.abs(res.params["color"] - truth.material.color).max() * 255 < 2.0
    assert abs(float(res.params["shininess"]) / 40.0 - 1.0) < 0.02
    np.testing.assert_array_equal(res.image, dl.render(res.scene))
    assert res.loss == pytest.approx(float(np.mean((res.image - target / 255.0) ** 2)), rel=1e-4)


def test_fitted_image_is_the_gl_exact_render_of_the_fitted_scene(teapot_fit, gl):
    _, _, _, res = teapot_fit
    np.testing.assert_array_equal(res.image, dl.render(res.scene))
    np.testing.assert_array_equal(dl.to_unorm8(res.image), gl.render(res.scene))


def test_second_pose_fit_compiles_nothing(teapot_fit, compiles):
    truth, target, _, _ = teapot_fit
    n = compiles["n"]
    dl.fit(_offset_scene(truth, 10.0, 0.02, seed=3), target, fit=["translate", "rotate"])
    assert compiles["n"] == n, f"{compiles['n'] - n} compilations in a second fit of the same shapes"


def test_pose_from_a_silhouette_alone():
    truth = dl.Scene(mesh=dl.builtin("teapot"), size=(48, 48), rotate_deg=(20.0, 30.0, 0.0))
    sil = dl.render_rgba(truth)[..., 3]
    start = dataclasses.replace(truth, translate=(0.15, -0.1, 0.0))
    res = dl.fit(start, None, fit=["translate"], silhouette=sil)
    err = np.abs(res.params["translate"]) / _size(truth)
    # across the image to 0.5 %; in depth, which only the outline's size tells, to 2 %
    assert err[:2].max() < 0.005 and err[2] < 0.02, err
    with pytest.raises(InputError, match="silhouette: expected a mask that covers some pixel"):
        dl.fit(start, None, fit=["translate"], silhouette=np.zeros((48, 48)))
    with pytest.raises(InputError, match="target: expected a colour target or a silhouette"):
        dl.fit(start, None, fit=["translate"])


def test_camera_eye_and_fovy_from_a_ten_percent_offset():
    truth = dl.Scene(mesh=dl.builtin("teapot"), size=(64, 64), rotate_deg=(20.0, 30.0, 0.0))
    target = dl.to_unorm8(dl.render(truth))
    c = truth.camera
    start = dataclasses.replace(truth, camera=dataclasses.replace(c, eye=(0.3, 0.2, 4.2), fovy_deg=c.fovy_deg * 1.1))
    res = dl.fit(start, target, fit=["camera_eye", "fovy"])
    err = lambda eye, fovy: (  # noqa: E731
        np.linalg.norm(np.asarray(eye) - c.eye) / np.linalg.norm(c.eye),
        abs(float(fovy) - c.fovy_deg) / c.fovy_deg,
    )
    start_eye, start_fovy = err(start.camera.eye, start.camera.fovy_deg)
    eye_err, fovy_err = err(res.params["camera_eye"], res.params["fovy_deg"])
    # measured 0.12 % and 0.07 % from 10 % (docs/geometry.md); a dolly and a zoom nearly undo
    # each other, which is what keeps it from issue 20's 0.1 % at 128x128
    assert start_eye > 0.09 and start_fovy > 0.09
    assert eye_err < 0.005 and fovy_err < 0.005, (eye_err, fovy_err)


def test_an_undetermined_rotation_has_infinite_standard_errors():
    """A rotation the image does not determine (a perfect sphere's: its rotation moves no pixel)
    has infinite standard errors, not a small number that looks fitted; the translation, which
    the image determines, keeps finite ones."""
    truth = dl.Scene(mesh=dl.builtin("sphere", stacks=8, slices=16), size=(32, 32))
    names = ["translate", "rotate"]
    p = _problem(truth, names)
    theta = {n: np.asarray(v) for n, v in _theta(p, names).items()}
    r, jac = GF._jacobian(p, {n: jnp.asarray(v) for n, v in theta.items()})
    jac = {n: np.asarray(v) for n, v in jac.items()}  # the tessellated sphere's, with a perfect one's rotation
    jac["rotate"] = np.zeros_like(jac["rotate"])
    se = GF._standard_errors(names, theta, jac, 1.0, r.shape[0], np.eye(3))
    assert np.all(np.isinf(se["rotate_deg"]))
    assert np.all(np.isfinite(se["translate"]))


def test_pose_names_and_bad_input():
    scene = dl.Scene(mesh=dl.builtin("torus"), size=(16, 16))
    assert GF.expand(["pose", "color"]) == ("translate", "rotate", "scale", "color")
    assert GF.moves_geometry(["pose"]) and not GF.moves_geometry(["color"])
    target = dl.render(scene)
    with pytest.raises(InputError, match="fit: expected parameters among"):
        dl.fit(scene, target, fit=["translate", "colour"])
    with pytest.raises(InputError, match="solver: a fit that moves geometry expects a least-squares solver"):
        dl.fit(scene, target, fit=["translate"], solver="bfgs")
    with pytest.raises(InputError, match="starts: a fit that moves geometry runs one start"):
        dl.fit(scene, target, fit=["translate"], starts=3)
    with pytest.raises(InputError, match="vertices of a mesh of"):
        GF.check_vertices_memory(dataclasses.replace(scene, size=(4096, 4096)), 4096 * 4096 * 4)
    with pytest.raises(InputError, match="fovy_deg"):
        dataclasses.replace(scene, camera=dl.Camera(fovy_deg=180.0))
