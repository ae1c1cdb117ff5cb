"""Stage 3: clipping and rasterization, with the rules of GL as Mesa's llvmpipe applies them.

Input: clip-space vertex positions (the vertex shader's ``gl_Position``) and triangles.
Output: `Fragments`, per pixel in GL's row order (row 0 is the *bottom* row): the id of the
triangle that won the depth test, its perspective-correct barycentrics, the window depth,
and coverage. Nothing here is differentiable or needs to be: which triangle covers a pixel is
piecewise constant in the geometry, and the shading stages differentiate the rest.

The rules (DESIGN.md, "Rasterization rules"):

* Clipping: triangles that cross the view volume's boundary are clipped (Sutherland-Hodgman,
  in clip space) against ``-w <= x, y <= w``, the near plane ``z >= -w`` and the far plane
  ``z <= w``, with the arithmetic and plane order of Mesa's clipper (llvmpipe clips x and y at
  the viewport: it has no guard band). Since ``near > 0``, every surviving vertex has
  ``w >= near > 0``: no vertex behind the eye is ever projected. New vertices carry
  clip-space-linear barycentrics of the original triangle, so attributes need no
  re-interpolation; they are exact up to float32 rounding, as in the driver.
* Window coordinates: ``x_w = (x/w + 1) W/2``, ``y_w = (y/w + 1) H/2``, ``z_w = (z/w + 1)/2``,
  computed in float32, then x_w and y_w snapped to 1/256 pixel (8 sub-pixel bits, round to
  nearest even, as llvmpipe's ``subpixel_snap``).
* Samples: pixel (i, j) is sampled at its centre (i + 0.5, j + 0.5), i.e. at fixed-point
  ``(256 i + 128, 256 j + 128)``.
* Coverage: edge functions evaluated exactly on the snapped coordinates, in float64, where
  every value is an integer below 2^50 (`_edge_table`; products of 24-bit numbers need 48
  bits). Each row's covered pixels are found from them as one span (`_bands`). Triangles of
  either winding are drawn (no culling); a clockwise one is reordered counter-clockwise
  first, so an edge shared by two triangles is always evaluated from the same two endpoints.
* Tie rule (a sample exactly on an edge), in GL's y-up window coordinates: `TIE_RULE`,
  established against llvmpipe by ``tests/test_raster_rules.py``.
* Depth: ``z_w`` interpolated linearly in window space, quantized to the 24-bit depth buffer,
  test LESS against the cleared value 1.0; on equal depth the triangle drawn first (lower
  index) wins. Depth and draw order are packed into one int64 key and resolved by a
  scatter-min, which is order independent.
* Barycentrics: screen-space weights from the exact edge functions, made perspective-correct
  with ``1/w``: ``b'_i = (b_i / w_i) / sum_j (b_j / w_j)``.

Cost: a primitive's box is cut into bands of `BAND` rows, and a band's samples are exactly
its covered pixels, row after row (`_bands` finds each row's span, `_cover` depth-tests
them): no sample outside the triangle is tested. Bands of more than `SINGLE` samples are cut
into jobs of that many. The jobs are grouped on the host by their number of samples, rounded
up to 3 2^k or 4 2^k (`AREAS`), and each group is one compiled kernel over jobs of that size
(group sizes are padded to m 2^k, m in 4..8, so a turning mesh reuses the compiled kernels).
Work follows triangles + covered pixels, not triangles x pixels. Barycentrics and depth per
pixel (`Fragments.bary`, `.depth`) are computed on use only: shading interpolates with the
driver's planes instead.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .errors import InputError
from .fp32 import fma, fmuladd, mat_vec, mul
from .xla import ahead, fence, jit, release_near_map_limit

SUBPIXEL_BITS = 8
ONE = 1 << SUBPIXEL_BITS  # one pixel in fixed point
HALF = ONE // 2
DEPTH_BITS = 24
DEPTH_MAX = (1 << DEPTH_BITS) - 1
SUB_TRIS = 8  # room for the up to 7 triangles one clipped triangle becomes (order key = 8 t + j)
_EMPTY = np.int64(np.iinfo(np.int64).max)
_CHUNK = 1 << 20  # samples evaluated at once by one kernel step

# The tie rule as llvmpipe applies it in GL's y-up window coordinates (found by experiment,
# kept as tests in tests/test_raster_rules.py). For a counter-clockwise triangle, whose
# interior lies left of each directed edge a -> b, a sample exactly on an edge (edge
# function == 0) is covered iff the edge is
#   a left edge: it runs downwards, dy < 0; or
#   a bottom edge: horizontal with the interior above it, which counter-clockwise means dx > 0.
# Right edges and horizontal top edges do not own their samples. This is Direct3D's and the GL
# conformance rasterizer's "top-left" rule stated in y-down coordinates; in GL's y-up window
# coordinates it reads bottom-left. Winding does not matter (both are reordered CCW first).
TIE_RULE = "bottom-left"


# --- vertex stage ---------------------------------------------------------------------------


@jit
def clip_positions(vertices, mv, proj):
    """(V, 3) object-space positions -> (V, 4) clip space, ``uPMatrix * (uMVMatrix * vec4(p, 1))``."""
    v = jnp.concatenate([vertices, jnp.ones_like(vertices[:, :1])], axis=1)
    return mat_vec(proj, mat_vec(mv, v))


# --- clipping -------------------------------------------------------------------------------

# Mesa's clip planes in its order (draw_context.c), as (axis, sign): the plane keeps
# ``sign * v[axis] <= w``: +x, -x, +y, -y, near (z >= -w), far (z <= w). llvmpipe enables
# clipping with no guard band, so x and y are clipped at the viewport itself; that also keeps
# window coordinates within [0, size] and the fixed-point edge functions exact.
PLANES = ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0), (2, -1.0), (2, 1.0))
_NMAX = 3 + len(PLANES)  # a triangle clipped by 6 planes has at most 9 vertices
_FAN = _NMAX - 2  # ... and becomes a fan of at most 7 triangles


def _plane_dist(v, axis, sign):
    """Mesa's ``dot4(clip, plane)``: ``w - sign * v[axis]``, >= 0 inside."""
    return v[..., 3] - sign * v[..., axis]


