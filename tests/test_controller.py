"""Controller stages against the NumPy oracle and against analytic properties."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref
from helpers import as_dicts, random_params
from hypothesis import given, settings
from hypothesis import strategies as st

import funnel_jax as fj
from funnel_jax import registry
from funnel_jax.model.controllers.base import Measurement, Reference
from funnel_jax.model.controllers.funnel import ControllerState, funnel_gain, fuzzy_regressor, memberships
from funnel_jax.model.scenarios.simulation_a import reference
from funnel_jax.params import funnel_width

finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(finite, finite, st.floats(0.05, 5.0))
def test_fuzzy_regressor_is_normalised_and_in_unit_interval(x1, x2, width):
    g = np.asarray(fuzzy_regressor(jnp.float64(x1), jnp.float64(x2), jnp.float64(width)))
    assert g.shape == (9,)
    assert np.all(np.isfinite(g)) and np.all(g >= 0.0) and np.all(g <= 1.0)
    np.testing.assert_allclose(g.sum(), 1.0, rtol=1e-12)


def test_fuzzy_regressor_matches_oracle_and_memberships_saturate():
    rng = np.random.default_rng(0)
    for x1, x2 in rng.normal(0, 2, (100, 2)):
        np.testing.assert_allclose(np.asarray(fuzzy_regressor(x1, x2, 0.5)), ref.fuzzy_regressor(x1, x2, 0.5),
                                   rtol=1e-12)
    mu = np.asarray(memberships(jnp.array([-3.0, -1.0, 0.0, 1.0, 3.0]), 0.5))
    np.testing.assert_allclose(mu[0], [1, 1, np.exp(-2), np.exp(-8), np.exp(-32)])  # μ_N, eq (24)
    np.testing.assert_allclose(mu[2], mu[0][::-1])  # μ_P mirrors μ_N, eq (26)
    np.testing.assert_allclose(mu[1], np.exp(-2 * np.array([9, 1, 0, 1, 9.0])))  # μ_Z, eq (25)


def test_funnel_width_starts_at_rho0_decreases_monotonically_to_rho_inf():
    cp = fj.MetricParams()
    t = jnp.concatenate([jnp.zeros(1), jnp.geomspace(1e-3, 1e12, 2000)])
    nu = np.asarray(funnel_width(t, cp))
    assert nu[0] == pytest.approx(25.0)
    assert np.all(np.diff(nu) < 0)
    assert nu[-1] == pytest.approx(0.25, rel=1e-8) and np.all(nu > 0.25)
    assert float(funnel_width(jnp.float64(100.0), cp)) == pytest.approx(24.75 / 7.0 + 0.25)  # 1 + 0.06·100 = 7


def test_funnel_gain_limits():
    nu = jnp.float64(2.0)
    g = np.asarray(funnel_gain(jnp.array([0.0, 1e-3, 1.0, 1.999999, 2.0, 3.0, -2.0]), nu))
    assert g[0] == 0.0
    np.testing.assert_allclose(g[1], (1e-6 / (4.0 - 1e-6)) ** 2, rtol=1e-9)  # tanh(χ²) ≈ χ² near 0
    np.testing.assert_allclose(g[2], np.tanh((1 / 3) ** 2))
    np.testing.assert_allclose(g[[3, 4, 6]], 1.0)  # at (and just inside) the boundary χ → ∞
    np.testing.assert_allclose(g[5], np.tanh((9.0 / (4.0 - 9.0)) ** 2))  # outside: χ < 0, χ² finite
    dg = jax.grad(lambda x: funnel_gain(x, nu))(jnp.float64(2.0))
    assert np.isfinite(dg)


def _meas_state(rng, scd):
    s = np.array([rng.normal(0, 20), rng.normal(0, 20), rng.uniform(-4, 4), rng.normal(0, 1), rng.normal(0, 1),
                  rng.normal(0, 0.5)])
    return s


@pytest.mark.parametrize("variant", ["paper", "no-funnel", "lookahead"])
def test_controller_matches_numpy_oracle(variant):
    rng = np.random.default_rng(7)
    for _ in range(60):
        params = random_params(rng)
        vd, cd, scd = as_dicts(params)
        t = rng.uniform(0, 1800)
        s = _meas_state(rng, scd)
        pdot = ref.earth_velocity(t, s, scd)
        meas_d = dict(x=s[0], y=s[1], psi=s[2], u=s[3], r=s[5], xdot=pdot[0], ydot=pdot[1])
        integral, theta, rho = rng.normal(0, 2, 2), rng.normal(0, 3, (2, 9)), rng.uniform(0, 3, 2)
        want = ref.controller(t, meas_d, integral, theta, rho, cd, variant=variant, sc=scd)
        meas = Measurement(s[0], s[1], s[2], s[3], s[5], pdot[0], pdot[1])
        nu = funnel_width(np.float64(t), params.metrics)  # the task's funnel, given to the law with the reference
        law = registry.controllers.get(variant)
        out, d = law.apply(np.float64(t), meas, Reference(*reference(np.float64(t), params.scenario), nu),
                           ControllerState(integral, theta, rho), params.controller)
        for got, key in [(out.tau, "tau"), (out.xi, "xi"), (out.xi_dot, "xidot"), (nu, "nu"),
                         (out.signals["s"], "x1"), (out.signals["s_dot"], "x2"), (d.integral, "dI"),
                         (d.theta, "dtheta"), (d.rho, "drho")]:
            np.testing.assert_allclose(np.asarray(got), want[key], rtol=1e-9, atol=1e-9, err_msg=key)


def test_controller_cannot_read_sway_velocity():
    assert "v" not in Measurement._fields


def test_funnel_gain_far_outside_tends_to_tanh_1():
    """χ = ξ²/(ν² - ξ²) → -1 as |ξ| → ∞, so tanh(χ²) → tanh(1) ≈ 0.762, not 1 (README)."""
    g = np.asarray(funnel_gain(jnp.array([1e3, 1e6]), jnp.float64(1.0)))
    np.testing.assert_allclose(g, np.tanh(1.0), rtol=1e-5)
