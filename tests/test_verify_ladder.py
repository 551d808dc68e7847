"""The escalating check (verify.ladder): bands by hand, escalation only where unsettled, a rung's bits, bad input."""
import math

import jax
import numpy as np
import pytest
from helpers import verify_metrics

import funnel_jax as fj
from funnel_jax.config import PIController, RunConfig
from funnel_jax.sim.driver import run
from funnel_jax.sim.verify import (
    STATUSES,
    Verification,
    compare,
    compare_ladder,
    from_table,
    gather_runs,
    ladder_band,
    run_verified,
    rung_lanes,
)
from funnel_jax.sweep import parse_spec
from funnel_jax.sweep.spec import SpecError

# RK4 (formal order 4), r = 2, dt = 1 ms: tolerance max(5 % |T|, 2 ms); the resolution at rung k is 2 dt / 2^k.
CFG = RunConfig(integrator="rk4", dt=1e-3, tf=100.0, log_interval=100.0)


def _rungs(times, converged=None):
    """Rungs 0, 1, 2 of six runs with the given conv_time per rung (and converged verdicts where given)."""
    conv = converged or [[True] * 6] * 3
    return [verify_metrics(converged=np.array(conv[k]), conv_time=np.array(times[k], float)) for k in range(3)]


def test_the_band_is_roaches_gci_computed_by_hand():
    """Observed order where it is sane (Fs 1.25), the formal order with Fs 3 elsewhere or with two rungs,
    and the probe's shift as the floor."""
    v = Verification(ladder=True)
    nan = math.nan
    #        p_obs = 2     p_obs < 0     2 rungs      probe floor   p_obs = 6 (> 4 + 1)  no event
    t0 = [10.0, 10.0, 5.0, 20.0, 10.0, nan]
    t1 = [10.16, 10.001, 5.3, 20.0001, 10.32, nan]
    t2 = [10.2, 10.1, nan, nan, 10.325, nan]
    used = np.array([3, 3, 2, 2, 3, 2])
    shift = np.array([0.001, 0.0, 0.0, 0.5, 0.0, nan])
    rungs = _rungs([t0, t1, t2])
    probe = verify_metrics(converged=np.ones(6, bool), conv_time=np.array(t0) + shift)
    c = compare_ladder(rungs, used, probe, CFG, v)
    want_gci = [1.25 * 0.04 / (2**2 - 1), 3 * 0.099 / 15, 3 * 0.3 / 15, 3 * 0.0001 / 15, 3 * 0.005 / 15]
    # floors: the resolution 2 steps of the finest rung (0.5 ms at rung 2, 1 ms at rung 1), the probe's 0.5 s
    want_band = [want_gci[0], want_gci[1], want_gci[2], 0.5, max(want_gci[4], 5e-4)]
    np.testing.assert_allclose(c["conv_time_band"][:5], want_band, rtol=1e-9)
    assert math.isnan(c["conv_time_band"][5])
    np.testing.assert_allclose(c["conv_time_order"][0], 2.0, rtol=1e-9)
    assert np.isnan(c["conv_time_order"][1:]).all()  # noise, two rungs, too high: the formal order was used
    # the primary's error: |T0 − T_finest| + GCI, floored by the probe's shift
    np.testing.assert_allclose(c["conv_time_err"][:5], [0.2 + want_gci[0], 0.1 + want_gci[1], 0.3 + want_gci[2],
                                                         0.5, 0.325 + want_gci[4]], rtol=1e-9)
    # run 2 moved 0.3 s > 5 % of 5.3 s at its last rung: not settled; run 4's primary is 0.33 s off, within 5 %
    assert list(c["time_settled"]) == [True, True, False, True, True, True]
    assert list(c["verify_status"]) == ["verified", "verified", "time not settled", "verified", "verified", "verified"]
    np.testing.assert_array_equal(c["rungs"], used)
    np.testing.assert_allclose(c["finest_dt"], 1e-3 / 2.0 ** (used - 1))
    np.testing.assert_array_equal(c["finest_conv_time"][:3], [10.2, 10.1, 5.3])
    np.testing.assert_array_equal(c["coarser_conv_time"][:3], [10.16, 10.001, 5.0])
    # without the floor the probe's 0.5 s is no longer run 3's band: 2 steps at rung 1 (1 ms) are
    c = compare_ladder(rungs, used, probe, CFG, Verification(ladder=True, noise_floor="none"))
    np.testing.assert_allclose(c["conv_time_band"][3], 1e-3)
    np.testing.assert_allclose(c["conv_time_err"][3], 0.0001 + want_gci[3], rtol=1e-9)


