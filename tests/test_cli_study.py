"""One command line: the study and bench subcommands, --help without the heavy modules, no `python -m` scripts."""
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

from funnel_jax import registry
from funnel_jax.cli.main import main

REPO = pathlib.Path(__file__).resolve().parent.parent


def run_cli(argv):
    try:
        return main(argv)
    except SystemExit as e:  # argparse: --help and usage errors
        return e.code


def test_builtin_names_for_help_are_the_registries_names():
    from funnel_jax.cli.common import BUILTIN_NAMES

    for kind, names in BUILTIN_NAMES.items():
        reg = getattr(registry, kind + "s")
        assert set(names) <= set(reg.names()), kind
        reg._load_builtins()
        builtin = {n for n in reg._factories if not n.startswith("test-")}  # a test may register its own
        assert set(names) == builtin, f"{kind}: update cli.common.BUILTIN_NAMES"


def test_cli_constants_mirror_the_library():
    from funnel_jax.cli import study, sweep
    from funnel_jax.study import convergence
    from funnel_jax.sweep import execute

    assert sweep.EXECUTORS == execute.EXECUTORS
    assert study.SPECS == convergence.SPECS
    assert {k: tuple(float(x) / 1e3 for x in v.split(",")) for k, v in study.LADDER_MS.items()} == convergence.LADDER


# (jax and funnel_jax.sim.rollout come with funnel_jax/__init__.py itself: test_help_does_not_import_jax)
HEAVY = ("pandas", "matplotlib", "optax", "pyarrow", "funnel_jax.sim.driver", "funnel_jax.sweep.execute",
         "funnel_jax.tune", "funnel_jax.study", "funnel_jax.analysis.plots")
PROBE = """
import sys
from funnel_jax.cli.main import main
try:
    main(sys.argv[1:])
except SystemExit as e:
    assert e.code == 0, e.code
print("imported:", " ".join(m for m in {mods!r} if m in sys.modules))
"""


@pytest.mark.parametrize("argv", [["--help"], ["simulate", "--help"], ["sweep", "--help"], ["study", "otter", "--help"],
                                  ["bench", "--help"], ["tune", "--help"], ["reproduce", "--help"], ["map", "--help"]])
