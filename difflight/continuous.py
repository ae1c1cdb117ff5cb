"""The continuous image a geometry solve fits: a function of the vertex positions whose value
and derivative agree, with the GL rasterization deciding only what each pixel shows.

An exact image is piecewise constant in the geometry: a sub-pixel move changes no byte. A
solver that compares the decrease it predicts with the decrease it gets (Levenberg-Marquardt)
needs a residual that moves as its Jacobian says; this module makes that residual
(docs/geometry.md):

* **Which triangle** covers each pixel is the GL rasterization at the current geometry
  (`visible_triangles`, the exact rasterizer on the host, piecewise constant, not
  differentiated).
* **What it shows** is differentiable in the vertices: perspective-correct barycentrics from
  the 2D homogeneous edge functions ``a_k = (c_k+1 x c_k+2) . (X, Y, 1)`` of the clip-space
  corners ``c = (x, y, w)`` (valid for corners behind the eye, finite for degenerate and
  edge-on triangles), the interpolated eye-space position and normal, and the reflection model.
* **Visibility**: where two neighbouring pixels show different surfaces (a silhouette against
  the background, or a part of the mesh in front of another; not two triangles that share a
  vertex), the edge between them crosses the segment between the pixel centres at ``t`` in
  [0, 1]: the front surface's boundary or fold edge, found by a walk over the mesh, or, where
  two surfaces pass through each other, the line where their depths cross. The nearer pixel
  takes ``max(0, 1/2 - t)`` of the other surface's colour at its own centre (a box filter of
  one pixel across the edge), the horizontal and vertical pairs sharing the edge by the
  squares of its normal's components. A pixel's value then changes continuously as an edge
  crosses its centre or turns, and the edge's position, a smooth function of its vertices,
  carries the gradient.

The image a user reads is never this one: `difflight.render` stays the GL-exact image.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import raster
from .fp32 import normalize
from .reflect import REFLECTION, light_vector


def _host(clip, faces, width, height):
    clip, faces = np.asarray(clip), np.asarray(faces)
    c = clip[faces][..., [0, 1, 3]].astype(np.float64)
    facing = np.linalg.det(c) > 0  # counter-clockwise in the window: its outside faces the eye
    ahead = (c[..., 2] > 0).all(axis=1)
    # the triangles that face away drawn as points (same shapes: nothing to compile again)
    shown = np.where((facing | ~ahead)[:, None], faces, faces[:, :1])
    return np.asarray(raster.rasterize(clip, shown, int(width), int(height), any_pose=True).tri)


def visible_triangles(clip, faces, width: int, height: int):
    """(H, W) int32, GL row order: the triangle the GL rasterization shows at each pixel of the
    clip-space positions ``clip`` (V, 4), -1 for the background, with the triangles that face
    away from the eye culled: on a closed mesh they show only in slivers along its outline,
    where a pixel would flip between the two sides of a fold. (An open mesh, the teapot, shows
    them through its openings too; there the continuous image shows what lies behind, and the
    exact refinement of `difflight.geometry_fit.refine_exact` reads GL's image.) In a traced
    computation, a host callback to `difflight.raster.rasterize` (not differentiated)."""
    clip = jax.lax.stop_gradient(clip)
    out = jax.ShapeDtypeStruct((height, width), jnp.int32)
    return jax.pure_callback(lambda c, f: _host(c, f, width, height), out, clip, faces, vmap_method="sequential")


def visible_triangles_views(clips, faces, sizes):
    """`visible_triangles` of several images in one host callback, one after another: ``clips``
    and ``faces`` one per image, ``sizes`` their (width, height). Callbacks that run at once
    would each wait for a thread of XLA's pool for their rasterization, and on a machine with
    as many cores as images none would be left."""
    clips = [jax.lax.stop_gradient(c) for c in clips]
    out = tuple(jax.ShapeDtypeStruct((h, w), jnp.int32) for w, h in sizes)

    def host(cs, fs):
        return tuple(_host(c, f, w, h) for c, f, (w, h) in zip(cs, fs, sizes))

    return jax.pure_callback(host, out, tuple(clips), tuple(faces), vmap_method="sequential")


def edge_functions(clip, faces):
    """(F, 3, 3): row k of triangle f is ``c_k+1 x c_k+2`` for its clip-space corners ``c = (x, y,
    w)``, so that ``a_k = row_k . (X, Y, 1)`` at NDC point (X, Y) is the k-th unnormalized
    perspective-correct barycentric (zero on the edge opposite corner k)."""
    c = clip[faces][..., jnp.array([0, 1, 3])]
    return jnp.cross(jnp.roll(c, -1, axis=1), jnp.roll(c, -2, axis=1))


def _ndc(width: int, height: int):
    """The pixel centres in NDC, (H, W) each, GL row order."""
    x = (2.0 * (jnp.arange(width, dtype=jnp.float32) + 0.5) / width) - 1.0
    y = (2.0 * (jnp.arange(height, dtype=jnp.float32) + 0.5) / height) - 1.0
    return jnp.broadcast_to(x[None, :], (height, width)), jnp.broadcast_to(y[:, None], (height, width))


def _eval(e, X, Y):
    """``a = e . (X, Y, 1)``: e (..., 3, 3), X, Y (...) -> (..., 3)."""
    return e[..., 0] * X[..., None] + e[..., 1] * Y[..., None] + e[..., 2]


def _safe_div(a, b):
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def surface_colors(config, faces, ids, e, eye_pos, eye_nrm, light_matrix, params, background, X=None, Y=None):
    """(..., 3) the colour of triangle ``ids`` (...) at the NDC points ``X``, ``Y`` (...; None:
    ``ids`` is (H, W) and the points its pixel centres, GL row order), at the nearest point of
    the triangle where the point lies outside it, clamped to [0, 1]; the background where
    ``ids`` is -1."""
    model, interp, light = config
    if X is None:
        X, Y = _ndc(ids.shape[1], ids.shape[0])
    t = jnp.maximum(ids, 0)
    a = _eval(e[t], X, Y)
    lam = _safe_div(a, jnp.sum(a, axis=-1, keepdims=True))  # perspective-correct barycentrics
    # a pixel the GL rasterization gives a triangle whose continuous edge it lies just outside
    # takes the nearest point of it: its colour goes on continuously to the neighbour's
    lam = jnp.maximum(lam, 0.0)
    lam = _safe_div(lam, jnp.sum(lam, axis=-1, keepdims=True))
    f = REFLECTION[model]
    corner = faces[t]  # (H, W, 3)
    pos = jnp.sum(lam[..., None] * eye_pos[corner], axis=-2)
    if interp == "gouraud":
        vcol = f(eye_nrm, light_vector(light, eye_pos, light_matrix, params), normalize(-eye_pos), params)
        color = jnp.sum(lam[..., None] * vcol[corner], axis=-2)
    else:
        if interp == "phong":
            n = normalize(jnp.sum(lam[..., None] * eye_nrm[corner], axis=-2))
        else:  # flat: the face normal of the eye-space corners
            p = eye_pos[faces]
            fn = normalize(jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
            n = fn[t]
        color = f(n, light_vector(light, pos, light_matrix, params), normalize(-pos), params)
    color = jnp.clip(color, 0.0, 1.0)
    return jnp.where((ids >= 0)[..., None], color, background)


def _depth(e, zc, wc, X, Y):
    """NDC z of a triangle's plane at (X, Y): ``sum a z / sum a w`` (for the occlusion test)."""
    a = _eval(e, X, Y)
    return _safe_div(jnp.sum(a * zc, -1), jnp.sum(a * wc, -1))


WALK = 64  # the most triangles a walk along one pixel pair's segment crosses (more: no edge found)
SHORT_WALK = 4  # the steps every pair's walk takes before the pairs still walking are compacted


def _walk(e, orient, adj, wf, start_tri, end_tri, Xs, Ys, Xe, Ye, room: int, single=False):
    """From ``start_tri`` at the start point towards the end point (NDC, each (...)), across
    shared edges while the next triangle faces the same way: the edge by which the segment
    leaves the start's surface. orient (F,): the sign of each triangle's ``det(c0, c1, c2)``,
    which way it faces; wf (F, 3): the triangles' corners, vertices at one position one id;
    end_tri: what the GL rasterization shows at the end point (-1: the background).

    Returns (level, tri, edge) (...) int32, not differentiated: level 2 where the segment
    leaves the surface by a silhouette edge (no triangle across it, or one facing the other
    way) before the end point; 1 where the segment ends in the surface although the end pixel
    shows the background or another surface (the continuous edge lies within the rounding of
    the GL rasterization's snapped one: the edge is the one just beyond the end); 0 where the
    surface goes on to the end pixel's triangle, or the walk is longer than `WALK`. tri, edge:
    the triangle and its edge (index k of `edge_functions`) at levels 1 and 2. room: how many
    walks may go on past `SHORT_WALK` steps (those of an outline); single (a traced bool): the
    start triangle's own edges only, as nvdiffrast's (one program for both)."""
    shape = start_tri.shape
    data = tuple(a.reshape(-1) for a in (end_tri, Xs, Ys, Xe, Ye))

    def step(state, data):
        cur, going, level, edge = state
        end, xs, ys, xe, ye = data
        et = e[cur]
        a_s, a_e = _eval(et, xs, ys), _eval(et, xe, ye)
        out = orient[cur][..., None] * (a_e - a_s) < 0  # the half-planes the segment leaves
        s = jnp.where(out, a_s / jnp.where(out, a_s - a_e, 1.0), jnp.inf)
        k = jnp.argmin(s, axis=-1).astype(jnp.int32)
        nxt = jnp.take_along_axis(adj[cur], k[..., None], -1)[..., 0]
        ends_here = jnp.min(s, axis=-1) >= 1.0
        silhouette = (nxt < 0) | (orient[jnp.maximum(nxt, 0)] != orient[cur])
        # the end pixel's triangle, or one with a vertex in common with it: the same surface
        shared = jnp.any(wf[cur][..., :, None] == wf[jnp.maximum(end, 0)][..., None, :], axis=(-1, -2))
        same = (end >= 0) & ((cur == end) | shared)
        genuine = going & ~ends_here & silhouette
        beyond = going & ends_here & ~same
        level = jnp.where(genuine, 2, jnp.where(beyond, 1, level))
        edge = jnp.where(genuine | beyond, k, edge)
        going = going & ~ends_here & ~silhouette
        return jnp.where(going, nxt, cur), going, level, edge

    flat = start_tri.reshape(-1)
    z = jnp.zeros(flat.shape, jnp.int32)
    state = (flat, flat >= 0, z, z)

    # most walks end within a few triangles (two, between neighbours of one surface): those
    # steps over every pair, then the rest over the pairs still walking (an outline's), compacted
    def short(_, st):
        cur, going, level, edge = step(st, data)
        return cur, going & ~single, level, edge  # single: none goes on past its first triangle

    state = jax.lax.fori_loop(0, SHORT_WALK, short, state)
    n = flat.shape[0]
    room = min(n, room)
    idx = jnp.nonzero(state[1], size=room, fill_value=n)[0]
    take = lambda a: jnp.take(a, idx, mode="clip")  # noqa: E731
    sub = tuple(take(a) for a in state)
    sub = (sub[0], sub[1] & (idx < n), sub[2], sub[3])

    def more(st):
        i, st = st
        return i + 1, step(st, tuple(take(a) for a in data))

    _, sub = jax.lax.while_loop(lambda st: (st[0] < WALK - SHORT_WALK) & jnp.any(st[1][1]), more, (0, sub))
    cur, going, level, edge = (a.at[idx].set(b, mode="drop") for a, b in zip(state, sub))
    # a walk that did not fit in the room, or is longer than WALK, found no edge
    level = jnp.where(going, 0, level)
    return level.reshape(shape), cur.reshape(shape), edge.reshape(shape)


def _crossing(e, tri, k, Xs, Ys, Xe, Ye):
    """Where edge ``k`` of triangle ``tri`` crosses the segment, as a fraction of it from the
    start point (differentiable in the corners), and the edge's line coefficients."""
    ek = jnp.take_along_axis(e[tri], k[..., None, None], -2)[..., 0, :]
    a_s = ek[..., 0] * Xs + ek[..., 1] * Ys + ek[..., 2]
    a_e = ek[..., 0] * Xe + ek[..., 1] * Ye + ek[..., 2]
    ok = a_s != a_e
    return jnp.where(ok, a_s / jnp.where(ok, a_s - a_e, 1.0), 0.0), ek


def _pairs(h: int, w: int):
    """Every pair of neighbouring pixels, the horizontal ones (each pixel and the one to its
    right) then the vertical ones (each pixel and the one above): their flat pixel indices
    (P,) twice, and whether each pair is horizontal."""
    i = np.arange(h * w).reshape(h, w)
    p = np.concatenate([i[:, :-1].reshape(-1), i[:-1, :].reshape(-1)])
    q = np.concatenate([i[:, 1:].reshape(-1), i[1:, :].reshape(-1)])
    return p, q, np.arange(len(p)) < h * (w - 1)


def _blend(ids, adj, wf, cw, e, zc, shade, nvdiffrast=False):
    """Each pixel's colour and coverage (H, W, 4) with the box filter across the visibility
    edges between it and its neighbours to the right and above. nvdiffrast: the baseline of
    nvdiffrast's ``antialias`` instead (the edge one of the pixel's own triangle's, on the axis
    it is more perpendicular to, towards the neighbour pixel's colour; no intersection edges): a
    traced bool, so that both are one compiled program.
    Both axes' pairs go through one walk, and the pixels and the other surfaces at them
    through one shading (`surface_colors`): one copy of each in the compiled program."""
    h, w = ids.shape
    p, q, horizontal = _pairs(h, w)
    X, Y = (a.reshape(-1) for a in _ndc(w, h))
    flat_ids = ids.reshape(-1)
    A, B = flat_ids[p], flat_ids[q]
    Xp, Yp, Xq, Yq = X[p], Y[p], X[q], Y[q]
    sg = jax.lax.stop_gradient
    es, wc = sg(e), sg(cw[..., 2])
    orient = jnp.sign(jnp.sum(es[:, 0] * sg(cw)[:, 0], axis=-1))
    differ = A != B
    n = A.shape[0]
    # each pair walked from both ends at once: from its first pixel towards the second, then back
    both = lambda a, b: jnp.concatenate([a, b])  # noqa: E731
    lev, tri_w, k_w = _walk(
        es, orient, adj, wf, both(jnp.where(differ, A, -1), jnp.where(differ, B, -1)), both(B, A),
        both(Xp, Xq), both(Yp, Yq), both(Xq, Xp), both(Yq, Yp), 32 * (h + w), nvdiffrast,
    )  # fmt: skip
    lev_a, lev_b, tri_a, tri_b, k_a, k_b = lev[:n], lev[n:], tri_w[:n], tri_w[n:], k_w[:n], k_w[n:]
    # the pairs an edge lies between (an outline's worth, or fewer), compacted
    active = differ & (jnp.maximum(lev_a, lev_b) > 0)
    idx = jnp.nonzero(active, size=min(n, 16 * (h + w)), fill_value=n)[0]
    take = lambda a: jnp.take(a, idx, axis=0, mode="clip")  # noqa: E731
    A, B, lev_a, lev_b, tri_a, tri_b, k_a, k_b = map(take, (A, B, lev_a, lev_b, tri_a, tri_b, k_a, k_b))
    pix_p, pix_q, hor = (take(jnp.asarray(a)) for a in (p, q, horizontal))
    Xp, Yp, Xq, Yq = map(take, (Xp, Yp, Xq, Yq))
    # what covers the rest of each pixel's box: the other surface at this pixel's centre (its
    # walk ends on the triangle that reaches here, or at its own edge), so that the value goes
    # on continuously when the GL rasterization hands the pixel to the other surface
    m = idx.shape[0]
    colours = shade(both(flat_ids, both(tri_b, tri_a)), both(X, both(Xp, Xq)), both(Y, both(Yp, Yq)))
    flat_rgba, other_p, other_q = colours[: h * w], colours[h * w : h * w + m], colours[h * w + m :]
    cp, cq = flat_rgba[pix_p], flat_rgba[pix_q]
    other_p, other_q = jnp.where(nvdiffrast, cq, other_p), jnp.where(nvdiffrast, cp, other_q)  # nvdiffrast's
    ta, tb = jnp.maximum(A, 0), jnp.maximum(B, 0)
    # the surface whose edge it is: the one the segment leaves by a silhouette; else the nearer
    zA = _depth(es[ta], zc[ta], wc[ta], Xp, Yp) + _depth(es[ta], zc[ta], wc[ta], Xq, Yq)
    zB = _depth(es[tb], zc[tb], wc[tb], Xp, Yp) + _depth(es[tb], zc[tb], wc[tb], Xq, Yq)
    front_a = (lev_a > lev_b) | ((lev_a == lev_b) & (zA < zB))
    tri, k = jnp.where(front_a, tri_a, tri_b), jnp.where(front_a, k_a, k_b)
    Xs, Ys = jnp.where(front_a, Xp, Xq), jnp.where(front_a, Yp, Yq)
    Xe, Ye = jnp.where(front_a, Xq, Xp), jnp.where(front_a, Yq, Yp)
    s, ek = _crossing(e, tri, k, Xs, Ys, Xe, Ye)
    t = jnp.clip(jnp.where(front_a, s, 1.0 - s), 0.0, 1.0)
    nx, ny = jnp.abs(sg(ek[..., 0])) / w, jnp.abs(sg(ek[..., 1])) / h  # the edge's normal, in pixels
    # two surfaces that go on past each other's pixel and swap depth order between the pixels
    # intersect: their edge is where the two planes' depths cross (no mesh edge is there)
    tb_p, ta_q = jnp.maximum(tri_b, 0), jnp.maximum(tri_a, 0)
    dp = _depth(e[ta], zc[ta], cw[ta, ..., 2], Xp, Yp) - _depth(e[tb_p], zc[tb_p], cw[tb_p, ..., 2], Xp, Yp)
    dq = _depth(e[ta_q], zc[ta_q], cw[ta_q, ..., 2], Xq, Yq) - _depth(e[tb], zc[tb], cw[tb, ..., 2], Xq, Yq)
    meet = (A >= 0) & (B >= 0) & (lev_a == 1) & (lev_b == 1) & (sg(dp) * sg(dq) < 0) & ~nvdiffrast
    t = jnp.where(meet, jnp.clip(_safe_div(dp, dp - dq), 0.0, 1.0), t)
    dd = lambda X, Y: _depth(es[ta], zc[ta], wc[ta], X, Y) - _depth(es[tb_p], zc[tb_p], wc[tb_p], X, Y)  # noqa: E731
    d0 = sg(dd(Xp, Yp))
    nx = jnp.where(meet, jnp.abs(sg(dd(Xp + 2.0 / w, Yp)) - d0), nx)
    ny = jnp.where(meet, jnp.abs(sg(dd(Xp, Yp + 2.0 / h)) - d0), ny)
    # each axis's pairs carry the edge by the square of its normal's share: both axes' box
    # filters give the edge's area exactly, and the share moves continuously as the edge turns
    along = _safe_div(jnp.where(hor, nx * nx, ny * ny), nx * nx + ny * ny)
    along = jnp.where(nvdiffrast, jnp.where(hor, nx >= ny, ny > nx).astype(along.dtype), along)
    gain_p = (along * jnp.maximum(0.5 - t, 0.0))[..., None] * (other_p - cp)
    gain_q = (along * jnp.maximum(t - 0.5, 0.0))[..., None] * (other_q - cq)
    gp, gq = (jnp.zeros((n, 4), g.dtype).at[idx].set(g, mode="drop") for g in (gain_p, gain_q))  # unused room dropped
    nh = h * (w - 1)
    out = flat_rgba.reshape(h, w, 4)
    out = out + jnp.pad(gp[:nh].reshape(h, w - 1, 4), ((0, 0), (0, 1), (0, 0)))
    out = out + jnp.pad(gq[:nh].reshape(h, w - 1, 4), ((0, 0), (1, 0), (0, 0)))
    out = out + jnp.pad(gp[nh:].reshape(h - 1, w, 4), ((0, 1), (0, 0), (0, 0)))
    return out + jnp.pad(gq[nh:].reshape(h - 1, w, 4), ((1, 0), (0, 0), (0, 0)))


def continuous_image(
    config,
    faces,
    adj,
    wf,
    ids,
    clip,
    eye_pos,
    eye_nrm,
    light_matrix,
    params,
    background,
    edges: bool = True,
    nvdiffrast=False,
):
    """The continuous image: (H, W, 3) colour and (H, W) alpha (coverage), top row first.

    config: `difflight.scene.ShadingConfig`. faces (F, 3) int32; adj, wf (F, 3) int32: `adjacency`; ids (H, W) int32 the
    GL rasterization (`visible_triangles`); clip (V, 4), eye_pos (V, 3), eye_nrm (V, 3) the
    vertex stage's positions and unit normals; light_matrix (4, 4) world -> eye; params: the
    material and light (`difflight.params_of`); background (3,). edges: False leaves out the
    visibility term (the pixels' own colours only: what the edge term adds is measured so);
    nvdiffrast: an nvdiffrast-style edge term instead, the baseline it is measured against (a
    bool, traced or not).
    """
    e = edge_functions(clip, faces)
    zc, cw = clip[faces][..., 2], clip[faces][..., jnp.array([0, 1, 3])]

    def shade(tri, X=None, Y=None):  # colour and coverage
        rgb = surface_colors(config, faces, tri, e, eye_pos, eye_nrm, light_matrix, params, background, X, Y)
        return jnp.concatenate([rgb, (tri >= 0).astype(rgb.dtype)[..., None]], axis=-1)

    out = _blend(ids, adj, wf, cw, e, zc, shade, jnp.asarray(nvdiffrast)) if edges else shade(ids)
    out = out[::-1]
    return out[..., :3], out[..., 3]


def adjacency(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3) int32 twice: the triangle across edge k of each triangle (the edge opposite corner
    k, as in `edge_functions`), -1 where none; and the triangles' corners with the vertices at
    one position as one (a mesh's seams repeat positions)."""
    _, weld = np.unique(np.asarray(vertices, np.float32), axis=0, return_inverse=True)
    f = weld.reshape(-1)[np.asarray(faces, np.int64)]
    nf = len(f)
    a, b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]]), np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    key = np.minimum(a, b) * (int(f.max(initial=0)) + 1) + np.maximum(a, b)
    # slot k F + t is edge k of triangle t
    order = np.argsort(key, kind="stable")
    ks = key[order]
    out = np.full(3 * nf, -1, np.int64)
    same_next = ks[:-1] == ks[1:]  # consecutive slots of one edge pair up (the first two of more)
    i = np.flatnonzero(same_next)
    out[order[i]], out[order[i + 1]] = order[i + 1] % nf, order[i] % nf
    return out.reshape(3, nf).T.astype(np.int32), f.astype(np.int32)
