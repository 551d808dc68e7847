"""The Ray executor on a local Ray instance started in this process: the local executor's rows and
metadata, retried lost workers without duplicate rows, resume, and failed chunks.

Not collected by the suite directly (the name does not start with ``test_``): ``tests/test_sweep_ray.py``
runs it in an interpreter of its own. After ``ray.shutdown()`` Ray's core worker leaves about ten native
threads running in the driver process, and a later test in the same pytest-xdist worker could crash with
them (a worker crash that only ever showed up in the test that happened to run next).
"""
import json
import os
import warnings

import pandas as pd
import pyarrow.parquet as pq
import pytest
from helpers import SMALL_SWEEP as SMALL  # 9 runs in 3 chunks, the last padded

from funnel_jax.sweep import ChunksFailed, execute, load_dataset, parse_spec, run_sweep

# Before Ray is imported (it reads this once): a single-machine Ray that binds to 127.0.0.1 only.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
ray = pytest.importorskip("ray")
ray_executor = pytest.importorskip("funnel_jax.sweep.ray_executor")
KILL_HOOK, RayExecutor = ray_executor.KILL_HOOK, ray_executor.RayExecutor


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for the module: 2 CPUs, no dashboard, loopback, a small object store."""
    with warnings.catch_warnings():  # JAX's fork warning, moot for Ray's fork + exec (see ray_executor)
        warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
        ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 2**20, log_to_driver=False)
    assert ray.util.get_node_ip_address() == "127.0.0.1"
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "small"
    run_sweep(parse_spec(SMALL), out)
    return out


def same_dataset(a, b):
    """Same files, same rows (exactly), same manifest and spec copy, same metadata but for creation time."""
    def names(d):
        return sorted(p.name for p in d.iterdir())

    assert names(a) == names(b) and not [n for n in names(b) if n.startswith(".")]
    pd.testing.assert_frame_equal(load_dataset(a), load_dataset(b), check_exact=True)
    assert (a / "_spec.toml").read_bytes() == (b / "_spec.toml").read_bytes()
    ma, mb = (json.loads((d / "_manifest.json").read_text()) for d in (a, b))
    ca, cb = ma.pop("chunks"), mb.pop("chunks")  # each chunk's sha256 covers its creation time
    ma.pop("made"), mb.pop("made")  # how each was made: its own wall time and executor
    assert ma == mb and sorted(ca) == sorted(cb)
    for f in a.glob("chunk-*.parquet"):
        ma, mb = pq.read_schema(f).metadata, pq.read_schema(b / f.name).metadata
        ma.pop(b"created_utc"), mb.pop(b"created_utc")
        assert ma == mb, f.name


def count_writes(monkeypatch):
    """The names of the chunk files the driver writes, one entry per write."""
    calls, real = [], execute.write_parquet_atomic

    def counting(df, path, **kw):
        calls.append(path.name)
        return real(df, path, **kw)

    monkeypatch.setattr(execute, "write_parquet_atomic", counting)
    return calls


@pytest.mark.slow  # about 1 min: the resume test below keeps Ray in the quick set
def test_ray_sweep_gives_the_local_executors_dataset(local_ray, local_result, tmp_path, monkeypatch):
    writes = count_writes(monkeypatch)
    res = run_sweep(parse_spec(SMALL), tmp_path / "small", executor="ray")
    assert res.chunks_run == [0, 1, 2] and res.chunks_skipped == [] and res.n_chunks == 3
    assert sorted(writes) == [f"chunk-00000{j}.parquet" for j in range(3)]
    same_dataset(local_result, tmp_path / "small")


@pytest.mark.slow  # 2 of the suite's 15 min: every chunk restarts a worker, which compiles again
def test_a_worker_killed_mid_chunk_is_retried_without_duplicate_rows(local_ray, local_result, tmp_path, monkeypatch):
    monkeypatch.setenv(KILL_HOOK, str(tmp_path / "killed"))
    writes = count_writes(monkeypatch)
    res = run_sweep(parse_spec(SMALL), tmp_path / "small", executor="ray")
    killed = sorted(p.name for p in (tmp_path / "killed").iterdir())
    assert killed == [f"chunk-00000{j}.killed" for j in range(3)]  # every chunk's first worker died mid-chunk
    assert res.chunks_run == [0, 1, 2] and sorted(writes) == sorted(set(writes)) and len(writes) == 3
    df = load_dataset(tmp_path / "small")
    assert len(df) == 9 and df._run_id.is_unique
    same_dataset(local_result, tmp_path / "small")


def test_a_resumed_ray_sweep_skips_finished_chunks(local_ray, local_result, tmp_path, capsys):
    spec, out = parse_spec(SMALL), tmp_path / "small"
    run_sweep(spec, out, shard=(1, 3))  # as if interrupted after chunk 1
    before = (out / "chunk-000001.parquet").stat().st_mtime_ns
    res = run_sweep(spec, out, resume=True, executor="ray", progress=True)  # with the workers' progress bar
    assert res.chunks_run == [0, 2] and res.chunks_skipped == [1]
    assert (out / "chunk-000001.parquet").stat().st_mtime_ns == before
    assert "5/5" in capsys.readouterr().err  # the bar counts the runs of chunks 0 and 2, to the end
    same_dataset(local_result, out)


@pytest.mark.slow  # retries restart workers, which compile again
def test_chunks_failing_after_the_retries_are_reported_and_resume_completes(local_ray, local_result, tmp_path,
                                                                            monkeypatch):
    spec, out = parse_spec(SMALL), tmp_path / "small"
    monkeypatch.setenv(KILL_HOOK, str(tmp_path / "killed"))
    with pytest.raises(ChunksFailed, match=r"3 chunk\(s\) failed \(0, 1, 2\).*--resume") as e:
        run_sweep(spec, out, executor=RayExecutor(max_retries=0))  # no retries: every first attempt is lost
    assert sorted(e.value.failed) == [0, 1, 2] and not list(out.glob("chunk-*"))
    res = run_sweep(spec, out, executor="ray", resume=True)  # the kill hook has fired for every chunk
    assert res.chunks_run == [0, 1, 2]
    same_dataset(local_result, out)
