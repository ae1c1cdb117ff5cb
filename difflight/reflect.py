"""Stage 5: the reflection models, one pure function each (docs/conventions.md, "Reflection models").

All vectors are in eye space, float32 arrays of shape ``(..., 3)`` that broadcast together.
``N`` is the unit normal, ``L`` the unit direction in which the light travels, ``V`` the unit
vector to the eye (``normalize(-p)``), ``p`` the parameters (a dict of float32 arrays, see
`difflight.params_of`; each model reads the keys `difflight.parameters.read_by` names). Each
function returns the unclamped colour ``(..., 3)`` float32; it mirrors one GLSL function in
``difflight/shaders/reflect.glsl``, written in the same order of operations so that float32
rounding agrees.

With ``d = max(dot(N, -L), 0)`` (the Lambert term), ``C`` the colour, ``S`` the highlight's
colour (``C`` unless the scene sets it), ``A`` the ambient and ``I`` the light's intensity:

=========  ======================================================================
lambert    ``A + C (d I)``
phong      ``A + C (d I) + S (max(dot(reflect(L, N), V), 0)^s I)``
blinn      ``A + C (d I) + S (max(dot(normalize(-L + V), N), 0)^s I)``
toon       ``A + C (level(d) I)``: levels[0] if d > t[0], levels[1] if d > t[1], levels[2] if d > t[2], else levels[3]
minnaert   ``A + C (d^(1+k) I) max(1 - dot(N, V), 0)^(1-k)``
=========  ======================================================================

``I`` multiplies a scalar before it meets a colour: at the lecture's ``I = 1`` every product
is exact, so the images are those of the lecture's shaders bit for bit.

The arithmetic (`difflight.fp32`) rounds as the GL driver does, GLSL's ``pow`` included. NaN
safety, in value and gradient: `normalize` of a zero vector is zero and `safe_pow` of a base
<= 0 is zero, both with the double-``where`` pattern, so gradients stay finite at ``d = 0``,
grazing and back-facing normals, and zero vectors.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .fp32 import dot, mat_vec, mul, normalize, reflect, safe_pow
from .xla import fence

MODELS = ("lambert", "phong", "blinn", "toon", "minnaert")
LIGHT_KINDS = ("directional", "point")  # the kinds `light_vector` computes L for


def lambert_term(N, L):
    """``d = max(dot(N, -L), 0)``."""
    return jnp.maximum(dot(N, -L), 0.0)


def lit(x, p):
    """A scalar term ``x`` (...,) scaled by the light's intensity: ``x I``."""
    return mul(x, p["light_intensity"])


def specular_color(p):
    """The highlight's colour ``S``: ``p["specular"]``, or the material colour where ``p`` has none."""
    return p["specular"] if "specular" in p else p["color"]


def lambert(N, L, V, p):
    """Lambert: ambient and diffuse, ``A + C d``.

    N: (..., 3) unit normals; L: (..., 3) the light's direction of travel; V: (..., 3) unit
    vectors towards the eye; p: the parameters (`difflight.params_of`). Returns (..., 3) colours."""
    return p["ambient"] + mul(p["color"], lit(lambert_term(N, L), p)[..., None])


def phong(N, L, V, p):
    """Phong: Lambert plus a specular lobe about the reflected light.

    N: (..., 3) unit normals; L: (..., 3) the light's direction of travel; V: (..., 3) unit
    vectors towards the eye; p: the parameters (`difflight.params_of`). Returns (..., 3) colours."""
    d = lambert_term(N, L)
    spec = safe_pow(jnp.maximum(dot(reflect(L, N), V), 0.0), p["shininess"])
    return (p["ambient"] + mul(p["color"], lit(d, p)[..., None])) + mul(specular_color(p), lit(spec, p)[..., None])


