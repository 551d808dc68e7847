"""The error-controlled rollout (funnel_jax/sim/adaptive.py, RunConfig(step_control=PIController(...))).

Most checks use a plug-in controller whose ξ is a known function of time (a clock: ξ_1 = A sin ωt,
ξ_2 = B e^{-λt}, τ = 0), so event times have closed forms and compiles are quick; the lock-step
batch is checked on the look-ahead law.
"""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import funnel_jax as fj
from funnel_jax import registry
from funnel_jax.config import PIController
from funnel_jax.domains import ANY, NONNEG, POS
from funnel_jax.model.controllers.base import Controller, ControlOutput, vessel_position
from funnel_jax.model.layout import stack
from funnel_jax.params import as_dtype, funnel_width
from funnel_jax.sim import adaptive
from funnel_jax.sim import metrics as M


class ClockParams(NamedTuple):
    """ξ_1 = amp sin(ω t), ξ_2 = b e^{-λ t}; a state q with q' = q², q(0) = q0 (blows up at 1/q0)."""

    omega: float = 0.5
    amp: float = 30.0
    b: float = 2.0
    lam: float = 1.0
    q0: float = 0.0

    DOMAINS = dict(omega=POS, amp=ANY, b=ANY, lam=NONNEG, q0=ANY)


def clock() -> Controller:
    def init(p, dtype):
        one = jnp.ones((), dtype)
        return stack([one, 0 * one, one, p.q0 * one])  # (cos ωt, sin ωt, e^{-λt}, q)

    def apply(t, meas, ref, s, p):
        xi = stack([p.amp * s[1], p.b * s[2]])
        xi_dot = stack([p.amp * p.omega * s[0], -p.lam * p.b * s[2]])
        d = stack([-p.omega * s[1], p.omega * s[0], -p.lam * s[2], s[3] ** 2])
        return ControlOutput(stack([0 * s[0], 0 * s[0]]), xi, xi_dot), d

    return Controller(ClockParams(), init, apply, vessel_position)


registry.controllers.register("test-clock", clock)

CLOCK = fj.RunConfig(controller="test-clock", integrator="tsit5", step_control=PIController(rtol=1e-8, atol=1e-10),
                     tf=4.0, log_interval=0.5, current_layout="none", norm_times=(1.3, 2.0))
CLOCK_PARAMS = fj.Params(controller=ClockParams())
TOL = CLOCK.step_control.rtol


@pytest.fixture(scope="module")
def clock_run():
    return adaptive.run(CLOCK_PARAMS, CLOCK)


def test_events_are_located_inside_the_step_to_rtol_level(clock_run):
    m = clock_run.metrics
    mp = fj.MetricParams()
    p = ClockParams()
    exact_violation = brentq(lambda t: p.amp * np.sin(p.omega * t) - float(funnel_width(t, mp)), 0.0,
                             np.pi / (2 * p.omega))
    exact_conv = np.log(p.b / (2 * mp.rho_inf)) / p.lam  # b e^{-λt} = ε = 2 ϱ∞
    got = float(m["first_violation_time_1"])
    assert abs(got - exact_violation) < 1e-7, (got, exact_violation)
    assert abs(float(m["conv_time_2"]) - exact_conv) < 1e-7, (float(m["conv_time_2"]), exact_conv)
    assert np.isnan(float(m["first_violation_time_2"])) and int(m["solver_status"]) == M.STATUS_OK
    # The steps are long: a time on the accepted grid would be off by far more.
    assert int(m["n_accepted"]) < 200
    # The fixed-step rollout quantises the same times to its grid (dt = 1 ms).
    fixed = fj.simulate(CLOCK_PARAMS, CLOCK.replace(step_control=None, integrator="rk4")).metrics
    assert 1e-6 < abs(float(fixed["first_violation_time_1"]) - exact_violation) < 1e-3


