"""`difflight.xla`: the stages' compiler options, the fence that keeps a value computed once, and
the guard that keeps a long process under its limit on memory mappings."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from difflight import fp32, xla


def test_fence_keeps_every_value_and_passes_gradients_and_vmap():
    """`fence` stops XLA fusing a value's producer into its consumers: by default it holds it
    with a loop that XLA keeps (it cannot know its trip count), bit for bit (-0, NaN,
    infinity); with ``product`` through the identity product (equal values). Gradients pass
    unchanged (the loop has no reverse mode of its own) and it batches."""
    x = jnp.array([[0.0, -0.0, 1.5], [-3e38, np.inf, -np.inf], [np.nan, 1e-30, -2.0]], jnp.float32)
    with np.errstate(over="ignore", invalid="ignore"):  # -3e38 * 2 overflows, as on the device
        want = np.asarray(x) * np.float32(2.0)
    held = jax.jit(lambda v: xla.fence(v * 2.0))
    got = np.asarray(held(x))
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(want))
    assert "while" in held.lower(x).compile().as_text()  # not optimized away
    v = jnp.asarray(np.random.default_rng(1).normal(size=(40, 3)).astype(np.float32))
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda w: xla.fence(w, product=True))(v)), np.asarray(v))
    for product in (False, True):
        g = jax.grad(lambda w: jnp.sum(3.0 * xla.fence(w, product=product)))(v)
        np.testing.assert_array_equal(np.asarray(g), np.full(v.shape, 3.0, np.float32))
        batched = jax.vmap(lambda w: xla.fence(w, product=product) * 2.0)(v)
        np.testing.assert_array_equal(np.asarray(batched), np.asarray(v) * np.float32(2.0))
    # integers (the depth test's pixel indices) are held by the loop too, every value kept
    for dtype in (np.int32, np.int64, np.uint8):
        info = np.iinfo(dtype)
        n = np.array([info.min, info.min + 1, -1 if info.min else 1, 0, 1, 7, info.max - 1, info.max], dtype)
        held_int = jax.jit(lambda w: xla.fence(w ^ w.dtype.type(5)))
        with jax.enable_x64(True):
            got = np.asarray(held_int(n))
            text = held_int.lower(n).compile().as_text()
        assert got.dtype == dtype
        np.testing.assert_array_equal(got, n ^ dtype(5))
        assert "while" in text


def test_stage_jit_keeps_its_options_and_nests():
    # the stages compile without XLA's YNNPACK fusions (their identity products and short
    # reductions run slower there); this jaxlib must accept the option, or that speed is lost
    assert xla.compiler_options() == {"xla_cpu_experimental_ynn_fusion_type": ""}
    # and the set-up stages compile with its older loop emitters (faster to compile)
    assert xla.compiler_options(quick=True) == {
        "xla_cpu_experimental_ynn_fusion_type": "",
        "xla_cpu_use_fusion_emitters": False,
    }
    v = jnp.arange(12, dtype=jnp.float32).reshape(4, 3) - 5.0
    want = np.asarray(v) * np.float32(1.5)
    for quick in (False, True):
        f = xla.jit(lambda v, scale: xla.fence(fp32.mul(v, scale)), static_argnames=("scale",), quick=quick)
        np.testing.assert_array_equal(np.asarray(f(v, scale=1.5)), want)
    # inside a user's jit, where JAX allows no compiler options, it is plain jax.jit
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda w: f(w, scale=1.5) + 1.0)(v)), want + 1.0)
    g = jax.grad(lambda w: jnp.sum(f(w, scale=1.5)))(v)
    np.testing.assert_array_equal(np.asarray(g), np.full((4, 3), 1.5, np.float32))


def test_compiled_programs_are_dropped_past_half_the_mapping_limit(monkeypatch):
    """Below `MAPPINGS_SHARE` of the process's limit on memory mappings nothing is dropped;
    past it JAX's compiled programs are, with a warning naming the limit, their kernels'
    mappings go back, and a dropped function compiles again and gives the same values."""
    traces = []

    @jax.jit
    def f(x):
        traces.append(x.shape)
        return jnp.cumsum(jnp.sin(x)) * 2.0 + jnp.sort(x)

    xs = [np.linspace(0, 1, n, dtype=np.float32) for n in range(5, 45)]
    before = [np.asarray(f(x)) for x in xs]
    assert len(traces) == len(xs)
    held = xla._mappings()
    monkeypatch.setattr(xla, "_map_limit", lambda: int(held / xla.MAPPINGS_SHARE) + 1000)
    assert not xla.release_near_map_limit()
    f(xs[0])
    assert len(traces) == len(xs)  # still compiled
    monkeypatch.setattr(xla, "_map_limit", lambda: int(held / xla.MAPPINGS_SHARE) - 1)
    with pytest.warns(RuntimeWarning, match="vm.max_map_count"):
        assert xla.release_near_map_limit()
    assert xla._mappings() < held - 3 * len(xs)  # at least a kernel's three mappings per program
    after = [np.asarray(f(x)) for x in xs]
    assert len(traces) == 2 * len(xs)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)
