"""The crash_rerun plugin: a worker's death reruns its test once; a Python failure, or a second death, fails."""
import os
import pathlib
import subprocess
import sys

import pytest

pytest.importorskip("xdist")

TESTS = pathlib.Path(__file__).parent

# Three tests in a scratch folder: one kills its worker the first time only (a marker file tells), one every
# time, and one fails in Python after writing a marker, so a rerun of it would show as a second line.
CASES = '''
import os, pathlib, signal
HERE = pathlib.Path(__file__).parent

def _count(name):
    with open(HERE / name, "a") as f:
        f.write("x")

def test_dies_once():
    _count("once")
    if (HERE / "once").read_text() == "x":
        os.kill(os.getpid(), signal.SIGSEGV)

def test_dies_always():
    _count("always")
    os.kill(os.getpid(), signal.SIGSEGV)

def test_fails_in_python():
    _count("python")
    assert False
'''


def _pytest_with_the_plugin(tmp_path, cases: str) -> subprocess.CompletedProcess:
    """``cases`` as a test file in tmp_path, run by pytest on two xdist workers with crash_rerun loaded."""
    (tmp_path / "test_cases.py").write_text(cases)
    env = {**os.environ, "PYTHONPATH": str(TESTS)}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-n", "2", "-p", "crash_rerun",
                           "-p", "no:cacheprovider", "-W", "ignore::pytest.PytestUnraisableExceptionWarning",
                           str(tmp_path / "test_cases.py")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)


def test_a_dead_worker_reruns_its_test_once_and_a_python_failure_never(tmp_path):
    out = _pytest_with_the_plugin(tmp_path, CASES)
    text = out.stdout + out.stderr
    assert out.returncode == 1, text  # the Python failure and the twice-dead test fail the session
    assert (tmp_path / "once").read_text() == "xx"  # died, ran again, passed
    assert (tmp_path / "always").read_text() == "xx"  # died twice: not a third time
    assert (tmp_path / "python").read_text() == "x"  # a Python failure is not run again
    assert "worker crashed while running test_cases.py::test_dies_once: run again" in text
    assert "worker crashed while running test_cases.py::test_dies_always: failed after 2 crashes" in text
    assert "2 failed, 1 passed" in text, text


def test_a_session_whose_only_trouble_was_one_dead_worker_passes(tmp_path):
    """The rerun counts as a rerun, not as a failure: the exit status is 0 (what lets CI go green)."""
    out = _pytest_with_the_plugin(tmp_path, CASES.split("def test_dies_always")[0])
    assert out.returncode == 0, out.stdout + out.stderr
    assert (tmp_path / "once").read_text() == "xx" and "1 passed, 1 rerun" in out.stdout
