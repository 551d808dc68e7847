"""The funnel-jax command line end to end, in subprocesses writing into tmp_path."""
import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import funnel_jax as fj
from funnel_jax.sim.io import TRAJECTORY_COLUMNS
from funnel_jax.sim.validate import ParamError, apply_overrides, parse_value, validate_params

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cli(*args, cwd):
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "funnel_jax.cli.main", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def test_simulate_writes_parquet_prints_metrics_and_plots(tmp_path):
    out = tmp_path / "run.parquet"
    toml = tmp_path / "gains.toml"
    toml.write_text("[controller]\nk1 = [6.0, 7.0]\n[run]\ntf = 2.0\n")
    r = cli("simulate", "--params", str(toml), "--set", "beta=0.1", "--log-interval", "0.5",
            "--out", str(out), "--plot", str(tmp_path / "figs"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    metrics = json.loads(r.stdout)
    df = pd.read_parquet(out)
    assert list(df.columns) == TRAJECTORY_COLUMNS and len(df) == 5
    assert df.t.iloc[-1] == pytest.approx(2.0)
    meta = pq.read_schema(out).metadata
    assert json.loads(meta[b"run_config"])["tf"] == 2.0
    # The same run through the library gives the same metrics.
    lib = fj.simulate(fj.Params(controller=fj.ControllerParams(k1=np.array([6.0, 7.0])),
                                metrics=fj.MetricParams(beta=0.1)),
                      fj.RunConfig(tf=2.0, log_interval=0.5)).metrics
    assert metrics["iae_1"] == pytest.approx(float(lib["iae_1"]), rel=1e-10)
    assert len(list((tmp_path / "figs").glob("*.png"))) == 7


@pytest.mark.parametrize(
    "args, message",
    [
        (["--set", "k3=1"], "did you mean 'k2'"),
        (["--set", "k1=-1"], "controller.k1 = -1 is outside the allowed range (0, inf)"),
        (["--set", "rho_inf=30"], "rho_inf must be < metrics.rho_0"),
        (["--dt", "0"], "dt = 0.0: must be > 0"),
        (["--tf", "1", "--log-interval", "0.3"], "tf / log_interval"),
        (["--set", "k1=1,2,3"], "expected 1 or 2 numbers"),
        (["--set", "k1"], "expected NAME=VALUE"),
        (["--params", "missing.toml"], "no such file"),
    ],
)
def test_bad_input_exits_2_with_a_named_error_and_writes_nothing(tmp_path, args, message):
    out = tmp_path / "never.parquet"
    r = cli("simulate", "--tf", "1", *args, "--out", str(out), cwd=tmp_path)
    assert r.returncode == 2
    assert message in r.stderr, r.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_reproduce_writes_figures_and_summary(tmp_path):
    r = cli("reproduce", "--tf", "2", "--log-interval", "0.5", "--plants", "design-model",
            "--controllers", "paper", "lookahead", "--out", str(tmp_path / "paper"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    table = pd.read_csv(tmp_path / "paper" / "summary.csv")
    assert table[["plant", "controller"]].values.tolist() == [["design-model", "paper"], ["design-model", "lookahead"]]
    assert (tmp_path / "paper" / "fig13_error_norms.png").stat().st_size > 0
    assert len(list((tmp_path / "paper" / "design-model_paper").glob("fig*.png"))) == 7
    assert "| design-model | paper |" in (tmp_path / "paper" / "summary.md").read_text()


def test_overrides_and_values():
    assert parse_value("pi/6") == pytest.approx(3.141592653589793 / 6)
    assert parse_value("[8, 10]") == [8.0, 10.0] and parse_value("inf") == float("inf")
    p = apply_overrides(fj.Params(), {"k1": 5, "controller.k2": [1, 2], "m_u": 40})
    assert p.controller.k1.tolist() == [5.0, 5.0] and p.controller.k2.tolist() == [1.0, 2.0]
    assert p.vessel.m_u == 40.0
    with pytest.raises(ParamError, match="scenario.current_scale = -1"):
        validate_params(apply_overrides(fj.Params(), {"current_scale": -1}))
    with pytest.raises(ParamError, match=r"controller.l = 0.4 is outside the allowed range \(0.5, inf\)"):
        validate_params(apply_overrides(fj.Params(), {"l": 0.4}))


@pytest.mark.parametrize(
    "args, block_ray, message",
    [
        (["--address", "auto"], False, "--address is for --executor ray"),
        (["--executor", "dask"], False, "invalid choice: 'dask'"),
        (["--executor", "ray"], True,
         "the Ray executor needs Ray, which is not installed: pip install 'funnel-jax[ray]'"),
    ],
)
def test_sweep_executor_options_are_checked_before_anything_runs(tmp_path, args, block_ray, message):
    spec = os.path.join(REPO, "sweeps", "quick.toml")
    argv = ["sweep", spec, "--out", str(tmp_path / "ds"), *args]
    # Without Ray: an import of ray fails as if it were not installed (ray may well be installed here).
    code = (f"import sys; sys.modules['ray'] = None if {block_ray} else sys.modules.get('ray'); "
            "from funnel_jax.cli.main import main; sys.exit(main(sys.argv[1:]))")
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", code, *argv], check=False, cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_cpu_devices_option_splits_a_batch_and_rejects_zero(tmp_path):
    r = cli("--cpu-devices", "0", "sweep", "missing.toml", cwd=tmp_path)
    assert r.returncode == 2 and "--cpu-devices 0: must be ≥ 1" in r.stderr
    spec = tmp_path / "s.toml"
    spec.write_text('name = "s"\nchunk_size = 5\n[base]\ntf = 0.2\n'
                    '[[axis]]\nname = "k1"\nlinspace = [4.0, 12.0, 5]\n')  # 5 runs: padded for 3 devices
    rows = {}
    many = str(min(3, os.cpu_count() or 1))  # at most one host device per core (--cpu-devices refuses more)
    for n in ("1", many):
        r = cli("--cpu-devices", n, "sweep", str(spec), "--out", str(tmp_path / n), "--no-progress", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        rows[n] = pd.concat([pd.read_parquet(f) for f in sorted((tmp_path / n).glob("chunk-*.parquet"))])
    cols = [c for c in rows["1"].columns if not c.startswith("_")]
    pd.testing.assert_frame_equal(rows["1"][cols].reset_index(drop=True), rows[many][cols].reset_index(drop=True))
