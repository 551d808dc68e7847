"""Rollout: against the NumPy oracle, RK4 order, batching, divergence isolation, dtypes, jit cache."""
import jax
import numpy as np
import pytest
import reference_numpy as ref
from helpers import as_dicts

import funnel_jax as fj
from funnel_jax.sim.driver import run
from funnel_jax.sim.rollout import _rollout_jit, simulate


def _state_vector(res):
    """(..., 28) closed-loop state in the oracle's layout [s(6), I(2), θ(18), ρ(2)]."""
    p, c = res.final.plant, res.final.ctrl
    s = np.stack([np.asarray(a) for a in p], -1)
    th = np.asarray(c.theta)
    return np.concatenate([s, np.asarray(c.integral), th.reshape(th.shape[:-2] + (18,)), np.asarray(c.rho)], -1)


@pytest.mark.parametrize("plant", ["vessel", "design-model"])
@pytest.mark.parametrize("controller", ["paper", "no-funnel", "lookahead"])
def test_euler_closed_loop_matches_numpy_oracle(plant, controller):
    n, dt = 400, 1e-3
    cfg = fj.RunConfig(plant=plant, controller=controller, dt=dt, tf=n * dt, log_interval=0.1)
    params = fj.Params()
    res = simulate(params, cfg)
    vd, cd, scd = as_dicts(params)
    want = ref.simulate(n, dt, vd, cd, scd, plant=plant, variant=controller)["X"][-1]
    np.testing.assert_allclose(_state_vector(res), want, rtol=1e-8, atol=1e-9)


@pytest.mark.slow
def test_rk4_matches_oracle_and_converges_at_fourth_order():
    """Smooth scenario: no current zones, start near the path (no large initial transient)."""
    base = dict(plant="vessel", controller="lookahead", integrator="rk4", current_layout="none", tf=2.0)
    params = fj.Params(scenario=fj.ScenarioParams(x0=-1.0, y0=0.3, psi0=0.0))
    vd, cd, scd = as_dicts(params)
    res = simulate(params, fj.RunConfig(dt=0.01, log_interval=0.1, **base))
    want = ref.simulate(200, 0.01, vd, cd, scd, plant="vessel", variant="lookahead", layout="none",
                        integrator="rk4")["X"][-1]
    np.testing.assert_allclose(_state_vector(res), want, rtol=1e-8, atol=1e-9)

    def final(dt):
        return _state_vector(simulate(params, fj.RunConfig(dt=dt, log_interval=0.1, **base)))[:6]

    exact = final(0.1 / 512)
    errs = [np.max(np.abs(final(0.1 / m) - exact)) for m in (16, 32, 64)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7), (errs, orders)


def _members():
    cp = fj.ControllerParams()
    k1 = np.array([[8.0, 8.0], [5.0, 7.0], [10.0, 3.0]])
    psi0 = np.array([np.pi / 6, 0.0, -1.0])
    return fj.Params(controller=cp._replace(k1=k1), scenario=fj.ScenarioParams(psi0=psi0)), k1, psi0


def test_batch_equals_runs_one_by_one():
    cfg = fj.RunConfig(tf=2.0, log_interval=0.5)
    batch, k1, psi0 = _members()
    res = fj.simulate_batch(batch, cfg)
    for i in range(3):
        one = fj.Params(controller=fj.ControllerParams(k1=k1[i]), scenario=fj.ScenarioParams(psi0=psi0[i]))
        solo = simulate(one, cfg)
        for a, b in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(solo)):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=1e-9, atol=1e-9)


def test_diverging_member_is_flagged_frozen_and_isolated():
    cfg = fj.RunConfig(tf=1.0, log_interval=0.1)
    k2 = np.array([[39.5, 39.5], [1e6, 1e6], [20.0, 20.0]])  # Euler is unstable for k2 dt ≫ 2
    batch = fj.Params(controller=fj.ControllerParams(k2=k2))
    res = fj.simulate_batch(batch, cfg)
    div = np.asarray(res.metrics["diverged"])
    assert div.tolist() == [False, True, False]
    t_div = float(res.metrics["divergence_time"][1])
    assert 0.0 < t_div < 0.1
    assert np.all(np.isfinite(_state_vector(res)))  # frozen at the last good state
    x_log = np.asarray(res.log.plant.x[1])
    assert np.all(x_log[np.asarray(res.log.t[1]) > t_div + 1e-9] == x_log[-1])
    for i in (0, 2):
        solo = simulate(fj.Params(controller=fj.ControllerParams(k2=k2[i])), cfg)
        np.testing.assert_allclose(_state_vector(res)[i], _state_vector(solo), rtol=1e-10, atol=1e-10)


def test_float32_agrees_with_float64_on_short_horizon():
    cfg = fj.RunConfig(controller="lookahead", tf=2.0, log_interval=0.1)
    a = simulate(fj.Params(), cfg)
    b = simulate(fj.Params(), cfg.replace(dtype="float32"))
    assert b.log.plant.x.dtype == np.float32 and a.log.plant.x.dtype == np.float64
    for name in ("x", "y", "psi"):
        np.testing.assert_allclose(np.asarray(getattr(b.log.plant, name)), np.asarray(getattr(a.log.plant, name)),
                                   atol=2e-3)
    np.testing.assert_allclose(np.asarray(b.log.out.xi), np.asarray(a.log.out.xi), atol=2e-3)


def test_jitted_rollout_does_not_recompile_for_new_values():
    cfg = fj.RunConfig(tf=0.2, log_interval=0.1)
    simulate(fj.Params(controller=fj.ControllerParams(k1=np.array([8.0, 8.0]))), cfg)
    n = _rollout_jit._cache_size()
    simulate(fj.Params(controller=fj.ControllerParams(k1=np.array([3.0, 4.0])), metrics=fj.MetricParams(beta=0.1)), cfg)
    assert _rollout_jit._cache_size() == n