@jit
def _tri_codes(clip, faces):
    """(T,) int8 per triangle: the OR of its vertices' outcodes (bit k: outside clip plane k),
    or -1 where all three lie outside one plane (culled). Computed on the device: only these
    bytes come back to the host, which sizes the clipping from them."""
    code = jnp.zeros(clip.shape[:1], jnp.int32)
    for k, (axis, sign) in enumerate(PLANES):
        code = code | ((_plane_dist(clip, axis, sign) < 0).astype(jnp.int32) << k)
    c = code[faces]
    culled = (c[:, 0] & c[:, 1] & c[:, 2]) != 0
    return jnp.where(culled, -1, c[:, 0] | c[:, 1] | c[:, 2]).astype(jnp.int8)


class ClipRecipe(NamedTuple):
    """How the vertices of clipped triangles derive from the original three, stage by stage.

    For each clip stage s and output slot: ``new = a + t (b - a)`` where ``fresh``, else a copy
    of slot ``a`` (a, b index the previous stage's slots). ``fan`` (7, 3) picks the final fan.
    Applying the recipe to any per-vertex attribute gives exactly the driver's clipped values.
    """

    a: jax.Array  # (S, N, 9) int32
    b: jax.Array  # (S, N, 9) int32
    t: jax.Array  # (S, N, 9) float32
    fresh: jax.Array  # (S, N, 9) bool: a new vertex made at this stage
    new_vertex: jax.Array  # (N, 7, 3) bool: the fan vertex is a new (clipped) vertex
    valid: jax.Array  # (N, 7) bool: fan triangle exists


def _lerp(a, t, b):
    """Mesa's ``LINTERP(t, out, in) = out + t * (in - out)`` in float32, unfused."""
    return a + mul(t[..., None], b - a)


def apply_recipe(recipe: ClipRecipe, corner):
    """(N, 3, C) attribute at the original corners -> (N, 7, 3, C) at the clipped fans' corners."""
    n, _, c = corner.shape
    poly = jnp.zeros((n, _NMAX, c), corner.dtype).at[:, :3].set(corner)
    for s in range(recipe.a.shape[0]):
        a = jnp.take_along_axis(poly, recipe.a[s][..., None], axis=1)
        b = jnp.take_along_axis(poly, recipe.b[s][..., None], axis=1)
        poly = jnp.where(recipe.fresh[s][..., None], _lerp(a, recipe.t[s], b), a)
    j = jnp.arange(1, _NMAX - 1)
    fan = jnp.stack([j, j + 1, jnp.zeros_like(j)], axis=1)  # Mesa's emit_poly: (p[i-1], p[i], p[0])
    return poly[:, fan]


