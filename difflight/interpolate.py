"""Stage 4: interpolation of varyings, and the three interpolation models.

A varying (a per-vertex attribute) is interpolated at each pixel exactly as the driver does
it: perspective-correct, ``plane(a/w) * (1 / plane(1/w))``, with llvmpipe's plane set-up and
float32 rounding (`difflight.raster.perspective_eval`), and through the clipper's arithmetic
where a triangle was clipped. The interpolation models decide *where* the reflection model
runs (DESIGN.md, "Interpolation models"):

* ``gouraud``: per vertex, with the vertex normal through the normal matrix and the vertex's
  eye-space position; the colour is the varying (interpolated unclamped, clamped on output).
* ``phong``: the normal and the eye-space position are the varyings; the model runs per pixel
  on the re-normalized interpolated normal.
* ``flat``: one face normal per triangle (``normalize(cross(p1 - p0, p2 - p0))`` through the
  normal matrix) at all three corners, with the interpolated eye-space position, per pixel.

The geometry is fixed while parameters change, so `surface` computes the per-pixel normal and
position once; the per-parameter work is only the reflection model (and, for Gouraud, the
per-vertex colours and their interpolation).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .fp32 import mat_vec, normalize
from .raster import ClipRecipe, Fragments, apply_recipe, perspective_eval

INTERPS = ("gouraud", "phong", "flat")


class PixelSetup(NamedTuple):
    """What interpolating a varying at each pixel needs, gathered once per scene.

    xs, ys, oow: (H, W, 3) the pixel's primitive's corners in the driver's setup order;
    i, j: (H, W) int32 pixel indices; tri: (H, W) int32 original triangle (0 where empty);
    corner: (H, W, 3) int32 setup-order corner -> corner of the original triangle (0..2) for
    unclipped primitives, or -> fan corner for clipped ones; fan: (H, W) int32 index into the
    clipped fans (-1: unclipped); recipe and clip_tri: the clipping recipe and the original
    triangle of each clipped slot.
    """

    mask: jax.Array
    xs: jax.Array
    ys: jax.Array
    oow: jax.Array
    i: jax.Array
    j: jax.Array
    tri: jax.Array
    corner: jax.Array
    fan: jax.Array
    recipe: ClipRecipe
    clip_tri: jax.Array


def pixel_setup(frags: Fragments) -> PixelSetup:
    p, pr = frags.prim, frags.prims
    h, w = frags.mask.shape
    n_direct = pr.X.shape[0] - frags.recipe.valid.size
    j, i = jnp.meshgrid(jnp.arange(h, dtype=jnp.int32), jnp.arange(w, dtype=jnp.int32), indexing="ij")
    fan = jnp.where(p >= n_direct, p - n_direct, -1)
    return PixelSetup(frags.mask, pr.xs[p], pr.ys[p], pr.oow[p], i, j, jnp.maximum(frags.tri, 0), pr.perm[p], fan,
                      frags.recipe, frags.clip_tri)


def _corner_values(ps: PixelSetup, corner_attr):
    """Varying values at the setup-order corners of each pixel's primitive: (H, W, 3, C).

    corner_attr(tri_ids (...)) -> (..., 3, C): the attribute at the three corners of triangles.
    """
    direct = corner_attr(ps.tri)  # (H, W, 3, C)
    direct = jnp.take_along_axis(direct, ps.corner[..., None], axis=-2)
    if ps.clip_tri.shape[0] == 0:
        return direct
    fans = apply_recipe(ps.recipe, corner_attr(ps.clip_tri))  # (N, 7, 3, C)
    fans = fans.reshape((-1,) + fans.shape[-2:])
    clipped = jnp.take_along_axis(fans[jnp.maximum(ps.fan, 0)], ps.corner[..., None], axis=-2)
    return jnp.where((ps.fan >= 0)[..., None, None], clipped, direct)


def interpolate_corners(ps: PixelSetup, corner_attr):
    """A varying given per triangle corner -> (H, W, C) at each pixel (0 where nothing was drawn)."""
    out = perspective_eval(ps.xs, ps.ys, ps.oow, _corner_values(ps, corner_attr), ps.i, ps.j)
    return jnp.where(ps.mask[..., None], out, 0.0)


def interpolate_attribute(attr, faces, frags_or_setup):
    """(V, C) per-vertex attribute -> (H, W, C) at each pixel, as the driver interpolates a varying."""
    ps = frags_or_setup if isinstance(frags_or_setup, PixelSetup) else pixel_setup(frags_or_setup)
    return interpolate_corners(ps, lambda t: attr[faces[t]])


class Surface(NamedTuple):
    """Everything about the geometry the shading needs, fixed while parameters change.

    mask (H, W) bool coverage. normal, position, view (H, W, 3): the unit eye-space normal,
    the eye-space position and the unit vector to the eye ``normalize(-p)`` per pixel (phong,
    flat; zeros for gouraud). vertex_normal, vertex_position, vertex_view (V, 3): the same per
    vertex (gouraud). faces (F, 3); setup: `PixelSetup`.
    """

    mask: jax.Array
    normal: jax.Array
    position: jax.Array
    view: jax.Array
    vertex_normal: jax.Array
    vertex_position: jax.Array
    vertex_view: jax.Array
    faces: jax.Array
    setup: PixelSetup


def eye_space(vertices, normals, mv, nmat):
    """The vertex shader's ``vVertex = uMVMatrix * vec4(p, 1)`` and ``vNormal = normalize(uNMatrix * n)``."""
    v4 = mat_vec(mv, jnp.concatenate([vertices, jnp.ones_like(vertices[:, :1])], axis=1))
    return v4, normalize(mat_vec(nmat, normals))


def surface(interp: str, vertices, normals, face_normals, faces, mv, nmat, frags: Fragments) -> Surface:
    """Per-pixel (or per-vertex, for Gouraud) geometry for one interpolation model."""
    if interp not in INTERPS:
        raise ValueError(f"interp: expected one of {', '.join(INTERPS)}, got {interp!r}")
    ps = pixel_setup(frags)
    v4, n = eye_space(vertices, normals, mv, nmat)
    zeros = jnp.zeros(frags.mask.shape + (3,), jnp.float32)
    if interp == "gouraud":
        return Surface(frags.mask, zeros, zeros, zeros, n, v4[:, :3], normalize(-v4[:, :3]), faces, ps)
    if interp == "phong":
        varyings = jnp.concatenate([n, v4], axis=1)  # vNormal, vVertex
        vals = interpolate_corners(ps, lambda t: varyings[faces[t]])
    else:  # flat: every corner carries its face's normal (the reference draws unwelded vertices)
        _, fn = eye_space(vertices[:1].repeat(len(face_normals), 0), face_normals, mv, nmat)
        vals = interpolate_corners(ps, lambda t: jnp.concatenate(
            [jnp.repeat(fn[t][..., None, :], 3, axis=-2), v4[faces[t]]], axis=-1))
    normal = jnp.where(frags.mask[..., None], normalize(vals[..., :3]), 0.0)
    position = vals[..., 3:6]
    return Surface(frags.mask, normal, position, normalize(-position), n, v4[:, :3], normalize(-v4[:, :3]), faces, ps)


def gouraud(vertex_color, surf: Surface):
    """(V, 3) per-vertex colours -> (H, W, 3), interpolated unclamped as the varying ``vFinalColor``."""
    return interpolate_corners(surf.setup, lambda t: vertex_color[surf.faces[t]])
