"""The chattering metric (metrics.py: tau_u_tv_rate, tau_r_tv_rate) against τ's total variation taken from the log.

With log_interval = dt the log holds τ at every step t_0 … t_N, so Σ_k |τ_k - τ_{k-1}| / T is a plain
NumPy sum over the logged rows, independent of the accumulators.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import funnel_jax as fj
from funnel_jax.config import PIController
from funnel_jax.model.controllers.base import ControlOutput
from funnel_jax.model.plants.base import PlantState
from funnel_jax.sim import driver
from funnel_jax.sim.metrics import finalize, init_metrics, mark_divergence, update_metrics

KEYS = ("tau_u_tv_rate", "tau_r_tv_rate")


def _rates(m, i=None) -> np.ndarray:
    return np.array([np.asarray(m[k]) if i is None else np.asarray(m[k])[i] for k in KEYS])


def _log_rate(tau: np.ndarray, duration: float) -> np.ndarray:
    """Σ |Δτ| / T per axis over the rows of a (rows, 2) τ log."""
    return np.abs(np.diff(tau, axis=0)).sum(0) / duration


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_continuous_rate_is_the_logged_total_variation(integrator):
    cfg = fj.RunConfig(controller="pid", integrator=integrator, tf=1.0, log_interval=1e-3)
    p = fj.default_params(cfg)
    res = fj.simulate(p, cfg)
    tau = np.asarray(res.log.out.tau)
    assert tau.shape == (1001, 2)
    want = _log_rate(tau, cfg.tf)
    assert np.all(want > 1.0)  # the check is not of two zeros
    np.testing.assert_allclose(_rates(res.metrics), want, rtol=1e-9)


def test_batch_rates_are_each_runs_own():
    cfg = fj.RunConfig(controller="pid", tf=0.5, log_interval=1e-3)
    p = fj.default_params(cfg)
    kp = np.asarray(p.controller.kp, float)
    pb = p._replace(controller=p.controller._replace(kp=np.stack([kp, 3.0 * kp])))
    res = fj.simulate_batch(pb, cfg)
    tau = np.asarray(res.log.out.tau)  # (B, rows, 2)
    for i in range(2):
        np.testing.assert_allclose(_rates(res.metrics, i), _log_rate(tau[i], cfg.tf), rtol=1e-9)
    assert np.all(_rates(res.metrics, 1) > _rates(res.metrics, 0))


def test_sampled_control_counts_the_held_tau_jumps_at_the_samples_only():
    cfg = fj.RunConfig(controller="pid", control="sampled", tf=1.0, log_interval=1e-3)
    p = fj.default_params(cfg)
    p = p._replace(sensor=p.sensor._replace(control_period=0.01))  # a sample every 10 steps, held between
    res = fj.simulate(p, cfg)
    tau = np.asarray(res.log.out.tau)
    jumps = np.abs(np.diff(tau, axis=0))  # row j + 1 minus row j
    moved = np.nonzero(jumps.sum(1))[0] + 1
    assert len(moved) > 50 and np.all(moved % 10 == 0)  # ideal actuator: τ changes at the samples only
    want = jumps[moved - 1].sum(0) / cfg.tf
    np.testing.assert_allclose(_rates(res.metrics), want, rtol=1e-9)
    # The same law, continuous: τ moves at every step, by about as much in total (a smooth law).
    cont = fj.simulate(p, cfg.replace(control="continuous", log_interval=cfg.tf)).metrics
    np.testing.assert_allclose(_rates(cont), want, rtol=0.2)


def test_diverged_run_counts_up_to_its_divergence():
    cfg = fj.RunConfig(controller="paper", tf=1.0, log_interval=1e-3)
    p = fj.default_params(cfg)
    p = p._replace(metrics=p.metrics._replace(blowup=200.0))  # the paper law's ρ̂ passes it within the second
    res = fj.simulate(p, cfg)
    m = res.metrics
    assert bool(m["diverged"])
    td = float(m["divergence_time"])
    k = int(round(td / cfg.dt))  # the state at t_k was rejected: the live samples are t_0 … t_{k-1}
    assert 10 < k < 900
    tau = np.asarray(res.log.out.tau)
    want = _log_rate(tau[:k], td)
    np.testing.assert_allclose(_rates(m), want, rtol=1e-9)
    # Counting the frozen tail (its rows are the held state, τ evaluated at later times) or dividing
    # by tf instead would both give other numbers.
    assert not np.allclose(want, _log_rate(tau[:k], cfg.tf), rtol=1e-3)
    longer = fj.simulate(p, cfg.replace(tf=1.5, log_interval=1.5)).metrics
    np.testing.assert_allclose(_rates(longer), want, rtol=1e-9)  # the horizon past divergence does not matter


def test_smooth_law_small_paper_law_large_after_the_first_minute():
    """Table 2's paper law (Euler, dt = 1 ms): its τ moves ~10⁴ times as much per second as a PID's."""
    cfg = fj.RunConfig(controller="paper", tf=75.0, log_interval=1e-3)
    res = fj.simulate(fj.default_params(cfg), cfg)
    assert not bool(res.metrics["diverged"])
    tau, t = np.asarray(res.log.out.tau), np.asarray(res.log.t)
    np.testing.assert_allclose(_rates(res.metrics), _log_rate(tau, cfg.tf), rtol=1e-9)
    late = _log_rate(tau[t >= 60.0], 15.0)  # the window after the first minute
    smooth_cfg = cfg.replace(controller="pid", log_interval=cfg.tf)
    smooth = fj.simulate(fj.default_params(smooth_cfg), smooth_cfg).metrics
    peak = np.array([float(smooth["max_abs_tau_u"]), float(smooth["max_abs_tau_r"])])
    assert np.all(_rates(smooth) < peak / 5.0)  # τ travels less than its own peak in 5 s
    assert np.all(late > 1e3 * _rates(smooth))


def test_error_controlled_loop_agrees_with_a_fine_fixed_step():
    """On the accepted grid of the error-controlled loop the variation of a smooth τ is the continuous one."""
    cfg = fj.RunConfig(controller="pid", integrator="rk4", tf=4.0, log_interval=4.0, dt=1e-3)
    p = fj.default_params(cfg)
    fixed = fj.simulate(p, cfg).metrics
    pi = driver.run(p, cfg.replace(integrator="tsit5", step_control=PIController(rtol=1e-8, atol=1e-10))).metrics
    assert np.all(_rates(fixed) > 1.0) and int(pi["n_accepted"]) < 1000  # a coarser, uneven grid
    np.testing.assert_allclose(_rates(pi), _rates(fixed), rtol=1e-3)


def _fold(taus, diverge_at=None, dt=0.1):
    """Fold a τ sequence (n, 2) through update_metrics as the fixed-step loop does, the last with weight 0."""
    mp = fj.Params().metrics
    acc = init_metrics(jnp.float64, 0)
    zero = jnp.zeros((), jnp.float64)
    s = PlantState(zero, zero, zero, zero, zero, zero)
    n = len(taus)
    for k, tau in enumerate(taus):
        t = jnp.asarray(k * dt)
        if diverge_at is not None and k == diverge_at:
            acc = mark_divergence(acc, jnp.array(True), t)
        out = ControlOutput(jnp.asarray(tau), jnp.full(2, 0.1), jnp.zeros(2))
        w = jnp.asarray(dt if k < n - 1 else 0.0)
        acc = update_metrics(acc, t, jnp.asarray(k), out, jnp.asarray(1.0), s, mp, w, jnp.zeros(0, jnp.int32))
    return finalize(acc, jnp.asarray((n - 1) * dt), ())


def test_first_sample_and_non_finite_tau_add_nothing():
    nan, inf = np.nan, np.inf
    taus = np.array([[1.0, 0.0], [3.0, -1.0], [nan, 2.0], [2.0, inf], [5.0, 1.0]])
    m = _fold(taus)
    # u: 1 → 3 → (skip) → 2 → 5; r: 0 → -1 → 2 → (skip) → 1; over T = 0.4 s
    np.testing.assert_allclose(_rates(m), np.array([2.0 + 1.0 + 3.0, 1.0 + 3.0 + 1.0]) / 0.4, rtol=1e-12)
    one = _fold(taus[:1])
    assert np.all(np.isnan(_rates(one)))  # a run of no duration has no rate


def test_frozen_steps_add_nothing_and_the_rate_is_over_the_time_to_divergence():
    taus = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 2.0], [100.0, -100.0], [-100.0, 100.0]])
    m = _fold(taus, diverge_at=3)  # flagged at t = 0.3: the samples from there on are frozen
    np.testing.assert_allclose(_rates(m), np.array([3.0, 2.0]) / 0.3, rtol=1e-12)


def test_gradient_through_the_first_sample_is_finite():
    base = np.array([[1.0, 0.0], [3.0, -1.0], [2.0, 2.0]])
    want = np.abs(np.diff(base, axis=0)).sum(0) / 0.2  # d/ds of Σ|s Δτ| / T for s > 0

    def rate(s, i):
        return _fold(s * jnp.asarray(base))[KEYS[i]]

    for i in (0, 1):
        g = jax.grad(rate)(jnp.asarray(1.5), i)
        assert np.isfinite(g)
        np.testing.assert_allclose(g, want[i], rtol=1e-12)
