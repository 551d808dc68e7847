"""The work-precision bench: its error measures on constructed cases, its run selection, its files."""
import json
import pathlib

import numpy as np
import pandas as pd
import pytest

from funnel_jax.bench import work_precision as wp
from funnel_jax.bench import work_precision_report as report


def _summary(n=4, **over):
    s = {
        "violated": np.array([True, False, True, False][:n]),
        "diverged": np.array([False, False, True, False][:n]),
        "converged": np.array([False, True, False, True][:n]),
        "first_violation_time": np.array([100.0, np.nan, 2.0, np.nan][:n]),
        "divergence_time": np.array([np.nan, np.nan, 3.0, np.nan][:n]),
        "conv_time": np.array([10.0, 0.05, np.nan, 4.0][:n]),
        "max_ratio": np.array([1.5, 0.5, 9.0, 0.25][:n]),
        "x": np.zeros(n), "y": np.zeros(n), "steps": np.full(n, 10.0),
    }
    s.update(over)
    return s


def test_a_method_against_itself_has_no_error():
    s = _summary()
    e = wp.errors(s, {k: v.copy() for k, v in s.items()})
    assert e["verdicts_equal"] == 1.0 and e["map_accuracy"]
    assert e["first_violation_time_worst"] == 0.0 and e["first_violation_time_n"] == 2
    assert e["divergence_time_n"] == 1 and e["conv_time_n"] == 3
    assert e["position_worst_m"] == 0.0 and e["max_ratio_worst"] == 0.0 and e["time_worst"] == 0.0


def test_known_offsets_give_the_known_errors():
    ref = _summary()
    res = _summary(first_violation_time=np.array([101.0, np.nan, 2.0, np.nan]),  # 1 % late
                   conv_time=np.array([10.0, 0.051, np.nan, 4.0]),  # 1 ms on 0.05 s: relative to the 0.2 s floor
                   x=np.array([3.0, 0.0, 50.0, 0.0]), y=np.array([4.0, 0.0, 0.0, 0.0]),  # run 2 diverged: not counted
                   max_ratio=np.array([1.5, 0.55, 9.0, 0.25]))
    e = wp.errors(res, ref)
    assert e["first_violation_time_worst"] == pytest.approx(0.01)
    assert e["first_violation_time_median"] == pytest.approx(0.005)
    assert e["conv_time_worst"] == pytest.approx(0.001 / wp.T_FLOOR)
    assert e["position_worst_m"] == pytest.approx(5.0)
    assert e["max_ratio_worst"] == pytest.approx(0.1)
    assert e["map_accuracy"]  # 1 % exactly is still within
    e2 = wp.errors(_summary(first_violation_time=np.array([101.5, np.nan, 2.0, np.nan])), ref)
    assert e2["time_worst"] == pytest.approx(0.015) and not e2["map_accuracy"]


def test_a_flipped_verdict_counts_and_fails_map_accuracy():
    ref = _summary()
    res = _summary(diverged=np.array([False, True, True, False]), divergence_time=np.array([np.nan, 1.0, 3.0, np.nan]))
    e = wp.errors(res, ref)
    assert e["diverged_equal"] == 0.75 and e["verdicts_equal"] == 0.75 and not e["map_accuracy"]
    assert e["divergence_time_n"] == 1  # only where both diverged
    assert e["position_n"] == 2  # runs neither diverged


def test_stratified_selection_keeps_every_outcome():
    cls = [(True, True, False)] * 50 + [(False, False, True)] * 40 + [(True, False, False)] * 2 + [(False, True, False)]
    df = pd.DataFrame(cls, columns=["violated", "diverged", "converged"])
    rows = wp._stratified(df, 16)
    assert len(rows) == 16 and len(set(rows)) == 16
    picked = df.iloc[rows]
    assert len(picked.drop_duplicates()) == 4  # all four classes, even the one-run class


def test_the_committed_datasets_give_the_documented_runs():
    cfg, params, table = wp.family_runs("lookahead")
    assert len(table) == 32 and set(table.dataset) == {"lookahead_verified", "initial_conditions_verified"}
    assert table.diverged.any() and table.violated.any() and table.converged.any()
    assert cfg.controller == "lookahead"
    assert np.shape(params.controller.lookahead)[0] == 32  # swept in one dataset, the base value in the other