def blinn(N, L, V, p):
    """Blinn-Phong: Lambert plus a specular lobe about the half vector.

    N: (..., 3) unit normals; L: (..., 3) the light's direction of travel; V: (..., 3) unit
    vectors towards the eye; p: the parameters (`difflight.params_of`). Returns (..., 3) colours."""
    d = lambert_term(N, L)
    spec = safe_pow(jnp.maximum(dot(normalize(-L + V), N), 0.0), p["shininess"])
    return (p["ambient"] + mul(p["color"], lit(d, p)[..., None])) + mul(specular_color(p), lit(spec, p)[..., None])


def toon(N, L, V, p):
    """Toon: the Lambert term quantized to levels by thresholds.

    N: (..., 3) unit normals; L: (..., 3) the light's direction of travel; V: (..., 3) unit
    vectors towards the eye; p: the parameters (`difflight.params_of`). Returns (..., 3) colours."""
    d = lambert_term(N, L)[..., None]
    t, lv = p["toon_thresholds"], p["toon_levels"]
    level = jnp.where(d > t[0], lv[0], jnp.where(d > t[1], lv[1], jnp.where(d > t[2], lv[2], lv[3])))
    return p["ambient"] + mul(p["color"], lit(level, p))


def minnaert(N, L, V, p):
    """Minnaert, with the exponent parameter ``k``.

    N: (..., 3) unit normals; L: (..., 3) the light's direction of travel; V: (..., 3) unit
    vectors towards the eye; p: the parameters (`difflight.params_of`). Returns (..., 3) colours."""
    d = lambert_term(N, L)
    k = p["k"]
    p1 = safe_pow(d, 1.0 + k)
    p2 = safe_pow(jnp.maximum(1.0 - dot(N, V), 0.0), 1.0 - k)
    return p["ambient"] + mul(mul(p["color"], lit(p1, p)[..., None]), p2[..., None])


REFLECTION = {"lambert": lambert, "phong": phong, "blinn": blinn, "toon": toon, "minnaert": minnaert}
ANY_MODEL = "any"  # a shading's model chosen at run time, by ``p["model_index"]`` (`by_index`)
ANY_LIGHT = "any"  # a shading's light kind chosen at run time, by ``p["light_index"]`` (`light_vector`)


def by_index(N, L, V, p):
    """The model ``MODELS[p["model_index"]]`` (an int32 array), chosen at run time: one compiled
    program shades all five, as a dataset's fits of several models share one solve
    (`difflight.dataset`). Each branch is that model's function, so the colours are its; ``p``
    holds every parameter the five read."""
    return jax.lax.switch(p["model_index"], [REFLECTION[m] for m in MODELS], N, L, V, p)


SHADERS = {**REFLECTION, ANY_MODEL: by_index}  # what `difflight.pipeline` shades with, by config's model


def light_vector(kind: str, position, light_matrix, p):
    """``L`` (..., 3) float32 at eye-space points ``position`` (..., 3) for a light given in world space.

    kind: one of `LIGHT_KINDS`, or `ANY_LIGHT` for ``LIGHT_KINDS[p["light_index"]]`` chosen at
    run time (an int32 array; ``p`` then holds both lights' parameters), as a dataset's fits of
    both kinds share one solve. light_matrix: (4, 4) float32, world -> eye (``uLightMatrix``).
    p: the parameters, with ``light_direction`` (3,) or ``light_position`` (3,) by ``kind``.
    directional: ``normalize(mat3(uLightMatrix) * uLightDirection)``.
    point: ``normalize(p - q)`` with ``q = (uLightMatrix * vec4(uPointLightLocation, 1)).xyz``.
    """
    if kind == ANY_LIGHT:
        branches = [lambda x, m, p, k=k: light_vector(k, x, m, p) for k in LIGHT_KINDS]
        return jax.lax.switch(p["light_index"], branches, position, light_matrix, p)
    m = light_matrix
    if kind == "directional":  # fenced: computed once, not once per fragment (`difflight.xla.fence`)
        return jnp.broadcast_to(fence(normalize(mat_vec(m[:3, :3], p["light_direction"]))), position.shape)
    q = fence(mat_vec(m, jnp.concatenate([p["light_position"], jnp.ones((1,), jnp.float32)]))[:3])
    return normalize(position - q)
