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
* Coverage: edge functions evaluated exactly in 64-bit integers on the snapped coordinates
  (products of 24-bit numbers need 48 bits). Triangles of either winding are drawn (no
  culling); a clockwise one is reordered counter-clockwise first, so an edge shared by two
  triangles is always evaluated from the same two endpoints.
* Tie rule (a sample exactly on an edge), in GL's y-up window coordinates: `TIE_RULE`,
  established against llvmpipe by ``tests/test_raster_rules.py``.
* Depth: ``z_w`` interpolated linearly in window space, quantized to the 24-bit depth buffer,
  test LESS against the cleared value 1.0; on equal depth the triangle drawn first (lower
  index) wins. Depth and draw order are packed into one int64 key and resolved by a
  scatter-min, which is order independent.
* Barycentrics: screen-space weights from the exact edge functions, made perspective-correct
  with ``1/w``: ``b'_i = (b_i / w_i) / sum_j (b_j / w_j)``.

Cost: each triangle is tested only against the pixels of its own bounding box. Triangles are
grouped on the host by the power-of-two size of their box, and each group is one compiled
kernel over windows of that size (padded group sizes are powers of two too, so a turning mesh
reuses the compiled kernels). Work follows triangles + covered pixels, not triangles x pixels.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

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


class Fragments(NamedTuple):
    """Per-pixel result of rasterization, rows in GL order (row 0 = bottom).

    tri: (H, W) int32 winning triangle index, -1 where nothing was drawn.
    bary: (H, W, 3) float32 perspective-correct barycentrics of the triangle's three vertices.
    depth: (H, W) float32 window-space depth z_w in [0, 1] (1 where nothing was drawn).
    mask: (H, W) bool coverage.
    """

    tri: jax.Array
    bary: jax.Array
    depth: jax.Array
    mask: jax.Array


# --- vertex stage ---------------------------------------------------------------------------


def _mat_vec(m, v):
    """``m * v`` for a 4x4 matrix and (N, 4) vectors, summed left to right in float32 like GLSL."""
    return v[:, 0:1] * m[:, 0] + v[:, 1:2] * m[:, 1] + v[:, 2:3] * m[:, 2] + v[:, 3:4] * m[:, 3]


@jax.jit
def clip_positions(vertices, mv, proj):
    """(V, 3) object-space positions -> (V, 4) clip space, ``uPMatrix * (uMVMatrix * vec4(p, 1))``."""
    v = jnp.concatenate([vertices, jnp.ones_like(vertices[:, :1])], axis=1)
    return _mat_vec(proj, _mat_vec(mv, v))


# --- clipping -------------------------------------------------------------------------------


def _planes(width: int, height: int):
    """(axis, sign, g) for each clip plane ``sign * v[axis] <= g * w``, in llvmpipe's order.

    Mesa's draw module (which llvmpipe uses without a guard band) clips against the view volume
    in plane order +x, -x, +y, -y, near (z >= -w), far (z <= w). Clipping x and y at the
    viewport itself also keeps window coordinates within [0, size], so that the fixed-point
    edge functions stay exact.
    """
    return ((0, 1.0, 1.0), (0, -1.0, 1.0), (1, 1.0, 1.0), (1, -1.0, 1.0), (2, -1.0, 1.0), (2, 1.0, 1.0))


def _outcodes(clip: np.ndarray, width: int, height: int) -> np.ndarray:
    """(V,) bit k set where a vertex lies outside clip plane k."""
    code = np.zeros(len(clip), np.int32)
    for k, (axis, sign, g) in enumerate(_planes(width, height)):
        code |= (sign * clip[:, axis] > g * clip[:, 3]).astype(np.int32) << k
    return code