@pytest.mark.parametrize("mode", ["adaptive", "fixed"])
def test_near_event_times_are_where_xi_comes_within_delta_of_the_funnel_and_the_band(clock_run, mode):
    """near_violation_time: first |ξ_i| = (1 − δ) ν; near_conv_time: last |ξ_i| = (1 − δ) ε.

    Closed forms of the clock.
    """
    mp, p = fj.MetricParams(), ClockParams()
    d = float(mp.near_margin)
    near_violation = brentq(lambda t: p.amp * np.sin(p.omega * t) - (1 - d) * float(funnel_width(t, mp)), 0.0,
                            np.pi / (2 * p.omega))
    near_conv = np.log(p.b / ((1 - d) * 2 * mp.rho_inf)) / p.lam
    if mode == "adaptive":  # located inside the step, as the events are
        m, tol = clock_run.metrics, 1e-7
    else:  # on the 1 ms grid: the step time at or after the crossing (violation), at or before it (band)
        m, tol = fj.simulate(CLOCK_PARAMS, CLOCK.replace(step_control=None, integrator="rk4")).metrics, 1e-3
    tv, tc = float(m["near_violation_time_1"]), float(m["near_conv_time_2"])
    assert (0 <= tv - near_violation < tol) if mode == "fixed" else abs(tv - near_violation) < tol, (tv, near_violation)
    assert abs(tc - near_conv) < tol, (tc, near_conv)
    assert float(m["near_violation_time"]) == tv  # the run's: the earlier axis (ξ_2 never comes near ν)
    # δ > 0: the near events come before the violation and after the convergence crossing
    assert tv < float(m["first_violation_time_1"]) and tc > float(m["conv_time_2"])


@pytest.mark.parametrize("mode", ["adaptive", "fixed"])
def test_far_event_times_are_where_xi_gets_delta_past_the_funnel_and_the_band(clock_run, mode):
    """far_violation_time: first |ξ_i| = (1 + δ) ν; far_conv_time: last |ξ_i| = (1 + δ) ε.

    Closed forms of the clock.
    """
    mp, p = fj.MetricParams(), ClockParams()
    d = float(mp.near_margin)
    far_violation = brentq(lambda t: p.amp * np.sin(p.omega * t) - (1 + d) * float(funnel_width(t, mp)), 0.0,
                           np.pi / (2 * p.omega))
    far_conv = np.log(p.b / ((1 + d) * 2 * mp.rho_inf)) / p.lam
    if mode == "adaptive":
        m, tol = clock_run.metrics, 1e-7
    else:
        m, tol = fj.simulate(CLOCK_PARAMS, CLOCK.replace(step_control=None, integrator="rk4")).metrics, 1e-3
    tv, tc = float(m["far_violation_time_1"]), float(m["far_conv_time_2"])
    assert (0 <= tv - far_violation < tol) if mode == "fixed" else abs(tv - far_violation) < tol, (tv, far_violation)
    assert abs(tc - far_conv) < tol, (tc, far_conv)
    assert float(m["far_violation_time"]) == tv and np.isnan(float(m["far_violation_time_2"]))  # ξ_2 never leaves
    # δ > 0: the far events come after the violation and before the convergence crossing
    assert tv > float(m["first_violation_time_1"]) and tc < float(m["conv_time_2"])


def test_rows_and_norms_land_exactly_on_their_times_and_the_names_match_the_fixed_rollout(clock_run):
    log_t = np.asarray(clock_run.log.t)
    fixed = fj.simulate(CLOCK_PARAMS, CLOCK.replace(step_control=None, integrator="rk4"))
    np.testing.assert_array_equal(log_t, np.asarray(fixed.log.t))
    assert set(fixed.metrics) | {"solver_status", "n_accepted", "n_rejected"} == set(clock_run.metrics)
    p = ClockParams()
    for tn in CLOCK.norm_times:  # recorded only where a step ended exactly on the time
        expect = np.hypot(p.amp * np.sin(p.omega * tn), p.b * np.exp(-p.lam * tn))
        np.testing.assert_allclose(float(clock_run.metrics[f"err_norm_at_{tn:g}"]), expect, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(clock_run.log.out.xi[:, 0]), p.amp * np.sin(p.omega * log_t), rtol=1e-7,
                               atol=1e-7)


def test_steps_end_exactly_on_log_norm_and_switch_times():
    sc = fj.ScenarioParams(t_c1=0.37, t_c2=2.71)
    params = CLOCK_PARAMS._replace(scenario=sc)
    ends = np.asarray(adaptive.step_times(params, CLOCK, 400))
    ends = ends[~np.isnan(ends)]
    assert ends[-1] == CLOCK.tf and np.all(np.diff(ends) > 0)
    for t in (0.37, 2.71, *CLOCK.norm_times, *np.asarray(fj.simulate(CLOCK_PARAMS, CLOCK.replace(
            step_control=None, integrator="rk4")).log.t)[1:]):
        assert np.any(ends == t), t


