"""Triangle set-up: window coordinates, snapping, vertex order, edge functions and planes.

Each primitive (an input triangle drawn as is, or one triangle of a clipped one's fan) is set
up as llvmpipe sets it up, under GL's rules (docs/conventions.md, "Spaces and the viewport"
and "Rasterization rules"): window coordinates ``x_w = (x/w + 1) W/2``, ``y_w = (y/w + 1) H/2``,
``z_w = (z/w + 1)/2`` in float32, then x_w and y_w snapped to 1/256 pixel (8 sub-pixel bits,
round to nearest even, as llvmpipe's ``subpixel_snap``); pixel (i, j) is sampled at its
centre, fixed-point ``(256 i + 128, 256 j + 128)``. Triangles of either winding are drawn (no
culling); a clockwise one is reordered counter-clockwise for coverage, so an edge shared by two
triangles is always evaluated from the same two endpoints, and its edge functions are exact
integers in float64 with the tie rule (`TIE_RULE`) folded in as a bias (`edge_table`). Depth
and varyings use llvmpipe's planes in its own vertex order (`plane_coefficients`,
`plane_eval`). Named ``triangles``: it turns clip-space triangles into the primitives the
coverage stage (`difflight.fragments`) draws.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .clipping import FAN, SUB_TRIS, ClipRecipe, clip_triangles, no_clip
from .fp32 import fma, fmuladd, mul
from .xla import jit

SUBPIXEL_BITS = 8
ONE = 1 << SUBPIXEL_BITS  # one pixel in fixed point
HALF = ONE // 2

# The tie rule as llvmpipe applies it in GL's y-up window coordinates (found by experiment,
# kept as tests in tests/test_gl_rules.py). For a counter-clockwise triangle, whose
# interior lies left of each directed edge a -> b, a sample exactly on an edge (edge
# function == 0) is covered iff the edge is
#   a left edge: it runs downwards, dy < 0; or
#   a bottom edge: horizontal with the interior above it, which counter-clockwise means dx > 0.
# Right edges and horizontal top edges do not own their samples. This is Direct3D's and the GL
# conformance rasterizer's "top-left" rule stated in y-down coordinates; in GL's y-up window
# coordinates it reads bottom-left. Winding does not matter (both are reordered CCW first).
TIE_RULE = "bottom-left"

# A band is up to BAND consecutive rows of one primitive's box, and its samples are exactly
# the covered pixels of those rows, row after row: each row's span of covered pixels follows
# from the exact edge functions (`fragments.band_spans`), so no sample outside the triangle is
# tested. Set-up counts each primitive's bands (`Prims.nbands`).
BAND = 4


# --- window coordinates, snapping, vertex order, sample boxes -------------------------------


class Prims(NamedTuple):
    """The primitives the rasterizer draws: every input triangle, then the clipped fans.

    Index p < T is triangle p drawn unclipped (valid only if it needed no clipping); index
    T + 7 s + j is fan triangle j of the s-th clipped triangle. Two vertex orders: the
    counter-clockwise one for coverage (the snapped corners, `snapped`), and the
    driver's setup order for the planes of depth and attributes (xs, ys, oow, zplane), with
    ``perm`` mapping setup corner -> prim corner.
    """

    xs: jax.Array  # (P, 3) float32 window x, setup order
    ys: jax.Array  # (P, 3) float32 window y
    oow: jax.Array  # (P, 3) float32 1 / clip w
    perm: jax.Array  # (P, 3) int32 setup corner -> prim corner
    zplane: jax.Array  # (P, 3) float32 the depth plane (z0, dzdx, dzdy) as llvmpipe sets it up
    bbox: jax.Array  # (P, 4) int32 sample box i0, i1, j0, j1 (inclusive)
    snapped: jax.Array  # (P, 6) float32 the corners X0 X1 X2 Y0 Y1 Y2 in 1/256 pixel, counter-clockwise (`edge_table`)
    nbands: jax.Array  # (P,) int32 its number of bands of `BAND` rows (0 if not drawn)
    valid: jax.Array  # (P,) bool


def _window(pos, new_vertex, width, height):
    """Clip -> window coordinates as llvmpipe computes them.

    Vertices from the vertex shader: ``fma(x * (1/w), W/2, W/2)`` (the draw module's LLVM code
    fuses the viewport transform); vertices made by the clipper: ``((x * (1/w)) * W/2) + W/2``
    (C code, unfused). z likewise with scale and offset 1/2.
    """
    oow = jnp.float32(1.0) / pos[..., 3]
    out = []
    for axis, half in ((0, width / 2), (1, height / 2), (2, 0.5)):
        h = jnp.float32(half)
        ndc = pos[..., axis] * oow
        fused = fma(ndc, jnp.broadcast_to(h, ndc.shape), jnp.broadcast_to(h, ndc.shape))
        plain = mul(ndc, jnp.broadcast_to(h, ndc.shape)) + h
        out.append(jnp.where(new_vertex, plain, fused))
    return (*out, oow)


class _Corners(NamedTuple):
    """The primitives' corners as set-up reads them, computed once (one compiled call: its
    results are stored, where XLA would recompute them within each consumer's loop)."""

    win: jax.Array  # (P, 3, 4) float32 window x, y, z and 1/w, in the primitives' own corner order
    snapped: jax.Array  # (P, 6) float32 X0 X1 X2 Y0 Y1 Y2, snapped to 1/256 pixel, counter-clockwise
    ccw: jax.Array  # (P,) bool the primitive is counter-clockwise as given
    valid: jax.Array  # (P,) bool drawn: not culled, not degenerate, every w > 0