@functools.partial(jax.jit, static_argnames=("width", "height"))
def clip_triangles(tri_clip, *, width: int, height: int):
    """Clip triangles against the view volume (Sutherland-Hodgman, Mesa's plane order).

    tri_clip: (N, 3, 4) float32 clip-space vertices of N triangles.
    Returns (pos (N, 7, 3, 4), bary (N, 7, 3, 3), valid (N, 7)): each triangle as a fan of up to
    7 triangles, their vertices' clip positions and barycentrics in the original triangle.
    """
    n = tri_clip.shape[0]
    nmax = 3 + 6  # a triangle clipped by 6 planes has at most 9 vertices
    eye3 = jnp.broadcast_to(jnp.eye(3, dtype=tri_clip.dtype), (n, 3, 3))
    poly = jnp.zeros((n, nmax, 7), tri_clip.dtype).at[:, :3].set(jnp.concatenate([tri_clip, eye3], -1))
    count = jnp.full((n,), 3, jnp.int32)
    rows = jnp.arange(n)[:, None]
    for axis, sign, g in _planes(width, height):
        cur = poly
        nxt_i = jnp.arange(nmax)[None, :] + 1
        nxt_i = jnp.where(nxt_i < count[:, None], nxt_i, 0)
        nxt = jnp.take_along_axis(poly, nxt_i[..., None], axis=1)
        dist = lambda p: g * p[..., 3] - sign * p[..., axis]  # noqa: E731
        d_c, d_n = dist(cur), dist(nxt)
        live = jnp.arange(nmax)[None, :] < count[:, None]
        in_c, in_n = d_c >= 0, d_n >= 0
        # As Mesa's clipper: the new vertex is interpolated from the *outside* end,
        # ``out + t (in - out)`` with ``t = d_out / (d_out - d_in)``, so an edge shared by two
        # triangles yields the same new vertex in both.
        o = jnp.where(in_c[..., None], nxt, cur)
        i = jnp.where(in_c[..., None], cur, nxt)
        d_o, d_i = jnp.where(in_c, d_n, d_c), jnp.where(in_c, d_c, d_n)
        denom = d_o - d_i
        t = d_o / jnp.where(denom != 0, denom, 1.0)
        x = o + t[..., None] * (i - o)
        emit_c = live & in_c
        emit_x = live & (in_c != in_n)
        cand = jnp.stack([cur, x], axis=2).reshape(n, 2 * nmax, 7)
        emit = jnp.stack([emit_c, emit_x], axis=2).reshape(n, 2 * nmax)
        pos = jnp.cumsum(emit, axis=1) - 1
        pos = jnp.where(emit, pos, nmax)  # out of range: dropped
        poly = jnp.zeros_like(poly).at[rows, pos].set(cand, mode="drop")
        count = jnp.sum(emit, axis=1).astype(jnp.int32)
    j = jnp.arange(1, nmax - 1)  # fan (0, j, j + 1)
    idx = jnp.stack([jnp.zeros_like(j), j, j + 1], axis=1)  # (7, 3)
    fan = poly[:, idx]  # (N, 7, 3, 7)
    valid = (j[None, :] + 1) < count[:, None]
    return fan[..., :4], fan[..., 4:], valid


# --- setup: window coordinates, snapping, bounding boxes -------------------------------------


class _Prims(NamedTuple):
    X: jax.Array  # (P, 3) int64 snapped window x, 1/256 pixel: coverage
    Y: jax.Array  # (P, 3) int64
    xw: jax.Array  # (P, 3) float32 window x before snapping: depth and attributes
    yw: jax.Array  # (P, 3) float32
    z: jax.Array  # (P, 3) float32 window z
    inv_w: jax.Array  # (P, 3) float32 1 / clip w
    bary: jax.Array  # (P, 3, 3) barycentrics of each vertex in the original triangle
    area: jax.Array  # (P,) int64 twice the signed area (> 0 after reordering)
    bbox: jax.Array  # (P, 4) int32 sample index box i0, i1, j0, j1 (inclusive)
    valid: jax.Array  # (P,) bool


