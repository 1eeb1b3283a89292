"""relightjax.xla: the programs relightjax compiles have no YNNPACK fusions where jaxlib accepts
the option, the results are XLA's own loops' (same values), and the wrapper is a jax.jit."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from relightjax import xla


def _soft_edges(x, width):
    # the light fit's pattern: a log-sum-exp over a short leading axis of a wide array
    return -width * jax.nn.logsumexp(-x / width, axis=0)


def _has_ynn(compiled) -> bool:
    return "__ynn_fusion" in compiled.as_text()


@pytest.fixture
def x():
    return jnp.asarray(np.random.default_rng(0).normal(size=(3, 8, 4096)), jnp.float32)


def test_programs_compile_without_ynn_fusions_and_agree_with_the_defaults(x):
    if not xla.options():
        pytest.skip("this jaxlib does not accept xla_cpu_experimental_ynn_fusion_type")
    default = jax.jit(_soft_edges).lower(x, 0.1).compile()
    ours = xla.jit(_soft_edges).lower(x, 0.1).compile()
    assert not _has_ynn(ours)
    if jax.default_backend() == "cpu":
        # the option is there because the CPU defaults fuse this reduction through YNNPACK; when a
        # jaxlib stops doing so this fails, and the option (and its measurements) need a new look
        assert _has_ynn(default)
    # same values: a reduction of 3 terms, summed in whatever order, agrees to float32 rounding
    np.testing.assert_allclose(np.asarray(ours(x, 0.1)), np.asarray(default(x, 0.1)), rtol=2e-6, atol=1e-6)


def test_jit_keeps_jax_jit_keywords_and_attributes(x):
    calls = []

    def f(a, n):
        calls.append(n)  # runs at trace time only
        return a.sum() * n

    g = xla.jit(f, static_argnames=("n",))
    assert g.__name__ == "f" and g.__wrapped__ is f
    assert float(g(x, 2)) == pytest.approx(2 * float(x.sum()), rel=1e-5)
    g(x, 2)
    assert calls == [2]  # compiled once, served from the cache
    g(x, 3)
    assert calls == [2, 3]  # a new static value traces again
    assert hasattr(g.lower(x, 2), "compile")
    g.clear_cache()
    g(x, 2)
    assert calls == [2, 3, 2]

    @xla.jit
    def h(a):
        return a * 2

    np.testing.assert_array_equal(np.asarray(h(x)), np.asarray(x) * 2)


def test_inside_another_trace_the_call_is_a_plain_jit(x):
    # JAX refuses compiler options on a program staged into another (the user's jit, grad):
    # there the call goes to a plain jax.jit and the outer program's options rule
    f = xla.jit(_soft_edges)
    direct = np.asarray(f(x, 0.1))
    np.testing.assert_allclose(np.asarray(jax.jit(lambda a: f(a, 0.1))(x)), direct, rtol=2e-6, atol=1e-6)
    g = jax.grad(lambda w: f(x, w).sum())(0.1)
    fd = (float(f(x, 0.1 + 1e-3).sum()) - float(f(x, 0.1 - 1e-3).sum())) / 2e-3
    assert np.isfinite(g) and float(g) == pytest.approx(fd, rel=1e-2)
    assert jax.vmap(lambda a: f(a, 0.1))(jnp.stack([x, x])).shape == (2,) + direct.shape


def test_default_setting_and_an_unknown_option(monkeypatch):
    xla.options.cache_clear()
    monkeypatch.setenv("RELIGHTJAX_XLA_OPTIONS", "default")
    try:
        assert xla.options() == {}
    finally:
        xla.options.cache_clear()
    monkeypatch.delenv("RELIGHTJAX_XLA_OPTIONS")
    # an option XLA does not know is left out, not an error at the user's first compile
    monkeypatch.setattr(xla, "CANDIDATE", {"xla_cpu_no_such_option_relightjax": "1"})
    try:
        assert xla.options() == {}
    finally:
        xla.options.cache_clear()
