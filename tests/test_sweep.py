"""Sweep specs, plans, chunked execution, resume, shards and bad input."""
import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from helpers import SMALL_SWEEP as SMALL  # 9 runs in 3 chunks, the last padded
from helpers import interrupt_sweep

import funnel_jax as fj
from funnel_jax.sweep import SpecError, batch_params, load_dataset, parse_spec, plan_table, run_sweep

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cli(*args, cwd, **kw):
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "funnel_jax.cli.main", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600, **kw)


def test_plan_is_the_product_of_axes_with_zipped_names():
    spec = parse_spec(SMALL)
    plan = plan_table(spec)
    assert spec.n_runs == 9 and list(plan.columns) == ["_run_id", "k1", "x0", "psi0"]
    assert plan.k1.tolist() == [4.0] * 3 + [8.0] * 3 + [12.0] * 3  # last axis fastest
    assert plan.x0.tolist()[:3] == [-1.2, 2.0, -40.0] and plan.psi0.tolist()[:3] == [0.5, 0.0, 1.0]
    p = batch_params(spec, plan)
    assert p.controller.k1.shape == (9, 2) and np.all(p.controller.k1[:, 0] == p.controller.k1[:, 1])
    assert np.all(np.asarray(p.controller.k2) == 30.0) and p.scenario.x0.shape == (9,)


def test_samplers_are_seeded_and_within_bounds():
    text = """
[base]
tf = 1.0
[[axis]]
names = ["x0", "y0"]
{kind} = {{ low = [-5.0, 0.0], high = [5.0, 2.0], n = 16, seed = 3 }}
[[axis]]
name = "k1[1]"
logspace = [0.0, 1.0, 3]
"""
    for kind in ("random", "lhs", "sobol"):
        a = plan_table(parse_spec(text.format(kind=kind)))
        b = plan_table(parse_spec(text.format(kind=kind)))
        pd.testing.assert_frame_equal(a, b)
        assert len(a) == 48 and a.x0.between(-5, 5).all() and a.y0.between(0, 2).all()
        assert sorted(set(a["k1[1]"].round(12))) == [1.0, round(10**0.5, 12), 10.0]
    lhs = plan_table(parse_spec(text.format(kind="lhs")))
    strata = np.floor((lhs.x0.to_numpy()[::3] + 5) / 10 * 16)  # one sample per stratum per dimension
    assert sorted(strata) == list(range(16))
    p = batch_params(parse_spec(text.format(kind="lhs")), lhs)
    assert np.all(np.asarray(p.controller.k1)[:, 0] == 8.0)  # k1[1] leaves axis 1 at its default


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "small"
    res = run_sweep(parse_spec(SMALL), out)
    return out, res


def test_sweep_rows_match_direct_batched_simulation_and_padding_does_not_leak(reference_run):
    out, res = reference_run
    assert res.n_chunks == 3 and res.chunks_run == [0, 1, 2]  # 9 runs in chunks of 4: the last padded
    df = load_dataset(out)
    assert len(df) == 9 and df._run_id.tolist() == list(range(9)) and df._pset_hash.nunique() == 9
    spec = parse_spec(SMALL)
    direct = fj.simulate_batch(batch_params(spec, plan_table(spec)), spec.cfg).metrics
    for name in ("iae_1", "max_ratio", "err_norm_at_0.2", "effort"):
        np.testing.assert_allclose(df[name].to_numpy(), np.asarray(direct[name]), rtol=1e-9)
    assert df._initially_inside.tolist() == [True, True, False] * 3  # x0 = -40 starts outside ϱ0 = 25
    meta = __import__("pyarrow.parquet", fromlist=["x"]).read_schema(out / "chunk-000000.parquet").metadata
    for key in (b"sweep_spec", b"funnel_jax_version", b"git_commit", b"jax_version", b"device", b"dtype",
                b"created_utc"):
        assert key in meta
    assert json.loads((out / "_manifest.json").read_text())["n_runs"] == 9


def test_rerun_gives_identical_rows(reference_run, tmp_path):
    out, _ = reference_run
    run_sweep(parse_spec(SMALL), tmp_path / "again")
    a, b = load_dataset(out), load_dataset(tmp_path / "again")
    pd.testing.assert_frame_equal(a, b)


def test_resume_skips_finished_chunks_and_refuses_other_specs(reference_run, tmp_path):
    out, _ = reference_run
    spec = parse_spec(SMALL)
    part = tmp_path / "part"
    run_sweep(spec, part, shard=(1, 3))  # as if interrupted after chunk 1
    with pytest.raises(SpecError, match="pass --resume"):
        run_sweep(spec, part)
    res = run_sweep(spec, part, resume=True)
    assert res.chunks_run == [0, 2] and res.chunks_skipped == [1]
    pd.testing.assert_frame_equal(load_dataset(part), load_dataset(out))
    other = parse_spec(SMALL.replace("k2 = 30.0", "k2 = 31.0"))
    with pytest.raises(SpecError, match="holds another sweep"):
        run_sweep(other, part, resume=True)


