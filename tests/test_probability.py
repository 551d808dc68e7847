"""Probability maps over the seed axis (funnel_jax.analysis.probability): Wilson intervals."""
import math

import numpy as np
import pandas as pd
import pytest

from funnel_jax.analysis.probability import Z95, min_seeds, probability_table, wilson


def _wilson_by_bisection(k, n, z=Z95):
    """The Wilson interval's definition: the p with |k/n - p| = z √(p(1-p)/n), solved numerically."""
    ph = k / n

    def f(p):
        return (ph - p) ** 2 - z * z * p * (1 - p) / n

    def root(a, b):
        for _ in range(200):
            m = (a + b) / 2
            if (f(a) > 0) == (f(m) > 0):
                a = m
            else:
                b = m
        return (a + b) / 2

    lo = 0.0 if k == 0 else root(0.0, ph)
    hi = 1.0 if k == n else root(ph, 1.0)
    return lo, hi


def test_wilson_against_known_cases():
    # 0 of 10: the upper bound is z²/(n + z²) = 0.2775 (textbook); 16 of 16: lower n/(n + z²) = 0.8064
    _, lo, hi = wilson(0, 10)
    assert lo == 0.0 and math.isclose(hi, Z95**2 / (10 + Z95**2), rel_tol=1e-12) and round(float(hi), 4) == 0.2775
    _, lo, hi = wilson(16, 16)
    assert math.isclose(lo, 16 / (16 + Z95**2), rel_tol=1e-12) and round(float(lo), 4) == 0.8064 and hi == 1.0
    # Newcombe (1998), Table I, example: 81 of 263 → 0.2553 – 0.3662
    _, lo, hi = wilson(81, 263)
    assert (round(float(lo), 4), round(float(hi), 4)) == (0.2553, 0.3662)
    for k, n in [(1, 16), (5, 16), (8, 16), (15, 16), (3, 7), (50, 100)]:
        p, lo, hi = wilson(k, n)
        elo, ehi = _wilson_by_bisection(k, n)
        assert p == k / n and math.isclose(lo, elo, abs_tol=1e-12) and math.isclose(hi, ehi, abs_tol=1e-12), (k, n)
    assert min_seeds(0.95) == 73 and 73 / (73 + Z95**2) >= 0.95 > 72 / (72 + Z95**2)


def test_probability_table_groups_over_the_seed_axis():
    rng = np.random.default_rng(0)
    rows = [dict(k1=k1, k2=k2, seed=s, violated=bool(k1 > 1 and s < 3), diverged=bool(k2 > 1 and s == 0),
                 converged=bool(s % 2 == 0)) for k1 in (1.0, 2.0) for k2 in (1.0, 2.0) for s in range(16)]
    df = pd.DataFrame(rows).sample(frac=1.0, random_state=1)
    t = probability_table(df, ["k2", "k1"]).set_index(["k2", "k1"])
    assert (t["n"] == 16).all()
    assert t.loc[(1.0, 2.0), "k_violation"] == 3 and t.loc[(2.0, 1.0), "k_divergence"] == 1
    assert t.loc[(1.0, 1.0), "k_safe"] == 16 and t.loc[(2.0, 2.0), "k_safe"] == 13
    assert t.loc[(1.0, 1.0), "p_converged"] == 0.5
    p, lo, hi = wilson(13, 16)
    assert math.isclose(t.loc[(2.0, 2.0), "lo_safe"], lo) and math.isclose(t.loc[(2.0, 2.0), "hi_safe"], hi)
    del rng


def test_map_draws_probability_maps_of_a_committed_dataset(tmp_path):
    from funnel_jax.cli.main import main

    out = tmp_path / "p.png"
    assert main(["map", "results/control_rate", "--x", "control_period", "--y", "k1", "--probability",
                 "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000


def test_probability_maps_of_a_verified_sweep_hatch_cells_whose_verdicts_did_not_survive():
    from funnel_jax.analysis.probability import fig_probability_maps

    # cell (k1=2, k2=1), seed 5: its violated verdict changes at the finer step; cell (k1=1, k2=2), seed 3: only
    # its convergence time is not reproduced (verdicts fine, not "verified"); every other run passed every check
    rows = []
    for k1 in (1.0, 2.0):
        for k2 in (1.0, 2.0):
            for s in range(8):
                flip, timing = (k1, k2, s) == (2.0, 1.0, 5), (k1, k2, s) == (1.0, 2.0, 3)
                rows.append(dict(k1=k1, k2=k2, seed=s, violated=False, diverged=False, converged=True,
                                 verdict_changed=flip, verified=not (flip or timing),
                                 chaos_first_violation_time_shift=np.nan, chaos_divergence_time_shift=np.nan))
    df = pd.DataFrame(rows)
    t = probability_table(df, ["k2", "k1"]).set_index(["k2", "k1"])
    assert t.loc[(1.0, 2.0), "n_verified"] == 7 and t.loc[(1.0, 2.0), "n_verdicts_verified"] == 7
    assert t.loc[(2.0, 1.0), "n_verified"] == 7 and t.loc[(2.0, 1.0), "n_verdicts_verified"] == 8
    assert t.loc[(1.0, 1.0), "verified_fraction"] == 1.0
    fig = fig_probability_maps(df, "k1", "k2")
    hatched = [c for ax in fig.axes for c in ax.collections if c.get_hatch() == "///"]
    assert len(hatched) == 3 and all(len(c.get_paths()) == 1 for c in hatched)  # one cell, on each of the 3 maps
    text = fig._suptitle.get_text()
    assert "verdicts verified in 96.9 % of runs" in text and "event times too, 93.8 %" in text
    assert "n_verified" not in probability_table(df.drop(columns="verified"), ["k2", "k1"])


def test_verdicts_verified_counts_a_probe_that_adds_or_removes_an_event():
    from funnel_jax.analysis import verdicts_verified

    df = pd.DataFrame({"verdict_changed": [False, False, False, True],
                       "chaos_first_violation_time_shift": [np.nan, np.inf, 3.0, np.nan],  # 3 s: a time, not a verdict
                       "chaos_divergence_time_shift": [0.0, np.nan, np.nan, np.nan]})
    assert verdicts_verified(df).tolist() == [True, False, True, False]
    df.loc[0, "chaos_divergence_time_shift"] = np.inf
    assert not verdicts_verified(df)[0]
    with pytest.raises(ValueError, match="no verification columns"):
        verdicts_verified(df.drop(columns="verdict_changed"))
