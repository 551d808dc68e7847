"""Sensor models (funnel_jax.model.sensors): injected noise statistics, biases, GNSS hold, seeds."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import funnel_jax as fj
from funnel_jax import registry
from funnel_jax.model.controllers.base import Measurement
from funnel_jax.model.sensors import SensorParams, normals

SIG = SensorParams(sigma_p=0.02, sigma_v=0.05, sigma_psi=0.03, sigma_yaw_rate=0.001, sigma_u=0.07,
                   bias_p=np.array([0.5, -0.2]), bias_v=np.array([0.01, 0.0]), bias_psi=0.1, bias_yaw_rate=-0.002,
                   bias_u=0.03, seed=7.0)
TRUE = Measurement(*(jnp.float64(v) for v in (3.0, -4.0, 0.5, 1.2, 0.01, 0.8, -0.3)))


def _measure_many(p, n, truth=TRUE):
    sensor = registry.sensors.get("noisy")
    state = sensor.init(p, jnp.float64)

    def body(state, j):
        m, state = sensor.measure(j, truth, state, p)
        return state, jnp.stack([m.x, m.y, m.x_dot, m.y_dot, m.psi, m.r, m.u, m.cos_psi, m.sin_psi])

    return np.asarray(jax.jit(lambda p: jax.lax.scan(body, state, jnp.arange(n))[1])(p))


def test_sample_mean_and_variance_of_the_injected_noise_match_sigma_and_bias():
    n = 40_000
    got = _measure_many(SIG, n)
    truth = np.array([TRUE.x, TRUE.y, TRUE.x_dot, TRUE.y_dot, TRUE.psi, TRUE.r, TRUE.u])
    sigma = np.array([SIG.sigma_p, SIG.sigma_p, SIG.sigma_v, SIG.sigma_v, SIG.sigma_psi, SIG.sigma_yaw_rate,
                      SIG.sigma_u])
    bias = np.array([*SIG.bias_p, *SIG.bias_v, SIG.bias_psi, SIG.bias_yaw_rate, SIG.bias_u])
    err = got[:, :7] - truth
    # mean within 4 standard errors; variance within 4 standard errors of a normal sample variance (√(2/n))
    np.testing.assert_array_less(np.abs(err.mean(0) - bias), 4 * sigma / np.sqrt(n))
    np.testing.assert_array_less(np.abs(err.var(0, ddof=1) / sigma**2 - 1), 4 * np.sqrt(2 / n))
    # the channels are independent of each other
    c = np.corrcoef(err.T)
    assert np.max(np.abs(c - np.eye(7))) < 4 / np.sqrt(n)
    # the controller gets cos, sin of the *measured* heading
    np.testing.assert_allclose(got[:, 7], np.cos(got[:, 4]), atol=1e-15)
    np.testing.assert_allclose(got[:, 8], np.sin(got[:, 4]), atol=1e-15)


def test_zero_noise_is_the_truth_and_gnss_is_held_between_fixes():
    got = _measure_many(SensorParams(), 5)
    truth = np.array([TRUE.x, TRUE.y, TRUE.x_dot, TRUE.y_dot, TRUE.psi, TRUE.r, TRUE.u])
    np.testing.assert_array_equal(got[:, :7], np.broadcast_to(truth, (5, 7)))
    # GNSS every 4 control samples: position and velocity held, heading fresh every sample
    p = SIG._replace(control_period=0.02, gnss_period=0.08)
    got = _measure_many(p, 12)
    for j in range(12):
        fix = 4 * (j // 4)
        np.testing.assert_array_equal(got[j, :4], got[fix, :4])
    assert len(np.unique(got[:, 4])) == 12 and len(np.unique(got[:, 0])) == 3


def test_seeds_are_reproducible_and_independent():
    a = np.asarray(normals(jnp.float64(3.0), jnp.arange(20_000), 7, jnp.float64))  # (7, 20000)
    b = np.asarray(normals(jnp.float64(3.0), jnp.arange(20_000), 7, jnp.float64))
    c = np.asarray(normals(jnp.float64(4.0), jnp.arange(20_000), 7, jnp.float64))
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)
    r = np.corrcoef(a.ravel(), c.ravel())[0, 1]
    assert abs(r) < 4 / np.sqrt(a.size)
    # a run's noise does not depend on the batch it is in
    batch = np.asarray(normals(jnp.array([4.0, 3.0, 9.0]), jnp.int32(17), 7, jnp.float64))
    np.testing.assert_array_equal(batch[:, 1], a[:, 17])
    np.testing.assert_array_equal(batch[:, 0], c[:, 17])


def test_closed_loop_same_seed_same_bytes_other_seed_other_run():
    cfg = fj.RunConfig(controller="lookahead", tf=0.2, log_interval=0.1, control="sampled", sensor="noisy")
    sp = SensorParams(control_period=0.01, sigma_p=0.05, sigma_psi=0.02, sigma_v=0.05)
    r1 = fj.simulate(fj.Params(sensor=sp._replace(seed=1.0)), cfg)
    r1b = fj.simulate(fj.Params(sensor=sp._replace(seed=1.0)), cfg)
    r2 = fj.simulate(fj.Params(sensor=sp._replace(seed=2.0)), cfg)
    assert np.asarray(r1.log.out.tau).tobytes() == np.asarray(r1b.log.out.tau).tobytes()
    assert not np.array_equal(r1.log.out.tau, r2.log.out.tau)
    # a noisy sensor with every σ and bias 0 is the exact one, to rounding (its controller evaluation is a
    # separate XLA computation: 1 ulp differences)
    e = fj.simulate(fj.Params(sensor=SensorParams(control_period=0.002)), cfg.replace(sensor="exact"))
    z = fj.simulate(fj.Params(sensor=SensorParams(control_period=0.002)), cfg)
    np.testing.assert_allclose(e.log.out.tau, z.log.out.tau, rtol=1e-13)


def test_seed_is_a_sweep_axis():
    from funnel_jax.sweep.plan import batch_params, plan_table
    from funnel_jax.sweep.spec import parse_spec

    spec = parse_spec('[base]\ncontroller = "lookahead"\ntf = 0.1\ncontrol = "sampled"\nsensor = "noisy"\n'
                      '[base.params]\nsigma_p = 0.01\n[[axis]]\nname = "seed"\nvalues = [0, 1, 2]\n')
    p = batch_params(spec, plan_table(spec))
    assert np.asarray(p.sensor.seed).tolist() == [0.0, 1.0, 2.0]
    with pytest.raises(Exception, match="never read"):
        parse_spec('[base]\ntf = 0.1\n[[axis]]\nname = "seed"\nvalues = [0, 1]\n')
