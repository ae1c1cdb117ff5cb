"""Stage 4: interpolation of varyings, and the three interpolation models.

A varying (a per-vertex attribute) is interpolated at each pixel exactly as the driver does
it: perspective-correct, ``plane(a/w) * (1 / plane(1/w))``, with llvmpipe's plane set-up and
float32 rounding (`difflight.triangles.plane_coefficients`, `plane_eval`), and through the clipper's arithmetic
where a triangle was clipped. The interpolation models decide *where* the reflection model
runs (docs/conventions.md, "Interpolation models"):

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

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .clipping import ClipRecipe, apply_recipe
from .fp32 import inv_length, mat_vec, mul, normalize, scale_unit
from .fragments import Fragments
from .schedule import shape_count
from .triangles import plane_eval, plane_from_geometry, plane_geometry
from .xla import fence, jit

INTERPS = ("gouraud", "phong", "flat")


class PixelSetup(NamedTuple):
    """What interpolating a varying needs, computed once per scene.

    The covered pixels are compacted into a list of N fragments (N = the covered count rounded
    up to m 2^k, m in 4..8, so that shapes, and compiled programs, change rarely); all per-pixel
    work runs on that list. Per fragment: valid (N,) bool; pix (N,) int32 the GL-order linear
    pixel index (H W for padding); top (N,) the same pixel's index in the image, top row
    first; prim (N,) the drawn primitive's index in ``vis``; i, j (N,) int32 pixel indices;
    inv_w (N,) ``1 / plane(1/w)``, shared by every varying. Per visible
    primitive (the Q primitives some fragment shows, of P = T triangles + 7 per clipped
    triangle; Q rounded up like N): vis (Q,) its index among the P; geom (Q, 6) the
    attribute-independent part of the plane set-up (`difflight.triangles.plane_geometry`); oow
    (Q, 3) the corners' 1/w in the driver's setup order; perm (Q, 3) setup-order corner ->
    primitive corner. recipe and clip_tri: the clipping recipe and the original triangle of
    each clipped slot. Per-primitive work thus follows the visible primitives, not the mesh.
    """

    valid: jax.Array
    pix: jax.Array
    top: jax.Array
    prim: jax.Array
    vis: jax.Array
    i: jax.Array
    j: jax.Array
    inv_w: jax.Array
    geom: jax.Array
    oow: jax.Array
    perm: jax.Array
    recipe: ClipRecipe
    clip_tri: jax.Array


class FragmentList(NamedTuple):
    """The covered pixels and what they show (numpy, int32): listed on the host, the visible
    primitives found on the device meanwhile (`_visible`).

    pix (N,) GL-order linear pixel indices, padded with H W; vis (Q,) the visible primitives,
    sorted, padded with 0; rank (P,) each primitive's index into ``vis`` (0 where it is not
    visible), which maps each fragment's primitive onto ``vis`` on the device; verts (M,) the
    mesh vertices those primitives use (their triangles', and every clipped triangle's),
    padded with 0; vrank (V,) each mesh vertex's index into ``verts`` (0 where it is not among
    them), which maps the mesh's triangles onto ``verts`` on the device. The vertex stage runs
    on ``verts`` only.
    """

    pix: np.ndarray
    vis: np.ndarray
    rank: np.ndarray
    verts: np.ndarray
    vrank: np.ndarray


@functools.lru_cache(maxsize=8)
def _iota(n: int) -> np.ndarray:
    """0 .. n - 1 as int32, read-only (shared by every rasterization of ``n`` pixels)."""
    out = np.arange(n, dtype=np.int32)
    out.flags.writeable = False
    return out


def _ranks(seen: np.ndarray):
    """The indices where ``seen`` (bool) holds, and each index's rank among them."""
    return np.flatnonzero(seen), np.maximum(np.cumsum(seen, dtype=np.int32) - 1, 0)


def _mark(n: int, ids: np.ndarray):
    """The sorted distinct ``ids`` (< n) and each id's rank among them, in linear time (no sort)."""
    return _ranks(np.bincount(ids, minlength=n) > 0)


@jit(static_argnums=2)
def _visible(prim, mask, n: int):
    """(n,) bool: the primitives that some covered pixel shows. Found on the device while the
    host lists the covered pixels, so the host waits for neither; each fragment's index into
    them is gathered on the device too (`pixel_setup`)."""
    return jnp.zeros(n, bool).at[jnp.where(mask, prim, n).reshape(-1)].set(True, mode="drop")


