"""What a newcomer trips over.

Replaying a tuning, a full disk, stray chunks, progress in a log file, plug-ins next to you.
"""
import errno
import json
import os
import pathlib
import subprocess
import sys
import warnings

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from funnel_jax.cli.main import main

REPO = pathlib.Path(__file__).resolve().parent.parent

SPEC = """name = "tiny"
chunk_size = 1
[base]
tf = 0.2
[[axis]]
name = "k1"
values = [4.0, 8.0]
"""

TUNE = """name = "t"
[base]
controller = "lookahead"
integrator = "rk4"
tf = 0.4
[base.params]
lookahead = 2.0
[tune]
params = ["k1"]
steps = 1
learning_rate = 0.1
[[robust]]
name = "psi0"
values = [0.0, 0.5]
"""


def run_cli(argv):
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


def _best_toml(tmp_path) -> pathlib.Path:
    from funnel_jax.tune import TuneResult, best_toml, parse_tune_spec

    spec = parse_tune_spec(TUNE, default_name="t")
    res = TuneResult(pd.DataFrame(), {"k1": np.array([7.5, 9.0])}, 0.5, 1.0)
    p = tmp_path / "best.toml"
    p.write_text(best_toml(spec, res))
    return p


def test_best_toml_carries_the_tunings_run_settings_and_base_parameters(tmp_path):
    import tomllib

    doc = tomllib.loads(_best_toml(tmp_path).read_text())
    assert doc["run"] == {"plant": "vessel", "controller": "lookahead", "scenario": "simulation-a", "integrator": "rk4",
                          "dt": 0.001, "tf": 0.4, "control": "continuous"}
    assert doc["controller"]["k1"] == [7.5, 9.0] and doc["controller"]["lookahead"] == 2.0


