"""Verification of verdicts against a finer integration and a chaos probe (funnel_jax.sim.verify)."""
import math

import jax
import numpy as np
import pandas as pd
import pytest
from helpers import verify_metrics

from funnel_jax.analysis import fig_gain_maps, safe_fraction, verified_fraction
from funnel_jax.config import PIController, RunConfig
from funnel_jax.sim.components import default_params
from funnel_jax.sim.driver import run
from funnel_jax.sim.validate import apply_overrides
from funnel_jax.sim.verify import STATUSES, Kick, Verification, compare, perturbed, run_verified
from funnel_jax.sweep import parse_spec, run_sweep
from funnel_jax.sweep.execute import load_dataset
from funnel_jax.sweep.spec import SpecError


def test_richardson_error_and_status_by_hand():
    cfg = RunConfig(dt=1e-3, tf=10.0, log_interval=10.0)  # euler: order 1, refine 2 → factor 2
    v = Verification(chaos=0.0)
    prim = verify_metrics(diverged=[True, True, True, False], divergence_time=[10.0, 10.0, 4.0, np.nan],
                    converged=[False, False, False, True], conv_time=[np.nan, np.nan, np.nan, 3.0])
    fine = verify_metrics(diverged=[True, True, False, False], divergence_time=[10.1, 9.0, np.nan, np.nan],
                    converged=[False, False, True, True], conv_time=[np.nan, np.nan, 2.0, 3.0015])
    c = compare(prim, fine, None, cfg, v)
    # |10 - 10.1| * 2 = 0.2 ≤ 5 % of 10.1; |10 - 9| * 2 = 2 > 0.45; one NaN → inf; 0.003 ≤ 2 steps
    np.testing.assert_allclose(c["divergence_time_err"][:2], [0.2, 2.0])
    assert math.isinf(c["divergence_time_err"][2]) and math.isnan(c["divergence_time_err"][3])
    np.testing.assert_allclose(c["conv_time_err"][3], 0.003)
    assert list(c["verify_status"]) == ["verified", "time not converged", "verdict changed", "verified"]
    assert list(c["verified"]) == [True, False, False, True] and "chaotic" not in c
    # another (finer) scheme: the fine run is the reference, factor 1; rk4 primary: 2^4 / 15
    assert Verification(integrator="rk4").error_factor(cfg) == 1.0
    assert Verification().error_factor(cfg.replace(integrator="rk4")) == pytest.approx(16 / 15)


def test_a_time_whose_near_event_lies_beyond_its_tolerance_is_not_verified():
    """Levels that agree do not make a grazing time verified: its δ-near event decides (module doc, "Conditioning")."""
    cfg = RunConfig(dt=1e-3, tf=300.0, log_interval=300.0)
    v = Verification(chaos=0.0)
    # converged at 13.3 s; run 1 comes back to within δ of ε at 201 s, run 0 leaves the band for good at 13.5 s
    prim = verify_metrics(converged=[True, True, True], conv_time=[13.3, 13.3, 13.3],
                          near_conv_time=[13.5, 201.0, np.nan], violated=[True, True, False],
                          first_violation_time=[120.0, 120.0, np.nan], near_violation_time=[119.0, 90.0, 40.0])
    c = compare(prim, prim, None, cfg, v)  # the finer level agrees exactly
    np.testing.assert_allclose(c["conv_time_near_gap"][:2], [0.2, 187.7])
    np.testing.assert_allclose(c["first_violation_time_near_gap"][:2], [1.0, 30.0])
    assert np.isnan(c["first_violation_time_near_gap"][2])  # it never left: no time to condition
    assert list(c["time_conditioned"]) == [True, False, True]
    assert list(c["verify_status"]) == ["verified", "time not converged", "verified"]
    # Without the near columns (metrics of an older run) nothing changes.
    old = {k: a for k, a in prim.items() if not k.startswith("near_")}
    assert ("time_conditioned" in compare(old, old, None, cfg, v)
            and list(compare(old, old, None, cfg, v)["verified"]) == [True] * 3)


