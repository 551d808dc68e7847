"""funnel_jax.model.fastmath: the vectorisable float64 sincos against NumPy's libm."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from funnel_jax.model.fastmath import FAST_LIMIT, heading_trig, log1p_unit, sincos


def _ulps(got, want):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    return np.abs(got - want) / np.spacing(np.maximum(np.abs(want), np.finfo(np.float64).tiny))


def _arguments():
    rng = np.random.default_rng(7)
    return np.concatenate([
        rng.uniform(-4.0, 4.0, 20000),  # headings
        rng.uniform(-1e3, 1e3, 20000),  # wound-up headings
        rng.uniform(-FAST_LIMIT, FAST_LIMIT, 20000),  # up to the limit of the exact reduction
        np.arange(-2000, 2001) * (np.pi / 4),  # octant edges, where the quadrant flips
        np.arange(-2000, 2001) * (np.pi / 2) + np.spacing(np.pi * 1000),
        np.array([0.0, -0.0, 1e-300, -1e-300, 5e-324, 1e-9, np.pi, -np.pi, FAST_LIMIT, -FAST_LIMIT]),
    ])


def test_sincos_is_within_two_ulps_of_libm_up_to_the_limit():
    x = _arguments()
    c, s = jax.jit(sincos)(jnp.asarray(x))
    # NumPy's libm is within 1 ulp of the exact value; sincos measured within 2 of mpmath's.
    assert _ulps(c, np.cos(x)).max() <= 2.0
    assert _ulps(s, np.sin(x)).max() <= 2.0
    # and on an absolute scale (near the zeros an ulp of the value is tiny)
    np.testing.assert_allclose(np.asarray(c), np.cos(x), rtol=0, atol=2e-16)
    np.testing.assert_allclose(np.asarray(s), np.sin(x), rtol=0, atol=2e-16)


def test_sincos_exact_values_and_signs():
    c, s = sincos(jnp.asarray([0.0, -0.0]))
    assert np.all(np.asarray(c) == 1.0)
    assert np.asarray(s)[0] == 0.0 and np.signbit(np.asarray(s)[1])  # sin(-0) = -0, as libm
    tiny = jnp.asarray(1e-300)
    assert sincos(tiny)[1] == tiny and sincos(tiny)[0] == 1.0


def test_sincos_derivatives_are_the_analytic_ones():
    x = jnp.asarray(np.linspace(-7.0, 7.0, 57))
    dc = jax.vmap(jax.grad(lambda a: sincos(a)[0]))(x)
    ds = jax.vmap(jax.grad(lambda a: sincos(a)[1]))(x)
    np.testing.assert_allclose(np.asarray(dc), -np.sin(np.asarray(x)), atol=2e-16)
    np.testing.assert_allclose(np.asarray(ds), np.cos(np.asarray(x)), atol=2e-16)
    # second derivative through the custom rule: d²/dx² sin = -sin
    d2s = jax.vmap(jax.grad(jax.grad(lambda a: sincos(a)[1])))(x)
    np.testing.assert_allclose(np.asarray(d2s), -np.sin(np.asarray(x)), atol=2e-16)


@pytest.mark.parametrize("big", [2.0 * FAST_LIMIT, 1e12, np.inf, np.nan])
def test_heading_trig_falls_back_to_libm_for_the_whole_batch(big):
    psi = jnp.asarray([0.3, -2.0, big])
    c, s = jax.jit(heading_trig)(psi)
    with np.errstate(invalid="ignore"):
        want_c, want_s = np.cos(np.asarray(psi)), np.sin(np.asarray(psi))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(psi)))
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(psi)))
    np.testing.assert_allclose(np.asarray(c)[:2], want_c[:2], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(s)[:2], want_s[:2], rtol=1e-15)


def test_float32_goes_to_jnp():
    x = jnp.asarray(np.linspace(-3, 3, 11), jnp.float32)
    c, s = sincos(x)
    assert c.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(x)))
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(x)))


def test_log1p_unit_is_within_two_ulps_of_libm():
    rng = np.random.default_rng(3)
    u = np.concatenate([rng.uniform(0.0, 1.0, 50000), np.logspace(-320, 0, 20000),
                        np.sqrt(2.0) - 1.0 + np.arange(-50, 51) * 1e-16,  # around the k switch
                        [0.0, 5e-324, 1e-300, 2.0**-29, 2.0**-54, 0.5, 1.0]])
    got = np.asarray(jax.jit(log1p_unit)(jnp.asarray(u)))
    want = np.log1p(u)
    normal = u >= np.finfo(np.float64).tiny  # XLA:CPU flushes subnormals to zero, jnp.log1p too
    assert _ulps(got[normal], want[normal]).max() <= 2.0
    np.testing.assert_array_equal(got[~normal], np.asarray(jax.jit(jnp.log1p)(jnp.asarray(u[~normal]))))


def test_softplus_uses_it_and_keeps_its_values():
    from funnel_jax.sim.metrics import _softplus

    a = np.concatenate([np.linspace(-800.0, 800.0, 20001), [0.0, -1e-12, 1e-12, 36.0, 37.0, 710.0]])
    got = np.asarray(jax.jit(_softplus)(jnp.asarray(a)))
    want = np.logaddexp(0.0, a)  # log(1 + e^a), NumPy's own formula
    tiny = np.finfo(np.float64).tiny  # below it XLA:CPU flushes to zero
    np.testing.assert_allclose(got, want, rtol=4e-16, atol=4 * tiny)
    assert np.isnan(np.asarray(_softplus(jnp.asarray(np.nan))))
    assert np.asarray(_softplus(jnp.asarray(np.inf))) == np.inf