def _setup(pos, bary, valid, width, height):
    """Window coordinates, snapping, orientation and sample boxes for (P, 3, 4) clip positions."""
    w = pos[..., 3]
    inv_w = jnp.float32(1.0) / jnp.where(valid[:, None], w, 1.0).astype(jnp.float32)
    hw, hh = jnp.float32(width / 2), jnp.float32(height / 2)
    xw = (pos[..., 0] * inv_w) * hw + hw
    yw = (pos[..., 1] * inv_w) * hh + hh
    zw = (pos[..., 2] * inv_w) * jnp.float32(0.5) + jnp.float32(0.5)
    X = jnp.round(xw * jnp.float32(ONE)).astype(jnp.int64)
    Y = jnp.round(yw * jnp.float32(ONE)).astype(jnp.int64)
    area = (X[:, 1] - X[:, 0]) * (Y[:, 2] - Y[:, 0]) - (X[:, 2] - X[:, 0]) * (Y[:, 1] - Y[:, 0])
    # Counter-clockwise order for every triangle: swap vertices 1 and 2 of clockwise ones.
    cw = area < 0
    perm = jnp.where(cw[:, None], jnp.array([0, 2, 1]), jnp.array([0, 1, 2]))
    take = lambda a: jnp.take_along_axis(a, perm.reshape(perm.shape + (1,) * (a.ndim - 2)), axis=1)  # noqa: E731
    X, Y, xw, yw, zw, inv_w, bary = (take(a) for a in (X, Y, xw, yw, zw, inv_w, bary))
    area = jnp.abs(area)
    i0 = (jnp.min(X, 1) - HALF + ONE - 1) // ONE
    i1 = (jnp.max(X, 1) - HALF) // ONE
    j0 = (jnp.min(Y, 1) - HALF + ONE - 1) // ONE
    j1 = (jnp.max(Y, 1) - HALF) // ONE
    i0, j0 = jnp.maximum(i0, 0), jnp.maximum(j0, 0)
    i1, j1 = jnp.minimum(i1, width - 1), jnp.minimum(j1, height - 1)
    valid = valid & (area > 0) & (i1 >= i0) & (j1 >= j0)
    bbox = jnp.stack([i0, i1, j0, j1], axis=1).astype(jnp.int32)
    return _Prims(X, Y, xw, yw, zw, inv_w, bary, area, bbox, valid)


@functools.partial(jax.jit, static_argnames=("width", "height"))
def _setup_all(clip, faces, direct, cl_pos, cl_bary, cl_valid, *, width, height):
    """Primitives: every input triangle (valid where drawn unclipped), then the clipped fans."""
    tri_pos = clip[faces]  # (T, 3, 4)
    eye3 = jnp.broadcast_to(jnp.eye(3, dtype=clip.dtype), tri_pos.shape[:1] + (3, 3))
    pos = jnp.concatenate([tri_pos, cl_pos.reshape(-1, 3, 4)], axis=0)
    bary = jnp.concatenate([eye3, cl_bary.reshape(-1, 3, 3)], axis=0)
    valid = jnp.concatenate([direct, cl_valid.reshape(-1)], axis=0)
    return _setup(pos, bary, valid, width, height)


# --- coverage and depth ---------------------------------------------------------------------


def _edges(X, Y, sx, sy):
    """Edge functions of the three edges (v1->v2, v2->v0, v0->v1) at samples; int64, exact."""
    def e(a, b):
        return (X[..., b] - X[..., a]) * (sy - Y[..., a]) - (Y[..., b] - Y[..., a]) * (sx - X[..., a])

    return e(1, 2), e(2, 0), e(0, 1)


def _tie_bias(X, Y):
    """(..., 3) 0 for edges that own their samples under the tie rule, -1 for the others."""
    out = []
    for a, b in ((1, 2), (2, 0), (0, 1)):
        dx, dy = X[..., b] - X[..., a], Y[..., b] - Y[..., a]
        owns = (dy < 0) | ((dy == 0) & (dx > 0))  # TIE_RULE, bottom-left in y-up coordinates
        out.append(jnp.where(owns, 0, -1).astype(jnp.int64))
    return out


def _screen_weights(xw, yw, px, py):
    """Screen-space barycentrics at samples from the *unsnapped* window positions, in float64.

    llvmpipe sets up depth and attribute planes from the float vertex positions; only coverage
    uses the snapped ones. xw, yw: (..., 3); px, py: sample positions in pixels.
    """
    x, y = xw.astype(jnp.float64), yw.astype(jnp.float64)

    def e(a, b):
        return (x[..., b] - x[..., a]) * (py - y[..., a]) - (y[..., b] - y[..., a]) * (px - x[..., a])

    area = (x[..., 1] - x[..., 0]) * (y[..., 2] - y[..., 0]) - (x[..., 2] - x[..., 0]) * (y[..., 1] - y[..., 0])
    area = jnp.where(area != 0, area, 1.0)
    return e(1, 2) / area, e(2, 0) / area, e(0, 1) / area


