"""The precision study of "verified" (funnel_jax.study.precision): the sampler, the criterion, the report, bad input."""
import contextlib
import importlib
import json
import pathlib
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from funnel_jax.analysis.probability import wilson
from funnel_jax.cli.main import main
from funnel_jax.study import precision

RUN = importlib.import_module("funnel_jax.study.precision.run")  # the module (precision.run is its function)

REPO = pathlib.Path(__file__).resolve().parent.parent
# (violated, diverged, converged) → rows: every verdict class, very unequal sizes
CLASSES = {(False, False, True): 30, (False, False, False): 2, (True, False, True): 5, (True, False, False): 9,
           (True, True, False): 1, (False, True, False): 3}


def verdict_table(n_unverified: int = 7) -> pd.DataFrame:
    """Rows of every verdict class, all verified, plus unverified ones (which the sampler must never draw)."""
    rows = [dict(violated=v, diverged=d, converged=c, verified=True)
            for (v, d, c), k in CLASSES.items() for _ in range(k)]
    rows += [dict(violated=False, diverged=False, converged=True, verified=False)] * n_unverified
    df = pd.DataFrame(rows)
    df.insert(0, "_run_id", np.arange(len(df)))
    return df


def test_the_sampler_covers_every_stratum_and_is_reproducible_with_its_seed():
    df = verdict_table()
    a = precision.stratified_sample(df, 12, seed=3, salt="x")
    assert len(a) == 12 and a["verified"].all() and a["_run_id"].is_unique
    assert set(a["stratum"]) == set(precision.strata(*np.array(list(CLASSES)).T))  # all 6 classes
    assert (a["stratum"].value_counts().max()
            == a["stratum"].value_counts()[precision.strata([False], [False], [True])[0]])
    b = precision.stratified_sample(df, 12, seed=3, salt="x")
    pd.testing.assert_frame_equal(a, b)
    others = [tuple(precision.stratified_sample(df, 12, seed=s, salt="x")["_run_id"]) for s in range(4, 9)]
    assert any(o != tuple(a["_run_id"]) for o in others)  # the seed matters
    assert tuple(precision.stratified_sample(df, 12, seed=3, salt="y")["_run_id"]) != tuple(a["_run_id"])
    everything = precision.stratified_sample(df, 1000, seed=3)  # all verified rows if fewer than asked
    assert len(everything) == sum(CLASSES.values())


def test_allocation_is_proportional_after_one_per_stratum_and_never_exceeds_a_stratum():
    take = precision.allocate({"a": 100, "b": 10, "c": 1}, 12)
    assert take == {"a": 10, "b": 1, "c": 1}
    assert precision.allocate({"a": 100, "b": 1, "c": 1}, 2) == {"a": 1, "b": 1, "c": 0}  # largest first
    assert precision.allocate({"a": 3, "b": 3}, 6) == {"a": 3, "b": 3}
    with pytest.raises(precision.PrecisionError, match="≥ 1"):
        precision.allocate({"a": 3}, 0)


def _times(t: float) -> dict:
    return {"violated": np.array([True]), "diverged": np.array([False]), "converged": np.array([True]),
            "first_violation_time": np.array([t]), "divergence_time": np.array([np.nan]),
            "conv_time": np.array([200.0])}


def test_a_time_6_percent_off_the_truth_is_wrong_and_4_percent_off_is_right():
    truth = _times(100.0)
    wrong = precision.judge(_times(106.0), truth, dt=1e-3)
    assert not wrong["right"][0] and not wrong["first_violation_time_ok"][0]
    assert wrong["first_violation_time_rel_err"][0] == pytest.approx(0.06)
    right = precision.judge(_times(96.0), truth, dt=1e-3)
    assert right["right"][0] and right["first_violation_time_rel_err"][0] == pytest.approx(0.04)
    # near t = 0 the absolute part, 2 primary steps, decides: 1.5 steps passes, 2.5 do not
    assert precision.judge(_times(1.5e-3), _times(0.0), dt=1e-3)["right"][0]
    assert not precision.judge(_times(2.5e-3), _times(0.0), dt=1e-3)["right"][0]


