"""analysis.real_boat: P(safe) with Wilson bounds, saturation fractions, the goal and the Pareto front."""
import numpy as np
import pandas as pd
import pytest

from funnel_jax.analysis.real_boat import hardware_table, pareto_front


def _runs(k1, n, n_unsafe, sat_s, tau=100.0):
    """n runs of gain k1, the first n_unsafe violated; sat_s: each run's saturated time, s."""
    return pd.DataFrame({"k1": k1, "seed": np.arange(n), "violated": np.arange(n) < n_unsafe,
                         "diverged": False, "time_saturated": sat_s, "max_abs_tau_cmd_u": tau,
                         "max_abs_tau_cmd_r": tau / 4, "iae_1": 1.0, "iae_2": 2.0})


def test_wilson_bounds_saturation_fractions_and_the_goal():
    tf = 1000.0
    df = pd.concat([_runs(1.0, 73, 0, np.full(73, 50.0)),          # all safe, 5 %: the goal, just
                    _runs(2.0, 72, 0, np.full(72, 50.0)),          # one seed short: lower bound < 0.95
                    _runs(3.0, 80, 0, np.linspace(0, 200, 80)),    # p95 of saturation 19 %: not met
                    _runs(4.0, 80, 8, np.full(80, 10.0))])         # 10 % unsafe
    t = hardware_table(df, ["k1"], tf).set_index("k1")
    # Wilson lower bound of 73/73 is 73 / (73 + 1.96²) = 0.950 (textbook: k = n gives n / (n + z²))
    assert t.loc[1.0, "lo_safe"] == pytest.approx(73 / (73 + 1.959963984540054 ** 2))
    assert t.loc[1.0, "goal"] and not t.loc[2.0, "goal"] and not t.loc[3.0, "goal"] and not t.loc[4.0, "goal"]
    assert t.loc[3.0, "sat_p95"] == pytest.approx(np.quantile(np.linspace(0, 200, 80), 0.95) / tf)
    assert t.loc[3.0, "sat_median"] == pytest.approx(0.1) and t.loc[3.0, "sat_max"] == pytest.approx(0.2)
    assert t.loc[4.0, "p_safe"] == pytest.approx(0.9) and t.loc[4.0, "k_safe"] == 72
    assert t.loc[1.0, "iae_median"] == 3.0 and t.loc[1.0, "tau_r_max"] == 25.0


def test_the_pareto_front_keeps_exactly_the_undominated_points():
    p = np.array([1.0, 1.0, 0.9, 0.5, 0.95])
    s = np.array([0.5, 0.2, 0.1, 0.0, 0.1])
    # (1.0, 0.5) is dominated by (1.0, 0.2); (0.9, 0.1) by (0.95, 0.1)
    assert pareto_front(p, s).tolist() == [False, True, False, True, True]
    # With IAE as a third objective (1.0, 0.5) is undominated again: it tracks best
    assert pareto_front(p, s, np.array([1.0, 2.0, 2.0, 2.0, 2.0])).tolist() == [True, True, False, True, True]


def test_a_dataset_without_the_hardware_metrics_is_a_named_error():
    df = _runs(1.0, 3, 0, np.zeros(3)).drop(columns=["time_saturated"])
    with pytest.raises(ValueError, match="time_saturated.*sampled loop with an actuator"):
        hardware_table(df, ["k1"], 10.0)
    with pytest.raises(ValueError, match="tf = 0"):
        hardware_table(_runs(1.0, 3, 0, np.zeros(3)), ["k1"], 0.0)


@pytest.mark.slow  # a real (tiny) sampled sweep through the study's whole path
def test_the_study_reads_a_real_sweep_and_writes_its_report(tmp_path):
    import json

    from funnel_jax.analysis import real_boat
    from funnel_jax.sweep.execute import run_sweep
    from funnel_jax.sweep.spec import parse_spec

    spec = parse_spec("""
name = "tiny_boat"
chunk_size = 2
[base]
controller = "lookahead"
profile = "asv-small"
tf = 0.4
[[axis]]
names = ["k1[0]", "k1[1]"]
values = [[0.25, 0.25], [8.0, 8.0]]
[[axis]]
name = "seed"
values = [0.0, 1.0]
""")
    run_sweep(spec, tmp_path / "tiny_boat")
    real_boat.run([tmp_path / "tiny_boat"], tmp_path / "out", log=lambda s: None)
    rows = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [r["n"] for r in rows] == [2, 2] and {r["label"] for r in rows} == {"k1=0.25/0.25", "k1=8/8"}
    assert all(0.0 <= r["sat_median"] <= 1.0 for r in rows)
    assert (tmp_path / "out" / "pareto.png").stat().st_size > 0
    assert "| k1=8/8 | 2 |" in (tmp_path / "out" / "summary.md").read_text()
    assert sorted((tmp_path / "out").iterdir()) == sorted(real_boat.outputs(tmp_path / "out"))  # the files it names
    # A sweep not finished (here: its second chunk gone) is refused, not counted with too few seeds.
    (tmp_path / "tiny_boat" / "chunk-000001.parquet").unlink()
    with pytest.raises((ValueError, Exception), match="of the spec's 4 runs|chunk"):
        real_boat.run([tmp_path / "tiny_boat"], tmp_path / "out2", log=lambda s: None)
