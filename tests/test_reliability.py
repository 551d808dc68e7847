"""Recovery after damage or a crash: resume recomputes bad chunks, writers cannot collide,
internal errors leave a traceback file, tune saves and resumes its state, defaults never replace full results."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from helpers import SMALL_SWEEP as SMALL  # 9 runs in 3 chunks, the last padded

from funnel_jax.cli.main import main, parser
from funnel_jax.sweep import load_dataset, parse_spec, run_sweep
from funnel_jax.sweep.integrity import DatasetError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "small"
    run_sweep(parse_spec(SMALL), out)
    return out


def test_manifest_records_every_chunk_and_resume_recomputes_damaged_ones_saying_so(reference, tmp_path, capsys):
    man = json.loads((reference / "_manifest.json").read_text())
    assert sorted(man["chunks"]) == ["0", "1", "2"]
    for j, rec in man["chunks"].items():
        assert rec["size"] == (reference / f"chunk-00000{j}.parquet").stat().st_size and len(rec["sha256"]) == 64
    ds = tmp_path / "ds"
    shutil.copytree(reference, ds)
    os.truncate(ds / "chunk-000001.parquet", 1000)
    shutil.copy(ds / "chunk-000000.parquet", ds / "chunk-000002.parquet")  # a foreign chunk under the right name
    with pytest.raises(DatasetError, match="chunk-000001.parquet: damaged"):
        load_dataset(ds)
    spec_path = tmp_path / "s.toml"
    spec_path.write_text(SMALL)
    assert main(["sweep", str(spec_path), "--out", str(ds), "--resume", "--no-progress"]) == 0
    out = capsys.readouterr()
    assert ("chunk 1 (chunk-000001.parquet) is damaged" in out.err
            and "chunk 2 (chunk-000002.parquet) is damaged" in out.err)
    assert json.loads(out.out)["chunks_run"] == 2 and json.loads(out.out)["chunks_skipped"] == 1
    pd.testing.assert_frame_equal(load_dataset(ds), load_dataset(reference), check_exact=True)
    assert not (ds / "_claims").exists()


def test_a_dataset_without_checksums_is_checked_by_content_and_adopted_on_resume(reference, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(reference, ds)
    doc = json.loads((ds / "_manifest.json").read_text())
    doc.pop("chunks")
    (ds / "_manifest.json").write_text(json.dumps(doc))
    pd.testing.assert_frame_equal(load_dataset(ds), load_dataset(reference))  # old datasets still load
    before = (ds / "_manifest.json").read_bytes()
    assert run_sweep(parse_spec(SMALL), ds, resume=True).chunks_run == []
    assert (ds / "_manifest.json").read_bytes() == before  # nothing to do: left exactly as it is
    (ds / "chunk-000002.parquet").unlink()
    res = run_sweep(parse_spec(SMALL), ds, resume=True)
    assert res.chunks_run == [2] and res.chunks_skipped == [0, 1]
    assert sorted(json.loads((ds / "_manifest.json").read_text())["chunks"]) == ["0", "1", "2"]


def test_a_killed_writers_claim_is_stale_and_ignored(reference, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(reference, ds)
    (ds / "chunk-000001.parquet").unlink()
    (ds / "_claims").mkdir()
    (ds / "_claims" / "elsewhere-99.json").write_text('{"chunks": [0, 1, 2]}')  # nobody holds its lock
    res = run_sweep(parse_spec(SMALL), ds, resume=True)
    assert res.chunks_run == [1] and not (ds / "_claims").exists()
    pd.testing.assert_frame_equal(load_dataset(ds), load_dataset(reference), check_exact=True)


@pytest.mark.slow
def test_a_second_writer_is_refused_and_a_sigkilled_sweep_resumes(reference, tmp_path):
    spec_path = tmp_path / "slow.toml"
    text = SMALL.replace("chunk_size = 4", "chunk_size = 1").replace("tf = 0.4", "tf = 50.0")
    spec_path.write_text(text)
    ds = tmp_path / "ds"
    env = dict(os.environ, PYTHONPATH=REPO)
    cmd = [sys.executable, "-m", "funnel_jax.cli.main", "sweep", str(spec_path), "--out", str(ds), "--no-progress"]
    first = subprocess.Popen(cmd, cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and not list(ds.glob("chunk-*.parquet")):
            time.sleep(0.01)
        first.send_signal(signal.SIGSTOP)  # alive, holding its claim, computing nothing: no race with the second
        second = subprocess.run(cmd + ["--resume"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert second.returncode == 2 and "being computed by another funnel-jax process" in second.stderr, second.stderr
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=60)
    finally:
        first.kill()
        first.communicate()
    written = list(ds.glob("chunk-*.parquet"))
    assert 1 <= len(written) < 9
    r = subprocess.run(cmd + ["--resume"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["chunks_skipped"] == len(written) and not (ds / "_claims").exists()
    df = load_dataset(ds)
    assert df._run_id.tolist() == list(range(9)) and df._pset_hash.is_unique


def test_an_internal_error_prints_one_line_and_saves_the_traceback(tmp_path, monkeypatch, capsys):
    import funnel_jax.cli.simulate as simulate

    def boom(args):
        raise RuntimeError("something deep broke")

    monkeypatch.setenv("FUNNEL_JAX_CRASH_DIR", str(tmp_path))
    monkeypatch.setattr(simulate, "run", boom)
    assert main(["simulate"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "internal error (RuntimeError: something deep broke)" in err
    (saved,) = tmp_path.glob("funnel-jax-crash-*.txt")
    assert str(saved) in err and "Traceback" in saved.read_text() and "boom" in saved.read_text()


def test_a_chunk_is_never_padded_beyond_the_sweep(tmp_path, capsys):
    spec_path = tmp_path / "one.toml"
    spec_path.write_text('name = "one"\nchunk_size = 1048576\n[base]\ntf = 0.2\n'
                         '[[axis]]\nname = "k1"\nvalues = [6.0]\n')
    assert main(["sweep", str(spec_path), "--dry-run", "--out", str(tmp_path / "one")]) == 0
    mem = float(capsys.readouterr().out.split("estimated memory ≈ ")[1].split()[0])
    assert mem < 1000  # MB: one run, not a million
    from funnel_jax.sweep.execute import run_chunk
    from funnel_jax.sweep.plan import plan_table

    spec = parse_spec(spec_path.read_text())
    import funnel_jax.sweep.chunk as chunk

    seen = []
    real = chunk.run_rollout
    chunk.run_rollout = lambda p, cfg, **kw: seen.append(np.shape(p.controller.k1)) or real(p, cfg, **kw)
    try:
        assert len(run_chunk(spec, plan_table(spec))) == 1
    finally:
        chunk.run_rollout = real
    assert seen == [(1, 2)]


def test_help_shows_default_outputs_and_its_examples_name_files_that_exist():
    helps = {name: sp.format_help() for name, sp in parser()._subparsers._group_actions[0].choices.items()}
    assert "results/simulate/trajectory.parquet" in helps["simulate"]
    assert "results/<name>/" in helps["sweep"] and "results/<name>/" in helps["tune"]
    assert "results/paper" in helps["reproduce"] and "results/bench-quick" in helps["bench"]
    import re

    readme = open(os.path.join(REPO, "README.md")).read()
    for text in [helps["simulate"], readme]:
        for path in re.findall(r"--params (\S+\.toml)", text):
            # results/… are written by the command shown beside them
            if path != "FILE.toml" and not path.startswith("results/"):
                assert os.path.exists(os.path.join(REPO, path)), path
    from funnel_jax.cli.common import build

    args = parser().parse_args(["simulate", "--params", os.path.join(REPO, "sweeps", "example_params.toml")])
    params, cfg = build(args)
    assert cfg.controller == "lookahead" and params.controller.k1.tolist() == [6.0, 8.0]


def test_bench_quick_and_short_reproduce_default_beside_the_full_results(tmp_path, monkeypatch):
    import funnel_jax.bench.report as report
    import funnel_jax.bench.run as bench_run
    from funnel_jax.cli.reproduce import default_out

    seen = {}
    monkeypatch.setattr(bench_run, "run_bench", lambda plan, log: {"quick": True})
    def write(result, out, command):
        seen["out"] = out
        (tmp_path / "x.md").write_text("")
        return tmp_path / "x.md"

    monkeypatch.setattr(report, "write", write)
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "--quick"]) == 0
    assert str(seen["out"]) == "results/bench-quick"
    args = parser().parse_args(["reproduce", "--tf", "300"])
    assert str(default_out(args)) == "results/paper-tf300"
    assert str(default_out(parser().parse_args(["reproduce"]))) == "results/paper"


TUNE = """name = "t"
[base]
controller = "lookahead"
tf = 0.2
[tune]
params = ["k1"]
steps = 3
learning_rate = 0.1
"""


def test_tune_saves_its_state_every_step_and_resume_continues_exactly(tmp_path):
    import funnel_jax.tune as tune
    import funnel_jax.tune.loop as loop
    from funnel_jax.sweep import SpecError

    spec = tune.parse_tune_spec(TUNE)
    state = tmp_path / tune.STATE_FILE
    lines, copies = [], []
    real = loop._save_state

    def save_and_copy(path, spec, step, *a):
        real(path, spec, step, *a)
        copies.append(step)
        if step == 2:  # as if interrupted after two steps
            shutil.copy(path, tmp_path / "after2.npz")

    loop._save_state = save_and_copy
    try:
        ref = tune.run_tune(spec, log=lines.append, state_path=state, log_every=1)
    finally:
        loop._save_state = real
    assert copies == [1, 2, 3]  # after every update
    assert [line.split(":")[0] for line in lines] == ["step 0/3", "step 1/3", "step 2/3", "step 3/3"]
    shutil.copy(tmp_path / "after2.npz", state)
    res = tune.run_tune(spec, log=lines.append, state_path=state, resume=True)
    assert "resuming at step 2 of 3" in lines[-1]
    pd.testing.assert_frame_equal(res.history, ref.history, check_exact=True)
    assert res.best_loss == ref.best_loss
    other = tune.parse_tune_spec(TUNE.replace("learning_rate = 0.1", "learning_rate = 0.2"))
    with pytest.raises(SpecError, match="another tuning spec"):
        tune.run_tune(other, state_path=state, resume=True)


def test_dry_run_says_when_the_real_run_would_be_refused_for_memory(tmp_path, monkeypatch, capsys):
    spec_path = tmp_path / "big.toml"
    spec_path.write_text('name = "big"\nchunk_size = 65536\n[base]\ntf = 0.2\n'
                         '[[axis]]\nname = "k1"\nlinspace = [1.0, 9.0, 65536]\n')
    monkeypatch.setenv("FUNNEL_JAX_MEMORY_MB", "1000")
    assert main(["sweep", str(spec_path), "--dry-run", "--out", str(tmp_path / "big")]) == 0
    assert "the real run would be refused: one chunk of 65536 runs" in capsys.readouterr().out
    assert main(["sweep", str(spec_path), "--out", str(tmp_path / "big")]) == 2
    assert "lower chunk_size" in capsys.readouterr().err and not (tmp_path / "big").exists()
