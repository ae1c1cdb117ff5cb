"""How difflight drives XLA: compiler options, compiling ahead on a worker, fences, the mapping guard.

`difflight.fp32` fixes how each GLSL operation rounds; this module fixes how the stages built from
those operations are compiled and kept apart: `jit` (``jax.jit`` with difflight's compiler options),
`ahead` (trace here, compile on a worker thread), `fence` (a value XLA computes once instead of
fusing it into every consumer) and `release_near_map_limit` (the guard that keeps a long process
under Linux's limit on memory mappings).
"""

from __future__ import annotations

import concurrent.futures
import functools
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import fp32
from .errors import outside_stacklevel

# XLA's CPU backend hands matrix products and reductions to YNNPACK ("ynn" fusions). For the
# identity products of `fence` and the short reductions of the stages, that library call is
# slower than XLA's own loops (docs/performance.md), so difflight compiles its stages without it.
_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}
# XLA's newer (MLIR) fusion emitters build an MLIR context and rewrite-pattern sets for every
# fused loop they compile, so they compile slower than its older loop emitters. Their loops run
# faster for the depth test and the shading, not for the per-triangle set-up, and a program that
# runs once per scene or per fit saves less than their compile time: those are compiled
# ``quick``, with the older ones (docs/performance.md has the figures).
_QUICK = {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def _accepted() -> bool:
    """Whether this jaxlib takes every option of `_OPTIONS` and `_QUICK`: one probe (a numpy
    argument, which needs no conversion program), so a process's first call compiles one tiny
    program for it."""
    try:
        jax.jit(lambda x: x + 1, compiler_options={**_OPTIONS, **_QUICK}).lower(np.float32(1)).compile()
    except Exception:  # an older or newer XLA without an option: its defaults
        return False
    return True


def compiler_options(quick: bool = False) -> dict | None:
    """The XLA options difflight compiles its stages with (``quick``: with the older loop
    emitters, `_QUICK`), or None where this jaxlib lacks them."""
    return {**_OPTIONS, **(_QUICK if quick else {})} if _accepted() else None


def jit(fun=None, *, quick: bool = False, **kwargs):
    """``jax.jit`` with `compiler_options`: a decorator, with or without ``jax.jit``'s keyword
    arguments; ``quick``: compiled with XLA's older loop emitters (`_QUICK`). The options are
    checked on the first call, so importing compiles nothing. Inside another function being
    compiled (a user's ``jax.jit``, an optimistix solve), where JAX allows no options, it is
    plain ``jax.jit``."""
    if fun is None:
        return functools.partial(jit, quick=quick, **kwargs)
    compiled = []

    def jits():
        if not compiled:
            compiled.extend([jax.jit(fun, compiler_options=compiler_options(quick), **kwargs), jax.jit(fun, **kwargs)])
        return compiled

    @functools.wraps(fun)
    def call(*args, **kw):
        with_options, plain = jits()
        try:
            return with_options(*args, **kw)
        except ValueError as exc:  # raised while tracing, before anything ran
            if "compiler_options" not in str(exc):
                raise
            return plain(*args, **kw)

    call.trace = lambda *args, **kw: jits()[0].trace(*args, **kw)  # at the top level, as ``jax.jit``'s
    return call


_WORKER: list = []  # the thread `ahead` compiles on, made on first use


def ahead(fun, *args, **kw):
    """Trace and lower ``fun(*args, **kw)`` (a `jit` function; arguments may be
    ``jax.ShapeDtypeStruct``) here, and compile it on a worker thread: XLA's compile releases the
    GIL, so the caller goes on meanwhile (tracing the next stage of a process's first fit).

    Returns the output's shapes and types, and a future of the compiled program (a
    ``jax.stages.Compiled``, to call with arrays of exactly those shapes, types and
    placements). Once it is done, the program is in JAX's caches too: ``fun(*args, **kw)`` with
    such arrays compiles nothing (wait for it before that call, which would otherwise compile
    the program a second time). One worker: the programs compile one after another, in the
    order given.
    """
    traced = fun.trace(*args, **kw)
    lowered = traced.lower()
    if not _WORKER:
        _WORKER.append(concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="difflight-compile"))
    return traced.out_info, _WORKER[0].submit(lowered.compile)