def test_ladder_band_alone_matches_the_formula():
    v = Verification(ladder=True, noise_floor="none", time_atol_steps=0.0)
    a, b, c = np.array([1.0]), np.array([1.08]), np.array([1.1])  # d1 0.08, d2 0.02: p_obs = 2
    band, gci, p = ladder_band(a, b, c, np.array([1e-3]), np.array([np.nan]), 4, v)
    assert p[0] == pytest.approx(2.0) and gci[0] == pytest.approx(1.25 * 0.02 / 3) and band[0] == gci[0]
    band, gci, p = ladder_band(np.array([np.nan]), b, c, np.array([1e-3]), np.array([np.nan]), 1, v)  # Euler, 2 rungs
    assert np.isnan(p[0]) and gci[0] == pytest.approx(3 * 0.02 / (2 - 1))
    band, _, _ = ladder_band(a, b, np.array([np.nan]), np.array([1e-3]), np.array([np.nan]), 4, v)
    assert math.isinf(band[0])  # the event at one rung only


def test_verdicts_held_at_every_rung_or_changed():
    """A verdict that differs at any rung is "verdict changed", even where the last two rungs agree."""
    v = Verification(ladder=True, chaos=0.0, noise_floor="none")
    conv = [[True] * 6, [True] * 6, [False] + [True] * 5]
    t = [[10.0] * 6, [10.0] * 6, [math.nan] + [10.0] * 5]
    c = compare_ladder(_rungs(t, conv), np.array([3, 2, 2, 2, 2, 2]), None, CFG, v)
    assert c["verify_status"][0] == "verdict changed" and c["verdict_changed"][0]
    assert not c["finest_converged"][0] and c["finest_converged"][1]
    # rung 2 of run 1 is not used (rungs = 2): its differing verdict there does not count
    conv[2] = [False] * 6
    c = compare_ladder(_rungs(t, conv), np.array([3, 2, 2, 2, 2, 2]), None, CFG, v)
    assert c["verify_status"][1] == "verified"
    with pytest.raises(ValueError, match="rung 1 for every run"):
        compare_ladder(_rungs(t, conv), np.array([1, 2, 2, 2, 2, 2]), None, CFG, v)


def test_the_new_status_is_listed_and_the_old_modes_never_give_it():
    assert "time not settled" in STATUSES and len(set(STATUSES)) == len(STATUSES) == 5
    prim = verify_metrics(converged=[True, True], conv_time=[10.0, 10.0])
    fine = verify_metrics(converged=[True, True], conv_time=[10.0, 13.0])
    finer = verify_metrics(converged=[True, True], conv_time=[10.0, 16.0])
    two = compare(prim, fine, None, CFG, Verification(chaos=0.0))
    three = compare(prim, fine, None, CFG, Verification(chaos=0.0, levels=3), finer=finer)
    for c in (two, three):
        assert list(c["verify_status"]) == ["verified", "time not converged"] and "rungs" not in c
    # Richardson of the 2-level mode, by hand: 3 s · 16/15
    assert two["conv_time_err"][1] == pytest.approx(3 * 16 / 15)


def test_rung_lanes_are_powers_of_two_of_at_least_two():
    assert [rung_lanes(n, 64) for n in (1, 2, 3, 5, 9, 33, 64)] == [2, 2, 4, 8, 16, 64, 64]
    assert rung_lanes(5, 6) == 6 and rung_lanes(1, 1) == 2 and rung_lanes(1, None) == 2
    p = fj.Params(controller=fj.ControllerParams(k1=np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])))
    g = gather_runs(p, np.array([0, 2]), 4)
    np.testing.assert_array_equal(g.controller.k1[:, 0], [1.0, 3.0, 3.0, 3.0])
    assert np.shape(g.controller.k2) == np.shape(p.controller.k2)  # a shared leaf stays shared