def test_a_time_decided_by_an_excursion_only_just_past_its_threshold_is_not_verified():
    """The far side of conditioning.

    Where a |ξ| smaller by δ moves the time beyond its tolerance, or removes the event.
    """
    cfg = RunConfig(dt=1e-3, tf=300.0, log_interval=300.0)
    v = Verification(chaos=0.0)
    # run 0: left the band for good at 13.3 s and was δ past ε until 13.2 s; run 1: a graze just past ε at 205.5 s,
    # δ past it last at 58 s; run 2: left the funnel by less than δ ν (no far time) and never diverged;
    # run 3: δ past ν 0.5 s after the violation
    prim = verify_metrics(converged=[True, True, False, False], conv_time=[13.3, 205.5, np.nan, np.nan],
                    far_conv_time=[13.2, 58.0, np.nan, np.nan],
                    violated=[False, False, True, True], first_violation_time=[np.nan, np.nan, 120.0, 120.0],
                    far_violation_time=[np.nan, np.nan, np.nan, 120.5])
    c = compare(prim, prim, None, cfg, v)
    np.testing.assert_allclose(c["conv_time_far_gap"][:2], [0.1, 147.5])
    assert np.isnan(c["conv_time_far_gap"][2:]).all() and np.isnan(c["first_violation_time_far_gap"][:2]).all()
    assert c["first_violation_time_far_gap"][2] == np.inf and c["first_violation_time_far_gap"][3] == pytest.approx(0.5)
    assert list(c["time_conditioned"]) == [True, False, False, True]
    assert list(c["verify_status"]) == ["verified", "time not converged", "time not converged", "verified"]


def test_probe_that_moves_a_time_or_a_verdict_is_chaotic():
    cfg = RunConfig(dt=1e-3, tf=10.0, log_interval=10.0)
    prim = verify_metrics(violated=[True, True, True], first_violation_time=[5.0, 5.0, 5.0])
    probe = verify_metrics(violated=[True, True, False], first_violation_time=[5.001, 7.0, np.nan])
    c = compare(prim, prim, probe, cfg, Verification())
    assert list(c["chaotic"]) == [False, True, True]
    assert list(c["verify_status"]) == ["verified", "chaotic", "chaotic"]
    np.testing.assert_allclose(c["chaos_first_violation_time_shift"][:2], [0.001, 2.0])


def test_smooth_converged_run_is_verified():
    cfg = RunConfig(controller="lookahead", tf=20.0, log_interval=20.0)
    p = default_params(cfg)
    primary, c = run_verified(p, cfg, Verification())
    assert bool(primary.metrics["converged"]) and not bool(primary.metrics["violated"])
    assert c["verify_status"][0] == "verified" and c["fine_converged"][0]
    assert 0 <= c["conv_time_err"][0] <= 0.05 * c["fine_conv_time"][0]


@pytest.mark.slow
def test_large_gain_blow_up_at_euler_1ms_is_flagged():
    # k1 k2 = 64 × 400: |λ| ~ 3.5e5 /s (results/convergence/stiffness.md), far beyond Euler at 1 ms
    cfg = RunConfig(controller="paper", tf=2.0, log_interval=2.0)
    p = apply_overrides(default_params(cfg), {"k1": 64.0, "k2": 400.0})
    primary, c = run_verified(p, cfg, Verification())
    assert bool(primary.metrics["diverged"]) and float(primary.metrics["divergence_time"]) < 0.1
    assert c["verify_status"][0] != "verified"
    rk4, c4 = run_verified(p, cfg, Verification(integrator="rk4", refine=4))
    assert c4["verify_status"][0] != "verified"