def test_verdicts_must_be_equal_and_a_time_without_its_event_is_not_compared():
    truth = _times(100.0)
    flipped = {**_times(100.0), "diverged": np.array([True]), "divergence_time": np.array([150.0])}
    j = precision.judge(flipped, truth, dt=1e-3)
    assert not j["right"][0] and not j["diverged_ok"][0] and j["divergence_time_ok"][0]  # the verdict says it
    never = {**_times(100.0), "converged": np.array([False]), "conv_time": np.array([300.0])}  # older data: tf
    truth_never = {**truth, "converged": np.array([False]), "conv_time": np.array([np.nan])}  # current code: NaN
    assert precision.judge(never, truth_never, dt=1e-3)["right"][0]
    lost = {**_times(100.0), "first_violation_time": np.array([np.nan])}  # violated, but no time: wrong
    assert not precision.judge(lost, truth, dt=1e-3)["right"][0]


def test_the_interval_is_the_wilson_interval_of_analysis_probability():
    for k, n in ((12, 12), (11, 12), (5, 10), (0, 3)):
        got = precision.fraction(k, n)
        f, lo, hi = wilson(k, n)
        assert (got["fraction"], got["wilson_low"], got["wilson_high"]) == (float(f), float(lo), float(hi))
        assert got["floor_met"] == (k / n >= 0.95)
    assert precision.fraction(12, 12)["wilson_low"] == pytest.approx(12 / (12 + 1.959963984540054**2))


def test_the_command_defaults_mirror_the_module():
    from funnel_jax.cli import study

    assert study.PRECISION == {"sample": precision.DEFAULT_SAMPLE, "confirm": precision.DEFAULT_CONFIRM,
                               "seed": precision.DEFAULT_SEED, "refine": precision.REFINE,
                               "confirm_refine": precision.CONFIRM_REFINE}


# ---- a tiny synthetic dataset, written by the sweep's own code (its executor fakes the simulation) ----

SPEC = """name = "tiny"
chunk_size = 8
[base]
plant = "vessel"
controller = "lookahead"
integrator = "rk4"
dt = 0.001
tf = 1.0
[[axis]]
name = "k1"
linspace = [2.0, 9.0, 8]
[verify]
refine = 2
"""


class FakeExecutor:
    """Metrics without simulating: run i violates at 0.1 (i + 1) s; every other run converges; all verified."""

    def session(self):
        return contextlib.nullcontext()

    def run(self, spec, jobs, progress):
        for j, rows in jobs:
            i = rows["_run_id"].to_numpy()
            yield j, pd.DataFrame({
                "violated": i % 3 == 0, "diverged": np.zeros(len(i), bool), "converged": i % 2 == 0,
                "first_violation_time": np.where(i % 3 == 0, 0.1 * (i + 1), np.nan),
                "divergence_time": np.full(len(i), np.nan), "conv_time": np.where(i % 2 == 0, 0.05 * (i + 1), np.nan),
                "verify_status": np.array(["verified"] * len(i), object), "verified": np.ones(len(i), bool)}), \
                {"jax_version": "fake", "device": "fake"}


@pytest.fixture
def results(tmp_path):
    from funnel_jax.sweep import parse_spec, run_sweep

    root = tmp_path / "results"
    run_sweep(parse_spec(SPEC), root / "tiny", executor=FakeExecutor())
    (root / "plain").mkdir()  # a directory without a dataset is no candidate
    return root


def fake_batches(calls, off: dict[int, float]):
    """run_batch's stand-in: the truth is the committed row, with run i's first violation time × off[i]."""
    def run_batch(b, log=print):
        calls.append((b.level, b.n))
        out = {}
        for job, ids in b.parts:
            rows = job.sample.set_index("_run_id")
            out[job.name] = {i: {k: (rows.loc[i, k].item() * (off.get(i, 1.0) if k == "first_violation_time" else 1))
                                 for k in precision.VERDICTS + precision.EVENT_TIMES} for i in ids}
        return out
    return run_batch


def test_the_study_reports_a_wrong_row_and_resumes_without_rerunning(results, monkeypatch):
    calls = []
    monkeypatch.setattr(RUN, "run_batch", fake_batches(calls, {0: 1.06, 3: 1.04}))
    precision.run(results, sample=8, confirm=2, seed=0, log=lambda s: None, machine="test machine")
    doc = json.loads((results / "verified_precision.json").read_text())
    assert [c[0] for c in calls] == ["truth", "confirm"] and calls[0][1] == 8
    d = doc["datasets"]["tiny"]
    assert d["sampled"] == 8 and d["right"] == 7 and d["floor_met"] is False
    wrong = [e for e in d["per_row"] if not e["right"]]
    assert [(e["run_id"], e["wrong"]) for e in wrong] == [(0, ["first_violation_time"])]
    assert 0 in d["confirm_run_ids"] and len(d["confirm_run_ids"]) == 2  # the wrong row is confirmed first
    assert [e["run_id"] for e in d["per_row"] if e["confirm"]] == d["confirm_run_ids"]
    md = (results / "verified_precision.md").read_text()
    assert "| tiny | rk4 1 ms | rk4 0.1 ms | 8 | 8 | 8 | 7 | 87.5% |" in md and "**not met**" in md
    assert "| tiny | 0 | " in md and "test machine" in md
    calls.clear()
    precision.run(results, sample=8, confirm=2, seed=0, resume=True, log=lambda s: None)
    assert calls == []  # every truth was in the JSON
    assert json.loads((results / "verified_precision.json").read_text())["datasets"]["tiny"]["right"] == 7


