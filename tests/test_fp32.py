"""`difflight.fp32` rounds as the GL driver does: each product, quotient and square root on its
own, correctly rounded, inside compiled code where XLA would fuse or rewrite them; `fma` fused.

numpy's float32 arithmetic is the reference: it rounds every operation once and fuses nothing.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from difflight import fp32, xla

N = 200_000


@pytest.fixture(scope="module")
def xyz():
    rng = np.random.default_rng(7)
    scale = (10.0 ** rng.uniform(-6, 6, (3, N))).astype(np.float32)
    return tuple(rng.standard_normal((3, N)).astype(np.float32) * scale)


def test_product_is_not_fused_into_the_following_add(xyz):
    a, b, c = xyz
    got = np.asarray(jax.jit(lambda a, b, c: fp32.mul(a, b) + c)(a, b, c))
    np.testing.assert_array_equal(got, a * b + c)  # numpy: rounded product, then rounded sum
    fused = (a.astype(np.float64) * b + c).astype(np.float32)
    assert np.mean(got != fused) > 0.01  # the data does tell fused from unfused


def test_chained_products_and_sums_round_every_step(xyz):
    a, b, c = xyz
    f = jax.jit(lambda a, b, c: fp32.mul(fp32.mul(a, b) + c, b) - fp32.mul(c, a))
    np.testing.assert_array_equal(np.asarray(f(a, b, c)), (a * b + c) * b - c * a)


def test_reciprocal_square_root_is_exact_not_rsqrt(xyz):
    x = np.abs(xyz[0])
    got = np.asarray(jax.jit(lambda x: fp32.div(1.0, fp32.sqrt(x)))(x))
    np.testing.assert_array_equal(got, np.float32(1.0) / np.sqrt(x))


def test_normalize_and_dot_match_their_glsl_lowering(xyz):
    v = np.stack(xyz, axis=-1)
    got_n = np.asarray(jax.jit(fp32.normalize)(v))
    d = (v[:, 2] * v[:, 2] + v[:, 1] * v[:, 1]) + v[:, 0] * v[:, 0]
    want = v * (np.float32(1.0) / np.sqrt(d))[:, None]
    ok = np.isfinite(d) & (d > 0)
    np.testing.assert_array_equal(got_n[ok], want[ok])
    got_d = np.asarray(jax.jit(fp32.dot)(v, v[::-1]))
    w = v[::-1]
    np.testing.assert_array_equal(got_d, (v[:, 2] * w[:, 2] + v[:, 1] * w[:, 1]) + v[:, 0] * w[:, 0])


def test_fma_is_fused(xyz):
    a, b, c = xyz
    got = np.asarray(jax.jit(fp32.fma)(a, b, c))
    want = (a.astype(np.float64) * b + c).astype(np.float32)  # exact product; one rounding in all but ~2^-29 of cases
    assert np.mean(got == want) == 1.0
    assert np.mean(got != a * b + c) > 0.01


def _cpu_has_fma() -> bool:
    with open("/proc/cpuinfo") as fh:
        return any(line.startswith("flags") and " fma " in f" {line.split(':', 1)[1]} " for line in fh)


@pytest.mark.parametrize("quick", [False, True])
def test_fmuladd_rounds_as_llvm_fmuladd_on_this_cpu(xyz, quick):
    """`fmuladd` is one correctly rounded fused multiply-add on a CPU with FMA (as llvmpipe's
    ``llvm.fmuladd``), a rounded product and sum without: compiled with either set of loop
    emitters, chained as in a polynomial and a plane (its sum the next one's addend), batched,
    and with the derivative of ``a b + c``."""
    a, b, c = xyz
    fused_cpu = _cpu_has_fma()

    def want(a, b, c):  # llvm.fmuladd on this CPU, in numpy
        return (a.astype(np.float64) * b + c).astype(np.float32) if fused_cpu else a * b + c

    fused = (a.astype(np.float64) * b + c).astype(np.float32)
    assert np.mean(fused != a * b + c) > 0.01  # the data does tell fused from unfused
    np.testing.assert_array_equal(np.asarray(xla.jit(fp32.fmuladd, quick=quick)(a, b, c)), want(a, b, c))
    chain = xla.jit(lambda a, b, c: fp32.fmuladd(c, b, fp32.fmuladd(a, b, c)), quick=quick)
    np.testing.assert_array_equal(np.asarray(chain(a, b, c)), want(c, b, want(a, b, c)))
    x = a.reshape(-1, 8)[:64]
    row = want(x, b[:8], c[:8])
    np.testing.assert_array_equal(np.asarray(jax.vmap(fp32.fmuladd, in_axes=(0, None, None))(x, b[:8], c[:8])), row)
    np.testing.assert_array_equal(np.asarray(fp32.fmuladd(x, b[:8], c[:8])), row)  # eager: the same
    g = jax.grad(lambda x, y, z: fp32.fmuladd(x, y, z), argnums=(0, 1, 2))(
        jnp.float32(2.0), jnp.float32(3.0), jnp.float32(5.0)
    )
    assert [float(v) for v in g] == [3.0, 2.0, 1.0]


def test_barrier_changes_no_value_and_passes_gradients():
    x = jnp.array([0.0, -0.0, 1.5, -3e38, np.inf, -np.inf, np.nan], jnp.float32)
    y = np.asarray(fp32.mul(x, jnp.ones_like(x)))
    np.testing.assert_array_equal(np.signbit(y), np.signbit(np.asarray(x)))
    np.testing.assert_array_equal(y, np.asarray(x))
    g = jax.grad(lambda a: fp32.mul(a, 3.0) + fp32.div(a, 2.0) + fp32.sqrt(a))(jnp.float32(4.0))
    assert float(g) == pytest.approx(3.0 + 0.5 + 0.25)


def test_primitives_broadcast_and_batch_as_numpy():
    """mul, div and fma take numpy-broadcast operands of any ranks, compiled and under vmap
    (batched against unbatched, of another rank, or a scalar), with the bytes numpy gives."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 3)).astype(np.float32)
    b = (rng.normal(size=3) + 2.0).astype(np.float32)
    c = np.float32(0.7)
    for f, ref in ((fp32.mul, np.multiply), (fp32.div, np.divide)):
        np.testing.assert_array_equal(np.asarray(jax.jit(f)(a, b)), ref(a, b))
        np.testing.assert_array_equal(np.asarray(jax.vmap(f, in_axes=(0, None))(a, b)), ref(a, b))
        np.testing.assert_array_equal(np.asarray(jax.vmap(f, in_axes=(None, 0))(b, a)), ref(b, a))
        np.testing.assert_array_equal(np.asarray(jax.vmap(lambda x: f(x, c))(a)), ref(a, c))
        np.testing.assert_array_equal(
            np.asarray(jax.vmap(jax.vmap(f, in_axes=(0, None)), in_axes=(None, 0))(b, a)),
            ref(b[None, :, None], a[:, None, :]),
        )
    want = (a.astype(np.float64) * b + c).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(jax.vmap(fp32.fma, in_axes=(0, None, None))(a, b, c)), want)
    np.testing.assert_array_equal(np.asarray(jax.vmap(fp32.sqrt)(np.abs(a))), np.sqrt(np.abs(a)))