@pytest.mark.slow
def test_chaos_probe_flags_a_perturbation_sensitive_event():
    # A divergence threshold set between the primary's and the probe's |y| after one step: the
    # primary "diverges" at 1 ms, the probe (moved by 1e-10) crosses it only later.
    cfg = RunConfig(controller="lookahead", tf=0.002, log_interval=0.001)
    p = default_params(cfg)
    y_a = abs(float(run(p, cfg).log.plant.y[1]))
    y_b = abs(float(run(perturbed(p, 1e-10), cfg).log.plant.y[1]))
    assert y_a != y_b
    cfg2 = RunConfig(controller="lookahead", tf=2.0, log_interval=2.0)
    q = apply_overrides(default_params(cfg2), {"blowup": (y_a + y_b) / 2})
    primary, c = run_verified(q, cfg2, Verification())
    assert float(primary.metrics["divergence_time"]) == pytest.approx(1e-3)
    assert c["chaotic"][0] and c["verify_status"][0] == "chaotic"
    _, c0 = run_verified(apply_overrides(default_params(cfg2), {"blowup": 1e6}), cfg2, Verification())
    assert not c0["chaotic"][0]


def test_a_kick_moves_the_state_at_its_log_time_and_nothing_before():
    cfg = RunConfig(controller="lookahead", tf=2.0, log_interval=0.1)
    p = default_params(cfg)
    a = run(p, cfg, segments=4)
    # 0.95 s is applied at the first log time at or after it: 1.0 s (row 10)
    b = run(p, cfg, segments=4, kick=(0.95, lambda x: x._replace(plant=x.plant._replace(x=x.plant.x + 5.0))))
    dx = np.asarray(b.log.plant.x) - np.asarray(a.log.plant.x)
    assert np.array_equal(np.asarray(b.log.plant.y)[:11], np.asarray(a.log.plant.y)[:11])
    assert np.all(dx[:10] == 0.0) and dx[10] == pytest.approx(5.0, abs=1e-12) and np.abs(dx[11:]).max() > 0.1
    # an identity kick splits the segments elsewhere and changes no number
    c = run(p, cfg, segments=4, kick=(0.95, lambda x: x))
    for u, w in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(c)):
        assert np.array_equal(np.asarray(u), np.asarray(w), equal_nan=True)
    with pytest.raises(ValueError, match=r"kick time 2.0 must be a number in \[0, tf\)"):
        run(p, cfg, kick=(2.0, lambda x: x))
    with pytest.raises(ValueError, match=r"kick time 1.95 s: the run logs every 0.1 s, so its first log time .* tf"):
        run(p, cfg, kick=(1.95, lambda x: x))
    with pytest.raises(ValueError, match="needs fixed steps"):  # refused, not ignored, by the error-controlled mode
        run(p, cfg.replace(integrator="tsit5", step_control=PIController()), kick=(1.0, lambda x: x))


@pytest.mark.slow
def test_a_mid_run_probe_flags_what_the_probe_at_t0_leaves_alone():
    # ε between the final |ξ| of the run and of the run kicked by 1e-3 at 1.9 s: the kick flips the
    # converged verdict; the same perturbation at t = 0 is damped by 2 s and leaves it (checked).
    cfg = RunConfig(controller="lookahead", tf=2.0, log_interval=0.1)
    p = default_params(cfg)

    def final_xi(r):
        return float(np.abs(np.asarray(r.log.out.xi[-1])).max())

    a, b, z = run(p, cfg), run(p, cfg, kick=(1.9, Kick(1e-3))), run(perturbed(p, 1e-3), cfg)
    eps = (final_xi(a) + final_xi(b)) / 2
    assert (final_xi(a) - eps) * (final_xi(z) - eps) > 0  # the t = 0 probe stays on the primary's side
    q = apply_overrides(p, {"conv_eps": eps})
    _, at0 = run_verified(q, cfg, Verification(chaos=1e-3))
    assert not at0["chaotic"][0] and "chaotic_at" not in at0
    _, both = run_verified(q, cfg, Verification(chaos=1e-3, chaos_times=[0, 1.9]))
    assert both["chaotic"][0] and both["chaotic_at"][0] == 1.9 and np.isinf(both["chaos_conv_time_shift"][0])
    _, early = run_verified(q, cfg, Verification(chaos=1e-3, chaos_times=[1.9, 1.0]))
    assert early["chaotic_at"][0] == 1.0  # the earliest probe that flags the run