def test_a_rejected_step_leaves_the_metrics_untouched():
    # the first trial step is far too long
    cfg = CLOCK.replace(dt=0.5, step_control=PIController(rtol=1e-12, atol=1e-14))
    params = as_dtype(CLOCK_PARAMS, jnp.float64)
    c0, cx, _, _ = adaptive._setup(params, cfg, None)
    c1 = adaptive._attempt(c0, jnp.asarray(0.5), cx)
    assert int(c1.n_rejected) == 1 and int(c1.n_accepted) == 0 and float(c1.dt) < float(c0.dt)
    for a, b in zip(jax.tree_util.tree_leaves((c0.acc, c0.t, c0.x)), jax.tree_util.tree_leaves((c1.acc, c1.t, c1.x))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # An accepted step does change them, and weighs the integrals by its length.
    c2 = c1
    while int(c2.n_accepted) == 0:
        c2 = adaptive._attempt(c2, jnp.asarray(0.5), cx)
    h = float(c2.t)
    np.testing.assert_allclose(np.asarray(c2.acc.iae), h * np.abs(np.array([0.0, 2.0])), rtol=1e-15)


def test_dtmin_and_max_steps_stop_a_run_with_its_status_not_an_error():
    res = adaptive.run(CLOCK_PARAMS, CLOCK.replace(step_control=CLOCK.step_control.replace(max_steps=7)))
    m = res.metrics
    assert int(m["solver_status"]) == M.STATUS_MAX_STEPS and int(m["n_accepted"]) + int(m["n_rejected"]) == 7
    assert np.asarray(res.log.t).shape == (9,) and np.all(np.isfinite(np.asarray(res.log.plant.x)))
    # Its later rows hold the state it stopped at.
    np.testing.assert_array_equal(np.asarray(res.log.plant.x)[-1], np.asarray(res.log.plant.x)[-2])
    stop = PIController(dtmin=0.25, rtol=1e-12, atol=1e-14)
    res = adaptive.run(CLOCK_PARAMS, CLOCK.replace(dt=0.5, step_control=stop))
    m = res.metrics
    assert int(m["solver_status"]) == M.STATUS_DTMIN and int(m["n_accepted"]) == 0 and not bool(m["diverged"])
    # Its metrics are those of the one sample it has, at t = 0 (ξ = (0, b), ν(0) = ϱ0).
    assert float(m["max_ratio"]) == 2.0 / 25.0 and float(m["iae_2"]) == 0.0


def test_divergence_freezes_the_run_and_is_located_inside_the_step():
    res = adaptive.run(CLOCK_PARAMS._replace(controller=ClockParams(q0=1.0)), CLOCK.replace(tf=2.0))
    m = res.metrics
    blowup = fj.MetricParams().blowup
    exact = 1.0 - 1.0 / blowup  # q = 1 / (1 - t) reaches blowup
    assert bool(m["diverged"]) and int(m["solver_status"]) == M.STATUS_OK
    # within 5 % of the distance to the pole (the cubic interpolates 1 / (1 - t) there), not at the step's end
    assert abs(float(m["divergence_time"]) - exact) < 5e-8, float(m["divergence_time"])
    q = float(res.final.ctrl[3])
    assert np.isfinite(q) and q < blowup and np.isnan(float(m["conv_time"]))


LOOK = fj.RunConfig(controller="lookahead", integrator="bosh3", step_control=PIController(rtol=1e-5), tf=0.3,
                    log_interval=0.1, norm_times=(0.2,))
LOOK_TOL = LOOK.step_control.rtol


def _one(batch, i):
    return jax.tree_util.tree_map(lambda a, ax: a[i] if ax == 0 else a, batch, fj.batch_axes(batch))


def test_the_batch_equals_the_runs_one_by_one():
    """Lanes do not interact: each run takes its own steps inside the lock-step batch.

    To the tolerance, not to the bit: the closed loop's last bits depend on the layout (one run
    or a trailing batch; the fixed-step rollout agrees to 1e-12 only), the error estimate is a
    difference of stages that magnifies them, and so the steps' ends differ by ~1e-8 s here.
    """
    batch = CLOCK_PARAMS._replace(controller=ClockParams(omega=np.array([0.4, 0.5, 0.7]), q0=np.array([0.0, 0.0, 0.5])))
    rb = adaptive.run(batch, CLOCK)
    assert len(set(np.asarray(rb.metrics["n_accepted"]).tolist())) > 1 and bool(rb.metrics["diverged"][2])
    for i in range(3):
        solo = adaptive.run(_one(batch, i), CLOCK)
        for a, b in zip(jax.tree_util.tree_leaves(rb), jax.tree_util.tree_leaves(solo)):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=100 * TOL, atol=100 * TOL)


