"""Every committed tuning replays: `funnel-jax simulate --params results/<tuning>/best.toml` as a user would run it.

A tuning writes its whole run (the [run] table, a profile's every sensor and actuator figure); replaying it
must not be refused for what the tuning itself set. Each file is validated as `simulate` validates it (the
names resolve and are read, the run settings hold); the short runs (its run at --tf 0.2 through the CLI)
are in the slow set but one.
"""
import json
import pathlib
import tomllib

import numpy as np
import pyarrow.parquet as pq
import pytest

from funnel_jax.cli.main import main

REPO = pathlib.Path(__file__).resolve().parent.parent
BEST = sorted(REPO.glob("results/**/best.toml"))
QUICK_RUN = "results/laws_asv_small/tune_lookahead/best.toml"  # sampled loop, noisy sensors, lagging thrusters


def test_there_are_committed_tunings_to_replay():
    assert len(BEST) >= 10, [str(p) for p in BEST]


@pytest.mark.parametrize("best", BEST, ids=lambda p: str(p.relative_to(REPO / "results")))
def test_a_committed_best_toml_validates_as_simulate_reads_it(best):
    import argparse

    from funnel_jax.cli.common import add_run_options, build

    p = argparse.ArgumentParser()
    add_run_options(p)
    params, cfg = build(p.parse_args(["--params", str(best)]))
    doc = tomllib.loads(best.read_text())
    for key, value in doc.get("run", {}).items():  # the file's run, replayed as written
        if key != "profile":
            assert getattr(cfg, key) == value, (key, getattr(cfg, key), value)
    for group in ("controller", "vessel"):  # and its tuned parameters
        for name, value in doc.get(group, {}).items():
            got = np.asarray(getattr(getattr(params, group), name), np.float64)
            np.testing.assert_array_equal(got, np.broadcast_to(np.asarray(value, np.float64), got.shape), name)


@pytest.mark.parametrize("best", [pytest.param(b, marks=[] if str(b.relative_to(REPO)) == QUICK_RUN
                                               else [pytest.mark.slow]) for b in BEST],
                         ids=lambda p: str(p.relative_to(REPO / "results")))
def test_a_committed_best_toml_replays_a_short_run(best, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = main(["simulate", "--params", str(best), "--tf", "0.2", "--log-interval", "0.1", "--out", "r.parquet",
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 0, err
    doc = tomllib.loads(best.read_text())
    if doc.get("run", {}).get("tf", 0.2) != 0.2:  # the option won over the file's horizon, and said so
        assert "tf = 0.2 instead of [run] tf" in err, err
    cfg = json.loads(pq.read_schema("r.parquet").metadata[b"run_config"])
    assert cfg["tf"] == 0.2 and cfg["controller"] == doc.get("run", {}).get("controller", cfg["controller"])
    t = pq.read_table("r.parquet").column("t").to_numpy()
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.2)