def test_several_probes_take_the_largest_shift_and_the_earliest_flag():
    cfg = RunConfig(dt=1e-3)
    v = Verification(chaos_times=[0, 50, 100])
    base = dict(violated=[True, True, False], diverged=[False] * 3, converged=[True, False, True],
                first_violation_time=[10.0, 20.0, np.nan], divergence_time=[np.nan] * 3,
                conv_time=[30.0, np.nan, 40.0])

    def arr(d):
        return {k: np.asarray(x) for k, x in d.items()}

    p0 = arr(base)
    p1 = arr({**base, "conv_time": [30.0005, np.nan, 90.0]})                    # run 2 moved far: flagged at 50 s
    p2 = arr({**base, "conv_time": [30.001, np.nan, 40.0], "converged": [True, True, True]})  # run 1 flips at 100 s
    c = compare(p0, p0, [p0, p1, p2], cfg, v)
    np.testing.assert_array_equal(c["chaotic"], [False, True, True])
    np.testing.assert_array_equal(c["chaotic_at"], [np.nan, 100.0, 50.0])
    np.testing.assert_allclose(c["chaos_conv_time_shift"], [0.001, np.nan, 50.0])
    with pytest.raises(ValueError, match="2 probes"):
        compare(p0, p0, [p0, p1], cfg, v)


@pytest.mark.parametrize("times, msg", [([], "non-empty list"), ([-1.0], "≥ 0 s"), ([0, 0], "distinct"),
                                        (["a"], "distinct times")])
def test_bad_chaos_times_are_refused(times, msg):
    with pytest.raises(ValueError, match=f"verify.chaos_times=.*{msg}"):
        Verification(chaos_times=times)


SPEC = """
name = "verify-small"
chunk_size = 4
[base]
controller = "paper"
tf = 1.0
[[axis]]
name = "k1"
values = [1.0, 64.0]
[[axis]]
name = "k2"
values = [4.0, 400.0]
"""


def test_sweep_verification_adds_columns_and_keeps_the_primary_numbers(tmp_path):
    plain, checked = parse_spec(SPEC), parse_spec(SPEC + "[verify]\nrefine = 2\n")
    run_sweep(plain, tmp_path / "plain")
    run_sweep(checked, tmp_path / "checked")
    a, b = load_dataset(tmp_path / "plain"), load_dataset(tmp_path / "checked")
    shared = [c for c in a.columns if c != "_pset_hash"]
    pd.testing.assert_frame_equal(a[shared], b[shared])  # bit for bit (NaNs equal)
    assert set(b["verify_status"]) <= set(STATUSES) and b["verified"].dtype == bool
    assert not b.loc[(b.k1 == 64.0) & (b.k2 == 400.0), "verified"].item()  # the Euler artifact
    assert b.loc[(b.k1 == 1.0) & (b.k2 == 4.0), "verified"].item()
    assert verified_fraction(b) == b["verified"].mean()
    s = safe_fraction(b, ["k1"], verified_only=True)
    assert s["n_runs"].sum() == b["verified"].sum()
    # the map hatches exactly the cells holding an unverified run
    fig = fig_gain_maps(b, "k1", "k2")
    hatched = [c for c in fig.axes[0].collections if c.get_hatch()]
    assert len(hatched) == 1 and len(hatched[0].get_paths()) == int((~b["verified"]).sum())
    assert "verified" in fig._suptitle.get_text()
    with pytest.raises(ValueError, match="no verification columns"):
        verified_fraction(a)


@pytest.mark.parametrize("table, msg", [
    ("refine = 1", r"verify.refine=1 must be an integer in \[2, 64\]"),
    ("refine = 2.5", r"verify.refine=2.5 must be an integer"),
    ("integrator = 'rk5'", "rk5"),
    ("time_rtol = 0", r"verify.time_rtol=0 must be a number in \(0, 1\]"),
    ("chaos = -1e-10", r"verify.chaos=-1e-10 must be a number in \[0, 0.001\]"),
    ("refin = 2", "unknown key 'refin'"),
    ("chaos_size = 'large'", "verify.chaos_size='large' is not one of fixed, error"),
    ("chaos = 0\nchaos_size = 'error'", "sizes the chaos probes, and verify.chaos = 0 runs none"),
    ("chaos = 1e-8\nchaos_size = 'error'", "sizes the probes after t = 0 .*: give chaos_times a time > 0"),
])
def test_bad_verify_table_is_refused_before_compute(table, msg):
    with pytest.raises(SpecError, match=msg):
        parse_spec(SPEC + "[verify]\n" + table + "\n")