# XLA loads each compiled kernel of a live program as three memory mappings (code, constants,
# data): a first render of new shapes adds about 500, a first fit about 2,000. Linux caps a
# process's mappings (``vm.max_map_count``, 65,530 by default). At the cap the next program's
# kernels fail to load, and jaxlib 0.10.2 then crashes the process: a segmentation fault in the
# C++ unwinder while it throws "Failed to materialize symbols" (its loader leaves the failed
# kernel's unwind tables registered). A process that compiles for many shapes (a sweep over
# meshes or image sizes: about 100 sizes) would get there.
MAPPINGS_SHARE = 0.5


def _map_limit() -> int:
    """This process's limit on memory mappings, 0 where the system does not say."""
    try:
        with open("/proc/sys/vm/max_map_count", "rb") as f:
            return int(f.read())
    except (OSError, ValueError):
        return 0


def _mappings() -> int:
    """How many memory mappings this process holds (the lines of ``/proc/self/maps``)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return f.read().count(b"\n")
    except OSError:
        return 0


def release_near_map_limit() -> bool:
    """Drop JAX's compiled programs (`jax.clear_caches`) where this process holds more than
    `MAPPINGS_SHARE` of its limit on memory mappings, so that a long process never reaches it;
    what it needs again compiles again (or loads from the persistent compilation cache). Warns
    and returns True when it drops them. `difflight.schedule` calls it on each first rasterization
    of new shapes, where a compile follows anyway."""
    limit = _map_limit()
    if not limit:
        return False
    held = _mappings()
    if held <= MAPPINGS_SHARE * limit:
        return False
    jax.clear_caches()
    warnings.warn(
        f"difflight: compiled programs held {held:,} memory mappings of the {limit:,} this process may "
        "have (vm.max_map_count): dropped them; each compiles again when next needed",
        RuntimeWarning,
        stacklevel=outside_stacklevel(),
    )
    return True


def fence(x, ndim: int = 1, product: bool = False):
    """``x``, computed once: XLA's CPU backend does not fuse its producers into its consumers.

    XLA duplicates cheap producers into each consumer's loop, so a small value (the light
    vector, a primitive's plane coefficients) that is broadcast or gathered to every fragment
    would be recomputed for every fragment, several times over; so would a value per fragment
    read by several consumers (the interpolated varyings).

    ``x`` passes through a loop XLA cannot see through (`_held`), exact for every value, float
    or integer.
    ``product``: each row of ``x`` (its last ``ndim`` axes, flattened) is multiplied by the
    identity matrix instead, a real matrix product, which XLA does not fuse either. It is
    exact, except that it turns -0 into +0 (which no output byte can tell: zeros reach the
    colour only through sums, products, comparisons and the clamp) and that a NaN or an
    infinity spreads along its row. The product has a fixed cost (a call into Eigen), the loop
    a pass over ``x``; which one its consumers run faster after depends on them
    (`difflight.interpolate` uses the product for one pair of values per fragment).
    """
    if fp32.plain_active() or x.ndim == 0:
        return x
    if not product and (jnp.issubdtype(x.dtype, jnp.floating) or jnp.issubdtype(x.dtype, jnp.integer)):
        return _held(x)
    k = math.prod(x.shape[x.ndim - ndim :])
    y = jnp.matmul(x.reshape(-1, k), jnp.eye(k, dtype=x.dtype), precision=lax.Precision.HIGHEST)
    return y.reshape(x.shape)


@jax.custom_jvp
def _held(x):
    """``x`` through a ``while`` loop whose trip count (1) and factor (1.0) XLA cannot know (an
    optimization barrier hides the 0 they derive from), so it neither removes the loop nor
    fuses ``x``'s producer into its consumers. Exact: ``x * 1.0`` is ``x`` for every float, and
    an integer ``x`` gets ``+ 0``."""
    zero = lax.optimization_barrier(jnp.int32(0))
    if jnp.issubdtype(x.dtype, jnp.integer):
        keep = lambda v: v + zero.astype(x.dtype)  # noqa: E731
    else:
        one = 1.0 + 0.0 * zero.astype(x.dtype)
        keep = lambda v: v * one  # noqa: E731
    return lax.while_loop(lambda c: c[0] < zero + 1, lambda c: (c[0] + 1, keep(c[1])), (zero, x))[1]


_held.defjvp(lambda primals, tangents: (_held(primals[0]), tangents[0]))  # a while loop has no reverse mode