def fragment_list(
    frags: Fragments, faces: np.ndarray, nverts: int | None = None, any_pose: bool = False
) -> FragmentList:
    """The `FragmentList` of rasterized fragments of the triangles ``faces`` (T, 3) of a mesh
    of ``nverts`` vertices (default: as many as ``faces`` uses). any_pose: its lists padded to
    what any pose could fill (every pixel, primitive and vertex), not to what this one does, so
    that every pose of a mesh at a size shades with one compiled program."""
    faces = np.asarray(faces)
    seen = _visible(frags.prim, frags.mask, frags.prims.valid.shape[0])  # dispatched first
    mask = np.asarray(frags.mask).reshape(-1)
    pix = _iota(mask.size)[mask]  # int32 at once: half the time of flatnonzero and a cast
    vis, rank = _ranks(np.asarray(seen))
    ntri = len(faces)
    tris = np.concatenate([vis[vis < ntri], np.asarray(frags.clip_tri)]).astype(np.int64)
    if nverts is None:
        nverts = int(faces.max()) + 1 if faces.size else 1
    verts, vrank = _mark(nverts, np.take(faces, tris, axis=0).reshape(-1))
    n, q, m = len(pix), len(vis), len(verts)
    if any_pose:
        n, q, m = mask.size, max(q, int(frags.prims.valid.shape[0])), max(m, nverts)
    out = FragmentList(
        np.full(shape_count(n, 64), mask.size, np.int32),
        np.zeros(shape_count(q, 16), np.int32),
        rank,
        np.zeros(shape_count(m, 16), np.int32),
        vrank,
    )
    out.pix[: len(pix)], out.vis[: len(vis)], out.verts[: len(verts)] = pix, vis, verts
    return out