def _corners(w, win, valid) -> _Corners:
    """(P, 3) clip-space w and the window coordinates (P, 3, 4) of the corners -> `_Corners`."""
    f64 = jnp.float64
    # snapped to 1/256 pixel; integers below 2^24, exact in float32 (and their products in float64)
    X, Y = jnp.round(win[..., 0] * jnp.float32(ONE)), jnp.round(win[..., 1] * jnp.float32(ONE))
    x0, x1, x2, y0, y1, y2 = (v.astype(f64) for v in (X[:, 0], X[:, 1], X[:, 2], Y[:, 0], Y[:, 1], Y[:, 2]))
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    ccw = area > 0
    # coverage: counter-clockwise order (swap 1 and 2 of clockwise triangles)
    X1, X2 = jnp.where(ccw, X[:, 1], X[:, 2]), jnp.where(ccw, X[:, 2], X[:, 1])
    Y1, Y2 = jnp.where(ccw, Y[:, 1], Y[:, 2]), jnp.where(ccw, Y[:, 2], Y[:, 1])
    snapped = jnp.stack([X[:, 0], X1, X2, Y[:, 0], Y1, Y2], axis=1)
    valid = valid & (area != 0) & (w[:, 0] > 0) & (w[:, 1] > 0) & (w[:, 2] > 0)
    return _Corners(win, snapped, ccw, valid)


