"""float32 arithmetic as the GL driver (Mesa llvmpipe) rounds it: GLSL's built-ins, bit for bit.

The forward pass must give the driver's pixels, and near a rounding tie (ambient 0.1 is
exactly 25.5/255) the last bit of a colour decides the byte. This module is the one place that
fixes how each operation rounds; every stage uses it. Established against llvmpipe (Mesa 22.3,
LLVM 15, x86-64 with FMA) by drawing points into a float32 target and reading the values back:

* products are rounded on their own, never fused with a following add (NIR emits no ffma
  for the shaders' own ``a * b + c``), except inside llvmpipe's pow polynomials, which use FMA;
* ``dot(a, b) = (z z' + y y') + x x'``; ``normalize(v) = v * (1 / sqrt(dot(v, v)))`` with a
  correctly rounded sqrt and a true division; ``reflect(I, N) = I - (2 dot(N, I)) N``;
  ``mat * vec = ((m0 v0 + m1 v1) + m2 v2) + m3 v3``;
* ``pow(x, y) = exp2(log2(x) * y)`` with Mesa's polynomial ``log2`` (degree 4) and ``exp2``
  (degree 5) approximations (gallivm ``lp_bld_arit.c``).

XLA's CPU backend contracts ``a * b + c`` into an FMA wherever the CPU has one, and its
algebraic simplifier turns ``1 / sqrt(x)`` into an approximate ``rsqrt`` and ``a / broadcast(b)``
into ``a * broadcast(1 / b)``; so a plain float32 ``a * b``, ``1 / sqrt(x)`` or ``a / b`` is
not enough. `mul`, `div` and `sqrt` are primitives of their own that compute in float32 and
pass their result (and `div` a broadcast divisor) through `_ir_keep`, a select that changes no
value but that neither LLVM's contraction nor XLA's rewrites look through. `fma` emulates a
true FMA in float64, so it is fused whatever the CPU. `fmuladd` is the plain ``a * b + c``
that XLA contracts, as LLVM contracts llvmpipe's ``llvm.fmuladd``: fused where the CPU has an
FMA, as the driver's, for the per-fragment planes (where it holds in every compiled context;
tested). Inputs and results are float32.
Everything is differentiable; `normalize` of a zero vector and `safe_pow` at a base <= 0
return 0 with finite gradients (the double-``where`` pattern).
"""

from __future__ import annotations

import contextlib
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.core import ShapedArray
from jax.extend.core import Primitive
from jax.extend.mlir import ir
from jax.extend.mlir.dialects import stablehlo as hlo
from jax.interpreters import ad, batching, mlir

f32, f64 = jnp.float32, jnp.float64

# Mesa src/gallium/auxiliary/gallivm/lp_bld_arit.c, EXP_POLY_DEGREE 5 and LOG_POLY_DEGREE 4
EXP2_POLY = (
    1.000000000000000000000,
    0.693153073200168932794,
    0.240153617044375388211,
    0.0558263180532956664775,
    0.00898934009049466391101,
    0.00187757667519147912699,
)
LOG2_POLY = (
    2.88539009343309178325,
    0.961791550404184197881,
    0.577440339438736392009,
    0.403343858251329912514,
    0.406718052498846252698,
)


_PLAIN = [False]


@contextlib.contextmanager
def plain_arithmetic():
    """Within this block, trace the primitives as ordinary ``jnp`` operations in the inputs' dtype.

    For checks only: under ``jax.enable_x64(True)`` with float64 inputs the whole shading then
    runs in float64 (central finite differences of the mathematical model). Functions already
    compiled keep their exact float32 arithmetic; call un-jitted functions inside the block.
    """
    _PLAIN[0] = True
    try:
        yield
    finally:
        _PLAIN[0] = False


def plain_active() -> bool:
    """Whether `plain_arithmetic` is in force (then `difflight.xla.fence` holds nothing either)."""
    return _PLAIN[0]