def test_simulate_params_best_toml_replays_the_tuned_run(tmp_path, monkeypatch, capsys):
    best = _best_toml(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert run_cli(["simulate", "--params", str(best), "--log-interval", "0.1", "--out", "r.parquet",
                    "--no-progress"]) == 0
    cfg = json.loads(pq.read_schema("r.parquet").metadata[b"run_config"])
    assert (cfg["controller"], cfg["integrator"], cfg["tf"]) == ("lookahead", "rk4", 0.4)


def test_a_controller_other_than_the_params_files_is_refused(tmp_path, monkeypatch, capsys):
    """The file's parameters belong to its controller: another one is refused, naming both, nothing written."""
    best = _best_toml(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert run_cli(["simulate", "--params", str(best), "--controller", "paper", "--out", "r.parquet"]) == 2
    err = capsys.readouterr().err
    assert "--controller 'paper' contradicts [run] controller = 'lookahead'" in err and "best.toml" in err, err
    assert not (tmp_path / "r.parquet").exists()


@pytest.mark.parametrize("option, key, value, note", [
    (["--tf", "0.2"], "tf", 0.2, "tf = 0.2 instead of [run] tf = 0.4"),
    (["--integrator", "euler"], "integrator", "euler", "integrator = 'euler' instead of [run] integrator = 'rk4'"),
])
def test_an_option_wins_over_the_params_run_table_with_a_note(option, key, value, note, tmp_path, monkeypatch,
                                                              capsys):
    best = _best_toml(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert run_cli(["simulate", "--params", str(best), *option, "--out", "r.parquet", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert note in err and "best.toml" in err, err
    cfg = json.loads(pq.read_schema("r.parquet").metadata[b"run_config"])
    assert cfg[key] == value and cfg["controller"] == "lookahead"  # the rest is the file's run


def test_the_same_value_on_the_command_line_is_no_conflict(tmp_path, monkeypatch):
    import argparse

    from funnel_jax.cli.common import add_run_options, build

    p = argparse.ArgumentParser()
    add_run_options(p)
    _, cfg = build(p.parse_args(["--params", str(_best_toml(tmp_path)), "--controller", "lookahead", "--tf", "0.4"]))
    assert cfg.controller == "lookahead" and cfg.integrator == "rk4"


def test_a_sweep_reads_best_toml_as_params_file_under_its_base_table(tmp_path):
    from funnel_jax.sweep.spec import SpecError, parse_spec

    best = _best_toml(tmp_path)
    spec = parse_spec(f'name = "n"\n[base]\ncontroller = "lookahead"\ntf = 1.0\nparams_file = "{best}"\n')
    assert spec.cfg.tf == 1.0 and list(spec.base.controller.k1) == [7.5, 9.0]
    # The file's [run] lies under [base], as under the command line's options: its controller unless [base] names one
    quiet = parse_spec(f'name = "n"\n[base]\ntf = 1.0\nparams_file = "{best}"\n')
    assert (quiet.cfg.controller, quiet.cfg.integrator, quiet.cfg.tf) == ("lookahead", "rk4", 1.0)
    with pytest.raises(SpecError, match="base.controller: 'paper' contradicts \\[run\\] controller = 'lookahead'"):
        parse_spec(f'name = "n"\n[base]\ncontroller = "paper"\ntf = 1.0\nparams_file = "{best}"\n')


def test_a_finished_sweep_whose_params_file_changed_is_not_taken_for_done(tmp_path, monkeypatch, capsys):
    """The spec text is the same, the numbers it reads are not: the finished dataset must not be reused silently."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.toml").write_text("[controller]\nk2 = [30.0, 30.0]\n")
    (tmp_path / "s.toml").write_text(SPEC.replace("tf = 0.2\n", 'tf = 0.2\nparams_file = "p.toml"\n'))
    assert run_cli(["sweep", "s.toml", "--out", "ds", "--no-progress"]) == 0
    capsys.readouterr()
    assert run_cli(["sweep", "s.toml", "--out", "ds", "--no-progress"]) == 0  # the same numbers: left as it is
    assert json.loads(capsys.readouterr().out)["chunks_skipped"] == 2
    (tmp_path / "p.toml").write_text("[controller]\nk2 = [31.0, 30.0]\n")
    for extra in ([], ["--resume"]):
        assert run_cli(["sweep", "s.toml", "--out", "ds", "--no-progress", *extra]) == 2
        err = capsys.readouterr().err
        assert "other base parameters" in err and "params_file" in err, err


# ---- a full disk ---------------------------------------------------------------------------------


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EIO, errno.EDQUOT])
def test_a_full_disk_is_a_named_error_and_resume_continues(code, tmp_path, monkeypatch, capsys):
    import funnel_jax.sim.io as io

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FUNNEL_JAX_CRASH_DIR", str(tmp_path / "crash"))
    (tmp_path / "s.toml").write_text(SPEC)
    real = io.pq.write_table
    calls = []

    def failing(table, where, *a, **kw):  # the second chunk file meets a full disk
        calls.append(where)
        if len(calls) == 2:
            pathlib.Path(where).write_bytes(b"PAR1 half")  # a partial temp file, which must not stay
            raise OSError(code, os.strerror(code))
        return real(table, where, *a, **kw)

    monkeypatch.setattr(io.pq, "write_table", failing)
    assert run_cli(["sweep", "s.toml", "--out", "ds", "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "cannot write ds/chunk-000001.parquet" in err and os.strerror(code) in err, err
    assert "1 of 2 chunks are complete in ds" in err and "--resume" in err
    assert "internal error" not in err and not (tmp_path / "crash").exists()
    assert sorted(p.name for p in (tmp_path / "ds").iterdir()) == ["_manifest.json", "_spec.toml",
                                                                   "chunk-000000.parquet"]
    monkeypatch.setattr(io.pq, "write_table", real)
    assert run_cli(["sweep", "s.toml", "--out", "ds", "--resume", "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["chunks_run"], out["chunks_skipped"]) == (1, 1)


def test_a_full_disk_while_simulate_writes_names_the_file(tmp_path, monkeypatch, capsys):
    import funnel_jax.sim.io as io

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(io.pq, "write_table",
                        lambda *a, **k: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")))
    assert run_cli(["simulate", "--tf", "0.2", "--log-interval", "0.1", "--out", "r.parquet", "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "cannot write r.parquet: No space left on device" in err and "internal error" not in err
    assert list(tmp_path.iterdir()) == []


# ---- progress without a terminal ------------------------------------------------------------------


def test_plain_progress_prints_at_an_interval_and_every_tenth():
    from funnel_jax.cli.common import PlainProgress

    now = [0.0]
    lines = []
    p = PlainProgress(100, "x", "runs", interval=10.0, log=lines.append, clock=lambda: now[0])
    for done, t in [(1, 20.0), (2, 21.0), (5, 25.0), (12, 26.0), (13, 27.0), (14, 37.5), (100, 40.0), (100, 41.0)]:
        now[0] = t
        p.update(done)
    assert [ln.split(": ")[2].split(" (")[0] for ln in lines] == ["1%", "12%", "14%", "100%"]
    assert "(compiled)" in lines[0] and "left" in lines[1]


def test_simulate_and_sweep_print_progress_lines_when_stderr_is_not_a_terminal(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FUNNEL_JAX_PROGRESS_INTERVAL", "0")
    assert run_cli(["simulate", "--tf", "0.4", "--log-interval", "0.1", "--out", "r.parquet"]) == 0
    err = capsys.readouterr().err
    assert "compiling" in err and "simulate: 100% (0.4 of 0.4 sim-s)" in err, err
    (tmp_path / "s.toml").write_text(SPEC)
    assert run_cli(["sweep", "s.toml", "--out", "ds"]) == 0
    err = capsys.readouterr().err
    assert "compiling the chunk program" in err and "tiny: 100% (2 of 2 runs)" in err, err
    assert err.index("compiling") < err.index("tiny: ")


def test_dry_run_estimates_compilation_apart(tmp_path, monkeypatch, capsys):
    from funnel_jax.cli.sweep import COMPILE_S_EULER, compile_estimate

    assert run_cli(["sweep", str(REPO / "sweeps" / "quick.toml"), "--dry-run", "--out", str(tmp_path / "q")]) == 0
    out = capsys.readouterr().out
    assert "compiling ≈" in out and "computing ≈" in out
    number, unit = out.split("estimated time ≈ ")[1].split()[:2]
    total = float(number) * {"s": 1, "min": 60, "h": 3600}[unit]
    assert total >= 10.0  # the compilation dominates the quick sweep (10 s of 64 runs, and their check)
    v = tmp_path / "verification.json"
    v.write_text(json.dumps({"cases": {
        "e": {"integrator": "euler", "control": "continuous", "plain_cold_s": 9.0, "plain_s": 1.0},
        "r": {"integrator": "rk4", "control": "continuous", "plain_cold_s": 14.0, "plain_s": 2.0}}}))
    assert compile_estimate("rk4", "continuous", False, v)[0] == pytest.approx(COMPILE_S_EULER * 1.5)
    assert compile_estimate("rk4", "continuous", True, v)[0] == pytest.approx(COMPILE_S_EULER * 3.0)
    secs, how = compile_estimate("heun", "continuous", False, tmp_path / "none.json")
    assert secs > 0 and "rule of thumb" in how


# ---- plug-ins next to you -------------------------------------------------------------------------


def test_the_console_script_imports_plug_ins_from_the_current_folder(tmp_path):
    script = pathlib.Path(sys.executable).with_name("funnel-jax")
    if not script.exists():
        pytest.skip("no installed funnel-jax console script beside this Python")
    (tmp_path / "mylaws.py").write_text("from funnel_jax import registry\n\n"
                                        "def pd(**opts):\n    return registry.controllers.get('paper', **opts)\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([str(script), "simulate", "--controller", "mylaws:pd", "--tf", "0.2", "--log-interval", "0.1",
                        "--out", "r.parquet", "--no-progress"], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads(pq.read_schema(tmp_path / "r.parquet").metadata[b"run_config"])["controller"] == "mylaws:pd"
    r = subprocess.run([str(script), "simulate", "--controller", "nolaws:pd", "--out", "r2.parquet"], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "from the current folder" in r.stderr, r.stderr


# ---- smaller ---------------------------------------------------------------------------------------


def test_a_map_without_violations_or_divergence_says_so():
    from funnel_jax.analysis import fig_gain_maps

    k1, k2 = np.meshgrid([1.0, 2.0], [3.0, 4.0])
    df = pd.DataFrame({"k1": k1.ravel(), "k2": k2.ravel(), "violated": False, "first_violation_time": np.nan,
                       "diverged": False, "divergence_time": np.nan})
    fig = fig_gain_maps(df, "k1", "k2")
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert "no run violated the funnel" in texts and "no run diverged" in texts
    assert len(fig.axes) == 3  # the outcome map (a legend, no colour bar) and the two empty time maps
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()][0] == "safe (4)"


def test_wording_of_range_and_unknown_name_errors(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert run_cli(["simulate", "--set", "scenario.psi0=inf", "--out", "r.parquet"]) == 2
    err = capsys.readouterr().err
    assert "scenario.psi0 = inf: must be a finite number" in err and "range any" not in err
    assert run_cli(["simulate", "--set", "vessel.k1=3", "--out", "r.parquet"]) == 2
    assert "did you mean 'controller.k1'?" in capsys.readouterr().err


def test_a_logspace_overflow_is_a_named_error_without_a_numpy_warning():
    from funnel_jax.sweep.spec import SpecError, parse_spec

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(SpecError, match=r"axis\[0\].logspace = \[0, 400, 3\]: 10\^400 overflows a float64"):
            parse_spec(SPEC.replace("values = [4.0, 8.0]", "logspace = [0.0, 400.0, 3]"))


def test_resume_accepts_a_spec_that_differs_only_in_comments(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(SPEC)
    assert run_cli(["sweep", "s.toml", "--out", "ds", "--no-progress"]) == 0
    (tmp_path / "ds" / "chunk-000001.parquet").unlink()
    (tmp_path / "s.toml").write_text("# the same sweep, with a note\n" + SPEC.replace("tf = 0.2", "tf = 0.2   # s"))
    capsys.readouterr()
    assert run_cli(["sweep", "s.toml", "--out", "ds", "--resume", "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["chunks_skipped"] == 1
    assert (tmp_path / "ds" / "_spec.toml").read_text() == SPEC  # the dataset keeps its own text
    from funnel_jax.sweep import load_dataset

    assert len(load_dataset(tmp_path / "ds")) == 2
    (tmp_path / "s.toml").write_text(SPEC.replace("tf = 0.2", "tf = 0.4"))
    assert run_cli(["sweep", "s.toml", "--out", "ds", "--resume"]) == 2
    assert "holds another sweep" in capsys.readouterr().err


def test_conv_time_is_nan_for_a_run_that_never_converged():
    import funnel_jax as fj

    m = fj.simulate(fj.Params(metrics=fj.MetricParams(conv_eps=1e-9)), fj.RunConfig(tf=0.2, log_interval=0.1)).metrics
    assert not bool(m["converged"])
    assert np.isnan(float(m["conv_time"]))
