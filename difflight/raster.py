"""Stage 3: clipping and rasterization, with the rules of GL as Mesa's llvmpipe applies them.

`rasterize` takes clip-space vertex positions (the vertex shader's ``gl_Position``,
`difflight.clipping.clip_positions`) and triangles, and returns `difflight.fragments.Fragments`:
per pixel in GL's row order (row 0 is the bottom row), the triangle that won the depth test, its
primitive, and coverage. It runs the stages in the order data flows, one module each, every rule
stated where it is applied and listed in docs/conventions.md ("Rasterization rules"):
`difflight.memory` refuses up front what would not fit, `difflight.clipping` finds the triangles
that cross the view volume and clips them as Mesa does, `difflight.triangles` sets up every
primitive (window coordinates, snapping, vertex order, planes, edge functions and the tie
rule), and `difflight.fragments` finds each row's covered span and depth-tests exactly the
covered samples; `difflight.schedule` decides on the host how that work is grouped and padded,
and remembers which shapes were compiled ahead (`_compile_ahead`) and which needed clipping.
Work follows triangles + covered pixels, not triangles x pixels.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .clipping import clip_codes
from .fragments import Fragments, band_counts, band_spans, cover_bands, empty_buffer, resolve_depth, unpack_spans
from .memory import check_memory
from .schedule import CACHE, band_list, job_grids, pad_ids, pow2_at_least
from .triangles import prepare_corners, setup_prims
from .xla import ahead


def rasterize(clip, faces, width: int, height: int, once: bool = False, any_pose: bool = False) -> Fragments:
    """Rasterize triangles given in clip space.

    clip: (V, 4) float32 clip-space positions. faces: (F, 3) int32. width, height: viewport.
    once: the rasterization is made once (for a fit or a `renderer`), not again and again:
    fewer depth-test kernels to compile, a little more padding (`schedule.AREAS_ONCE`); the
    same fragments. any_pose: rasterized again at every pose of a fit that moves geometry: the
    classes of ``once``, and the band and job counts padded to powers of two, so that the poses
    of a fit share few compiled depth tests; the same fragments.
    Returns `Fragments` with rows in GL order (row 0 = bottom). Raises `InputError` up front if
    the job would not fit in the memory available (`check_memory`).
    """
    check_memory(len(faces), width, height)
    with jax.enable_x64(True):
        clip, faces = jnp.asarray(clip, jnp.float32), jnp.asarray(faces, jnp.int32)
        ntri = faces.shape[0]
        none = np.zeros(0, np.int32)
        speculate = CACHE.speculates(ntri, width, height)
        _compile_ahead(clip, faces, width, height, speculate)  # before the first call: the codes' included
        codes = clip_codes(clip, faces)

        def set_up(direct, cl_ids, cl_mask):  # -> recipe, prims, order
            recipe, corners, order = prepare_corners(clip, faces, direct, cl_ids, cl_mask, width=width, height=height)
            return recipe, setup_prims(corners, width=width, height=height), order

        if speculate:  # set up as if nothing needed clipping while the codes come back
            recipe, prims, order = set_up(None, none, none)
        tri_mask = np.asarray(codes).astype(np.int32)
        culled = tri_mask < 0  # all three vertices outside one plane
        needs = tri_mask > 0
        cl_ids = np.flatnonzero(needs).astype(np.int32)
        clip_slot = np.full(ntri, -1, np.int32)
        clip_slot[cl_ids] = np.arange(len(cl_ids), dtype=np.int32)
        padded, clipped = none, bool(tri_mask.any())
        CACHE.note_clipped(ntri, width, height, clipped)
        if clipped or not speculate:
            padded = pad_ids(cl_ids, pow2_at_least(len(cl_ids)) if len(cl_ids) else 0)
            cl_mask = np.where(padded >= 0, tri_mask[np.maximum(padded, 0)], 0).astype(np.int32)
            recipe, prims, order = set_up(~culled & ~needs, padded, cl_mask)
        buf = empty_buffer(width * height)  # cleared while the host lists the bands
        once = once or any_pose
        band_prim, band_first = band_list(np.asarray(prims.nbands), pow2=any_pose)
        packed, row0 = band_spans(prims.snapped, prims.bbox, band_prim, band_first)
        bands = (*unpack_spans(packed), row0, band_prim)
        for area, grid, starts in job_grids(band_counts(packed), once, pow2=any_pose):
            buf = cover_bands(buf, bands, prims.zplane, order, grid, starts, area=area, width=width, hold=not once)
        tri, mask, prim = resolve_depth(buf, clip_slot, width=width, height=height, ntri=ntri)
        # the clipped slots' triangles by device_put, not jnp.asarray, which compiles a program
        return Fragments(tri, mask, prim, prims, recipe, jax.device_put(np.maximum(padded, 0)))


def _compile_ahead(clip, faces, width: int, height: int, speculate: bool) -> None:
    """On the first rasterization of these shapes (`schedule.RasterCache.first_time`): the stages
    of `rasterize` whose shapes the input fixes (the clip codes, the speculative set-up, the
    cleared buffer, the resolve) are traced here, with the arguments `rasterize` gives them, and
    compiled on `xla.ahead`'s worker, each while the next one traces. Nothing on later ones:
    looking the traced stages up again would cost time on every call."""
    if not CACHE.first_time((len(clip), len(faces), width, height)):
        return
    none, ntri = np.zeros(0, np.int32), len(faces)
    pending = [ahead(clip_codes, clip, faces)[1]]
    if speculate:
        (_, corners, _), compiled = ahead(prepare_corners, clip, faces, None, none, none, width=width, height=height)
        pending += [compiled, ahead(setup_prims, corners, width=width, height=height)[1]]
    buf, compiled = ahead(empty_buffer, width * height)
    pending += [compiled, ahead(resolve_depth, buf, np.zeros(ntri, np.int32), width=width, height=height, ntri=ntri)[1]]
    for compiled in pending:
        compiled.result()
