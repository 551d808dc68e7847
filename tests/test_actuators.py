"""Actuator models (funnel_jax.model.actuators): lag step response, rate limit, saturation, the stagewise output."""
import jax.numpy as jnp
import numpy as np

import funnel_jax as fj
from funnel_jax.model.actuators import ActuatorParams, lag_exact, lag_step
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


def _rate_limited_lag_numpy(tau0, target, t_a, rate, s_end, h=1e-5):
    """τ̇ = clip((target - τ)/T_a, ±rate) by small RK4 steps, float64 (T_a = 0: steps of ±rate h, up to the target)."""
    lagged = t_a > 0

    def f(tau):
        return np.clip((target - tau) / np.where(lagged, t_a, 1.0), -rate, rate)

    tau, out = np.array(tau0, float), []
    for _ in range(int(round(s_end / h))):
        k1 = f(tau)
        k2 = f(tau + h / 2 * k1)
        k3 = f(tau + h / 2 * k2)
        k4 = f(tau + h * k3)
        ramp = tau + np.clip(target - tau, -rate * h, rate * h)
        tau = np.where(lagged, tau + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), ramp)
        out.append(tau.copy())
    return np.array(out)


def test_lag_exact_solves_the_rate_limited_lag():
    # four axes: ramp then exponential, exponential only, a pure rate limiter, no rate limit
    target = np.array([80.0, 10.0, -30.0, 5.0])
    tau0 = np.array([-20.0, 0.0, 10.0, 1.0])
    t_a = np.array([0.1, 0.1, 0.0, 0.2])
    rate = np.array([400.0, 400.0, 120.0, np.inf])
    p = ActuatorParams(tau_sat=np.full(4, np.inf), rate_max=rate, t_a=t_a)
    ref = _rate_limited_lag_numpy(tau0, target, t_a, rate, 0.6)
    s = np.array([1e-3, 0.01, 0.1, 0.2, 0.25, 0.3333, 0.6])
    got = np.array([np.asarray(lag_exact(jnp.asarray(target), jnp.asarray(tau0), p, si)) for si in s])
    np.testing.assert_allclose(got, ref[np.round(s / 1e-5).astype(int) - 1], rtol=0, atol=1e-6)
    # the ramp of axis 0 lasts (100 - 40) / 400 = 0.15 s: linear before, exponential after
    assert abs(got[2, 0] - (-20.0 + 400.0 * 0.1)) < 1e-12
    np.testing.assert_allclose(np.asarray(lag_exact(jnp.asarray(target), jnp.asarray(tau0), p, 0.0)), tau0)
    # saturation first: the target is the clipped command
    ps = p._replace(tau_sat=np.full(4, 6.0))
    np.testing.assert_allclose(np.asarray(lag_exact(jnp.asarray(target), jnp.asarray(tau0), ps, 50.0)),
                               [6.0, 6.0, -6.0, 5.0])


def test_lag_exact_agrees_with_the_held_step_where_that_is_exact():
    # the lag alone and the rate limit alone: the held model's step-end values are exact too
    for p in (ActuatorParams(t_a=np.array([0.1, 0.3])),
              ActuatorParams(rate_max=np.array([50.0, 5.0]))):
        tau_h = tau_e = jnp.zeros(2)
        for _ in range(300):
            tau_h = lag_step(jnp.array([4.0, -1.0]), tau_h, p, 1e-3)
            tau_e = lag_exact(jnp.array([4.0, -1.0]), tau_e, p, 1e-3)
        np.testing.assert_allclose(np.asarray(tau_h), np.asarray(tau_e), rtol=1e-12, atol=1e-12)


def _observed_order(output: str, layout: str = "uniform", switch: str = "stage", tf: float = 0.5, x0=None) -> float:
    """log2 of the ratio of successive differences of the final plant state: the sampled loop with the
    rate-limited lag (the asv-small values), T_c = 20 ms, RK4 at dt = 2, 1, 0.5 ms over tf."""
    ap = ActuatorParams(tau_sat=np.array([80.0, 24.0]), rate_max=np.array([400.0, 120.0]), t_a=np.array([0.1, 0.1]))
    p = fj.Params(sensor=SensorParams(control_period=0.02), actuator=ap)
    if x0 is not None:
        p = p._replace(scenario=p.scenario._replace(x0=x0[0], y0=x0[1]))
    finals = []
    for dt in (2e-3, 1e-3, 5e-4):
        cfg = fj.RunConfig(controller="lookahead", integrator="rk4", dt=dt, tf=tf, log_interval=tf, norm_times=(),
                           control="sampled", actuator="lag", actuator_output=output, current_layout=layout,
                           current_switch=switch)
        f = fj.simulate(p, cfg).final.plant
        finals.append(np.array([f.x, f.y, f.psi, f.u, f.v, f.r], float))
    d = [np.abs(finals[i] - finals[i + 1]).max() for i in range(2)]
    return float(np.log2(d[0] / d[1]))