def test_shards_merge_to_the_unsharded_result(reference_run, tmp_path):
    out, _ = reference_run
    merged = tmp_path / "merged"
    for i in range(2):
        run_sweep(parse_spec(SMALL), merged, shard=(i, 2))
    pd.testing.assert_frame_equal(load_dataset(merged), load_dataset(out))


@pytest.mark.slow
def test_ctrl_c_keeps_finished_chunks_and_resume_completes(tmp_path):
    spec_path = tmp_path / "slow.toml"
    text = SMALL.replace("chunk_size = 4", "chunk_size = 1").replace("tf = 0.4", "tf = 100.0")
    spec_path.write_text(text)
    env = dict(os.environ, PYTHONPATH=REPO)
    cmd = [sys.executable, "-m", "funnel_jax.cli.main", "sweep", str(spec_path), "--out", str(tmp_path / "ds")]
    rc, err, written = interrupt_sweep(cmd, tmp_path / "ds", cwd=tmp_path, env=env)
    assert rc == 130 and "--resume" in err, err
    assert 2 <= len(written) < 9 and not list((tmp_path / "ds").glob(".*tmp"))
    r = cli("sweep", str(spec_path), "--out", str(tmp_path / "ds"), "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["chunks_skipped"] == len(written)
    df, spec = load_dataset(tmp_path / "ds"), parse_spec(text)
    assert df._run_id.tolist() == list(range(9))
    direct = fj.simulate_batch(batch_params(spec, plan_table(spec)), spec.cfg).metrics
    np.testing.assert_allclose(df.iae_1.to_numpy(), np.asarray(direct["iae_1"]), rtol=1e-9)


@pytest.mark.parametrize(
    "edit, message",
    [
        (("[base]", "[base]\nplnt = 'vessel'"), "unknown key 'plnt'; did you mean 'plant'?"),
        (("chunk_size = 4", "chunk_size = 4\ncolour = 1"), "unknown key 'colour'"),
        (('name = "k1"', 'name = "kk1"'), "unknown parameter 'kk1'; did you mean 'k1'?"),
        (("values = [4.0, 8.0, 12.0]", "values = [4.0, -8.0]"),
         "controller.k1 = -8 is outside the allowed range (0, inf)"),
        (("values = [4.0, 8.0, 12.0]", "values = ['a']"), "expected a number"),
        (("values = [4.0, 8.0, 12.0]", "values = []"), "expected a non-empty list"),
        (("k2 = 30.0", "rho_inf = 30.0"), "rho_inf must be < metrics.rho_0"),
        (("tf = 0.4", "tf = 0.4\ndt = 0.0"), "dt = 0.0: must be > 0"),
        (("chunk_size = 4", "chunk_size = 0"), "chunk_size"),
    ],
)
def test_bad_spec_exits_2_naming_the_key_and_writes_nothing(tmp_path, edit, message):
    spec = tmp_path / "bad.toml"
    spec.write_text(SMALL.replace(*edit, 1))
    r = cli("sweep", str(spec), "--out", str(tmp_path / "ds"), cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert not (tmp_path / "ds").exists()


def test_output_directory_with_other_content_is_refused(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SMALL)
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "notes.txt").write_text("mine")
    r = cli("sweep", str(spec), "--out", str(tmp_path / "ds"), cwd=tmp_path)
    assert r.returncode == 2 and "holds no funnel-jax sweep" in r.stderr
    assert sorted(p.name for p in (tmp_path / "ds").iterdir()) == ["notes.txt"]


def test_dry_run_prints_plan_and_writes_nothing(tmp_path):
    r = cli("sweep", os.path.join(REPO, "sweeps", "quick.toml"), "--dry-run", "--out", str(tmp_path / "q"),
            cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "64 runs" in r.stdout and "chunks: 1 of 64" in r.stdout and "estimated time" in r.stdout
    assert "verification: every run again at dt / 2" in r.stdout  # the quick map is checked
    assert not (tmp_path / "q").exists()


def test_dry_run_of_an_escalating_check_names_its_rungs_and_its_most_cost(tmp_path):
    # rungs = 4 at refine = 2, the same scheme at every rung: primary 1 + probe 1 + dt/2 2 (the least, 4×), then
    # dt/4 (4) and dt/8 (8) for every run at most: 16×
    r = cli("sweep", os.path.join(REPO, "sweeps", "paper_gains.toml"), "--dry-run", "--out", str(tmp_path / "p"),
            cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "then dt / 4 only for the runs not settled (the escalating check, 3 rungs: at most ≈ 8×)" in r.stdout
    spec = tmp_path / "s.toml"
    spec.write_text(SMALL + "\n[verify]\nladder = true\nrungs = 4\n")
    r = cli("sweep", str(spec), "--dry-run", "--out", str(tmp_path / "s"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "≈ 4× a plain sweep, then dt / 4 … dt / 8 only for the runs not settled" in r.stdout
    assert "(the escalating check, 4 rungs: at most ≈ 16×)" in r.stdout


def test_every_example_spec_parses():
    for path in sorted(os.listdir(os.path.join(REPO, "sweeps"))):
        if path.endswith(".toml"):
            text = open(os.path.join(REPO, "sweeps", path)).read()
            if "[[axis]]" in text and "tune" not in path:
                spec = parse_spec(text, default_name=path[:-5])
                assert spec.n_runs >= 1


def test_early_stop_when_all_diverged_gives_the_full_horizon_metrics():
    from funnel_jax.sim.driver import run

    k2 = np.array([[1e6, 1e6], [3e5, 3e5]])  # Euler-unstable: both diverge within a fraction of a second
    params = fj.Params(controller=fj.ControllerParams(k2=k2))
    cfg = fj.RunConfig(tf=4.0, log_interval=0.2)
    full = run(params, cfg, segments=20).metrics
    early = run(params, cfg, segments=20, stop_when_all_diverged=True)
    assert np.all(np.asarray(early.metrics["diverged"]))
    assert float(np.asarray(early.log.t)[0, -1]) < 4.0  # it did stop early
    for name, value in full.items():
        np.testing.assert_array_equal(np.asarray(early.metrics[name]), np.asarray(value), err_msg=name)


def test_rerunning_a_complete_sweep_does_nothing(reference_run):
    out, _ = reference_run
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("chunk-*.parquet")}
    res = run_sweep(parse_spec(SMALL), out)
    assert res.chunks_run == [] and len(res.chunks_skipped) == 3
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("chunk-*.parquet")} == before


def test_dry_run_step_cost_comes_from_the_measured_verification_bench(tmp_path):
    import json

    from funnel_jax.cli.sweep import _step_cost

    path = tmp_path / "verification.json"
    cases = {"a": {"integrator": "euler", "control": "continuous", "run_steps_per_s": 4.0e6},
             "b": {"integrator": "euler", "control": "continuous", "run_steps_per_s": 3.0e6},  # the fastest counts
             "c": {"integrator": "rk4", "control": "continuous", "run_steps_per_s": 5.0e5},
             "d": {"integrator": "euler", "control": "sampled", "run_steps_per_s": 2.0e6}}
    path.write_text(json.dumps({"cases": cases}))
    assert _step_cost("rk4", "continuous", path) == 8.0 and _step_cost("euler", "sampled", path) == 2.0
    assert _step_cost("heun", "continuous", path) is None and _step_cost("rk4", "continuous", tmp_path / "none") is None


def test_every_row_names_its_controller_period():
    """control_period: NaN for the continuous loop, T_c for the sampled one (0 → every plant step, dt)."""
    from funnel_jax.sweep.chunk import control_period

    cfg = fj.RunConfig(dt=0.002)
    assert np.isnan(control_period(fj.Params(), cfg, 3)).all()
    sampled = fj.RunConfig(dt=0.002, control="sampled")
    np.testing.assert_array_equal(control_period(fj.Params(), sampled, 2), [0.002, 0.002])
    p = fj.Params(sensor=fj.Params().sensor._replace(control_period=np.array([0.0, 0.01, 0.02])))
    np.testing.assert_array_equal(control_period(p, sampled, 3), [0.002, 0.01, 0.02])


def test_a_sweep_over_control_period_keeps_its_axis_as_the_rows_controller_period(tmp_path):
    # sweeps/control_rate.toml sweeps T_c under the name control_period: the metric column must not clash with it
    text = ('name = "rate"\nchunk_size = 2\n[base]\ncontrol = "sampled"\ntf = 0.05\n'
            '[[axis]]\nname = "control_period"\nvalues = [0.002, 0.01]\n')
    run_sweep(parse_spec(text), tmp_path / "rate", progress=False)  # the clash raised "Duplicate column names"
    df = load_dataset(tmp_path / "rate")
    assert list(df.columns).count("control_period") == 1 and df.control_period.tolist() == [0.002, 0.01]
    spec = parse_spec(text.replace('name = "control_period"', 'name = "k1"').replace("[0.002, 0.01]", "[6.0, 8.0]"))
    run_sweep(spec, tmp_path / "k1", progress=False)
    np.testing.assert_array_equal(load_dataset(tmp_path / "k1").control_period, [0.001, 0.001])  # dt: T_c = 0