@jax.jit  # also called inside `_prepare`: a nested jit takes no compiler options
def clip_triangles(tri_clip, mask):
    """Clip triangles against the view volume with the arithmetic of Mesa's clipper.

    tri_clip: (N, 3, 4) float32 clip-space vertices; mask: (N,) int32 the OR of the three
    vertices' outcodes (only those planes are applied, as in Mesa). Sutherland-Hodgman per
    plane; the new vertex on an edge is interpolated from the end nearer the plane (Mesa 22's
    choice, which also makes an edge shared by two triangles clip identically in both).
    Returns (recipe, fan positions (N, 7, 3, 4)).
    """
    n = tri_clip.shape[0]
    poly = jnp.zeros((n, _NMAX, 4), tri_clip.dtype).at[:, :3].set(tri_clip)
    count = jnp.full((n,), 3, jnp.int32)
    slots = jnp.arange(_NMAX)[None, :]
    rows = jnp.arange(n)[:, None]
    stages = []
    for k, (axis, sign) in enumerate(PLANES):
        active = ((mask >> k) & 1).astype(bool) & (count >= 3)
        nxt_i = jnp.where(slots + 1 < count[:, None], slots + 1, 0)
        prev, nxt = poly, jnp.take_along_axis(poly, nxt_i[..., None], axis=1)
        d_p, d_v = _plane_dist(prev, axis, sign), _plane_dist(nxt, axis, sign)
        live = slots < count[:, None]
        in_p, in_v = d_p >= 0, d_v >= 0
        anchor_v = jnp.where(in_p, -d_v < d_p, ~(-d_p < d_v))
        denom = d_v - d_p
        denom = jnp.where(denom != 0, denom, 1.0)
        t = jnp.where(anchor_v, d_v / denom, -d_p / denom)
        ia = jnp.where(anchor_v, nxt_i, slots)
        ib = jnp.where(anchor_v, slots, nxt_i)
        emit_p = live & in_p
        emit_x = live & (in_p != in_v)
        # candidates in output order: slot i's own vertex, then the new one on edge (i, i+1)
        cand_a = jnp.stack([jnp.broadcast_to(slots, (n, _NMAX)), ia], axis=2).reshape(n, 2 * _NMAX)
        cand_b = jnp.stack([jnp.broadcast_to(slots, (n, _NMAX)), ib], axis=2).reshape(n, 2 * _NMAX)
        cand_t = jnp.stack([jnp.zeros_like(t), t], axis=2).reshape(n, 2 * _NMAX)
        cand_f = jnp.stack([jnp.zeros_like(emit_x), jnp.ones_like(emit_x)], axis=2).reshape(n, 2 * _NMAX)
        emit = jnp.stack([emit_p, emit_x], axis=2).reshape(n, 2 * _NMAX)
        pos = jnp.where(emit, jnp.cumsum(emit, axis=1) - 1, _NMAX)  # out of range: dropped
        put = lambda cand, fill: jnp.full((n, _NMAX), fill, cand.dtype).at[rows, pos].set(cand, mode="drop")  # noqa: E731
        a, b, tt, fr = put(cand_a, 0), put(cand_b, 0), put(cand_t, 0.0), put(cand_f, False)
        # an inactive stage copies every slot unchanged
        a = jnp.where(active[:, None], a, slots)
        b = jnp.where(active[:, None], b, slots)
        fr = fr & active[:, None]
        count = jnp.where(active, jnp.sum(emit, axis=1), count).astype(jnp.int32)
        stage = (a, b, tt, fr)
        stages.append(stage)
        pa = jnp.take_along_axis(poly, a[..., None], axis=1)
        pb = jnp.take_along_axis(poly, b[..., None], axis=1)
        poly = jnp.where(fr[..., None], _lerp(pa, tt, pb), pa)
    a, b, tt, fr = (jnp.stack(x) for x in zip(*stages))
    # which final slots are new vertices: follow copies back through the stages
    new = jnp.zeros((n, _NMAX), bool)
    for s in range(len(PLANES)):
        new = jnp.where(fr[s], True, jnp.take_along_axis(new, a[s], axis=1))
    j = jnp.arange(1, _NMAX - 1)
    fan = jnp.stack([j, j + 1, jnp.zeros_like(j)], axis=1)
    valid = (j[None, :] + 1) < count[:, None]
    recipe = ClipRecipe(a, b, tt, fr, new[:, fan], valid)
    return recipe, poly[:, fan]


def _no_clip(dtype):
    """`clip_triangles`' outputs for no triangle: an empty recipe and no fan positions."""
    stages = (len(PLANES), 0, _NMAX)  # slot indices in the default integer type, as `clip_triangles` gives them
    recipe = ClipRecipe(jnp.zeros(stages, int), jnp.zeros(stages, int), jnp.zeros(stages, dtype),
                        jnp.zeros(stages, bool), jnp.zeros((0, _FAN, 3), bool), jnp.zeros((0, _FAN), bool))
    return recipe, jnp.zeros((0, _FAN, 3, 4), dtype)


# --- setup: window coordinates, snapping, vertex order, sample boxes --------------------------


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
    snapped: jax.Array  # (P, 6) float32 the corners X0 X1 X2 Y0 Y1 Y2 in 1/256 pixel, counter-clockwise (`_edge_table`)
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
def _setup(c: _Corners, *, width, height):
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


# --- coverage and depth ---------------------------------------------------------------------


def _tie_bias(X, Y):
    """(..., 3) 0 for edges that own their samples under the tie rule, -1 for the others."""
    out = []
    for a, b in ((1, 2), (2, 0), (0, 1)):
        dx, dy = X[..., b] - X[..., a], Y[..., b] - Y[..., a]
        owns = (dy < 0) | ((dy == 0) & (dx > 0))  # TIE_RULE, bottom-left in y-up coordinates
        out.append(jnp.where(owns, 0.0, -1.0).astype(X.dtype))
    return out


def _edge_table(X, Y):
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


def _depth_key(z):
    """Window z -> the 24-bit depth buffer value: round-half-even of fp32(z * (2^24 - 1))."""
    q = jnp.round(mul(jnp.clip(z, 0.0, 1.0), jnp.full(z.shape, DEPTH_MAX, jnp.float32)))
    # through int32 (exact: below 2^24), since float32 -> int64 has no vector instruction
    # before AVX-512 and XLA's loop converts one value at a time (sphere 100k at 1024x1024:
    # 1.3 ms of 67)
    return q.astype(jnp.int32).astype(jnp.int64)