@jit(static_argnames=("width", "height"), quick=True)
def setup_prims(c: _Corners, *, width, height):
    """`_Corners` -> `Prims`. The box is exact in float32: the snapped corners are integers
    below 2^24, and dividing by 256 is exact."""
    X, Y = c.snapped[:, 0:3], c.snapped[:, 3:6]
    # planes: llvmpipe sets a counter-clockwise triangle up as (v1, v0, v2), a clockwise one as is
    perm = jnp.where(c.ccw[:, None], jnp.array([1, 0, 2], jnp.int32), jnp.array([0, 1, 2], jnp.int32))
    v0, v1, v2 = c.win[:, 0], c.win[:, 1], c.win[:, 2]
    setup = jnp.stack([jnp.where(c.ccw[:, None], v1, v0), jnp.where(c.ccw[:, None], v0, v1), v2], axis=1)
    xs, ys, zs, oow = (setup[..., k] for k in range(4))
    fold = lambda f, v: f(f(v[:, 0], v[:, 1]), v[:, 2])  # noqa: E731  (elementwise: a reduction is a slower kernel)
    i0 = jnp.maximum(jnp.ceil((fold(jnp.minimum, X) - HALF) / ONE), 0)
    i1 = jnp.minimum(jnp.floor((fold(jnp.maximum, X) - HALF) / ONE), width - 1)
    j0 = jnp.maximum(jnp.ceil((fold(jnp.minimum, Y) - HALF) / ONE), 0)
    j1 = jnp.minimum(jnp.floor((fold(jnp.maximum, Y) - HALF) / ONE), height - 1)
    valid = c.valid & (i1 >= i0) & (j1 >= j0)
    bbox = jnp.stack([i0, i1, j0, j1], axis=1).astype(jnp.int32)
    zplane = jnp.stack(plane_coefficients(xs, ys, zs), axis=-1)
    nbands = jnp.where(valid, jnp.floor((j1 - j0 + BAND) / BAND), 0).astype(jnp.int32)
    return Prims(xs, ys, oow, perm, zplane, bbox, c.snapped, nbands, valid)


def _setup_all(clip, faces, direct, cl_pos, recipe: ClipRecipe, *, width, height):
    cl_pos = cl_pos.reshape(-1, 3, 4)
    w = jnp.concatenate([clip[faces][..., 3], cl_pos[..., 3]], axis=0)
    valid = jnp.concatenate([direct, recipe.valid.reshape(-1)], axis=0)
    unit = jnp.array([0.0, 0.0, 0.0, 1.0], clip.dtype)  # what an invalid primitive is set up from

    def window(p, new):
        return jnp.stack(_window(p, new, width, height), axis=-1)

    # a mesh vertex's window position is the same in every triangle: computed once per vertex
    tri_win = window(clip, jnp.zeros(clip.shape[:1], bool))[faces]
    cl_win = window(cl_pos, recipe.new_vertex.reshape(-1, 3))
    unit_win = window(unit[None], jnp.zeros((1,), bool))[0]
    win = jnp.where(valid[:, None, None], jnp.concatenate([tri_win, cl_win], axis=0), unit_win)
    return _corners(w, win, valid)


@jit(static_argnames=("width", "height"), quick=True)
def prepare_corners(clip, faces, direct, cl_ids, cl_mask, *, width, height):
    """Clip what needs clipping, set up every primitive, and give each its draw order.

    ``direct`` (T,) bool: the triangles drawn unclipped; None: all of them (nothing to clip).
    """
    ntri = faces.shape[0]
    if direct is None:
        direct = jnp.ones(ntri, bool)
    if cl_ids.shape[0]:
        recipe, cl_pos = clip_triangles(clip[faces[jnp.maximum(cl_ids, 0)]], cl_mask)
        recipe = recipe._replace(valid=recipe.valid & (cl_ids >= 0)[:, None])
    else:  # nothing to clip (the usual case): no clipper to trace and compile
        recipe, cl_pos = no_clip(clip.dtype)
    corners = _setup_all(clip, faces, direct, cl_pos, recipe, width=width, height=height)
    # draw order: triangle t's fan triangle j has order SUB_TRIS t + j
    tri_of = jnp.concatenate([jnp.arange(ntri), jnp.repeat(jnp.maximum(cl_ids, 0), FAN)])
    sub_of = jnp.concatenate([jnp.zeros(ntri, jnp.int32), jnp.tile(jnp.arange(FAN, dtype=jnp.int32), cl_ids.shape[0])])
    order = tri_of.astype(jnp.int64) * SUB_TRIS + sub_of
    return recipe, corners, order


# --- planes: depth and attributes, as llvmpipe sets them up and evaluates them ------------------


