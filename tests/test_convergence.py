"""The convergence study's reduction against the reference (funnel_jax.study.convergence)."""
import numpy as np
import pandas as pd

from funnel_jax.study import convergence
from funnel_jax.study.convergence import REFERENCE, RTOL, against_reference, representative
from funnel_jax.sweep import parse_spec


def _rows(integrator, dt, times, violated, probe=False):
    n = len(times)
    return pd.DataFrame({"_run_id": np.arange(n), "sweep": "s", "integrator": integrator, "dt": dt, "probe": probe,
                         "violated": violated, "diverged": [True] * n, "converged": [False] * n,
                         "first_violation_time": [np.nan] * n, "divergence_time": times, "conv_time": [np.nan] * n,
                         "wall_s": 1.0})


def test_verdicts_and_relative_errors_against_the_reference_by_hand():
    ref = _rows(*REFERENCE, [100.0, 200.0], [False, False])
    coarse = _rows("euler", 1e-3, [110.0, 201.0], [False, True])  # 10 % and 0.5 %; one verdict differs
    close = _rows("rk4", 1e-3, [101.0, 202.0], [False, False])  # 1 %, 1 %
    probe = _rows(*REFERENCE, [100.0, 260.0], [False, False], probe=True)  # 30 %: chaotic
    res = against_reference(pd.concat([coarse, close, ref, probe], ignore_index=True)).set_index(
        ["integrator", "dt_ms", "probe"])
    e = res.loc[("euler", 1.0, False)]
    assert e.verdicts_agree == 0.5 and np.isclose(e.time_err_max, 0.10) and np.isclose(e.time_err_median, 0.0525)
    assert not e.converged
    r = res.loc[("rk4", 1.0, False)]
    assert r.verdicts_agree == 1.0 and np.isclose(r.time_err_max, 0.01) and bool(r.converged) and RTOL > 0.01
    assert (np.isclose(res.loc[("rk4", REFERENCE[1] * 1e3, True)].time_err_max, 0.30)
            and not res.loc[("rk4", REFERENCE[1] * 1e3, True)].converged)


def test_representative_runs_span_the_plan():
    spec = parse_spec('[base]\ntf = 1.0\n[[axis]]\nname = "k1"\nlinspace = [1.0, 10.0, 10]\n'
                      '[[axis]]\nname = "k2"\nvalues = [4.0, 40.0]\n')
    rows = representative(spec, 6)
    assert list(rows._run_id) == [0, 4, 8, 11, 15, 19]  # evenly spaced, first and last included
    assert rows.k1.iloc[0] == 1.0 and rows.k1.iloc[-1] == 10.0


def test_a_group_runs_every_rung_and_the_probe_through_the_driver(monkeypatch):
    """study_group hands each rung's config to the driver (a stand-in here) and labels the rows with it."""
    spec = parse_spec('name = "s"\n[base]\ntf = 1.0\n[[axis]]\nname = "k1"\nlinspace = [1.0, 10.0, 3]\n')
    seen = []

    class Result:
        def __init__(self, n, dt):
            self.metrics = {"violated": np.zeros(n, bool), "diverged": np.zeros(n, bool), "converged": np.ones(n, bool),
                            "first_violation_time": np.full(n, np.nan), "divergence_time": np.full(n, np.nan),
                            "conv_time": np.full(n, 1000 * dt)}

    def driver(params, cfg, segments, stop_when_all_diverged):
        seen.append((cfg.integrator, cfg.dt))
        return Result(3, cfg.dt)

    monkeypatch.setattr(convergence, "run_rollout", driver)
    df = convergence.study_group([spec], k=3, log=lambda s: None, ladder={"euler": (1e-3,), "rk4": (5e-4, 2.5e-4)},
                                 reference=("rk4", 2.5e-4))
    assert seen == [("euler", 1e-3), ("rk4", 5e-4), ("rk4", 2.5e-4), ("rk4", 2.5e-4)]  # the last: the probe
    assert len(df) == 12 and df.probe.sum() == 3
    assert (df.conv_time == 1000 * df.dt).all()  # each row carries its own rung's metrics