def test_help_imports_none_of_the_heavy_modules(argv):
    r = subprocess.run([sys.executable, "-c", PROBE.format(mods=HEAVY), *argv], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    last = r.stdout.strip().splitlines()[-1]
    assert last == "imported:", f"--help {last}"


def test_help_does_not_import_jax():
    r = subprocess.run([sys.executable, "-c", PROBE.format(mods=("jax",)), "simulate", "--help"], capture_output=True,
                       text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "imported:", r.stdout + r.stderr


@pytest.mark.parametrize("argv", [["study", "convergence"], ["study", "stiffness"], ["study", "otter"],
                                  ["study", "comparison"], ["study", "verified"], ["bench"]])
def test_every_study_and_bench_has_help_with_an_example(argv, capsys):
    assert run_cli([*argv, "--help"]) == 0
    out = capsys.readouterr().out
    assert "example" in out and "usage: funnel-jax " + " ".join(argv) in out


def test_bench_help_names_the_other_benches(capsys):
    assert run_cli(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--verification" in out and "--ablation" in out and "--work-precision" in out


def test_no_python_m_or_import_time_scripts_remain():
    for d in ("analysis", "study", "tune", "bench"):
        for f in (REPO / "funnel_jax" / d).rglob("*.py"):
            assert '__name__ == "__main__"' not in f.read_text(), f
    from funnel_jax.analysis import comparison, verified  # importing runs nothing
    from funnel_jax.study import otter

    assert callable(otter.run) and callable(comparison.run) and callable(verified.run)


def _without_line_3(text):
    lines = text.splitlines()
    return lines[:2] + lines[3:], lines[2]


def _committed_results(dst: pathlib.Path) -> None:
    """Copy the files of results/ that the repository tracks (a user's own datasets there are not its tables')."""
    try:
        tracked = subprocess.run(["git", "ls-files", "-z", "results"], cwd=REPO, capture_output=True, check=True,
                                 text=True).stdout.split("\0")
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: every file
        shutil.copytree(REPO / "results", dst)
        return
    for rel in filter(None, tracked):
        out = dst.parent / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, out)


def test_study_comparison_and_verified_regenerate_the_committed_tables(tmp_path):
    res = tmp_path / "results"
    _committed_results(res)  # e.g. the README's quick-run, written into results/, is not among the committed tables
    assert run_cli(["study", "comparison", "--results", str(res)]) == 0
    assert run_cli(["study", "verified", "--results", str(res)]) == 0
    for rel, cmd in (("comparison/summary.md", "funnel-jax study comparison"),
                     ("verified.md", "funnel-jax study verified")):
        new, made = _without_line_3((res / rel).read_text())
        old, _ = _without_line_3((REPO / "results" / rel).read_text())
        assert new == old, rel
        assert f"`{cmd}`" in made, made


@pytest.mark.parametrize("argv, words", [
    (["study", "otter", "--tf", "-1"], ["--tf -1", "> 0"]),
    (["study", "otter", "--tf", "1.00001"], ["--tf 1.00001"]),
    (["study", "convergence", "out", "nope"], ["'nope'", "no such spec file sweeps/nope.toml"]),
    (["study", "convergence", "out", "--euler", "1,x"], ["--euler", "ms"]),
    (["study", "convergence", "out", "--from", "missing.parquet"], ["--from missing.parquet", "no such file"]),
    (["study", "comparison", "--results", "missing"], ["--results", "no such directory"]),
    (["study", "comparison", "--results", "."], ["no dataset in", "funnel-jax sweep sweeps/comparison/paper.toml"]),
    (["study", "verified", "--results", "."], ["no dataset below", "verification columns"]),
    (["study"], ["required"]),
    (["bench", "--ablation", "--quick"], ["--ablation runs on its own", "--quick"]),
    (["bench", "--verification", "--ablation"], ["one bench at a time"]),
    (["bench", "--batch", "8"], ["--batch goes with --ablation"]),
    (["bench", "--ablation", "--steps", "0"], ["--steps 0", "≥ 1"]),
    (["bench", "--verification", "f"], ["--verification f", "is a file"]),
])
def test_study_and_bench_bad_input_is_a_named_error_and_writes_nothing(argv, words, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "f").write_text("x")
    before = sorted(p.name for p in tmp_path.rglob("*"))
    assert run_cli(argv) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_work_precision_runs_the_bench_module_or_says_it_is_missing(tmp_path, monkeypatch, capsys):
    import types

    calls = []

    def fake_run(out_dir, log=print, budget_s=2400.0):
        calls.append((out_dir, budget_s))
        p = pathlib.Path(out_dir) / "work_precision.md"
        p.write_text("# work precision\n")
        return p

    import funnel_jax.bench as bench_pkg

    fake = types.SimpleNamespace(run=fake_run)
    monkeypatch.setitem(sys.modules, "funnel_jax.bench.work_precision", fake)
    monkeypatch.setattr(bench_pkg, "work_precision", fake, raising=False)  # as if already imported
    assert run_cli(["bench", "--work-precision", str(tmp_path)]) == 0
    assert calls == [(str(tmp_path), 2400.0)] and "# work precision" in capsys.readouterr().out
    assert run_cli(["bench", "--work-precision", str(tmp_path), "--budget", "60"]) == 0  # --budget bounds it too
    assert calls[-1] == (str(tmp_path), 60.0)
    monkeypatch.setitem(sys.modules, "funnel_jax.bench.work_precision", None)  # not installed
    monkeypatch.delattr(bench_pkg, "work_precision", raising=False)
    assert run_cli(["bench", "--work-precision", str(tmp_path / "w")]) == 2
    assert "no funnel_jax.bench.work_precision" in capsys.readouterr().err


def test_study_docstrings_name_the_new_commands():
    for mod, cmd in (("study/convergence.py", "funnel-jax study convergence"),
                     ("study/stiffness.py", "funnel-jax study stiffness"),
                     ("study/otter.py", "funnel-jax study otter"),
                     ("analysis/comparison.py", "funnel-jax study comparison"),
                     ("study/precision/__init__.py", "funnel-jax study precision"),
                     ("analysis/laws.py", "funnel-jax study laws"),
                     ("analysis/real_boat.py", "funnel-jax study real-boat"),
                     ("analysis/verified.py", "funnel-jax study verified"),
                     ("bench/verification.py", "funnel-jax bench --verification"),
                     ("bench/ablation.py", "funnel-jax bench --ablation")):
        text = (REPO / "funnel_jax" / mod).read_text()
        assert cmd in text and not re.search(r"python (-m funnel_jax|results/)", text), mod


def test_the_comparison_table_names_each_datasets_own_check():
    from funnel_jax.analysis.comparison import integration

    text = (REPO / "sweeps" / "comparison" / "paper.toml").read_text()
    assert integration(text) == "rk4 0.5 ms; every run again with rk4 0.05 ms, probe"
    assert "again with rk4 0.25 ms" in integration(text.replace("refine = 10", "refine = 2"))
    assert integration(text[:text.index("[verify]")]) == "rk4 0.5 ms"  # no check: nothing claimed


@pytest.mark.parametrize("study, argv", [("verified", ["--results", "R"]), ("comparison", ["--results", "R"]),
                                         ("laws", ["--results", "R", "--out", "O"]),
                                         ("real-boat", ["D", "--out", "O"])])
def test_each_study_checks_the_files_it_names_before_it_reads_anything(study, argv, tmp_path, monkeypatch, capsys):
    """The command takes the output names from the study module: each of them, made a directory, is refused."""
    from funnel_jax.analysis import comparison, laws, real_boat, verified

    monkeypatch.chdir(tmp_path)
    for law in comparison.LAWS:  # comparison needs its datasets first (only their chunk files are looked for)
        (tmp_path / "R" / comparison.FOLDER / law).mkdir(parents=True)
        (tmp_path / "R" / comparison.FOLDER / law / "chunk-000000.parquet").write_text("")
    (tmp_path / "D").mkdir()
    files = {"verified": verified.outputs("R"), "comparison": comparison.outputs("R"), "laws": laws.outputs("O"),
             "real-boat": real_boat.outputs("O")}[study]
    assert files
    for f in files:
        f.mkdir(parents=True)
        assert run_cli(["study", study, *argv]) == 2
        err = capsys.readouterr().err
        assert f"{f}: is a directory" in err, err
        f.rmdir()
