"""The Ray executor: the in-process checks (``tests/ray_in_process.py``) in an interpreter of their own,
Ctrl-C on the driver, and an unusable address."""
import json
import os
import subprocess
import sys

import pytest

from funnel_jax.sweep import load_dataset

pytest.importorskip("ray")
pytest.importorskip("funnel_jax.sweep.ray_executor")

from helpers import SMALL_SWEEP as SMALL  # 9 runs in 3 chunks, the last padded
from helpers import interrupt_sweep

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IN_PROCESS = os.path.join(REPO, "tests", "ray_in_process.py")


def run_in_own_interpreter(markexpr: str):
    """pytest on ``tests/ray_in_process.py`` in a fresh Python, so that the native threads Ray's core
    worker leaves behind after ``ray.shutdown()`` end with that process instead of living on in this
    pytest-xdist worker beside every later test."""
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", markexpr, IN_PROCESS]
    r = subprocess.run(cmd, check=False, cwd=REPO, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-3000:]
    assert " passed" in r.stdout and " failed" not in r.stdout, r.stdout[-3000:]


def test_the_in_process_ray_checks_pass_in_their_own_interpreter():
    """The quick one: a resumed Ray sweep skips the finished chunks and gives the local executor's dataset."""
    run_in_own_interpreter("not slow")


@pytest.mark.slow  # about 4 min: killed workers and retries restart workers, which compile again
def test_the_slow_in_process_ray_checks_pass_in_their_own_interpreter():
    run_in_own_interpreter("slow")


@pytest.mark.slow
def test_ctrl_c_on_the_driver_cancels_keeps_finished_chunks_and_resume_completes(tmp_path):
    """Through the CLI, which starts (and stops) its own local Ray instance."""
    spec_path = tmp_path / "slow.toml"
    text = SMALL.replace("chunk_size = 4", "chunk_size = 1").replace("tf = 0.4", "tf = 300.0")
    spec_path.write_text(text)
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""), RAY_ADDRESS="local")
    cmd = [sys.executable, "-m", "funnel_jax.cli.main", "sweep", str(spec_path), "--out", str(tmp_path / "ds"),
           "--executor", "ray"]
    rc, err, written = interrupt_sweep(cmd, tmp_path / "ds", cwd=tmp_path, env=env)
    assert rc == 130 and "--resume" in err, err
    assert 2 <= len(written) < 9 and not list((tmp_path / "ds").glob(".*tmp"))
    r = subprocess.run(cmd + ["--resume"], check=False, cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["chunks_skipped"] >= len(written)
    df = load_dataset(tmp_path / "ds")
    assert df._run_id.tolist() == list(range(9))


def test_an_unusable_ray_address_is_an_error_before_anything_is_written(tmp_path):
    spec = os.path.join(REPO, "sweeps", "quick.toml")
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "funnel_jax.cli.main", "sweep", spec, "--out", str(tmp_path / "ds"),
                        "--executor", "ray", "--address", "no-port-here"], check=False, cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    assert (r.returncode == 2
            and "funnel-jax: error: cannot start or reach a Ray cluster at 'no-port-here'" in r.stderr), r.stderr
    assert list(tmp_path.iterdir()) == []