def plane_geometry(xs, ys):
    """The attribute-independent half of llvmpipe's plane set-up, per primitive: (..., 6).

    ``(x0 - 1/2, y0 - 1/2, dx20 / det, dy20 / det, dx01 / det, dy01 / det)`` for corners
    (xs, ys) (..., 3) in setup order. Shared by every varying of the primitive.
    """
    h = jnp.float32(0.5)
    x0c, y0c = xs[..., 0] - h, ys[..., 0] - h
    dx01, dy01 = xs[..., 0] - xs[..., 1], ys[..., 0] - ys[..., 1]
    dx20, dy20 = xs[..., 2] - xs[..., 0], ys[..., 2] - ys[..., 0]
    det = mul(dx01, dy20) - mul(dy01, dx20)
    ooa = jnp.float32(1.0) / jnp.where(det != 0, det, 1.0)
    return jnp.stack([x0c, y0c] + [mul(v, ooa) for v in (dx20, dy20, dx01, dy01)], axis=-1)


def plane_from_geometry(geom, a):
    """(a0, dadx, dady) for values ``a`` (..., 3) at the corners of primitives with `plane_geometry` ``geom``."""
    x0c, y0c, dx20o, dy20o, dx01o, dy01o = (geom[..., k] for k in range(6))
    da01, da20 = a[..., 0] - a[..., 1], a[..., 2] - a[..., 0]
    dadx = mul(da01, dy20o) - mul(da20, dy01o)
    dady = mul(da20, dx01o) - mul(da01, dx20o)
    a0 = a[..., 0] - (mul(dadx, x0c) + mul(dady, y0c))
    return a0, dadx, dady


def plane_coefficients(xs, ys, a):
    """llvmpipe's plane setup for values ``a`` (..., 3) at corners (xs, ys) (..., 3), setup order.

    Returns (a0, dadx, dady), the plane ``a0 + dadx x + dady y`` over integer pixel indices
    (the 0.5 pixel-centre offset is folded into a0, as llvmpipe does).
    """
    return plane_from_geometry(plane_geometry(xs, ys), a)


def plane_eval(coef, i, j):
    """Evaluate a plane at integer pixel (i, j): ``fmuladd(dady, j, fmuladd(dadx, i, a0))``, as
    llvmpipe's generated code (`difflight.fp32.fmuladd`: fused on a CPU with FMA)."""
    a0, dadx, dady = coef
    fi, fj = i.astype(jnp.float32), j.astype(jnp.float32)
    return fmuladd(dady, fj, fmuladd(dadx, fi, a0))


# --- edge functions, with the tie rule ------------------------------------------------------


def _tie_bias(X, Y):
    """(..., 3) 0 for edges that own their samples under the tie rule, -1 for the others."""
    out = []
    for a, b in ((1, 2), (2, 0), (0, 1)):
        dx, dy = X[..., b] - X[..., a], Y[..., b] - Y[..., a]
        owns = (dy < 0) | ((dy == 0) & (dx > 0))  # TIE_RULE, bottom-left in y-up coordinates
        out.append(jnp.where(owns, 0.0, -1.0).astype(X.dtype))
    return out


def edge_table(X, Y):
    """(P, 9) float64 from the snapped corners (P, 3) float64: per edge (v1->v2, v2->v0, v0->v1),
    its edge function plus tie bias at the sample of pixel (0, 0), and its steps per pixel in i
    and in j.

    The edge function at pixel (i, j) is then ``e00 + i de_di + j de_dj``: linear, and every
    term an integer below 2^50, so exact in float64 (which vectorizes; int64 products do not).
    """
    out = []
    for (a, b), bias in zip(((1, 2), (2, 0), (0, 1)), _tie_bias(X, Y)):
        dx, dy = X[..., b] - X[..., a], Y[..., b] - Y[..., a]
        e00 = dx * (HALF - Y[..., a]) - dy * (HALF - X[..., a]) + bias
        out += [e00, -dy * ONE, dx * ONE]
    return jnp.stack(out, axis=-1)