def test_three_levels_trust_a_time_only_in_the_asymptotic_regime():
    """Observed order from h, h/2, h/4 (RK4, p = 4): Richardson where p_obs ≈ 4, 'time not converged' elsewhere."""
    cfg = RunConfig(integrator="rk4", dt=1e-3, tf=2000.0, log_interval=2000.0)
    v = Verification(chaos=0.0, levels=3)
    # run 0: differences shrink 16× per halving (p_obs = 4); run 1: 560 → 575 → 584 (p_obs ≈ 0.74), whose two-level
    # estimate 15 · 16/15 = 16 s passes 5 % of 575 s; run 2: all three within 2 steps; run 3: a violation only at h/4.
    prim = verify_metrics(diverged=[True, True, True, False], divergence_time=[10.16, 560.0, 50.0, np.nan],
                    violated=[False, False, False, False])
    fine = verify_metrics(diverged=[True, True, True, False], divergence_time=[10.01, 575.0, 50.001, np.nan],
                    violated=[False, False, False, False])
    finer = verify_metrics(diverged=[True, True, True, False], divergence_time=[10.000625, 584.0, 50.0015, np.nan],
                     violated=[False, False, False, True], first_violation_time=[np.nan, np.nan, np.nan, 7.0])
    two = compare(prim, fine, None, cfg, Verification(chaos=0.0))
    assert two["verified"][1]  # two levels believe it
    c = compare(prim, fine, None, cfg, v, finer=finer)
    np.testing.assert_allclose(c["divergence_time_order"][:2], [4.0, np.log(15 / 9) / np.log(2)])
    np.testing.assert_allclose(c["divergence_time_err"][0], 0.15 * 16 / 15)
    assert c["divergence_time_err"][1] >= 24.0  # at least the distance to the finest level
    assert list(c["verify_status"]) == ["verified", "time not converged", "verified", "verdict changed"]
    assert c["finer_violated"][3] and not c["fine_violated"][3]
    with pytest.raises(ValueError, match="third-level"):
        compare(prim, fine, None, cfg, v)


def test_three_level_settings_are_checked():
    with pytest.raises(ValueError, match="levels"):
        Verification(levels=4)
    with pytest.raises(ValueError, match="order_tol"):
        Verification(levels=3, order_tol=0.0)
    with pytest.raises(ValueError, match=r"verify.settle_rtol=0 must be a number in \(0, 1\]"):
        Verification(levels=3, integrator="rk4", settle_rtol=0)
    cfg = RunConfig(dt=1e-3)
    assert Verification(levels=3).finer_config(cfg).dt == pytest.approx(2.5e-4)
    assert Verification(levels=3, chaos=0.0).cost(cfg) == pytest.approx(1 + 2 + 4)
    # another fine scheme: its third level is that scheme again, at dt / refine² (Euler → RK4: 4 stages each)
    other = Verification(levels=3, integrator="rk4", chaos=0.0)
    assert other.finer_config(cfg) == cfg.replace(dt=2.5e-4, integrator="rk4")
    assert other.cost(cfg) == pytest.approx(1 + 2 * 4 + 4 * 4)
    assert other.same_scheme(cfg) is False and Verification(levels=3).same_scheme(cfg) is True