def test_the_truth_is_finer_than_the_datasets_own_check():
    from funnel_jax.sim.verify import Verification

    assert precision.truth_refines(None) == (10, 20)
    assert precision.truth_refines(Verification(refine=2)) == (10, 20)
    assert precision.truth_refines(Verification(refine=2, levels=3)) == (10, 20)  # finest check dt / 4
    assert precision.truth_refines(Verification(refine=5)) == (10, 20)  # twice the check already
    assert precision.truth_refines(Verification(refine=10)) == (20, 40)  # a truth at dt / 10 would be the check
    assert precision.truth_refines(Verification(refine=4, levels=3)) == (32, 64)  # finest check dt / 16


def test_a_dataset_checked_at_a_tenth_of_its_step_is_judged_at_a_twentieth(tmp_path, monkeypatch):
    from funnel_jax.sweep import parse_spec, run_sweep

    root = tmp_path / "results"
    run_sweep(parse_spec(SPEC.replace("refine = 2", "refine = 10")), root / "tiny", executor=FakeExecutor())
    steps = []

    def run_batch(b, log=print):
        steps.append((b.level, b.cfg.dt))
        return fake_batches([], {})(b, log)

    monkeypatch.setattr(RUN, "run_batch", run_batch)
    precision.run(root, sample=3, confirm=1, log=lambda s: None)
    assert steps == [("truth", pytest.approx(1e-3 / 20)), ("confirm", pytest.approx(1e-3 / 40))]
    d = json.loads((root / "verified_precision.json").read_text())["datasets"]["tiny"]
    assert (d["truth"], d["confirm"], d["refine"], d["confirm_refine"]) == ("rk4 0.05 ms", "rk4 0.025 ms", 20, 40)
    assert "| tiny | rk4 1 ms | rk4 0.05 ms | 8 | 8 | 3 | 3 | 100.0% |" in (root / "verified_precision.md").read_text()


def test_a_resume_of_some_datasets_keeps_the_others_and_the_earlier_call(results, monkeypatch):
    from funnel_jax.sweep import parse_spec, run_sweep

    run_sweep(parse_spec(SPEC.replace('"tiny"', '"tiny2"')), results / "group" / "tiny2", executor=FakeExecutor())
    calls = []
    monkeypatch.setattr(RUN, "run_batch", fake_batches(calls, {}))
    precision.run(results, sample=3, confirm=0, log=lambda s: None, command="first")
    assert calls == [("truth", 6)]  # one batch: the same truth settings
    precision.run(results, ["tiny"], sample=3, confirm=1, resume=True, log=lambda s: None, command="second")
    assert calls[1:] == [("confirm", 1)]
    doc = json.loads((results / "verified_precision.json").read_text())
    assert sorted(doc["datasets"]) == ["group/tiny2", "tiny"] and doc["datasets"]["group/tiny2"]["right"] == 3
    assert [c["command"] for c in doc["calls"]] == ["first", "second"]
    assert "`first`" in (results / "verified_precision.md").read_text()


def test_an_entry_of_a_dataset_made_again_since_is_marked_stale_until_re_run(results, monkeypatch):
    import shutil

    from funnel_jax.sweep import parse_spec, run_sweep

    run_sweep(parse_spec(SPEC.replace('"tiny"', '"tiny2"')), results / "tiny2", executor=FakeExecutor())
    monkeypatch.setattr(RUN, "run_batch", fake_batches([], {}))
    precision.run(results, sample=3, confirm=0, log=lambda s: None)
    shutil.rmtree(results / "tiny")  # the dataset made again from another spec
    run_sweep(parse_spec(SPEC.replace("tf = 1.0", "tf = 2.0")), results / "tiny", executor=FakeExecutor())
    precision.run(results, ["tiny2"], sample=3, confirm=0, resume=True, log=lambda s: None)
    doc = json.loads((results / "verified_precision.json").read_text())
    assert "made again" in doc["datasets"]["tiny"]["stale"] and "stale" not in doc["datasets"]["tiny2"]
    md = (results / "verified_precision.md").read_text()
    assert "| tiny (**stale**) |" in md and "## Stale entries" in md and "--datasets tiny --resume" in md
    precision.run(results, ["tiny"], sample=3, confirm=0, resume=True, log=lambda s: None)  # re-run: no longer stale
    doc = json.loads((results / "verified_precision.json").read_text())
    assert not any("stale" in v for v in doc["datasets"].values())
    assert "Stale" not in (results / "verified_precision.md").read_text()