def test_a_batch_larger_than_a_block_is_cut_into_padded_blocks_with_the_same_runs():
    """adaptive.BLOCK runs per while loop: 19 runs = two blocks of 16 (the last padded), 19 rows back.

    Each row is its own run.
    """
    n = adaptive.BLOCK + 3
    omega = np.linspace(0.3, 0.9, n)
    batch = CLOCK_PARAMS._replace(controller=ClockParams(omega=omega, q0=np.where(np.arange(n) == n - 1, 0.5, 0.0)))
    rb = adaptive.run(batch, CLOCK)
    assert np.shape(rb.metrics["n_accepted"]) == (n,) and np.shape(rb.final.plant.x) == (n,)
    assert np.asarray(rb.metrics["diverged"]).tolist() == [False] * (n - 1) + [True]  # the padded copies are cut off
    for i in (0, adaptive.BLOCK - 1, adaptive.BLOCK, n - 1):  # both ends of both blocks
        solo = adaptive.run(_one(batch, i), CLOCK)
        for a, b in zip(jax.tree_util.tree_leaves(rb.metrics), jax.tree_util.tree_leaves(solo.metrics)):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=100 * TOL, atol=100 * TOL)


def test_a_queue_of_runs_gives_every_run_what_its_block_gives(monkeypatch):
    """One log interval (a sweep's metrics): QUEUE_LANES lanes take the batch's runs one after another.

    11 runs on 4 lanes: runs end at different attempts (ω sets the steps) and two diverge early
    (q' = q², q0 = 0.5 blows up at t = 2), so lanes are refilled out of order. Every field of every
    run equals the blocks' (one block of 11) bit for bit: the lanes never mix.
    """
    n = 11
    cfg = CLOCK.replace(log_interval=CLOCK.tf)
    omega = np.linspace(0.3, 1.5, n)
    q0 = np.where(np.isin(np.arange(n), (1, 6)), 0.5, 0.0)
    batch = as_dtype(CLOCK_PARAMS._replace(controller=ClockParams(omega=omega, q0=q0)), jnp.float64)
    results = {}
    for lanes in (0, 4):
        monkeypatch.setattr(adaptive, "QUEUE_LANES", lanes)
        # traced afresh: QUEUE_LANES is read then
        results[lanes] = jax.jit(lambda p: adaptive._batched(p, cfg)[0])(batch)
        if lanes:  # and through adaptive.run, as a sweep calls it (split over the local devices, if several)
            split = adaptive.run(batch, cfg)
    blocks, queue = results[0], results[4]
    for a, b in zip(jax.tree_util.tree_leaves(split), jax.tree_util.tree_leaves(queue)):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    steps = np.asarray(blocks.metrics["n_accepted"])
    assert len(set(steps.tolist())) > 5
    assert np.asarray(blocks.metrics["diverged"]).tolist() == [i in (1, 6) for i in range(n)]
    for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(blocks)[0], jax.tree_util.tree_leaves(queue)):
        same = np.shape(a) == np.shape(b) and np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
        assert same, jax.tree_util.keystr(path)
    solo = adaptive.run(_one(batch, 9), cfg)  # and a run of the queue is that run
    for a, b in zip(jax.tree_util.tree_leaves(queue.metrics), jax.tree_util.tree_leaves(solo.metrics)):
        np.testing.assert_allclose(np.asarray(a)[9], np.asarray(b), rtol=100 * TOL, atol=100 * TOL)


@pytest.mark.slow  # the same property as the test above, on the look-ahead law (four compiles)
def test_the_batch_of_the_look_ahead_law_equals_its_runs_to_the_tolerance():
    """As above, on the look-ahead law's fast transient.

    Its steps' counts may differ by a few tenths of a percent: a last-bit difference moves an
    accept/reject decision near ε = 1, and the run then takes a slightly different grid (1444 against
    1438 steps, final states within 4e-6 m of each other at rtol 1e-5).
    """
    k1 = np.array([6.0, 8.0, 10.0])
    batch = fj.Params(controller=fj.ControllerParams(k1=np.stack([k1, k1], -1)),
                      scenario=fj.ScenarioParams(psi0=np.array([0.5, 0.0, -0.3])))
    rb = adaptive.run(batch, LOOK)
    for i in range(3):
        solo = adaptive.run(_one(batch, i), LOOK)
        n_solo = int(solo.metrics["n_accepted"])
        assert abs(int(rb.metrics["n_accepted"][i]) - n_solo) <= max(3, 0.01 * n_solo)
        for a, b in zip(rb.final.plant, solo.final.plant):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=20 * LOOK_TOL, atol=20 * LOOK_TOL)