# A band is up to BAND consecutive rows of one primitive's box, and its samples are exactly
# the covered pixels of those rows, row after row: each row's span of covered pixels follows
# from the exact edge functions (`_bands`), so no sample outside the triangle is tested.
BAND = 4
_SPAN_BITS = 16  # `_bands` packs a row's first pixel and count into one int32


@jit(quick=True)
def _bands(snapped, bbox, prim, first):
    """The bands ``(prim, first)`` (Nb,): rows ``first .. first + BAND - 1`` (counted from the
    box's first row) of primitive ``prim``'s box.

    Row j's covered pixels are i with ``e + i de_di >= 0`` for its three edge functions
    ``e = e00 + j de_dj`` (`_edge_table`): the span ``lo <= i <= hi`` with ``lo`` the largest
    ``ceil(-e / de_di)`` over edges with ``de_di > 0`` and ``hi`` the smallest
    ``floor(-e / de_di)`` over those with ``de_di < 0``, clamped to the box. The integers e and
    de_di are exact in float64 (below 2^50). The quotient is within a few float64 ulps of the
    true one (XLA may divide by a reciprocal). Where the true one is not an integer it lies
    at least 2^-32 from one, far beyond that error, and its ceil or floor is exact; where it
    is an integer, the computed one may fall just outside it, one pixel too far into the
    triangle, and the exact edge test at the pixel before puts that right.

    Returns, as `_cover` reads them: each row's first covered pixel and number of covered
    pixels packed as ``first << 16 | count`` (Nb, BAND) int32 (both are at most 8193), and the
    band's first row (Nb,) float32.
    """
    f64, f32 = jnp.float64, jnp.float32
    corners, box = snapped[prim].astype(f64), bbox[prim].astype(f64)
    e = _edge_table(corners[:, 0:3], corners[:, 3:6])  # (Nb, 9): exact, and cheaper than reading it
    j = (box[:, 2] + first)[:, None] + jnp.arange(BAND, dtype=f64)[None, :]  # (Nb, BAND)
    lo, hi = box[:, 0:1], box[:, 1:2]
    empty = (j > box[:, 3:4]) | (prim < 0)[:, None]  # padding (-1) has no samples
    for m in range(3):
        c, di, dj = e[:, 3 * m:3 * m + 1], e[:, 3 * m + 1:3 * m + 2], e[:, 3 * m + 2:3 * m + 3]
        a = c + j * dj  # the edge function at pixel (0, j): exact
        step = jnp.where(di > 0, 1.0, -1.0)  # the way i runs into the triangle
        q = -a / jnp.where(di != 0, di, 1.0)  # XLA may divide by a reciprocal: checked below
        q = jnp.clip(q, box[:, 0:1] - 1, box[:, 1:2] + 1)
        x = jnp.where(di > 0, jnp.ceil(q), jnp.floor(q))  # the bound, or its neighbour
        ok = lambda i: a + i * di >= 0  # noqa: E731  exact, |i| <= 8193
        x = jnp.where(ok(x - step), x - step, x)  # an integer quotient rounded outwards: put back
        lo = jnp.where(di > 0, jnp.maximum(lo, x), lo)
        hi = jnp.where(di < 0, jnp.minimum(hi, x), hi)
        empty = empty | ((di == 0) & (a < 0))
    n = jnp.where(empty, 0.0, jnp.maximum(hi - lo + 1, 0.0))
    lo = jnp.clip(lo, box[:, 0:1], box[:, 1:2] + 1)  # an empty row's lo is any value: keep it small
    # one output, so one loop: XLA would run the whole computation once per output
    packed = (lo.astype(jnp.int32) << _SPAN_BITS) | n.astype(jnp.int32)
    return packed, j[:, 0].astype(f32)


@jit(quick=True)
def _unpack(packed):
    """`_bands`' packed spans -> each row's first pixel and count, (Nb, BAND) float32 each."""
    return (packed >> _SPAN_BITS).astype(jnp.float32), (packed & ((1 << _SPAN_BITS) - 1)).astype(jnp.float32)