def test_stagewise_output_keeps_rk4_order_and_held_output_is_first_order():
    # Independent of the code: a scheme of order q shrinks successive differences by 2^q per halving
    # (measured 1.00 and 3.99; the rate limit binds, so the held model's O(dt) switch is in play too).
    assert 0.7 < _observed_order("held") < 1.5  # the staircase: first order
    assert _observed_order("stagewise") > 3.3  # RK4 between the control samples


def _differences(switch: str, start, tf: float) -> list[float]:
    """Successive differences of the final plant state, RK4 at dt = 2, 1, 0.5 ms, stagewise thrusters, sectors."""
    ap = ActuatorParams(tau_sat=np.array([80.0, 24.0]), rate_max=np.array([400.0, 120.0]), t_a=np.array([0.1, 0.1]))
    p = fj.Params(sensor=SensorParams(control_period=0.02), actuator=ap)
    p = p._replace(scenario=p.scenario._replace(x0=start[0], y0=start[1]))
    finals = []
    for dt in (2e-3, 1e-3, 5e-4):
        cfg = fj.RunConfig(controller="lookahead", integrator="rk4", dt=dt, tf=tf, log_interval=tf, norm_times=(),
                           control="sampled", actuator="lag", actuator_output="stagewise", current_switch=switch)
        f = fj.simulate(p, cfg).final.plant
        finals.append(np.array([f.x, f.y, f.psi, f.u, f.v, f.r], float))
    return [float(np.abs(finals[i] - finals[i + 1]).max()) for i in range(2)]


def test_a_located_zone_switch_removes_the_currents_jump_from_the_step():
    # From (0, 3) m (zone Z2) the loop crosses the diagonal y = x into Z1 once, at 3.555 s, where the
    # current jumps. Stage-wise zones integrate the jump inside a step: differences of 1e-5-1e-4 m that do
    # not shrink with dt (measured 4.9e-5, 7.4e-5, 1.2e-5 over dt = 2 … 0.25 ms). A located switch redoes the
    # step in two parts at the crossing: 9e-12, 5e-12 (the same floor as before the crossing, 1.5e-11 and
    # 6.9e-12 at 3.5 s).
    stage = _differences("stage", (0.0, 3.0), 4.0)
    located = _differences("located", (0.0, 3.0), 4.0)
    assert min(stage) > 1e-6
    assert max(located) < 1e-9


def _continuous_differences(switch: str, start, tf: float) -> list[float]:
    """The difference of the final plant state between RK4 at dt = 1 and 0.5 ms, the continuous loop, sectors."""
    p = fj.Params()
    p = p._replace(scenario=p.scenario._replace(x0=start[0], y0=start[1]))
    finals = []
    for dt in (1e-3, 5e-4):
        cfg = fj.RunConfig(controller="lookahead", integrator="rk4", dt=dt, tf=tf, log_interval=tf, norm_times=(),
                           current_switch=switch)
        f = fj.simulate(p, cfg).final.plant
        finals.append(np.array([f.x, f.y, f.psi, f.u, f.v, f.r], float))
    return float(np.abs(finals[0] - finals[1]).max())


def test_a_located_zone_switch_in_the_continuous_loop_removes_most_of_the_step_dependence():
    # From (0, 3) m the continuous loop crosses into another zone before 3.5 s. Its controller is evaluated at
    # every stage and has non-smooth terms of its own, so RK4 is not in its asymptotic regime at these steps
    # either way; but integrated across, the current's jump dominates the difference between 1 and 0.5 ms (measured
    # 3.5e-3 m; 5.4e-3 m between 0.5 and 0.25 ms), and located, the whole closed loop split at the crossing, it is
    # 2.0e-4 m (2.6e-4 m).
    stage = _continuous_differences("stage", (0.0, 3.0), 3.5)
    located = _continuous_differences("located", (0.0, 3.0), 3.5)
    assert stage > 5 * located, (stage, located)