def pixel_setup(frags: Fragments, fl: FragmentList) -> PixelSetup:
    """`PixelSetup` for the fragment list ``fl`` (`fragment_list`, as device arrays)."""
    pr = frags.prims
    pix, vis = fl.pix, fl.vis
    h, w = frags.mask.shape
    valid = pix < h * w
    safe = jnp.where(valid, pix, 0)
    prim = fl.rank[frags.prim.reshape(-1)[safe]]  # each fragment's primitive, as an index into vis
    j, i = (safe // w).astype(jnp.int32), (safe % w).astype(jnp.int32)
    xs, ys, oow, perm = (a[vis] for a in (pr.xs, pr.ys, pr.oow, pr.perm))
    geom = fence(plane_geometry(xs, ys))  # once per primitive (`difflight.xla.fence`)
    wcoef = fence(jnp.stack(plane_from_geometry(geom, oow), axis=-1))[prim]  # gathered once
    q = plane_eval(tuple(wcoef[:, k] for k in range(3)), i, j)
    inv_w = jnp.float32(1.0) / jnp.where(valid, q, 1.0)
    top = jnp.where(valid, (h - 1 - j) * w + i, h * w).astype(jnp.int32)
    return PixelSetup(
        valid, pix.astype(jnp.int32), top, prim, vis, i, j, inv_w, geom, oow, perm, frags.recipe, frags.clip_tri
    )


def _prim_corner_values(ps: PixelSetup, corner_attr, ntri: int):
    """Varying values at every visible primitive's setup-order corners: (Q, 3, C).

    corner_attr(tri_ids (N,)) -> (N, 3, C): the attribute at the three corners of triangles.
    Primitive p < ntri is triangle p; primitive ntri + 7 s + k is triangle k of clipped slot
    s's fan.
    """
    vals = corner_attr(jnp.minimum(ps.vis, ntri - 1))
    if ps.clip_tri.shape[0]:
        fans = apply_recipe(ps.recipe, corner_attr(ps.clip_tri))  # (S, 7, 3, C)
        fans = fans.reshape((-1,) + fans.shape[-2:])
        fan = jnp.clip(ps.vis - ntri, 0, fans.shape[0] - 1)
        vals = jnp.where((ps.vis >= ntri)[:, None, None], fans[fan], vals)
    return jnp.take_along_axis(vals, ps.perm[..., None], axis=1)


def interpolate_corners(ps: PixelSetup, corner_attr, ntri: int):
    """A varying given per triangle corner -> (N, C) at each fragment (0 for padding).

    As llvmpipe: per primitive, the plane of ``a/w`` (set up from the corners); per pixel,
    ``plane(a/w)(i, j) * (1 / plane(1/w)(i, j))``.
    """
    vals = _prim_corner_values(ps, corner_attr, ntri)  # (Q, 3, C)
    a_w = fence(mul(jnp.swapaxes(vals, -1, -2), ps.oow[:, None, :]), ndim=2)  # (Q, C, 3)
    # (Q, C, 3), once per primitive
    coef = fence(jnp.stack(plane_from_geometry(ps.geom[:, None, :], a_w), axis=-1), ndim=2)
    coef = coef[ps.prim]  # (N, C, 3), one gather
    out = mul(plane_eval(tuple(coef[..., k] for k in range(3)), ps.i[..., None], ps.j[..., None]), ps.inv_w[..., None])
    return fence(jnp.where(ps.valid[..., None], out, 0.0))  # once, not once per consumer


def to_pixels(values, ps: PixelSetup, shape, fill=0.0):
    """(N, C) per-fragment values -> (H, W, C) per pixel (GL row order), ``fill`` elsewhere."""
    h, w = shape
    out = jnp.full((h * w, values.shape[-1]), fill, values.dtype)
    return out.at[jnp.where(ps.valid, ps.pix, h * w)].set(values, mode="drop").reshape(h, w, -1)


def interpolate_attribute(attr, faces, frags: Fragments):
    """(V, C) per-vertex attribute -> (H, W, C) at each pixel (GL row order), as the driver
    interpolates a varying; 0 where nothing was drawn.

    attr: (V, C) float32 values per vertex; faces: (F, 3) int32 the mesh's triangles; frags: the
    `Fragments` that `rasterize` gave for them."""
    ps = pixel_setup(frags, jax.device_put(fragment_list(frags, np.asarray(faces))))
    return to_pixels(interpolate_corners(ps, lambda t: attr[faces[t]], faces.shape[0]), ps, frags.mask.shape)


class Surface(NamedTuple):
    """Everything about the geometry the shading needs, fixed while parameters change.

    mask (H, W) bool coverage (GL row order). normal, position, view (N, 3): the unit eye-space
    normal, the eye-space position and the unit vector to the eye ``normalize(-p)`` per
    fragment (phong, flat; None for gouraud). vertex_normal, vertex_position, vertex_view
    (M, 3): the same per vertex (gouraud; None otherwise), for the M vertices the visible
    primitives use (`FragmentList.verts`). faces (F, 3) the triangles as indices into those
    (gouraud); setup: `PixelSetup` (the fragments; for phong and flat only ``valid`` and
    ``top``, all that shading per fragment needs: each array is one more argument to every
    compiled call that takes it).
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


def _only(t, *fields):
    """The NamedTuple ``t`` with every field but ``fields`` set to None (an empty pytree): each
    array handed to a compiled call costs time, whether it reads it or not."""
    return type(t)(*(getattr(t, f) if f in fields else None for f in t._fields))


def surface_fragments(frags: Fragments) -> Fragments:
    """``frags`` with only what `surface` reads, to hand to its compiled call."""
    return frags._replace(tri=None, prims=_only(frags.prims, "xs", "ys", "oow", "perm"))


def eye_space(vertices, normals, mv, nmat):
    """The vertex shader's ``vVertex = uMVMatrix * vec4(p, 1)`` and ``vNormal = normalize(uNMatrix * n)``."""
    v4 = mat_vec(mv, jnp.concatenate([vertices, jnp.ones_like(vertices[:, :1])], axis=1))
    return v4, normalize(mat_vec(nmat, normals))


def surface(
    interp: str, vertices, normals, face_normals, faces, mv, nmat, frags: Fragments, fl: FragmentList
) -> Surface:
    """Per-fragment (or per-vertex, for Gouraud) geometry for one interpolation model."""
    if interp not in INTERPS:
        raise ValueError(f"interp: expected one of {', '.join(INTERPS)}, got {interp!r}")
    ps = pixel_setup(frags, fl)
    # the vertex stage for the vertices the visible primitives use; ``faces`` index into them
    vertices, normals, faces = vertices[fl.verts], normals[fl.verts], fl.vrank[faces]
    v4, n = eye_space(vertices, normals, mv, nmat)
    if interp == "gouraud":
        return Surface(frags.mask, None, None, None, n, v4[:, :3], normalize(-v4[:, :3]), faces, ps)
    if interp == "phong":
        varyings = fence(jnp.concatenate([n, v4[:, :3]], axis=1))  # vNormal, vVertex.xyz (w is not used)
        vals = interpolate_corners(ps, lambda t: varyings[faces[t]], faces.shape[0])
    else:  # flat: every corner carries its face's normal (the reference draws unwelded vertices)
        _, fn = eye_space(vertices[:1].repeat(len(face_normals), 0), face_normals, mv, nmat)
        vals = interpolate_corners(
            ps,
            lambda t: jnp.concatenate([jnp.repeat(fn[t][..., None, :], 3, axis=-2), v4[faces[t]][..., :3]], axis=-1),
            faces.shape[0],
        )
    position = vals[..., 3:6]
    normal, view = _normalize_pair(vals[..., :3], -position)
    normal = jnp.where(ps.valid[..., None], normal, 0.0)
    # shading per fragment needs only where the fragments go (fewer arrays for each compiled call)
    return Surface(frags.mask, normal, position, view, None, None, None, None, _only(ps, "valid", "top"))


def _normalize_pair(a, b):
    """``normalize(a), normalize(b)`` (`difflight.fp32.normalize`, bit for bit) for (N, 3)
    vectors, with both 1 / length computed once per fragment (fenced), not once per component.
    Fenced by the identity product, which its consumers run faster after than after the loop."""
    r = fence(jnp.stack([inv_length(a), inv_length(b)], axis=-1), product=True)
    return scale_unit(a, r[:, 0:1]), scale_unit(b, r[:, 1:2])


def gouraud(vertex_color, surf: Surface):
    """(V, 3) per-vertex colours -> (N, 3) per fragment, interpolated unclamped as ``vFinalColor``."""
    vertex_color = fence(vertex_color)  # the vertex stage runs once per vertex, not once per corner
    return interpolate_corners(surf.setup, lambda t: vertex_color[surf.faces[t]], surf.faces.shape[0])