def test_a_check_by_another_scheme_passes_a_time_only_where_the_check_is_settled():
    """Euler primary, RK4 at h/2 and h/4: the time passes where the two RK4 times agree within settle_rtol
    and the primary is within 5 % of the finer one; an unsettled check refuses it however close the primary is."""
    cfg = RunConfig(dt=1e-3, tf=300.0, log_interval=300.0)
    v = Verification(chaos=0.0, levels=3, integrator="rk4")
    # run 0: settled (0.1 % apart), primary 2 % off → verified; run 1: the check moves 20 s (not settled) although
    # the primary equals the fine run; run 2: settled, primary 8 % off the finer → not converged; run 3: nothing happens
    prim = verify_metrics(violated=[True, True, True, False], first_violation_time=[100.0, 120.0, 108.0, np.nan])
    fine = verify_metrics(violated=[True, True, True, False], first_violation_time=[102.1, 120.0, 100.05, np.nan])
    finer = verify_metrics(violated=[True, True, True, False], first_violation_time=[102.0, 140.0, 100.0, np.nan])
    c = compare(prim, fine, None, cfg, v, finer=finer)
    assert list(c["verify_status"]) == ["verified", "time not converged", "time not converged", "verified"]
    np.testing.assert_allclose(c["first_violation_time_err"][:3], [2.0, 20.0, 8.0])
    assert np.isnan(c["first_violation_time_err"][3])
    assert "first_violation_time_order" not in c  # no order of the primary to observe
    np.testing.assert_allclose(c["finer_first_violation_time"][:3], [102.0, 140.0, 100.0])
    # a looser settle_rtol lets run 1 through: the primary is at the fine run, 14 % off the finer one → still refused
    loose = compare(prim, fine, None, cfg, Verification(chaos=0.0, levels=3, integrator="rk4", settle_rtol=0.2),
                    finer=finer)
    assert list(loose["verify_status"])[:2] == ["verified", "time not converged"]
    # a verdict only the finer check sees
    finer2 = verify_metrics(violated=[True, True, True, True], first_violation_time=[102.0, 140.0, 100.0, 50.0])
    assert compare(prim, fine, None, cfg, v, finer=finer2)["verify_status"][3] == "verdict changed"


def test_three_levels_on_a_smooth_run_give_the_finest_columns():
    cfg = RunConfig(controller="lookahead", tf=20.0, log_interval=20.0)
    p = default_params(cfg)
    _, c = run_verified(p, cfg, Verification(levels=3))
    assert {"finer_converged", "finer_conv_time", "conv_time_order"} <= set(c)
    assert c["finer_converged"][0] == c["fine_converged"][0]
    assert c["verify_status"][0] in STATUSES


def test_an_error_controlled_primary_is_checked_at_a_tenth_of_its_tolerance():
    cfg = RunConfig(integrator="tsit5", step_control=PIController(rtol=1e-6, atol=1e-8, max_steps=5000), dt=1e-3,
                    tf=10.0, log_interval=10.0)
    fine = Verification().fine_config(cfg)
    assert (fine.step_control.rtol, fine.step_control.atol) == (pytest.approx(1e-7), pytest.approx(1e-9))
    assert fine.step_control.replace(rtol=1e-6, atol=1e-8) == cfg.step_control  # every other setting kept
    assert Verification().error_factor(cfg) == 1.0
    assert Verification(chaos=0.0).cost(RunConfig(integrator="tsit5")) == pytest.approx(1 + 2)  # tsit5: 6 stages / 6
    prim = verify_metrics(violated=[False])
    with pytest.raises(ValueError, match="fixed step"):
        compare(prim, prim, None, cfg, Verification(levels=3), finer=prim)


def test_verified_progress_counts_every_run_by_its_steps():
    """A verified sweep's progress covers the probe and the finer step too, not the primary alone (which is a
    quarter of the work at refine = 2): fractions rise to 1 once, the primary ending at its share."""
    from funnel_jax.sim.verify import Verification, run_verified

    cfg = RunConfig(controller="lookahead", tf=0.2, log_interval=0.1)
    seen = []
    res, checks = run_verified(default_params(cfg), cfg, Verification(), on_segment=seen.append)
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0)
    # primary 1 (n steps), probe 1 (n), fine at dt/2: 2 → the primary's end is at 1/4, the probe's at 1/2
    assert 0.25 in [pytest.approx(f) for f in seen] and 0.5 in [pytest.approx(f) for f in seen]
    assert "verified" in checks and len(checks["verified"]) == 1  # the columns are still made