def test_a_batch_that_does_not_fit_the_budget_is_named_not_run(results, monkeypatch):
    calls = []
    monkeypatch.setattr(RUN, "run_batch", fake_batches(calls, {}))
    monkeypatch.setattr(RUN, "COMPILE_S", 1e6)
    precision.run(results, sample=4, confirm=0, budget_s=60, log=lambda s: None)
    assert calls == []
    md = (results / "verified_precision.md").read_text()
    assert "**tiny**: not run" in md and "--resume" in md


def cli(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("argv,needle", [
    (["--sample", "0"], "--sample 0: rows per dataset must be an integer in [1, 10000]"),
    (["--confirm", "5", "--sample", "4"],
     "--confirm 5: rows per dataset re-run at dt/20 must be an integer in [0, --sample = 4]"),
    (["--budget", "-1"], "--budget -1: minutes must be a finite number ≥ 0"),
    (["--datasets", "nope"], "--datasets 'nope': no verified dataset of that name below"),
])
def test_bad_input_is_named_before_any_compute(results, monkeypatch, capsys, argv, needle):
    def boom(*a, **k):
        raise AssertionError("computed")
    monkeypatch.setattr(RUN, "run_batch", boom)
    monkeypatch.setattr(RUN, "prepare", boom)
    code, err = cli(["study", "precision", "--results", str(results), *argv], capsys)
    assert code == 2 and needle in err, err
    if argv[0] == "--datasets":
        assert "choose from tiny" in err
    assert not (results / "verified_precision.json").exists()


def test_no_verified_dataset_is_a_named_error(tmp_path, capsys):
    code, err = cli(["study", "precision", "--results", str(tmp_path)], capsys)
    assert code == 2 and "has verification columns" in err


def test_help_imports_neither_jax_nor_the_heavy_modules():
    probe = ("import sys\nfrom funnel_jax.cli.main import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit as e:\n"
             "    assert e.code == 0, e.code\nmods = ('pandas', 'pyarrow', 'funnel_jax.sim.driver', "
             "'funnel_jax.study.precision')\nprint('imported:', ' '.join(m for m in mods if m in sys.modules))\n")
    for argv in (["study", "--help"], ["study", "precision", "--help"]):
        r = subprocess.run([sys.executable, "-c", probe, *argv], capture_output=True, text=True, cwd=REPO, timeout=120)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip().splitlines()[-1] == "imported:", r.stdout
        assert "precision" in r.stdout


@pytest.mark.slow
def test_a_tiny_real_sweep_re_run_by_the_driver(tmp_path):
    """The real path: a 4-run RK4 sweep of 0.2 s with verification, then its truth and confirm batches."""
    from funnel_jax.sweep import parse_spec, run_sweep

    root = tmp_path / "results"
    run_sweep(parse_spec(SPEC.replace("tf = 1.0", "tf = 0.2").replace("[2.0, 9.0, 8]", "[2.0, 9.0, 4]")), root / "tiny")
    precision.run(root, sample=4, confirm=1, log=lambda s: None)
    d = json.loads((root / "verified_precision.json").read_text())["datasets"]["tiny"]
    assert d["complete"] and all(e["truth"] is not None for e in d["per_row"])
    assert sum(e["confirm"] is not None for e in d["per_row"]) == 1


def test_the_truth_config_changes_only_the_integration_and_the_sampled_loops_thrusters():
    import funnel_jax as fj

    sampled = fj.RunConfig(control="sampled", actuator="lag", dt=1e-3, tf=1.0, log_interval=1.0)
    cont = fj.RunConfig(dt=1e-3, tf=1.0, log_interval=1.0)
    assert precision.truth_config(sampled, 10) == sampled.replace(integrator="rk4", dt=1e-4)
    assert precision.truth_config(sampled, 10, "stagewise") == sampled.replace(integrator="rk4", dt=1e-4,
                                                                              actuator_output="stagewise")
    assert precision.truth_config(cont, 10, "stagewise") == cont.replace(integrator="rk4", dt=1e-4)
    with pytest.raises(ValueError, match="held, stagewise"):
        precision.truth_config(sampled, 10, "exact")
    assert precision.truth_config(sampled, 10, "stagewise", "located") == sampled.replace(
        integrator="rk4", dt=1e-4, actuator_output="stagewise", current_switch="located")
    assert precision.truth_config(cont, 10, "held", "located") == cont.replace(integrator="rk4", dt=1e-4)
    with pytest.raises(ValueError, match="stage, located"):
        precision.truth_config(sampled, 10, "held", "exact")
    assert precision.report_stem("stagewise", "located") == "verified_precision_stagewise_located"
    assert precision.report_stem() == "verified_precision"


def test_a_stagewise_truth_writes_its_own_report_and_reuses_only_the_continuous_truths(results, monkeypatch):
    from funnel_jax.sweep import parse_spec, run_sweep

    sampled = SPEC.replace('"tiny"', '"tiny_s"').replace('dt = 0.001',
                                                         'dt = 0.001\ncontrol = "sampled"\nactuator = "lag"')
    run_sweep(parse_spec(sampled), results / "tiny_s", executor=FakeExecutor())
    calls = []
    monkeypatch.setattr(RUN, "run_batch", fake_batches(calls, {}))
    precision.run(results, sample=3, confirm=0, log=lambda s: None)
    held = (results / "verified_precision.json").read_text()
    assert sorted(calls) == [("truth", 3), ("truth", 3)]
    # the held report as the stagewise one's starting point: only the sampled dataset's truth is run again
    (results / "verified_precision_stagewise.json").write_text(held)
    calls.clear()
    precision.run(results, sample=3, confirm=0, resume=True, truth_output="stagewise", log=lambda s: None)
    assert calls == [("truth", 3)]
    assert (results / "verified_precision.json").read_text() == held  # the held report stands
    doc = json.loads((results / "verified_precision_stagewise.json").read_text())
    assert doc["settings"]["truth_actuator_output"] == "stagewise"
    assert doc["datasets"]["tiny_s"]["truth"] == "rk4 0.1 ms, stagewise thrusters"
    assert doc["datasets"]["tiny"]["truth"] == "rk4 0.1 ms"
    md = (results / "verified_precision_stagewise.md").read_text()
    assert "| tiny_s | rk4 1 ms | rk4 0.1 ms, stagewise thrusters |" in md and "**stagewise**" in md


def test_a_located_truth_writes_its_own_report_and_names_its_truth(results, monkeypatch):
    from funnel_jax.sweep import parse_spec, run_sweep

    sampled = SPEC.replace('"tiny"', '"tiny_s"').replace('dt = 0.001',
                                                         'dt = 0.001\ncontrol = "sampled"\nactuator = "lag"')
    run_sweep(parse_spec(sampled), results / "tiny_s", executor=FakeExecutor())
    calls = []
    monkeypatch.setattr(RUN, "run_batch", fake_batches(calls, {}))
    precision.run(results, ["tiny_s"], sample=3, confirm=0, truth_output="stagewise", truth_switch="located",
                  log=lambda s: None)
    assert not (results / "verified_precision_stagewise.json").exists()
    doc = json.loads((results / "verified_precision_stagewise_located.json").read_text())
    assert doc["settings"]["truth_current_switch"] == "located"
    assert doc["datasets"]["tiny_s"]["truth"] == "rk4 0.1 ms, stagewise thrusters, located zone crossings"
    md = (results / "verified_precision_stagewise_located.md").read_text()
    assert "**located**" in md and "verified_precision_stagewise_located.json" in md


def test_the_cli_passes_the_truths_zone_crossings_and_names_them_in_the_command(results, monkeypatch, capsys):
    seen = {}
    monkeypatch.setattr(precision, "run", lambda *a, **k: seen.update(k))
    code, err = cli(["study", "precision", "--results", str(results), "--truth-actuator-output", "stagewise",
                     "--truth-current-switch", "located"], capsys)
    assert code == 0, err
    assert (seen["truth_output"], seen["truth_switch"]) == ("stagewise", "located")
    assert seen["command"].endswith("--truth-actuator-output stagewise --truth-current-switch located")
    code, err = cli(["study", "precision", "--results", str(results), "--truth-current-switch", "halfway"], capsys)
    assert code == 2 and "halfway" in err