@pytest.mark.parametrize("table, msg", [
    ({"ladder": True, "rungs": 1}, r"verify.rungs=1 must be an integer in \[2, 8\]"),
    ({"ladder": True, "rungs": 9}, r"verify.rungs=9 must be an integer in \[2, 8\]"),
    ({"ladder": True, "rungs": 2.5}, "verify.rungs=2.5 must be an integer"),
    ({"ladder": True, "time_rtol": 0}, r"verify.time_rtol=0 must be a number in \(0, 1\]"),
    ({"ladder": True, "time_rtol": -0.1}, r"verify.time_rtol=-0.1 must be a number in \(0, 1\]"),
    ({"ladder": True, "noise_floor": "median"}, "verify.noise_floor='median' is not one of probe, none"),
    ({"ladder": "yes"}, "verify.ladder='yes' must be true or false"),
    ({"rungs": 3}, "set the ladder: add ladder = true"),
    ({"noise_floor": "none"}, "set the ladder: add ladder = true"),
    ({"ladder": True, "levels": 3}, "the ladder chooses its own levels"),
    ({"ladder": True, "integrator": "rk4"}, "leave verify.integrator out"),
    ({"ladder": True, "chaos": 0.0}, "noise_floor='probe' .*chaos = 0 runs no probe"),
    ({"ladder": True, "rung": 3}, "unknown key 'rung'"),
    ({"ladder": True, "blowup_rungs": 1}, r"verify.blowup_rungs=1 must be an integer in \[2, 8\]"),
    ({"ladder": True, "ratio_margin": "yes"}, "verify.ratio_margin='yes' must be true or false"),
    ({"blowup_rungs": 2}, "set the ladder: add ladder = true"),
])
def test_bad_ladder_input_is_a_named_error_before_any_compute(table, msg):
    with pytest.raises(ValueError, match=msg):
        from_table(table)


SPEC = """
name = "ladder-small"
[base]
controller = "lookahead"
integrator = "rk4"
tf = 1.0
[[axis]]
name = "k1"
values = [1.0, 64.0]
"""


def test_a_spec_takes_a_ladder_and_refuses_one_without_fixed_steps():
    spec = parse_spec(SPEC + "[verify]\nladder = true\nrungs = 3\nnoise_floor = 'none'\n")
    assert spec.verify.ladder and spec.verify.rungs == 3 and spec.verify.cost(spec.cfg) == pytest.approx(1 + 1 + 2)
    with pytest.raises(SpecError, match="verify.rungs=0"):
        parse_spec(SPEC + "[verify]\nladder = true\nrungs = 0\n")
    with pytest.raises(ValueError, match="verify.ladder needs a fixed step"):
        Verification(ladder=True).check(RunConfig(integrator="tsit5", step_control=PIController()))