# The four primitives below round as the driver does. Each is a JAX primitive of its own, bound
# as one operation and lowered straight to StableHLO: the float32 operation, then `_ir_keep`'s
# select, so that tracing and lowering a stage costs one operation per call. Operands broadcast as
# in numpy (`_ranked` gives them one rank: JAX's broadcasting batching rule needs that, except
# for scalars). Their derivatives are plain float32 expressions: the barrier is not needed
# there, and `fma`'s float64 must not reach a linearized or transposed computation that JAX
# evaluates later (optimistix's Jacobian operators, reverse mode).


def _ir_keep(x, shape):
    """``x``, unchanged (a NaN stays a NaN), behind a select that keeps it a value of its own
    (StableHLO ``select(x != x, NaN, x)``): LLVM does not contract a product behind it into a
    following add, and XLA does not rewrite ``1 / sqrt`` through it. Checked bit for bit
    against numpy by ``tests/test_fp32.py``."""
    t = ir.RankedTensorType.get(shape, ir.F32Type.get())
    nan = hlo.constant(ir.DenseElementsAttr.get_splat(t, ir.FloatAttr.get(ir.F32Type.get(), math.nan)))
    isnan = hlo.compare(x, x, hlo.ComparisonDirectionAttr.get("NE"), compare_type=hlo.ComparisonTypeAttr.get("FLOAT"))
    return hlo.select(isnan, nan, x)


def _ir_fma(a, b, c, shape):
    """``fma`` in StableHLO: the float64 product is exact and the float64 sum is rounded once
    before the rounding to float32; the two roundings differ from one only when the float64
    sum lands exactly on a float32 midpoint (about 1 in 2^29 operations), which is left alone
    for speed."""
    t64 = ir.RankedTensorType.get(shape, ir.F64Type.get())
    a, b, c = (hlo.convert(t64, x) for x in (a, b, c))
    return hlo.convert(ir.RankedTensorType.get(shape, ir.F32Type.get()), hlo.add(hlo.multiply(a, b), c))


def _lowering(body, hide_broadcasts: bool = False):
    """A lowering rule: the operands broadcast to the result's shape, then ``body``.
    ``hide_broadcasts``: a broadcast operand goes through `_ir_keep`'s select first, which XLA
    does not look through: it rewrites ``a / broadcast(b)`` into ``a * broadcast(1 / b)``,
    two roundings instead of one."""

    def rule(ctx, *args):
        shape = ctx.avals_out[0].shape
        out = []
        for x, aval in zip(args, ctx.avals_in):
            if aval.shape != shape:
                t = ir.RankedTensorType.get(shape, ir.F32Type.get())
                dims = list(range(len(shape) - len(aval.shape), len(shape)))  # numpy's alignment
                x = hlo.broadcast_in_dim(t, x, ir.DenseI64ArrayAttr.get(dims))
                if hide_broadcasts:
                    x = _ir_keep(x, shape)
            out.append(x)
        return [body(*out, shape)]

    return rule


def _primitive(name: str, lowered, jvp, nargs: int, hide_broadcasts: bool = False):
    """An elementwise float32 primitive of ``nargs`` operands: ``lowered`` (StableHLO
    operations) computes it, eagerly too (as a compiled program of its own);
    ``jvp(bind, primals, tangents)`` is its derivative (tangents as arrays)."""
    prim = Primitive(f"difflight_{name}")
    prim.def_impl(jax.jit(lambda *args: prim.bind(*args)))
    prim.def_abstract_eval(lambda *avals: ShapedArray(np.broadcast_shapes(*(a.shape for a in avals)), f32))
    mlir.register_lowering(prim, _lowering(lowered, hide_broadcasts))
    (batching.defbroadcasting if nargs > 1 else batching.defvectorized)(prim)

    def rule(primals, tangents):
        tangents = [ad.instantiate_zeros(t) for t in tangents]
        return jvp(prim.bind, primals, tangents)

    ad.primitive_jvps[prim] = rule
    return prim.bind


def _mul_jvp(bind, primals, tangents):
    (a, b), (da, db) = primals, tangents
    return bind(a, b), da * b + a * db