@jit(static_argnames=("area", "width", "hold"), donate_argnames=("buf",))
def _cover(buf, bands, zplane, order, idx, k0, *, area: int, width: int, hold: bool = True):
    """Depth-test the jobs ``idx`` (nchunks, n) into ``buf``.

    A job is ``area`` samples of a band (``bands``: what `_bands` returns and the bands'
    primitives), from its sample ``k0`` (nchunks, n) float32 on. Sample k of a band, for k
    below its count C, is in row r, the number of row starts S_1 .. S_{BAND-1} at or below
    k, at pixel ``first_r + k - S_r``. Padding has ``k0`` beyond any band. Covered by
    construction, a sample is drawn if it passes the depth test: LESS against the cleared
    1.0, then the lowest key wins (``zplane`` (P, 3), ``order`` (P,) the primitives').
    ``hold``: the pixel index is computed once (fenced) and the depth's pixel read back from
    it, faster to run; otherwise the rows are walked twice, faster to compile (by about 0.05 s
    a kernel: for a rasterization made once).
    """
    f32 = jnp.float32
    kf = jnp.arange(area, dtype=f32)[None, :]
    lo, n, row0, prim = bands

    def step(buf, job):
        ids, start = job
        ids = jnp.maximum(ids, 0)
        p, lo_b, n_b = prim[ids], lo[ids], n[ids]  # (n,), (n, BAND), (n, BAND)
        s = [jnp.zeros_like(n_b[:, :1])]  # per job: where each row starts (S_r)
        for r in range(1, BAND + 1):
            s.append(s[-1] + n_b[:, r - 1:r])
        k = start[:, None] + kf
        pi, pj = k + lo_b[:, :1], jnp.broadcast_to(row0[ids][:, None], k.shape)
        for r in range(1, BAND):
            passed = k >= s[r]
            pi = pi + jnp.where(passed, (lo_b[:, r:r + 1] - s[r]) - (lo_b[:, r - 1:r] - s[r - 1]), 0.0)
            pj = pj + passed.astype(f32)
        # ``hold``: the pixel's index computed once (`fence`): the scatter takes it, and the depth reads
        # the pixel back from it (an integer division by a constant) instead of walking the rows
        # again (the 10k sphere at 512x512: depth test 3.9 -> 3.5 ms)
        pix = pj.astype(jnp.int32) * width + pi.astype(jnp.int32)
        if hold:
            pix = fence(pix)
            pj = pix // width
            pi = pix - pj * width
        zp = zplane[p]
        z = plane_eval((zp[:, 0:1], zp[:, 1:2], zp[:, 2:3]), pi, pj)
        d = _depth_key(z)
        inside = (k < s[BAND]) & (d < DEPTH_MAX)  # LESS against the cleared depth 1.0
        # a sample that is not drawn scatters the empty key (a no-op for min) to wherever its
        # index points
        key = jnp.where(inside, (d << 32) | order[p][:, None], _EMPTY)
        return buf.at[pix.reshape(-1)].min(key.reshape(-1), mode="drop"), None

    buf, _ = lax.scan(step, buf, (idx, k0))
    return buf


class Fragments(NamedTuple):
    """Per-pixel result of rasterization, rows in GL order (row 0 = bottom).

    tri: (H, W) int32 winning triangle index, -1 where nothing was drawn.
    mask: (H, W) bool coverage.
    prim: (H, W) int32 the primitive (a triangle, or one triangle of a clipped one's fan).
    prims, recipe, clip_tri: the primitive table, the clipping recipe and the original triangle
    of each clipped slot, which `difflight.interpolate` needs to interpolate varyings exactly
    as the driver does.

    ``bary`` (H, W, 3) float32, the perspective-correct barycentrics of the triangle's three
    vertices, and ``depth`` (H, W) float32, the window depth z_w (1 where nothing was drawn),
    are computed on first use: shading does not need them (it interpolates with the driver's
    planes, `difflight.interpolate`).
    """

    tri: jax.Array
    mask: jax.Array
    prim: jax.Array
    prims: Prims
    recipe: ClipRecipe
    clip_tri: jax.Array

    @property
    def bary(self) -> jax.Array:
        return _per_pixel(self, "bary")

    @property
    def depth(self) -> jax.Array:
        return _per_pixel(self, "depth")


def _screen_weights(xs, ys, px, py):
    """Screen-space barycentrics (setup order) at pixel centres, in float64."""
    x, y = xs.astype(jnp.float64), ys.astype(jnp.float64)

    def e(a, b):
        return (x[..., b] - x[..., a]) * (py - y[..., a]) - (y[..., b] - y[..., a]) * (px - x[..., a])

    area = (x[..., 1] - x[..., 0]) * (y[..., 2] - y[..., 0]) - (x[..., 2] - x[..., 0]) * (y[..., 1] - y[..., 0])
    area = jnp.where(area != 0, area, 1.0)
    return jnp.stack([e(1, 2) / area, e(2, 0) / area, e(0, 1) / area], -1)


@jit(static_argnames=("what",))
def _per_pixel_jit(frags: Fragments, what: str):
    mask, prims, recipe, clip_tri = frags.mask.reshape(-1), frags.prims, frags.recipe, frags.clip_tri
    prim = frags.prim.reshape(-1)
    height, width = frags.mask.shape
    ntri = prims.xs.shape[0] - clip_tri.shape[0] * _FAN
    j, i = jnp.divmod(jnp.arange(width * height, dtype=jnp.int32), width)
    xs, ys, oow, perm, zp = (a[prim] for a in (prims.xs, prims.ys, prims.oow, prims.perm, prims.zplane))
    depth = plane_eval((zp[:, 0], zp[:, 1], zp[:, 2]), i, j)
    # barycentrics of the original triangle: perspective-correct weights of the setup corners,
    # mapped to prim corners, then through the clipped corners' own barycentrics
    b = _screen_weights(xs, ys, i + 0.5, j + 0.5) * oow
    b = b / jnp.sum(b, -1, keepdims=True)
    # unclipped: the setup order is a permutation of the corners that is its own inverse
    bary = jnp.take_along_axis(b, perm, axis=1)
    if clip_tri.shape[0]:
        fan_bary = apply_recipe(recipe, jnp.broadcast_to(jnp.eye(3, dtype=jnp.float32), (clip_tri.shape[0], 3, 3)))
        fan_bary = fan_bary.reshape(-1, 3, 3)
        fan = jnp.maximum(prim - ntri, 0)
        cb = jnp.take_along_axis(fan_bary[fan], perm[..., None], axis=1)  # setup order
        bary = jnp.where((prim >= ntri)[:, None], jnp.einsum("pk,pkv->pv", b, cb.astype(jnp.float64)), bary)
    shape = (height, width)
    if what == "depth":  # only the one asked for is compiled and computed
        return jnp.where(mask, depth, 1.0).astype(jnp.float32).reshape(shape)
    return jnp.where(mask[:, None], bary, 0.0).astype(jnp.float32).reshape(shape + (3,))