def test_a_held_sampled_primary_can_be_checked_with_stagewise_thrusters():
    import funnel_jax as fj
    from funnel_jax.sim.verify import Verification, from_table

    cfg = fj.RunConfig(control="sampled", actuator="lag", dt=1e-3, tf=1.0, log_interval=1.0)
    v = from_table({"refine": 2, "integrator": "rk4", "actuator_output": "stagewise"})
    assert v.fine_config(cfg) == cfg.replace(dt=5e-4, integrator="rk4", actuator_output="stagewise")
    assert Verification(refine=2).fine_config(cfg).actuator_output == "held"  # unset: the primary's
    # another discretisation of the thrusters: no Richardson factor of the primary's order
    assert Verification(refine=2, actuator_output="stagewise").error_factor(cfg) == 1.0
    assert Verification(refine=2, actuator_output="held").error_factor(cfg) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="held, stagewise"):
        Verification(actuator_output="exact")
    assert Verification(levels=3, actuator_output="stagewise").finer_config(cfg) == cfg.replace(
        dt=2.5e-4, actuator_output="stagewise")
    with pytest.raises(ValueError, match="control='sampled'"):  # a continuous loop has no thrusters to check
        v.fine_config(fj.RunConfig(dt=1e-3, tf=1.0, log_interval=1.0))