def _fma_jvp(bind, primals, tangents):
    (a, b, c), (da, db, dc) = primals, tangents
    return bind(a, b, c), da * b + a * db + dc


def _div_jvp(bind, primals, tangents):
    (a, b), (da, db) = primals, tangents
    q = bind(a, b)
    return q, (da - q * db) / b


def _sqrt_jvp(bind, primals, tangents):
    (a,), (da,) = primals, tangents
    r = bind(a)
    return r, da / (2.0 * jnp.where(r > 0, r, 1.0))


_mul = _primitive("mul", lambda a, b, s: _ir_keep(hlo.multiply(a, b), s), _mul_jvp, 2)
_fma = _primitive("fma", _ir_fma, _fma_jvp, 3)
_fmuladd = _primitive("fmuladd", lambda a, b, c, s: hlo.add(hlo.multiply(a, b), c), _fma_jvp, 3)
_div = _primitive("div", lambda a, b, s: _ir_keep(hlo.divide(a, b), s), _div_jvp, 2, hide_broadcasts=True)
_sqrt = _primitive("sqrt", lambda a, s: _ir_keep(hlo.sqrt(a), s), _sqrt_jvp, 1)


def _ranked(*xs):
    """The operands as float32 arrays of one rank (leading axes of 1 added, as numpy aligns
    shapes): JAX's broadcasting batching rule, which the primitives use, needs equal ranks."""
    xs = [jnp.asarray(x, f32) for x in xs]
    n = max(x.ndim for x in xs)
    return [x.reshape((1,) * (n - x.ndim) + x.shape) for x in xs]


def mul(a, b):
    """float32 ``a * b``, rounded once, never fused into a following add."""
    if _PLAIN[0]:
        return jnp.multiply(a, b)
    return _mul(*_ranked(a, b))


def fma(a, b, c):
    """float32 ``fma(a, b, c)``, correctly rounded (``llvm.fmuladd`` on an FMA CPU)."""
    if _PLAIN[0]:
        return jnp.multiply(a, b) + c
    return _fma(*_ranked(a, b, c))


def fmuladd(a, b, c):
    """float32 ``a * b + c`` as LLVM's ``llvm.fmuladd``, which llvmpipe's generated code uses:
    one fused multiply-add where the CPU has one, a product and a sum otherwise. XLA's CPU
    compiler contracts the product into the sum just as LLVM does for the driver, at the cost
    of one instruction where `fma` converts to float64 and back; but only where the product
    has no other use, which depends on what XLA makes of the program around it. Used for the
    per-fragment planes (`difflight.triangles.plane_eval`), where it holds in every program
    difflight compiles: checked bit for bit against a correctly rounded fma by
    ``tests/test_fp32.py``, end to end by the parity matrix, and in a fit's forward-mode
    step and under ``vmap`` by ``tests/test_fit.py``. Not for the ``pow`` polynomials: there,
    a fit's step and a batch of minnaert shadings left some of them unfused (up to 605 of
    27,648 values of a sphere one ulp off the render's), so they keep `fma`; nor for the
    viewport transform, whose product XLA shares with the unfused variant."""
    if _PLAIN[0]:
        return jnp.multiply(a, b) + c
    return _fmuladd(*_ranked(a, b, c))  # one primitive, so that an eager call fuses too


def div(a, b):
    """float32 ``a / b``, correctly rounded."""
    if _PLAIN[0]:
        return jnp.divide(a, b)
    return _div(*_ranked(a, b))


def sqrt(a):
    """float32 ``sqrt(a)``, correctly rounded (1/sqrt is never turned into an approximate rsqrt)."""
    if _PLAIN[0]:
        return jnp.sqrt(a)
    return _sqrt(jnp.asarray(a, f32))


def dot(a, b):
    """(..., n) x (..., n) -> (...): NIR's lowered fdot, ((z*z' + y*y') + x*x'), products unfused."""
    p = mul(a, b)
    s = p[..., -1]
    for i in range(p.shape[-1] - 2, -1, -1):
        s = s + p[..., i]
    return s