def test_segmented_driver_equals_single_rollout_and_log_spans_0_to_tf():
    cfg = fj.RunConfig(tf=3.0, log_interval=0.25)
    a, b = simulate(fj.Params(), cfg), run(fj.Params(), cfg, segments=5)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-12, atol=1e-12)
    t = np.asarray(a.log.t)
    np.testing.assert_allclose(t, np.arange(13) * 0.25, atol=1e-12)
    assert float(a.log.plant.x[0]) == -1.2 and float(a.log.plant.psi[0]) == pytest.approx(np.pi / 6)


def test_metrics_match_definitions_on_oracle_trajectory():
    """A narrow, fast funnel that the error leaves: every metric recomputed from the oracle."""
    n, dt = 3000, 1e-3
    params = fj.Params(metrics=fj.MetricParams(rho_0=8.0, rho_inf=0.5, beta=20.0))
    cfg = fj.RunConfig(tf=n * dt, log_interval=0.5, norm_times=(1.0, 3.0, 99.0))
    m = simulate(params, cfg).metrics
    vd, cd, scd = as_dicts(params)
    X = ref.simulate(n, dt, vd, cd, scd)["X"]
    t = np.arange(n + 1) * dt
    outs = [ref.closed_loop_derivative(t[k], X[k], vd, cd, scd)[1] for k in range(n + 1)]
    xi = np.array([o["xi"] for o in outs])
    tau = np.array([o["tau"] for o in outs])
    nu = np.array([o["nu"] for o in outs])
    ratio = np.abs(xi) / nu[:, None]
    out = ratio >= 1
    assert out.any(), "scenario must leave the funnel for this test to mean something"
    np.testing.assert_allclose([m["max_ratio_1"], m["max_ratio_2"]], ratio.max(0), rtol=1e-8)
    for i in range(2):
        first = t[np.argmax(out[:, i])] if out[:, i].any() else np.nan
        np.testing.assert_allclose(float(m[f"first_violation_time_{i + 1}"]), first, atol=1e-9)
        np.testing.assert_allclose(float(m[f"time_outside_{i + 1}"]), out[:-1, i].sum() * dt, atol=1e-9)
        np.testing.assert_allclose(float(m[f"iae_{i + 1}"]), np.abs(xi[:-1, i]).sum() * dt, rtol=1e-8)
        np.testing.assert_allclose(float(m[f"ise_{i + 1}"]), (xi[:-1, i] ** 2).sum() * dt, rtol=1e-8)
        eps = 2 * 0.5
        exceed = np.abs(xi[:, i]) >= eps
        conv = np.nan if exceed[-1] else (t[np.nonzero(exceed)[0][-1]] if exceed.any() else 0.0)  # NaN: never converged
        np.testing.assert_allclose(float(m[f"conv_time_{i + 1}"]), conv, atol=1e-9)
        assert bool(m[f"converged_{i + 1}"]) == (not exceed[-1])
    np.testing.assert_allclose(float(m["time_outside"]), out[:-1].any(1).sum() * dt, atol=1e-9)
    np.testing.assert_allclose(float(m["effort"]), (tau[:-1] ** 2).sum() * dt, rtol=1e-8)
    np.testing.assert_allclose([m["max_abs_tau_u"], m["max_abs_tau_r"]], np.abs(tau).max(0), rtol=1e-8)
    np.testing.assert_allclose(float(m["max_abs_r"]), np.abs(X[:, 5]).max(), rtol=1e-8)
    np.testing.assert_allclose(float(m["max_abs_v"]), np.abs(X[:, 4]).max(), rtol=1e-8)
    np.testing.assert_allclose(float(m["err_norm_at_1"]), np.linalg.norm(xi[1000]), rtol=1e-8)
    np.testing.assert_allclose(float(m["err_norm_at_3"]), np.linalg.norm(xi[3000]), rtol=1e-8)
    assert np.isnan(float(m["err_norm_at_99"]))
    assert not bool(m["diverged"]) and np.isnan(float(m["divergence_time"]))


@pytest.mark.slow
def test_batch_in_blocks_equals_whole_batch(monkeypatch):
    """loop.in_blocks (cache-sized blocks of a large batch): same numbers, log and metrics, incl. the driver."""
    from funnel_jax.sim import loop as R
    cfg = fj.RunConfig(tf=0.37, log_interval=0.01)
    k1 = np.stack([np.linspace(3.0, 12.0, 8)] * 2, -1)
    k2 = np.full((8, 2), 39.5)
    k2[5] = 1e6  # one member diverges inside its block
    batch = fj.Params(controller=fj.ControllerParams(k1=k1, k2=k2))
    whole = fj.simulate_batch(batch, cfg)
    monkeypatch.setattr(R, "BLOCK", 4)
    blocked = fj.simulate_batch(batch, cfg.replace(norm_times=(0.1,)))  # a new trace sees BLOCK = 4
    segmented = run(batch, cfg.replace(norm_times=(0.1,)), segments=3)
    whole = whole._replace(metrics={k: v for k, v in whole.metrics.items() if not k.startswith("err_norm_at")})
    for res in (blocked, segmented):
        res.metrics.pop("err_norm_at_0.1")
    for other in (blocked, segmented):
        assert set(other.metrics) == set(whole.metrics)
        for a, b in zip(jax.tree_util.tree_leaves(whole), jax.tree_util.tree_leaves(other)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)
    assert np.asarray(blocked.metrics["diverged"]).tolist() == [i == 5 for i in range(8)]