def _doc(tmp_points=()):
    e = wp.errors(_summary(), _summary())
    return {"machine": {"cpu": "Test CPU", "cores": 2, "simd_f64_lanes": 4, "jax": "0"}, "tf": 1.0, "ref_dt": 1e-4,
            "repeats": 2, "grid_dt": 1e-3, "t_floor": 0.2, "map_time_rtol": 0.01, "quick": True, "budget_s": 1.0,
            "total_s": 1.0, "skipped": [],
            "families": {"paper": {"n_runs": 4, "reference": {"method": "rk4", "wall_s": 1.0, "compile_s": 1.0,
                                                             "run_steps_per_s": 1e5, "coarser": "rk4 2",
                                                             "coarser_errors": e},
                                   "reference_outcomes": {}}},
            "points": [{"family": "paper", "kind": "fixed", "method": "rk4", "setting": 1e-3, "label": "rk4 1 ms",
                        "wall_s": 2.0, "compile_s": 1.0, "steps_mean": 1, "steps_max": 1, "errors": e},
                       {"family": "paper", "kind": "pi", "method": "bosh3", "setting": 1e-4,
                        "label": "bosh3 rtol 1e-04", "wall_s": 0.5, "compile_s": 1.0, "steps_mean": 1,
                        "steps_max": 1, "errors": e},
                       {"family": "paper", "kind": "diffrax", "method": "Tsit5", "setting": 1e-4,
                        "label": "diffrax Tsit5 rtol 1e-04", "wall_s": 1.0, "compile_s": 1.0, "steps_mean": 1,
                        "steps_max": 1, "errors": e}]}


def test_headline_picks_the_fastest_at_map_accuracy():
    h = report.headline(_doc(), "paper")
    assert h["fastest_project"] == "bosh3 rtol 1e-04"
    assert h["speedup_over_rk4_1ms"] == pytest.approx(4.0) and h["speedup_over_diffrax"] == pytest.approx(2.0)
    assert "not met" in report._md(_doc())  # 2× over diffrax is below the 3× floor


def test_the_rk4_baseline_at_map_accuracy_is_the_cheapest_rk4_that_reaches_it():
    """A cheaper RK4 with a wrong verdict is not the equal-accuracy baseline; the speed-ups over both are reported."""
    doc = _doc()
    wrong = wp.errors(_summary(converged=np.array([False, False, False, True])), _summary())
    assert not wrong["map_accuracy"]
    right = doc["points"][0]["errors"]
    doc["points"][0].update(wall_s=0.25, errors=wrong)  # rk4 1 ms: fast, one verdict wrong
    for dt, wall in ((2.5e-4, 2.0), (1.25e-4, 4.0)):
        doc["points"].append({"family": "paper", "kind": "fixed", "method": "rk4", "setting": dt,
                              "label": f"rk4 {dt * 1e3:g} ms", "wall_s": wall, "compile_s": 1.0, "steps_mean": 1,
                              "steps_max": 1, "errors": right})
    h = report.headline(doc, "paper")
    assert h["rk4_at_accuracy"] == "rk4 0.25 ms" and h["speedup_over_rk4_at_accuracy"] == pytest.approx(4.0)
    assert h["speedup_over_rk4_1ms"] == pytest.approx(0.5) and not h["rk4_1ms_at_map_accuracy"]
    md = report._md(doc)
    assert "≥ 3× over RK4 at 1 ms: **not met**" in md and "≥ 3× over RK4 at that accuracy: **met**" in md


def test_the_budget_estimate_is_the_methods_last_setting_in_the_family():
    pts = [{"family": "paper", "kind": "diffrax", "method": "Kvaerno5", "setting": 1e-3, "wall_s": 237.0,
            "compile_s": 24.0},
           {"family": "paper", "kind": "diffrax", "method": "Tsit5", "setting": 1e-3, "wall_s": 1.3, "compile_s": 11.0},
           {"family": "lookahead", "kind": "diffrax", "method": "Kvaerno5", "setting": 1e-3, "wall_s": 9.0,
            "compile_s": 5.0},
           {"family": "paper", "kind": "diffrax", "method": "Kvaerno5", "setting": 1e-4, "error": "failed"}]
    assert wp.estimated_s(pts, "paper", "diffrax", "Kvaerno5", 2) == pytest.approx(24.0 + 2 * 237.0)
    assert wp.estimated_s(pts, "lookahead", "diffrax", "Kvaerno5", 1) == pytest.approx(14.0)
    assert wp.estimated_s(pts, "paper", "pi", "tsit5", 2) == 0.0  # nothing measured yet: it may start