def inv_length(v):
    """``1 / sqrt(dot(v, v))`` as `normalize` computes it, (...,); 0 for a zero vector (and only then)."""
    d = dot(v, v)
    ok = d > 0
    return jnp.where(ok, div(1.0, sqrt(jnp.where(ok, d, 1.0))), 0.0)


def scale_unit(v, r):
    """``v * r`` for ``r = inv_length(v)`` (..., 1): normalize's last step; 0 where ``r`` is 0."""
    return jnp.where(r > 0, mul(v, r), 0.0)


def normalize(v):
    """GLSL normalize as llvmpipe computes it, v * (1 / sqrt(dot(v, v))); zero for a zero vector."""
    return scale_unit(v, inv_length(v)[..., None])


def _straight(value, x, slope):
    """`value` forward (bit exact), d/dx = slope (x - stop_gradient(x) is exactly 0 forward)."""
    return value + (x - lax.stop_gradient(x)) * slope


def _polynomial(x, coeffs):
    """lp_build_polynomial: even and odd Horner chains in x^2 with fmuladd, then odd * x + even."""
    x2 = mul(x, x)
    even = odd = None
    for i in range(len(coeffs) - 1, -1, -1):
        c = jnp.asarray(coeffs[i], f32)
        if i % 2 == 0:
            even = jnp.broadcast_to(c, x.shape) if even is None else fma(x2, even, c)
        else:
            odd = jnp.broadcast_to(c, x.shape) if odd is None else fma(x2, odd, c)
    return fma(odd, x, even)


def log2_approx(x):
    """lp_build_log2_approx for normal x > 0: exponent + y P(y^2), y = (m - 1)/(m + 1), m in [1, 2)."""
    bits = lax.bitcast_convert_type(lax.stop_gradient(x), jnp.uint32)
    e = ((bits >> 23) & 255).astype(jnp.int32)
    logexp = (e - 127).astype(f32)
    mant = lax.bitcast_convert_type((bits & 0x007FFFFF) | 0x3F800000, f32)
    k = lax.bitcast_convert_type((jnp.clip(254 - e, 1, 254) << 23).astype(jnp.uint32), f32)  # d mant / dx
    mant = _straight(mant, x, k)
    y = div(mant - 1.0, mant + 1.0)
    return fma(y, _polynomial(mul(y, y), LOG2_POLY), logexp)


def exp2_approx(t):
    """lp_build_exp2: clamp to [-126.99999, 128], 2^floor(t) (from bits) * P(fract(t))."""
    t = jnp.maximum(jnp.asarray(-126.99999, f32), jnp.minimum(jnp.asarray(128.0, f32), t))
    ip = jnp.floor(t)
    fp = t - lax.stop_gradient(ip)
    ii = lax.stop_gradient(ip).astype(jnp.int32)
    expi = lax.bitcast_convert_type(((ii + 127) << 23).astype(jnp.uint32), f32)
    return mul(expi, _polynomial(fp, EXP2_POLY))


def safe_pow(x, y):
    """GLSL pow(x, y) as llvmpipe computes it (lp_build_pow: exp2(log2(x) * y)), 0 for x <= 0."""
    if _PLAIN[0]:
        ok = x > 0
        return jnp.where(ok, jnp.exp2(y * jnp.log2(jnp.where(ok, x, 1.0))), 0.0)
    x, y = jnp.asarray(x, f32), jnp.asarray(y, f32)
    ok = x > 0
    xs = jnp.where(ok, x, 1.0)
    return jnp.where(ok, exp2_approx(mul(log2_approx(xs), y)), 0.0)


def reflect(i, n):
    """GLSL reflect(I, N) = I - (2 dot(N, I)) N, unfused."""
    return i - mul((2.0 * dot(n, i))[..., None], n)


def mat_vec(m, v):
    """(rows, cols) matrix times (..., cols) vectors: ((m[:,0] v0 + m[:,1] v1) + m[:,2] v2) + ..., unfused."""
    s = mul(m[:, 0], v[..., 0:1])
    for j in range(1, m.shape[1]):
        s = s + mul(m[:, j], v[..., j : j + 1])
    return s
