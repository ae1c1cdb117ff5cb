"""The five reflection models against a direct NumPy (float64) transcription of the lecture's GLSL,
and finite gradients at the edge cases of docs/conventions.md ("Reflection models", "Gradients").

The reference below is written from the GLSL, independently of difflight's helpers.
L is the direction in which the light travels, so the Lambert term is d = max(dot(N, -L), 0).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from difflight import reflect as R
from difflight.parameters import PARAMETERS

MODEL_NAMES = ("lambert", "phong", "blinn", "toon", "minnaert")
N_VEC = 4000
ATOL = 2e-5

# --- the reference: GLSL written out in NumPy float64 ----------------------------------------


def g_dot(a, b):
    return np.sum(a * b, axis=-1)


def g_normalize(v):
    return v / np.sqrt(g_dot(v, v))[..., None]


def g_reflect(i, n):
    # GLSL reflect(I, N) = I - 2 dot(N, I) N
    return i - 2.0 * g_dot(n, i)[..., None] * n


def g_pow(x, y):
    # GLSL pow(x, y) = exp2(y log2(x)); x = 0 with y > 0 gives 0.
    x = np.asarray(x, np.float64)
    pos = np.where(x > 0, x, 1.0)
    return np.where(x > 0, pos**y, 0.0)


def g_max(a, b):
    return np.maximum(a, b)


def light(p):
    # uLightIntensity, which scales the diffuse and specular terms (1 in the lecture)
    return p.get("light_intensity", 1.0)


def spec_color(p):
    # uSpecular: the material colour unless set
    return p.get("specular", p["color"])


def ref_lambert(N, L, V, p):
    d = g_max(g_dot(N, -L), 0.0)
    return p["ambient"] + p["color"] * light(p) * d[..., None]


def ref_phong(N, L, V, p):
    d = g_max(g_dot(N, -L), 0.0)
    spec = g_pow(g_max(g_dot(g_reflect(L, N), V), 0.0), p["shininess"])
    return p["ambient"] + light(p) * (p["color"] * d[..., None] + spec_color(p) * spec[..., None])


def ref_blinn(N, L, V, p):
    d = g_max(g_dot(N, -L), 0.0)
    h = g_normalize(-L + V)
    spec = g_pow(g_max(g_dot(h, N), 0.0), p["shininess"])
    return p["ambient"] + light(p) * (p["color"] * d[..., None] + spec_color(p) * spec[..., None])


def ref_toon(N, L, V, p):
    d = g_max(g_dot(N, -L), 0.0)
    t, lv = p["toon_thresholds"], p["toon_levels"]
    out = np.empty(d.shape + (3,))
    for i, di in enumerate(d):
        # if (d > t0) c = l0 * C; else if (d > t1) c = l1 * C; else if (d > t2) c = l2 * C; else c = l3 * C;
        if di > t[0]:
            level = lv[0]
        elif di > t[1]:
            level = lv[1]
        elif di > t[2]:
            level = lv[2]
        else:
            level = lv[3]
        out[i] = p["ambient"] + p["color"] * level * light(p)
    return out


def ref_minnaert(N, L, V, p):
    k = p["k"]
    a = g_pow(g_max(g_dot(N, -L), 0.0), 1.0 + k)
    b = g_pow(g_max(1.0 - g_dot(N, V), 0.0), 1.0 - k)
    return p["ambient"] + p["color"] * light(p) * (a * b)[..., None]


REF = {"lambert": ref_lambert, "phong": ref_phong, "blinn": ref_blinn, "toon": ref_toon, "minnaert": ref_minnaert}
IMPL = {"lambert": R.lambert, "phong": R.phong, "blinn": R.blinn, "toon": R.toon, "minnaert": R.minnaert}

# --- inputs ----------------------------------------------------------------------------------


def unit_vectors(rng, n):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return v.astype(np.float32)


def random_params(rng):
    th = np.sort(rng.uniform(0.0, 1.0, 3))[::-1]
    return {
        "color": rng.uniform(0.0, 1.0, 3),
        "ambient": rng.uniform(0.0, 1.0, 3),
        "shininess": rng.uniform(1.0, 200.0),
        "k": rng.uniform(0.0, 1.0),
        "toon_levels": rng.uniform(0.0, 1.0, 4),
        "toon_thresholds": th,
        "specular": rng.uniform(0.0, 1.0, 3),
        "light_intensity": rng.uniform(0.3, 1.7),
    }


LECTURE = {
    "color": np.array([0.8, 0.3, 0.2]),
    "ambient": np.array([0.1, 0.1, 0.1]),
    "shininess": 30.0,
    "k": 0.7,
    "toon_levels": np.array([1.0, 0.7, 0.2, 0.05]),
    "toon_thresholds": np.array([0.95, 0.5, 0.2]),
    "light_intensity": 1.0,
}


def as_f32(p):
    """The float32 parameters for difflight, and the same (float32-rounded) values in float64 for the reference."""
    pj = {k: jnp.asarray(np.asarray(v, np.float32)) for k, v in p.items()}
    pn = {k: np.asarray(np.asarray(v, np.float32), np.float64) for k, v in p.items()}
    return pj, pn


def compare(model, N32, L32, V32, p):
    pj, pn = as_f32(p)
    got = np.asarray(IMPL[model](jnp.asarray(N32), jnp.asarray(L32), jnp.asarray(V32), pj))
    N, L, V = (np.asarray(x, np.float64) for x in (N32, L32, V32))
    want = REF[model](N, L, V, pn)
    assert got.shape == want.shape == (len(N32), 3)
    assert got.dtype == np.float32
    keep = np.ones(len(N32), bool)
    if model == "toon":
        d = np.maximum(g_dot(N, -L), 0.0)
        keep = np.all(np.abs(d[:, None] - pn["toon_thresholds"][None, :]) > 1e-4, axis=1)
        assert keep.sum() > 0.9 * len(keep)
    err = np.abs(got[keep] - want[keep])
    i = int(np.argmax(err.max(axis=1)))
    tol = ATOL * max(1.0, light(pn))  # the light scales its terms' rounding with them
    assert err.max() <= tol, (
        f"{model}: max abs error {err.max():.3g} at N={N32[keep][i]}, L={L32[keep][i]}, V={V32[keep][i]}, "
        f"params={ {k: v.tolist() for k, v in pn.items()} }: expected {want[keep][i]}, got {got[keep][i]}"
    )


@pytest.mark.parametrize("model", MODEL_NAMES)
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_model_matches_glsl_reference_random(model, seed):
    rng = np.random.default_rng(1000 * seed + MODEL_NAMES.index(model))
    N, L, V = (unit_vectors(rng, N_VEC) for _ in range(3))
    compare(model, N, L, V, random_params(rng))


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_model_matches_glsl_reference_lecture_params(model):
    rng = np.random.default_rng(77)
    N, L, V = (unit_vectors(rng, N_VEC) for _ in range(3))
    compare(model, N, L, V, LECTURE)


@pytest.mark.parametrize("model", ["phong", "blinn"])
@pytest.mark.parametrize("s", [1.0, 200.0])
def test_specular_matches_reference_at_extreme_shininess(model, s):
    rng = np.random.default_rng(5)
    N, L, V = (unit_vectors(rng, N_VEC) for _ in range(3))
    compare(model, N, L, V, {**LECTURE, "shininess": s})


@pytest.mark.parametrize("k", [0.0, 1.0])
def test_minnaert_matches_reference_at_k_bounds(k):
    rng = np.random.default_rng(6)
    N, L, V = (unit_vectors(rng, N_VEC) for _ in range(3))
    compare("minnaert", N, L, V, {**LECTURE, "k": k})


def test_front_lit_hemisphere_is_lit():
    """Sanity of the convention: L is the direction of travel, so N facing against L is lit."""
    N = np.array([[0.0, 0.0, 1.0]], np.float32)
    L = np.array([[0.0, 0.0, -1.0]], np.float32)
    V = np.array([[0.0, 0.0, 1.0]], np.float32)
    pj, _ = as_f32({**LECTURE, "ambient": np.zeros(3)})
    out = np.asarray(R.lambert(jnp.asarray(N), jnp.asarray(L), jnp.asarray(V), pj))
    np.testing.assert_allclose(out[0], LECTURE["color"], atol=1e-6)
    out = np.asarray(R.lambert(jnp.asarray(N), jnp.asarray(-L), jnp.asarray(V), pj))
    np.testing.assert_allclose(out[0], 0.0, atol=0)


# --- NaN safety of the helpers ---------------------------------------------------------------


def test_normalize_zero_vector_is_zero_with_finite_gradient():
    z = jnp.zeros(3, jnp.float32)
    np.testing.assert_array_equal(np.asarray(R.normalize(z)), np.zeros(3, np.float32))
    g = jax.grad(lambda v: jnp.sum(R.normalize(v)))(z)
    assert np.all(np.isfinite(np.asarray(g)))
    # in a batch with non-zero vectors too
    vs = jnp.asarray(np.array([[0, 0, 0], [3, 0, 4], [1, 2, 2]], np.float32))
    out = np.asarray(R.normalize(vs))
    np.testing.assert_allclose(out, [[0, 0, 0], [0.6, 0, 0.8], [1 / 3, 2 / 3, 2 / 3]], atol=1e-6)
    jac = jax.jacobian(lambda v: R.normalize(v))(vs)
    assert np.all(np.isfinite(np.asarray(jac)))


@pytest.mark.parametrize("s", [0.0, 1.0, 2.5, 30.0, 200.0])
def test_safe_pow_zero_base_is_zero_with_finite_gradients(s):
    x0, s0 = jnp.float32(0.0), jnp.float32(s)
    assert float(R.safe_pow(x0, s0)) == 0.0
    gx, gs = jax.grad(lambda x, y: R.safe_pow(x, y), argnums=(0, 1))(x0, s0)
    assert np.isfinite(float(gx)) and np.isfinite(float(gs))
    # and a negative base (GLSL: undefined) is also 0 with finite gradients
    assert float(R.safe_pow(jnp.float32(-0.5), s0)) == 0.0
    gx, gs = jax.grad(lambda x, y: R.safe_pow(x, y), argnums=(0, 1))(jnp.float32(-0.5), s0)
    assert np.isfinite(float(gx)) and np.isfinite(float(gs))


def test_safe_pow_positive_base_matches_pow():
    rng = np.random.default_rng(3)
    x = rng.uniform(1e-3, 1.0, 1000).astype(np.float32)
    y = rng.uniform(0.0, 200.0, 1000).astype(np.float32)
    got = np.asarray(R.safe_pow(jnp.asarray(x), jnp.asarray(y)))
    want = np.asarray(x, np.float64) ** np.asarray(y, np.float64)
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-6)


# --- finite gradients at the edge cases --------------------------------------------------------

S2 = np.float32(1 / np.sqrt(2))
Z = (0.0, 0.0, 1.0)

# (N, L, V) unit vectors in float32
EDGE_GEOMETRY = {
    # d = 0 exactly: N perpendicular to L
    "d_zero": (Z, (1.0, 0.0, 0.0), (0.0, S2, S2)),
    # back-facing: dot(N, -L) < 0
    "back_facing": (Z, (0.0, 0.0, 1.0), (0.0, S2, S2)),
    # grazing V: dot(N, V) = 0
    "grazing_V": (Z, (-S2, 0.0, -S2), (1.0, 0.0, 0.0)),
    # V = N: Minnaert's base 1 - dot(N, V) = 0
    "V_equals_N": (Z, (S2, 0.0, -S2), Z),
    # reflect(L, N) = (S2, 0, S2) exactly opposite to V; Blinn's half vector is then perpendicular to N
    "reflection_opposite_V": (Z, (S2, 0.0, -S2), (-S2, 0.0, -S2)),
    # V along reflect(L, N): specular base 1
    "reflection_along_V": (Z, (S2, 0.0, -S2), (S2, 0.0, S2)),
    # Blinn's -L + V = 0 exactly (a zero half vector)
    "half_vector_zero": (Z, (S2, 0.0, -S2), (S2, 0.0, -S2)),
    # N facing straight at the light and the eye
    "head_on": (Z, (0.0, 0.0, -1.0), Z),
    # d = 0 and V = N together
    "d_zero_and_V_equals_N": (Z, (0.0, 1.0, 0.0), Z),
}

EDGE_PARAMS = {
    "lecture": {},
    "k0_s0": {"k": 0.0, "shininess": 0.0},
    "k1_s1": {"k": 1.0, "shininess": 1.0},
    "k1_s0": {"k": 1.0, "shininess": 0.0},
    "k0_s1": {"k": 0.0, "shininess": 1.0},
}

# the material parameters each model reads, as the table of parameters says (the light's reach
# the models as L, not through p)
USES = {m: tuple(p.name for p in PARAMETERS if m in p.models and p.section == "material") for m in MODEL_NAMES}


def test_the_table_names_each_models_material_parameters():
    assert USES == {
        "lambert": ("color", "ambient"),
        "phong": ("color", "ambient", "shininess", "specular"),
        "blinn": ("color", "ambient", "shininess", "specular"),
        "toon": ("color", "ambient", "toon_levels", "toon_thresholds"),
        "minnaert": ("color", "ambient", "k"),
    }
    # the lecture's shaders: every material parameter but the highlight's colour (the colour's),
    # and a light of intensity 1
    assert set(LECTURE) == {p.name for p in PARAMETERS if p.section == "material" and not p.tied} | {"light_intensity"}


@functools.cache
def grad_fn(model):
    f = IMPL[model]
    return jax.jit(jax.grad(lambda N, L, V, p: jnp.sum(f(N, L, V, p)), argnums=(0, 1, 2, 3)))


@pytest.mark.parametrize("pname", list(EDGE_PARAMS))
@pytest.mark.parametrize("case", list(EDGE_GEOMETRY))
@pytest.mark.parametrize("model", MODEL_NAMES)
def test_gradients_finite_at_edge_cases(model, case, pname):
    N, L, V = (jnp.asarray(np.array(v, np.float32)) for v in EDGE_GEOMETRY[case])
    pj, _ = as_f32({**LECTURE, "specular": LECTURE["color"], **EDGE_PARAMS[pname]})
    value = np.asarray(IMPL[model](N, L, V, pj))
    assert np.all(np.isfinite(value)), f"{model} at {case}/{pname}: colour {value}"
    gN, gL, gV, gp = grad_fn(model)(N, L, V, pj)
    for name, g in (("N", gN), ("L", gL), ("V", gV)):
        assert np.all(np.isfinite(np.asarray(g))), f"{model} at {case}/{pname}: d/d{name} = {np.asarray(g)}"
    for name in (*USES[model], "light_intensity"):
        g = np.asarray(gp[name])
        assert np.all(np.isfinite(g)), f"{model} at {case}/{pname}: d/d{name} = {g}"
    # material parameters a model does not use have a zero (and finite) gradient
    for name in set(pj) - set(USES[model]) - {"light_intensity"}:
        np.testing.assert_array_equal(np.asarray(gp[name]), 0.0)


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_gradients_finite_on_a_batch_of_edge_cases(model):
    """All edge cases in one batch, in the (..., 3) broadcasting form the renderer uses."""
    N, L, V = (jnp.asarray(np.array([EDGE_GEOMETRY[c][j] for c in EDGE_GEOMETRY], np.float32)) for j in range(3))
    for extra in EDGE_PARAMS.values():
        pj, _ = as_f32({**LECTURE, **extra})
        gN, gL, gV, gp = grad_fn(model)(N, L, V, pj)
        for g in (gN, gL, gV, *gp.values()):
            assert np.all(np.isfinite(np.asarray(g)))