def test_a_failed_write_leaves_the_old_files(tmp_path, monkeypatch):
    report.write(_doc(), tmp_path, log=lambda s: None)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert set(before) == {"work_precision.json", "work_precision.md", "work_precision.png"}

    def boom(doc, path):
        pathlib.Path(path).write_bytes(b"half")
        raise RuntimeError("disk full")

    monkeypatch.setattr(report, "_png", boom)
    with pytest.raises(RuntimeError):
        report.write(dict(_doc(), tf=2.0), tmp_path, log=lambda s: None)
    assert (tmp_path / "work_precision.png").read_bytes() == before["work_precision.png"]
    assert (tmp_path / "work_precision.md").read_bytes() == before["work_precision.md"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before)  # no temporary file left


@pytest.mark.slow
def test_quick_mode_writes_the_three_files(tmp_path):
    md = wp.run(tmp_path, log=lambda s: None, quick=True, families=("lookahead",))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work_precision.json", "work_precision.md",
                                                          "work_precision.png"]
    doc = json.loads((tmp_path / "work_precision.json").read_text())
    assert doc["quick"] and doc["machine"]["cpu"] and doc["families"]["lookahead"]["n_runs"] == 4
    pts = doc["points"]
    assert [p["label"] for p in pts] == ["euler 1 ms", "rk4 1 ms"]
    for p in pts:
        assert p["wall_s"] > 0 and p["compile_s"] > 0 and 0 <= p["errors"]["verdicts_equal"] <= 1
    assert doc["machine"]["cpu"] in pathlib.Path(md).read_text()
    assert (tmp_path / "work_precision.png").read_bytes()[:4] == b"\x89PNG"


def test_the_sample_fold_gives_the_rollouts_metrics_on_the_rollouts_grid():
    """The diffrax method's metrics (bench._grid_metrics: samples folded by the error-controlled loop's own
    adaptive.fold_interval) on RK4 samples at every step of a run: the fixed-step rollout's integrals and
    verdicts at the same dt, its event times to within a step (they are located between the samples)."""
    import jax
    import jax.numpy as jnp

    import funnel_jax as fj
    from funnel_jax.bench import work_precision_methods as wpm
    from funnel_jax.model.layout import trailing_params
    from funnel_jax.params import as_dtype, batch_axes
    from funnel_jax.sim.components import components
    from funnel_jax.sim.loop import closed_loop, initial_state
    from funnel_jax.sim.solvers import axpy

    dt, n = 1e-3, 600
    cfg = fj.RunConfig(controller="lookahead", integrator="rk4", dt=dt, tf=n * dt, log_interval=n * dt, norm_times=())
    # a funnel that closes in on the first run's error (a violation inside the horizon), a band both runs enter
    mp = fj.MetricParams(rho_0=7.0, beta=np.array([20.0, 0.06]), conv_eps=3.0)
    p = as_dtype(fj.Params(metrics=mp), jnp.float64)
    comps = components(cfg)
    hot = trailing_params(p)
    x0 = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1),
                                jax.vmap(lambda q: initial_state(q, comps), in_axes=(batch_axes(p),))(p))

    def step(x, i):
        incr, _ = comps.integrator.increment(lambda t, y, trig=None: closed_loop(t, y, hot, cfg, comps, trig),
                                             i * dt, x, dt)
        x = axpy(dt, incr, x)
        return x, x

    ts = jnp.arange(n + 1) * dt
    ys = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), x0,
                                jax.lax.scan(step, x0, jnp.arange(n))[1])
    got = jax.jit(lambda ts, ys, hot: wpm._grid_metrics(ts, ys, hot, cfg, comps)[0])(ts, ys, hot)
    want = fj.simulate_batch(p, cfg).metrics
    for k in ("violated", "diverged", "converged"):
        assert np.array_equal(np.asarray(got[k]), np.asarray(want[k])), k
    assert np.asarray(want["violated"]).tolist() == [True, False] and np.all(np.asarray(want["conv_time"]) > 0)
    np.testing.assert_allclose(np.asarray(got["max_ratio"]), np.asarray(want["max_ratio"]), rtol=1e-6)
    for k in ("first_violation_time", "conv_time"):
        a, b = np.asarray(got[k], float), np.asarray(want[k], float)
        assert np.array_equal(np.isnan(a), np.isnan(b)) and np.all(np.abs(a - b)[~np.isnan(a)] <= dt), (k, a, b)