def test_error_sized_probes_move_each_run_by_its_own_distance_to_the_fine_run():
    """chaos_size = "error": the kick at t is, per run, the primary's relative distance to the fine run there
    (position to max(‖p‖, 1 m), heading to max(|ψ|, 1 rad)), computed here by hand from the two logs."""
    import funnel_jax as fj

    cfg = RunConfig(controller="lookahead", integrator="rk4", dt=2e-3, tf=1.0, log_interval=0.25)
    k1 = np.array([2.0, 6.0, 12.0])
    p = fj.Params(controller=fj.ControllerParams(k1=np.stack([k1, k1], -1)))
    v = Verification(chaos=1e-14, chaos_times=(0.0, 0.5), chaos_size="error")
    kicks = []

    def spy(params, c, **kw):
        if "kick" in kw:
            kicks.append(kw["kick"])
        return run(params, c, **kw)

    primary, cols = run_verified(p, cfg, v, run=spy)
    fine = run(p, v.fine_config(cfg))
    (t, kick), = kicks
    assert t == 0.5 and isinstance(kick.chaos, tuple) and len(kick.chaos) == 3
    k = 2  # the log row at 0.5 s
    P, F = primary.log.plant, fine.log.plant
    for i in range(3):
        px, py, psi = (float(np.asarray(a)[i, k]) for a in (P.x, P.y, P.psi))
        fx, fy, fpsi = (float(np.asarray(a)[i, k]) for a in (F.x, F.y, F.psi))
        want = max(math.hypot(px - fx, py - fy) / max(math.hypot(px, py), 1.0), abs(psi - fpsi) / max(abs(psi), 1.0))
        assert kick.chaos[i] == pytest.approx(want, rel=1e-12) and want > 100 * v.chaos  # RK4's error, not the floor
    assert len(set(kick.chaos)) == 3  # each run its own size
    assert "chaotic_at" in cols and len(cols["verified"]) == 3
    # the primary is the primary whatever the probes: sized or fixed, the same numbers
    plain, _ = run_verified(p, cfg, Verification(chaos=1e-14, chaos_times=(0.0, 0.5)))
    for a, b in zip(jax.tree_util.tree_leaves(plain.metrics), jax.tree_util.tree_leaves(primary.metrics)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_error_sizes_are_floored_capped_and_the_floor_where_a_run_is_not_finite():
    from types import SimpleNamespace as NS

    from funnel_jax.sim.verify import CHAOS_MAX, error_sizes

    def log(x, y, psi):
        return NS(log=NS(plant=NS(x=np.array(x), y=np.array(y), psi=np.array(psi))))

    a = log([[0.0, 10.0]] * 4, [[0.0, 0.0]] * 4, [[0.0, 2.0]] * 4)
    b = log([[0.0, 10.0 + 1e-6], [0.0, 10.0], [0.0, 12.0], [0.0, np.nan]], [[0.0, 0.0]] * 4,
            [[0.0, 2.0], [0.0, 2.0 + 4e-7], [0.0, 2.0], [0.0, 2.0]])
    sizes = error_sizes(a, b, 1, 1e-9)
    # position 1e-6 m on ‖p‖ = 10 m; heading 4e-7 rad on |ψ| = 2 rad; 2 m: capped; NaN (diverged): the floor
    assert sizes == pytest.approx((1e-7, 2e-7, CHAOS_MAX, 1e-9), rel=1e-9)
    assert error_sizes(a, a, 1, 1e-9) == (1e-9,) * 4  # no difference: the floor


def test_a_per_run_kick_repeats_the_last_size_over_a_padded_batch():
    import jax.numpy as jnp

    sizes = Kick((1e-6, 2e-6, 3e-6))._size(jnp.zeros(5))
    np.testing.assert_array_equal(np.asarray(sizes), [1e-6, 2e-6, 3e-6, 3e-6, 3e-6])
    assert float(Kick((4e-6,))._size(jnp.zeros(()))) == 4e-6 and Kick(1e-8)._size(jnp.zeros(3)) == 1e-8


def test_a_stage_primary_can_be_checked_with_located_zone_crossings():
    import funnel_jax as fj
    from funnel_jax.sim.verify import from_table

    cfg = fj.RunConfig(control="sampled", actuator="lag", dt=1e-3, tf=1.0, log_interval=1.0)
    v = from_table({"integrator": "rk4", "actuator_output": "stagewise", "current_switch": "located", "levels": 3})
    assert v.fine_config(cfg) == cfg.replace(dt=5e-4, integrator="rk4", actuator_output="stagewise",
                                             current_switch="located")
    assert v.finer_config(cfg).current_switch == "located" and v.finer_config(cfg).dt == pytest.approx(2.5e-4)
    assert Verification().fine_config(cfg).current_switch == "stage"  # unset: the primary's
    # only the zone switch differs: another discretisation, so no Richardson factor of the primary's order
    assert Verification(current_switch="located").error_factor(cfg) == 1.0
    assert Verification(current_switch="stage").error_factor(cfg) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="verify.current_switch='exact' is not one of stage, located"):
        Verification(current_switch="exact")
    with pytest.raises(ValueError,
                       match="verify: the fine run's settings .*current_switch='located'.*control='sampled'"):
        v.fine_config(fj.RunConfig(dt=1e-3, tf=1.0, log_interval=1.0))  # the continuous loop has no located switch


def test_a_located_check_runs_the_located_loop():
    """The fine and finer runs are made at the located settings, and on a run that crosses a zone these differ."""
    import funnel_jax as fj
    from funnel_jax.sim.driver import run

    cfg = fj.RunConfig(control="sampled", actuator="lag", dt=1e-3, tf=12.0, log_interval=0.1)
    p = fj.default_params(cfg)
    v = Verification(integrator="rk4", actuator_output="stagewise", current_switch="located", levels=3, chaos=0.0)
    seen = []

    def recording(params, c, **kw):
        seen.append(c)
        return run(params, c, **kw)

    _, cols = run_verified(p, cfg, v, run=recording)
    assert seen == [cfg, v.fine_config(cfg), v.finer_config(cfg)]
    assert [c.current_switch for c in seen] == ["stage", "located", "located"]
    assert cols["verify_status"][0] in STATUSES
    primary = run(p, cfg)
    assert len(np.unique(np.asarray(primary.log.zone))) > 1  # the default start crosses into another zone
    located = run(p, v.fine_config(cfg)).final.plant
    stage = run(p, v.fine_config(cfg).replace(current_switch="stage")).final.plant
    assert float(located.x) != float(stage.x)  # where the crossing is integrated matters