def _depth_key(z):
    """Window z in [0, 1] -> the 24-bit depth buffer value."""
    return jnp.round(jnp.clip(z, 0.0, 1.0) * jnp.float32(DEPTH_MAX)).astype(jnp.int64)


@functools.partial(jax.jit, static_argnames=("sx", "sy", "width", "height"), donate_argnames=("buf",))
def _cover(buf, prims: _Prims, order, idx, *, sx: int, sy: int, width: int, height: int):
    """Depth-test the triangles ``idx`` (nchunks, n) over (sy, sx) windows into ``buf``."""
    ii = jnp.arange(sx, dtype=jnp.int32)
    jj = jnp.arange(sy, dtype=jnp.int32)

    def step(buf, ids):
        ok = ids >= 0
        ids = jnp.where(ok, ids, 0)
        X, Y, z, bb = prims.X[ids], prims.Y[ids], prims.z[ids], prims.bbox[ids]
        xw, yw = prims.xw[ids], prims.yw[ids]
        ok = ok & prims.valid[ids]
        pi = bb[:, 0, None, None] + ii[None, None, :]  # (n, 1, sx)
        pj = bb[:, 2, None, None] + jj[None, :, None]  # (n, sy, 1)
        inside_box = ok[:, None, None] & (pi <= bb[:, 1, None, None]) & (pj <= bb[:, 3, None, None])
        px = pi.astype(jnp.int64) * ONE + HALF
        py = pj.astype(jnp.int64) * ONE + HALF
        Xb, Yb = X[:, None, None, :], Y[:, None, None, :]
        e0, e1, e2 = _edges(Xb, Yb, px, py)
        b0, b1, b2 = _tie_bias(Xb, Yb)
        inside = inside_box & (e0 + b0 >= 0) & (e1 + b1 >= 0) & (e2 + b2 >= 0)
        w0, w1, w2 = _screen_weights(xw[:, None, None, :], yw[:, None, None, :], pi + 0.5, pj + 0.5)
        zs = w0 * z[:, None, None, 0] + w1 * z[:, None, None, 1] + w2 * z[:, None, None, 2]
        d = _depth_key(zs.astype(jnp.float32))
        inside = inside & (d < DEPTH_MAX)  # LESS against the cleared depth 1.0
        key = (d << 32) | order[ids][:, None, None].astype(jnp.int64)
        pix = jnp.where(inside, pj * width + pi, width * height)
        return buf.at[pix.reshape(-1)].min(key.reshape(-1), mode="drop"), None

    buf, _ = lax.scan(step, buf, idx)
    return buf