def _assert_same_run(got, want, exact=True):
    assert set(got.metrics) == set(want.metrics) and "n_accepted" in got.metrics
    np.testing.assert_array_equal(np.asarray(got.metrics["n_accepted"]), np.asarray(want.metrics["n_accepted"]))
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        if exact:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        else:
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)


def test_every_public_entry_point_runs_the_error_controlled_mode():
    """fj.simulate, fj.simulate_batch, fj.rollout and fj.rollout_batch give driver.run's error-controlled run."""
    from funnel_jax.sim.driver import run

    one = run(CLOCK_PARAMS, CLOCK)
    assert int(one.metrics["n_accepted"]) > 0 and int(one.metrics["solver_status"]) == M.STATUS_OK
    # the fixed-step program at dt has no step counts: these are the error-controlled loop's
    assert "n_accepted" not in fj.simulate(CLOCK_PARAMS, CLOCK.replace(step_control=None)).metrics
    _assert_same_run(fj.simulate(CLOCK_PARAMS, CLOCK), one)
    _assert_same_run(fj.rollout(CLOCK_PARAMS, CLOCK), one)
    _assert_same_run(jax.jit(fj.rollout, static_argnums=1)(CLOCK_PARAMS, CLOCK), one, exact=False)
    batch = CLOCK_PARAMS._replace(controller=CLOCK_PARAMS.controller._replace(omega=np.array([0.5, 0.8])))
    many = run(batch, CLOCK)
    assert np.asarray(many.metrics["n_accepted"]).shape == (2,)
    _assert_same_run(fj.simulate_batch(batch, CLOCK), many)
    _assert_same_run(fj.rollout_batch(batch, CLOCK), many)


def test_reverse_mode_through_the_error_controlled_mode_is_refused_by_name():
    """grad of a loss on fj.rollout with a step_control is a ValueError before any compute (the while loop has no
    reverse-mode derivative); the fixed-step rollout of the same loss differentiates."""
    def loss(b, cfg):
        return fj.rollout(CLOCK_PARAMS._replace(controller=CLOCK_PARAMS.controller._replace(b=b)), cfg).metrics["iae_2"]

    for grad in (jax.grad(loss, argnums=0), jax.jit(jax.grad(loss, argnums=0), static_argnums=1)):
        with pytest.raises(ValueError, match="stepsize='pi' .* no reverse-mode derivative"):
            grad(2.0, CLOCK)
    fixed = CLOCK.replace(step_control=None, tf=0.5)
    assert np.isfinite(float(jax.grad(loss)(2.0, fixed)))


@pytest.mark.slow  # a whole sweep in the error-controlled mode; the batch tests above stay quick
def test_the_sweep_path_runs_the_error_controlled_mode_by_name():
    """driver.run (the sweep's path) dispatches a step_control; the pairs resolve by name in a fresh registry lookup."""
    import subprocess
    import sys

    code = ("import funnel_jax as fj, numpy as np\n"
            "from funnel_jax.config import PIController\n"
            "from funnel_jax.sim.driver import run\n"
            "cfg = fj.RunConfig(controller='lookahead', integrator='tsit5', tf=2.0, log_interval=1.0, "
            "step_control=PIController(rtol=1e-5, atol=1e-7))\n"
            "p = fj.Params(controller=fj.ControllerParams(k1=np.array([[6.0, 6.0], [9.0, 9.0]])))\n"
            "m = run(p, cfg).metrics\n"
            "assert np.all(np.asarray(m['solver_status']) == 0) and np.all(np.asarray(m['n_accepted']) > 0), m\n"
            "print('ok', int(np.asarray(m['n_accepted']).max()))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stdout.startswith("ok"), r.stdout + r.stderr


def test_the_queue_takes_half_a_small_share_in_whole_vectors_and_no_more_than_its_lanes():
    """queue_lanes: at most QUEUE_LANES, at most half the share in multiples of 4, none below 8 runs."""
    sizes = (1, 7, 8, 15, 16, 23, 24, 32, 33, 1000)
    assert [adaptive.queue_lanes(n) for n in sizes] == [0, 0, 4, 4, 8, 8, 12, 16, 16, 16]
