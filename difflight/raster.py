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
covered samples; `difflight.schedule` decides on the host how that work is grouped and what to
compile ahead. Work follows triangles + covered pixels, not triangles x pixels.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .clipping import _tri_codes
from .fragments import Fragments, _bands, _cover, _empty, _resolve, _unpack
from .memory import check_memory
from .schedule import _band_list, _compile_ahead, _counts, _grids, _pad, _pow2, note_clipped, speculates
from .triangles import _prepare, _setup


def rasterize(clip, faces, width: int, height: int, once: bool = False) -> Fragments:
    """Rasterize triangles given in clip space.

    clip: (V, 4) float32 clip-space positions. faces: (F, 3) int32. width, height: viewport.
    once: the rasterization is made once (for a fit or a `renderer`), not again and again:
    fewer depth-test kernels to compile, a little more padding (`schedule.AREAS_ONCE`); the
    same fragments.
    Returns `Fragments` with rows in GL order (row 0 = bottom). Raises `InputError` up front if
    the job would not fit in the memory available (`check_memory`).
    """
    check_memory(len(faces), width, height)
    with jax.enable_x64(True):
        clip, faces = jnp.asarray(clip, jnp.float32), jnp.asarray(faces, jnp.int32)
        ntri = faces.shape[0]
        none = np.zeros(0, np.int32)
        speculate = speculates(ntri, width, height)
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
        note_clipped(ntri, width, height, clipped)
        if clipped or not speculate:
            padded = _pad(cl_ids, _pow2(len(cl_ids)) if len(cl_ids) else 0)
            cl_mask = np.where(padded >= 0, tri_mask[np.maximum(padded, 0)], 0).astype(np.int32)
            recipe, prims, order = set_up(~culled & ~needs, padded, cl_mask)
        buf = _empty(width * height)  # cleared while the host lists the bands
        band_prim, band_first = _band_list(np.asarray(prims.nbands))
        packed, row0 = _bands(prims.snapped, prims.bbox, band_prim, band_first)
        bands = (*_unpack(packed), row0, band_prim)
        for area, grid, starts in _grids(_counts(packed), once):
            buf = _cover(buf, bands, prims.zplane, order, grid, starts, area=area, width=width, hold=not once)
        tri, mask, prim = _resolve(buf, clip_slot, width=width, height=height, ntri=ntri)
        return Fragments(
            tri, mask, prim, prims, recipe, jax.device_put(np.maximum(padded, 0))
        )  # jnp.asarray: a program
