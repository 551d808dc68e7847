"""The committed results/ are what the shipped code computes.

`funnel-jax reproduce --tf 300` against results/paper/summary.csv (made with tf = 1800 s): a run's
metrics up to 300 s do not depend on the horizon, and a diverged run's metrics freeze at its
divergence, so
- a variant that diverged before 300 s has its whole committed row reproduced;
- every variant reproduces the error norms at 10 s and 100 s, the first violation time when it lies
  before 300 s, and its peaks up to 300 s are at most the committed peaks over 1800 s.

Tolerance: the same Euler / float64 code; another CPU or XLA version may pick other instructions (FMA,
vector width) and change the last bits. Values not yet amplified by an instability (error norms at 10 s
and 100 s, a stable run's convergence times and peaks) agree to 1e-6 relative. The paper's law on the
vessel is unstable, and its divergence time is not reproducible beyond seconds: a change of ~1e-12
relative in the error norm at 100 s (the fastmath polynomials, nothing else) moved it from
276.472 s to 274.633 s (and the no-funnel run's from 18.712 s to 18.637 s, now with |ξ| crossing ν one
step before the state blows up). So event times of runs that diverge get 5 s, and the magnitudes they
freeze at (blow-up effort, peaks) and a violation within those seconds of the blow-up are not compared;
a change to the model, controller or a metric moves the compared numbers by far more.
"""
import math
import os

import pandas as pd
import pytest

from funnel_jax.cli.main import main

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COMMITTED = os.path.join(REPO, "results", "paper", "summary.csv")
TF = 300.0
RTOL, EVENT_ATOL, UNSTABLE_ATOL = 1e-6, 2e-3, 5.0  # see the module docstring


def close(a, b, atol: float = 1e-12) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, (bool, str)) or isinstance(b, (bool, str)):
        return a == b
    return math.isclose(a, b, rel_tol=RTOL, abs_tol=atol)


@pytest.mark.slow
def test_reproduce_tf_300_agrees_with_the_committed_paper_summary(tmp_path):
    committed = pd.read_csv(COMMITTED)
    assert main(["reproduce", "--tf", str(TF), "--no-trajectories", "--out", str(tmp_path / "p")]) == 0
    short = pd.read_csv(tmp_path / "p" / "summary.csv")
    assert short[["plant", "controller"]].values.tolist() == committed[["plant", "controller"]].values.tolist()
    checked = 0

    def check(got, want, what, atol=1e-12):
        nonlocal checked
        assert close(got, want, atol), f"{what}: reproduced {got!r}, committed {want!r}"
        checked += 1

    for (_, c), (_, s) in zip(committed.iterrows(), short.iterrows()):
        name = f"{c.plant}/{c.controller}"
        for k in ("err_norm_at_10", "err_norm_at_100"):
            check(s[k], c[k], f"{name} {k}")
        if bool(c.diverged) and c.divergence_time < TF - UNSTABLE_ATOL:  # diverged within the short horizon
            check(bool(s.diverged), True, f"{name} diverged")
            check(s.divergence_time, c.divergence_time, f"{name} divergence_time", UNSTABLE_ATOL)
            if bool(c.violated) and c.first_violation_time < c.divergence_time - UNSTABLE_ATOL:
                check(bool(s.violated), True, f"{name} violated")
                check(s.first_violation_time, c.first_violation_time, f"{name} first_violation_time", UNSTABLE_ATOL)
            elif bool(s.violated):  # a violation in the last moments of a blow-up is part of the divergence
                assert s.first_violation_time >= s.divergence_time - UNSTABLE_ATOL, name
        elif not bool(c.diverged):  # stable: the first 300 s are part of the committed 1800 s
            check(bool(s.diverged), False, f"{name} diverged")
            for k in ("conv_time_1", "conv_time_2", "first_violation_time"):
                if not math.isnan(c[k]) and c[k] < TF - 1.0:
                    check(s[k], c[k], f"{name} {k}", EVENT_ATOL)
            for k in ("max_abs_tau_u", "max_abs_tau_r", "max_abs_r", "max_abs_v", "max_ratio"):
                assert s[k] <= c[k] * (1 + RTOL), f"{name} {k}: {s[k]} over 300 s > committed {c[k]} over 1800 s"
                checked += 1
    assert checked >= 30


def test_the_committed_precision_reports_describe_the_committed_datasets():
    """Each entry of results/verified_precision*.json was measured on the dataset now committed (same spec)."""
    import json
    import pathlib

    from funnel_jax.study.precision import stale

    root = pathlib.Path(REPO) / "results"
    reports = sorted(root.glob("verified_precision*.json"))
    assert reports
    checked = 0
    for report in reports:
        for name, entry in json.loads(report.read_text())["datasets"].items():
            assert stale(root, name, entry) is None, f"{report.name}: {name}"
            checked += "spec_sha256" in entry
    assert checked >= 20