def _per_pixel(frags: Fragments, what: str):
    """``Fragments.bary`` or ``.depth``, computed on use."""
    with jax.enable_x64(True):
        return _per_pixel_jit(frags, what)


@jit(static_argnums=0)
def _empty(n: int):
    """The cleared depth buffer: ``n`` empty keys, made on the device."""
    return jnp.full(n, _EMPTY, jnp.int64)


@jit(static_argnames=("width", "height", "ntri"))
def _resolve(buf, clip_slot, *, width: int, height: int, ntri: int):
    """Winning keys -> (tri, mask, prim) per pixel (GL row order)."""
    mask = buf != _EMPTY
    order = jnp.where(mask, buf & 0xFFFFFFFF, 0)
    tri = (order // SUB_TRIS).astype(jnp.int32)
    sub = (order % SUB_TRIS).astype(jnp.int32)
    slot = clip_slot[tri]
    prim = jnp.where(slot >= 0, ntri + slot * _FAN + sub, tri).astype(jnp.int32)
    shape = (height, width)
    return jnp.where(mask, tri, -1).reshape(shape), mask.reshape(shape), jnp.where(mask, prim, 0).reshape(shape)


# --- driver ---------------------------------------------------------------------------------


def _pow2(n: int) -> int:
    return 1 << max(0, int(n - 1).bit_length())


def _pad(ids: np.ndarray, n: int) -> np.ndarray:
    out = np.full(n, -1, np.int32)
    out[: len(ids)] = ids
    return out


@jit(static_argnames=("width", "height"), quick=True)
def _prepare(clip, faces, direct, cl_ids, cl_mask, *, width, height):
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
        recipe, cl_pos = _no_clip(clip.dtype)
    corners = _setup_all(clip, faces, direct, cl_pos, recipe, width=width, height=height)
    # draw order: triangle t's fan triangle j has order 8 t + j
    tri_of = jnp.concatenate([jnp.arange(ntri), jnp.repeat(jnp.maximum(cl_ids, 0), _FAN)])
    sub_of = jnp.concatenate([jnp.zeros(ntri, jnp.int32), jnp.tile(jnp.arange(_FAN, dtype=jnp.int32), cl_ids.shape[0])])
    order = tri_of.astype(jnp.int64) * SUB_TRIS + sub_of
    return recipe, corners, order


# Jobs: a band of at most SINGLE samples is one job; a longer one is cut into jobs of SINGLE
# samples (and one of the rest). Jobs are grouped by their number of samples rounded up to
# `_area_class`: few kernels to compile, at most 41% padding.
SINGLE = 128  # the most samples of one job


def _shape_count(n: int, least: int = 1) -> int:
    """``n`` rounded up to a size m 2^k with m in 4..8 (at most 25% padding, few distinct shapes,
    so few compiled programs), at least ``least``."""
    k = max(0, n.bit_length() - 3)
    return max(least, -(-n >> k) << k)


def _area_class(n: np.ndarray) -> np.ndarray:
    """Samples per job, rounded up to 4, 6, 8, 12, 16, ... (3 2^k or 4 2^k): at most 41% padding
    (about 10% on average), and few compiled kernels."""
    n = np.maximum(n, 4)
    k = np.maximum(0, np.ceil(np.log2(n) - 1e-9).astype(np.int64) - 2)
    return -(-n >> k) << k  # (n > 4: 3 or 4) times 2^k


# A job's class by its number of samples (at most SINGLE): the index of its `_area_class`
AREAS = np.unique(_area_class(np.arange(SINGLE + 1)))
_CLASS = np.searchsorted(AREAS, _area_class(np.arange(SINGLE + 1))).astype(np.uint8)  # uint8: radix-sorted
# For a rasterization made once (a fit, a `renderer`): three classes, so at most three depth-test
# kernels to compile (each about 0.17 s on a process's first call) instead of up to eleven; the
# padding costs a little more, once (the rasterization of a 10k sphere at 512x512: the same
# 8 ms; a 100k sphere at 1024x1024: 32 -> 41 ms; 1M triangles: 170-181 -> 190-197 ms). The
# fragments do not depend on the grouping (a scatter-min; tests/test_raster.py compares them).
AREAS_ONCE = np.array([8, 32, SINGLE])
_CLASS_ONCE = np.searchsorted(AREAS_ONCE, np.arange(SINGLE + 1)).astype(np.uint8)
_TABLES = {False: (AREAS, _CLASS), True: (AREAS_ONCE, _CLASS_ONCE)}  # by `rasterize`'s ``once``
_PAD_K0 = np.float32(1 << 24)  # a padding job's first sample: beyond every band's count


def _band_list(nbands: np.ndarray):
    """(prim (Nb,), first row offset (Nb,)) int32 for every band of every primitive, padded
    with prim -1 (`_bands` gives padding no samples, so no jobs).

    Band k of every primitive that has one, for k = 0, 1, ...: each pass keeps the primitives
    with more bands, so the work is the number of bands (np.repeat costs several times more).
    """
    nbands = np.asarray(nbands)
    prims, firsts = [], []
    live, k = np.flatnonzero(nbands > 0).astype(np.int32), 0
    while len(live):
        prims.append(live)
        firsts.append(np.full(len(live), k * BAND, np.int32))
        k += 1
        live = live[nbands[live] > k]
    prim, first = (np.concatenate(v) if v else np.zeros(0, np.int32) for v in (prims, firsts))
    n = _shape_count(len(prim), 16)
    return _pad(prim, n), np.pad(first, (0, n - len(prim))).astype(np.int32)


def _jobs(count: np.ndarray, once: bool = False):
    """[(area, band ids (J,), first samples (J,) float32)]: the bands' jobs, grouped by class.

    count (Nb,) the bands' numbers of samples. ``once``: the classes of `AREAS_ONCE` instead of
    `AREAS`. Grouping sorts the classes, unsigned bytes: numpy radix-sorts those (twice as fast
    as signed ones, 8x a comparison sort).
    """
    areas, classes = _TABLES[once]
    count = np.asarray(count)
    band = np.flatnonzero(count).astype(np.int32)
    c = np.take(count, band)  # np.take: faster than indexing
    long = c > SINGLE
    cut = bool(long.any())
    cls = np.take(classes, np.minimum(c, SINGLE))
    k0 = np.zeros(len(band), np.float32)
    if cut:  # cut: full jobs of SINGLE samples, then the rest
        lb, lc = band[long], c[long]
        pieces = -(-lc // SINGLE)
        rb = np.repeat(lb, pieces)
        piece = np.arange(len(rb)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
        rest = np.repeat(lc, pieces) - piece * SINGLE
        band = np.concatenate([band[~long], rb])
        k0 = np.concatenate([k0[~long], (piece * SINGLE).astype(np.float32)])
        cls = np.concatenate([cls[~long], np.take(classes, np.minimum(rest, SINGLE))])
    srt = np.argsort(cls, kind="stable")
    band, k0 = np.take(band, srt), (np.take(k0, srt) if cut else k0)  # uncut: all zeros
    ends = np.searchsorted(np.take(cls, srt), np.arange(1, len(areas) + 1))  # a group ends where the next class starts
    return [(int(areas[g]), band[ends[g] - n: ends[g]], k0[ends[g] - n: ends[g]])
            for g, n in enumerate(np.diff(ends, prepend=0)) if n]


# Peak memory of rasterizing and shading, measured by tests/test_scale.py's probe (the rise of
# the peak resident size over a render): 1M triangles at 1024x1024 use about 340 MB, 250k at
# 1024x1024 about 120 MB; the estimate below is about 3x that, generous on purpose.
BYTES_PER_TRIANGLE = 400
BYTES_PER_PIXEL = 400
BYTES_OVERHEAD = 256 << 20


def estimate_bytes(ntri: int, width: int, height: int) -> int:
    """A generous estimate of the memory rendering ``ntri`` triangles at ``width x height`` needs."""
    return BYTES_PER_TRIANGLE * ntri + BYTES_PER_PIXEL * width * height + BYTES_OVERHEAD


def available_bytes() -> int:
    """Memory available to this process now (``MemAvailable``), or the physical memory."""
    try:  # one read and no line loop: this runs before every render
        fd = os.open("/proc/meminfo", os.O_RDONLY)
        try:
            data = os.read(fd, 1 << 14)
        finally:
            os.close(fd)
        at = data.find(b"MemAvailable:")
        if at >= 0:
            return int(data[at + len(b"MemAvailable:"):data.index(b"kB", at)]) * 1024
    except (OSError, ValueError):
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(ntri: int, width: int, height: int) -> None:
    """Refuse up front, with `InputError`, what would not fit in the memory at hand."""
    need, have = estimate_bytes(ntri, width, height), available_bytes()
    if need > have:
        raise InputError(f"scene: expected a scene that fits in memory: {ntri} triangles at {width}x{height} need about "
                         f"{need / 2**30:.1f} GiB, {have / 2**30:.1f} GiB available")


# Up to this many triangles, the set-up is started before the clip codes are read, as if no
# triangle needed clipping or culling, and redone in full if one did: the device need not wait
# for the host's round trip. Not where the last rasterization of as many triangles at the
# same size needed clipping (a scene drawn again mostly needs it again), nor beyond this
# size, where a wasted set-up would cost far more than the round trip.
SPECULATE = 200_000
_CLIPPED: dict = {}  # (triangles, width, height) -> the last such rasterization clipped or culled a triangle


_SEEN: set = set()  # (vertices, triangles, width, height) rasterized before in this process


def _compile_ahead(clip, faces, width: int, height: int, speculate: bool) -> None:
    """On the first rasterization of these shapes: the stages whose shapes the input fixes (the
    clip codes, the speculative set-up, the cleared buffer, the resolve) are traced here and
    compiled on `xla.ahead`'s worker, each while the next one traces (a process's first fit
    at 256x256: -0.15 s). Nothing on later ones: a traced stage costs 0.2 ms to look up again."""
    key = (len(clip), len(faces), width, height)
    if key in _SEEN:
        return
    if len(_SEEN) > 64 or release_near_map_limit():  # dropped programs: compile them ahead again
        _SEEN.clear()
    _SEEN.add(key)
    none, ntri = np.zeros(0, np.int32), len(faces)
    pending = [ahead(_tri_codes, clip, faces)[1]]
    if speculate:
        (_, corners, _), compiled = ahead(_prepare, clip, faces, None, none, none, width=width, height=height)
        pending += [compiled, ahead(_setup, corners, width=width, height=height)[1]]
    buf, compiled = ahead(_empty, width * height)
    pending += [compiled, ahead(_resolve, buf, np.zeros(ntri, np.int32), width=width, height=height, ntri=ntri)[1]]
    for compiled in pending:
        compiled.result()


def rasterize(clip, faces, width: int, height: int, once: bool = False) -> Fragments:
    """Rasterize triangles given in clip space.

    clip: (V, 4) float32 clip-space positions. faces: (F, 3) int32. width, height: viewport.
    once: the rasterization is made once (for a fit or a `renderer`), not again and again:
    fewer depth-test kernels to compile, a little more padding (`AREAS_ONCE`); the same
    fragments.
    Returns `Fragments` with rows in GL order (row 0 = bottom). Raises `InputError` up front if
    the job would not fit in the memory available (`check_memory`).
    """
    check_memory(len(faces), width, height)
    with jax.enable_x64(True):
        clip, faces = jnp.asarray(clip, jnp.float32), jnp.asarray(faces, jnp.int32)
        ntri = faces.shape[0]
        none, key = np.zeros(0, np.int32), (ntri, width, height)
        speculate = ntri <= SPECULATE and not _CLIPPED.get(key, False)
        _compile_ahead(clip, faces, width, height, speculate)  # before the first call: the codes' included
        codes = _tri_codes(clip, faces)

        def set_up(direct, cl_ids, cl_mask):  # -> recipe, prims, order
            recipe, corners, order = _prepare(clip, faces, direct, cl_ids, cl_mask, width=width, height=height)
            return recipe, _setup(corners, width=width, height=height), order

        if speculate:  # set up as if nothing needed clipping while the codes come back
            recipe, prims, order = set_up(None, none, none)
        tri_mask = np.asarray(codes).astype(np.int32)
        culled = tri_mask < 0  # all three vertices outside one plane
        needs = tri_mask > 0
        cl_ids = np.flatnonzero(needs).astype(np.int32)
        clip_slot = np.full(ntri, -1, np.int32)
        clip_slot[cl_ids] = np.arange(len(cl_ids), dtype=np.int32)
        padded, clipped = none, bool(tri_mask.any())
        if len(_CLIPPED) > 64:
            _CLIPPED.clear()
        _CLIPPED[key] = clipped
        if clipped or not speculate:
            padded = _pad(cl_ids, _pow2(len(cl_ids)) if len(cl_ids) else 0)
            cl_mask = np.where(padded >= 0, tri_mask[np.maximum(padded, 0)], 0).astype(np.int32)
            recipe, prims, order = set_up(~culled & ~needs, padded, cl_mask)
        buf = _empty(width * height)  # cleared while the host lists the bands
        band_prim, band_first = _band_list(np.asarray(prims.nbands))
        packed, row0 = _bands(prims.snapped, prims.bbox, band_prim, band_first)
        bands = (*_unpack(packed), row0, band_prim)
        # the counts on the host, from the spans it reads anyway: on the device the sum would
        # be a loop of its own that recomputes every span
        rows = np.asarray(packed) & ((1 << _SPAN_BITS) - 1)
        count = rows[:, 0].copy()
        for r in range(1, BAND):  # column adds: numpy's sum along a short axis costs several times more
            count += rows[:, r]
        for area, ids, k0 in _jobs(count, once):
            nchunks = -(-len(ids) * area // _CHUNK)  # steps of at most _CHUNK samples
            n = _shape_count(-(-len(ids) // nchunks))
            grid = _pad(ids, n * nchunks).reshape(nchunks, n)
            starts = np.full(n * nchunks, _PAD_K0, np.float32)
            starts[: len(ids)] = k0
            buf = _cover(buf, bands, prims.zplane, order, grid, starts.reshape(nchunks, n), area=area, width=width,
                         hold=not once)
        tri, mask, prim = _resolve(buf, clip_slot, width=width, height=height, ntri=ntri)
        return Fragments(tri, mask, prim, prims, recipe, jax.device_put(np.maximum(padded, 0)))  # jnp.asarray: a program
