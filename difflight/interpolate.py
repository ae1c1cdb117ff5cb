"""Stage 4: interpolation of vertex attributes, and the three interpolation models.

`interpolate_attribute` evaluates a per-vertex attribute at every pixel with the perspective-correct
barycentrics of `Fragments` (GL's ``varying``). The interpolation models decide *where* the
reflection model runs (DESIGN.md, "Interpolation models"):

* ``gouraud``: per vertex, with the vertex normal through the normal matrix and the vertex's
  eye-space position; the colour is the varying (interpolated unclamped, clamped on output).
* ``phong``: the normal and the eye-space position are the varyings; the model runs per pixel
  on the re-normalized interpolated normal.
* ``flat``: one face normal per triangle (``normalize(cross(p1 - p0, p2 - p0))`` through the
  normal matrix), with the interpolated eye-space position, per pixel.

The geometry is fixed while parameters change, so `surface` computes the per-pixel normal and
position once; the per-parameter work is only the reflection model (and, for Gouraud, the
per-vertex colours and their interpolation).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .raster import Fragments, _mat_vec
from .reflect import normalize

INTERPS = ("gouraud", "phong", "flat")


def interpolate_attribute(attr, faces, frags: Fragments):
    """(V, C) per-vertex attribute -> (H, W, C) at each pixel (0 where nothing was drawn)."""
    tri = jnp.maximum(frags.tri, 0)
    corner = attr[faces[tri]]  # (H, W, 3, C)
    out = jnp.einsum("hwk,hwkc->hwc", frags.bary, corner)
    return jnp.where(frags.mask[..., None], out, 0.0)


class Surface(NamedTuple):
    """Everything about the geometry the shading needs, fixed while parameters change.

    mask (H, W) bool coverage; tri (H, W) int32; bary (H, W, 3) float32.
    normal (H, W, 3): the unit eye-space normal per pixel (phong, flat) or zeros (gouraud).
    position (H, W, 3): the eye-space position per pixel (phong, flat) or zeros (gouraud).
    vertex_normal (V, 3), vertex_position (V, 3): eye space, per vertex (gouraud).
    corner (H, W, 3) int32: the vertex indices of each pixel's triangle (gouraud).
    """

    mask: jax.Array
    bary: jax.Array
    normal: jax.Array
    position: jax.Array
    vertex_normal: jax.Array
    vertex_position: jax.Array
    corner: jax.Array


def eye_space(vertices, normals, mv, nmat):
    """The vertex shader's ``vVertex = uMVMatrix * vec4(p, 1)`` and ``vNormal = normalize(uNMatrix * n)``."""
    v4 = _mat_vec(mv, jnp.concatenate([vertices, jnp.ones_like(vertices[:, :1])], axis=1))
    n = normals[:, 0:1] * nmat[:, 0] + normals[:, 1:2] * nmat[:, 1] + normals[:, 2:3] * nmat[:, 2]
    return v4, normalize(n)


def surface(interp: str, vertices, normals, face_normals, faces, mv, nmat, frags: Fragments) -> Surface:
    """Per-pixel (or per-vertex, for Gouraud) geometry for one interpolation model."""
    v4, n = eye_space(vertices, normals, mv, nmat)
    zeros = jnp.zeros(frags.bary.shape, jnp.float32)
    corner = faces[jnp.maximum(frags.tri, 0)]
    if interp == "gouraud":
        return Surface(frags.mask, frags.bary, zeros, zeros, n, v4[:, :3], corner)
    position = interpolate_attribute(v4, faces, frags)[..., :3]
    if interp == "phong":
        normal = normalize(interpolate_attribute(n, faces, frags))
    elif interp == "flat":
        fn = face_normals[:, 0:1] * nmat[:, 0] + face_normals[:, 1:2] * nmat[:, 1] + face_normals[:, 2:3] * nmat[:, 2]
        normal = normalize(normalize(fn)[jnp.maximum(frags.tri, 0)])
    else:
        raise ValueError(f"interp: expected one of {', '.join(INTERPS)}, got {interp!r}")
    normal = jnp.where(frags.mask[..., None], normal, 0.0)
    return Surface(frags.mask, frags.bary, normal, position, n, v4[:, :3], corner)


def gouraud(vertex_color, surf: Surface):
    """(V, 3) per-vertex colours -> (H, W, 3), interpolated unclamped."""
    out = jnp.einsum("hwk,hwkc->hwc", surf.bary, vertex_color[surf.corner])
    return jnp.where(surf.mask[..., None], out, 0.0)