@functools.partial(jax.jit, static_argnames=("width", "height", "ntri"))
def _resolve(buf, prims: _Prims, clip_slot, *, width: int, height: int, ntri: int):
    """Winning keys -> `Fragments` (GL row order)."""
    mask = buf != _EMPTY
    order = jnp.where(mask, buf & 0xFFFFFFFF, 0)
    tri = (order // SUB_TRIS).astype(jnp.int32)
    sub = (order % SUB_TRIS).astype(jnp.int32)
    slot = clip_slot[tri]
    prim = jnp.where(slot >= 0, ntri + slot * 7 + sub, tri)
    xw, yw, z, inv_w, bary = (a[prim] for a in (prims.xw, prims.yw, prims.z, prims.inv_w, prims.bary))
    j, i = jnp.divmod(jnp.arange(width * height), width)
    b = jnp.stack(_screen_weights(xw, yw, i + 0.5, j + 0.5), -1)
    depth = jnp.sum(b * z, -1)
    bw = b * inv_w
    bp = bw / jnp.sum(bw, -1, keepdims=True)
    bary_orig = jnp.einsum("pk,pkv->pv", bp, bary)
    tri = jnp.where(mask, tri, -1)
    bary_orig = jnp.where(mask[:, None], bary_orig, 0.0)
    depth = jnp.where(mask, depth, 1.0)
    shape = (height, width)
    return Fragments(tri.reshape(shape), bary_orig.astype(jnp.float32).reshape(shape + (3,)),
                     depth.astype(jnp.float32).reshape(shape), mask.reshape(shape))


# --- driver ---------------------------------------------------------------------------------


def _pow2(n: int) -> int:
    return 1 << max(0, int(n - 1).bit_length())


def _pad(ids: np.ndarray, n: int) -> np.ndarray:
    out = np.full(n, -1, np.int32)
    out[: len(ids)] = ids
    return out


def rasterize(clip, faces, width: int, height: int) -> Fragments:
    """Rasterize triangles given in clip space.

    clip: (V, 4) float32 clip-space positions. faces: (F, 3) int32. width, height: viewport.
    Returns `Fragments` with rows in GL order (row 0 = bottom).
    """
    with jax.enable_x64(True):
        clip = jnp.asarray(clip, jnp.float32)
        faces_np = np.asarray(faces, np.int32)
        ntri = len(faces_np)
        code = _outcodes(np.asarray(clip), width, height)[faces_np]  # (T, 3)
        culled = (code[:, 0] & code[:, 1] & code[:, 2]) != 0  # all outside one plane
        needs = ~culled & ((code[:, 0] | code[:, 1] | code[:, 2]) != 0)
        direct = ~culled & ~needs
        cl_ids = np.flatnonzero(needs).astype(np.int32)
        clip_slot = np.full(ntri, -1, np.int32)
        clip_slot[cl_ids] = np.arange(len(cl_ids), dtype=np.int32)
        ncl = _pow2(len(cl_ids)) if len(cl_ids) else 0
        faces_j = jnp.asarray(faces_np)
        if ncl:
            padded = _pad(cl_ids, ncl)
            cl_tri = clip[faces_j[jnp.maximum(padded, 0)]]
            cl_pos, cl_bary, cl_valid = clip_triangles(cl_tri, width=width, height=height)
            cl_valid = cl_valid & jnp.asarray(padded >= 0)[:, None]
        else:
            cl_pos = jnp.zeros((0, 7, 3, 4), jnp.float32)
            cl_bary = jnp.zeros((0, 7, 3, 3), jnp.float32)
            cl_valid = jnp.zeros((0, 7), bool)
        prims = _setup_all(clip, faces_j, jnp.asarray(direct), cl_pos, cl_bary, cl_valid, width=width, height=height)
        # Draw order: triangle t's sub-triangle j has order 8 t + j.
        tri_of = np.concatenate([np.arange(ntri), np.repeat(_pad(cl_ids, ncl), 7)]).astype(np.int64)
        sub_of = np.concatenate([np.zeros(ntri, np.int64), np.tile(np.arange(7), ncl)])
        order = jnp.asarray(tri_of * SUB_TRIS + sub_of)
        bbox = np.asarray(prims.bbox)
        valid = np.asarray(prims.valid)
        buf = jnp.full((width * height,), _EMPTY, jnp.int64)
        ids = np.flatnonzero(valid)
        if len(ids):
            bw = bbox[ids, 1] - bbox[ids, 0] + 1
            bh = bbox[ids, 3] - bbox[ids, 2] + 1
            cls_w = np.left_shift(1, np.ceil(np.log2(bw)).astype(np.int64))
            cls_h = np.left_shift(1, np.ceil(np.log2(bh)).astype(np.int64))
            key = cls_w * (1 << 20) + cls_h
            srt = np.argsort(key, kind="stable")
            keys, starts = np.unique(key[srt], return_index=True)
            ends = np.append(starts[1:], len(srt))
            for k, s, e in zip(keys, starts, ends):
                sx, sy = int(k >> 20), int(k & ((1 << 20) - 1))
                members = ids[srt[s:e]].astype(np.int32)
                per = max(1, _CHUNK // (sx * sy))
                n = min(_pow2(len(members)), _pow2(per))
                nchunks = _pow2(-(-len(members) // n))
                grid = _pad(members, n * nchunks).reshape(nchunks, n)
                buf = _cover(buf, prims, order, jnp.asarray(grid), sx=sx, sy=sy, width=width, height=height)
        return _resolve(buf, prims, jnp.asarray(clip_slot), width=width, height=height, ntri=ntri)
