"""Actuator models (funnel_jax.model.actuators): lag step response, rate limit, saturation."""
import jax
import jax.numpy as jnp
import numpy as np

import funnel_jax as fj
from funnel_jax.model.actuators import ActuatorParams, lag_step
from funnel_jax.model.sensors import SensorParams


def test_lag_step_response_is_one_minus_exp():
    dt, t_a = 1e-3, np.array([0.1, 0.25])
    p = ActuatorParams(t_a=t_a)
    tau = jnp.zeros(2)
    out = []
    for _ in range(1000):
        tau = lag_step(jnp.ones(2), tau, p, dt)
        out.append(np.asarray(tau))
    t = dt * np.arange(1, 1001)[:, None]
    np.testing.assert_allclose(np.array(out), 1 - np.exp(-t / t_a), rtol=0, atol=1e-12)
    # T_a = 0: no lag
    assert np.array_equal(np.asarray(lag_step(jnp.array([3.0, -2.0]), jnp.zeros(2), ActuatorParams(), dt)), [3.0, -2.0])


def test_rate_limit_never_exceeded_and_saturation_held_in_the_closed_loop():
    cfg = fj.RunConfig(controller="lookahead", tf=1.0, log_interval=1e-3, control="sampled", actuator="lag")
    rate, sat = np.array([400.0, 120.0]), np.array([80.0, 24.0])
    ap = ActuatorParams(tau_sat=sat, rate_max=rate, t_a=np.array([0.05, 0.05]))
    res = fj.simulate(fj.Params(sensor=SensorParams(control_period=0.02), actuator=ap), cfg)
    tau = np.asarray(res.log.out.tau)
    applied_rate = np.abs(np.diff(np.concatenate([np.zeros((1, 2)), tau]), axis=0)) / cfg.dt
    assert np.all(applied_rate <= rate * (1 + 1e-12))
    assert np.max(applied_rate[:, 0]) > 0.99 * rate[0]  # the limit binds (Table 2 gains ask for 1e5 N)
    assert np.all(np.abs(tau) <= sat)
    cmd = np.asarray(res.log.out.signals["tau_cmd"])
    assert res.metrics["max_abs_tau_cmd_u"] == np.max(np.abs(cmd[:, 0]))
    assert res.metrics["max_abs_tau_u"] == np.max(np.abs(tau[:, 0]))
    # time saturated: the rectangle rule over the steps of |τ_c| > τ_sat
    np.testing.assert_allclose(res.metrics["time_saturated_1"], cfg.dt * np.sum(np.abs(cmd[:-1, 0]) > sat[0]))


def test_ideal_actuator_applies_the_command():
    cfg = fj.RunConfig(controller="lookahead", tf=0.1, log_interval=1e-3, control="sampled")
    res = fj.simulate(fj.Params(sensor=SensorParams(control_period=0.01)), cfg)
    assert np.array_equal(res.log.out.tau, res.log.out.signals["tau_cmd"])
    assert res.metrics["time_saturated"] == 0.0