def test_only_unsettled_runs_climb_and_a_rung_has_the_bits_of_the_run_at_that_step():
    """Two runs; the tolerance is tight enough that one moves between dt and dt/2 and the other does not
    (read here from the runs themselves). Only the mover gets dt/4, in a batch of its own, and its metrics
    there are bit for bit those of the two-run batch at dt/4; the primary is the plain run's."""
    cfg = RunConfig(controller="lookahead", integrator="rk4", dt=4e-3, tf=5.0, log_interval=1.0)
    k1 = np.array([1.0, 2.0])
    p = fj.Params(controller=fj.ControllerParams(k1=np.stack([k1, k1], -1)))
    v = Verification(ladder=True, rungs=3, chaos=0.0, noise_floor="none", time_rtol=5e-4, time_atol_steps=0.25)
    calls, seen = [], []

    def counting(params, c, **kw):
        calls.append((c.dt, np.asarray(params.controller.k1)[:, 0].tolist()))
        return run(params, c, **kw)

    primary, cols = run_verified(p, cfg, v, run=counting, on_segment=seen.append)
    plain, half, quarter = run(p, cfg).metrics, run(p, v.rung_config(cfg, 1)).metrics, run(p, v.rung_config(cfg, 2))
    # which runs should climb, from the runs by hand: the conv time moved by more than max(rtol |T|, 0.25 steps)
    t0, t1 = np.asarray(plain["conv_time"]), np.asarray(half["conv_time"])
    moved = np.abs(t0 - t1) > np.maximum(5e-4 * np.abs(t1), 0.25 * cfg.dt)
    assert moved.tolist() == [False, True], (t0, t1)  # the premise of the test: one settles, one climbs
    assert [dt for dt, _ in calls] == [cfg.dt, cfg.dt / 2, cfg.dt / 4]  # no probe; the settled run gets no rung 2
    assert calls[2][1] == [2.0, 2.0]  # the mover alone, padded to two lanes
    np.testing.assert_array_equal(cols["rungs"], [2, 3])
    np.testing.assert_allclose(cols["finest_dt"], [cfg.dt / 2, cfg.dt / 4])
    for name in ("conv_time", "first_violation_time", "divergence_time"):
        np.testing.assert_array_equal(cols["finest_" + name][1], np.asarray(quarter.metrics[name])[1])
        np.testing.assert_array_equal(cols["finest_" + name][0], np.asarray(half[name])[0])
    for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(primary.metrics)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert seen == sorted(seen) and seen[-1] == 1.0
    assert set(cols["verify_status"]) <= set(STATUSES)


def test_a_peak_ratio_that_moves_past_its_margin_to_one_is_not_settled():
    """Both rungs leave the funnel (ratios 1.063, 1.010): the change 0.053 exceeds the margin 0.010, so the
    violated verdict is not decided and the run climbs; a change within the margin settles."""
    v = Verification(ladder=True, chaos=0.0, noise_floor="none")
    fv = [[500.0, 500.0], [500.4, 500.4]]
    ratio = [[1.063, 1.30], [1.010, 1.28]]  # run 0: |Δ| 0.053 ≥ |1.010 − 1|; run 1: |Δ| 0.02 < 0.28
    rungs = [verify_metrics(violated=np.array([True, True]), first_violation_time=np.array(fv[k]),
                      max_ratio=np.array(ratio[k])) for k in range(2)]
    c = compare_ladder(rungs, np.array([2, 2]), None, CFG, v)
    assert list(c["time_settled"]) == [False, True]
    assert list(c["verify_status"]) == ["time not settled", "verified"]
    off = compare_ladder(rungs, np.array([2, 2]), None, CFG, Verification(ladder=True, chaos=0.0,
                                                                         noise_floor="none", ratio_margin=False))
    assert list(off["time_settled"]) == [True, True]


def test_a_diverged_run_needs_blowup_rungs_before_its_time_settles():
    """Blow-ups at 0.2035 and 0.1958 s agree within 5 %, yet with two rungs a diverged run is not settled;
    with a third rung in its tolerance it is, and blowup_rungs = 2 trusts the two."""
    v = Verification(ladder=True, chaos=0.0, noise_floor="none")
    d = [[0.2035, 50.0], [0.19575, 50.0], [0.1958, 50.0]]
    rungs = [verify_metrics(diverged=np.array([True, False]), divergence_time=np.array(
        [d[k][0], np.nan])) for k in range(3)]
    c = compare_ladder(rungs[:2], np.array([2, 2]), None, CFG, v)
    assert list(c["time_settled"]) == [False, True]
    c = compare_ladder(rungs, np.array([3, 2]), None, CFG, v)
    assert c["time_settled"][0]
    two = compare_ladder(rungs[:2], np.array([2, 2]), None, CFG, Verification(ladder=True, chaos=0.0,
                                                                              noise_floor="none", blowup_rungs=2))
    assert two["time_settled"][0]
    capped = compare_ladder(rungs[:2], np.array([2, 2]), None, CFG, Verification(ladder=True, chaos=0.0, rungs=2,
                                                                                 noise_floor="none"))
    assert capped["time_settled"][0]  # blowup_rungs is capped at rungs: two rungs are all there are
