"""A dataset's manifest records how it was made: wall time, machine, JAX, per call; a resume adds its own."""
import json
import time

import jax
import pyarrow.parquet as pq
import pytest
from helpers import SMALL_SWEEP as SMALL  # 9 runs in 3 chunks, the last padded

from funnel_jax.sweep import parse_spec, run_sweep
from funnel_jax.sweep.execute import _machine, _vector_width

XEON = """processor	: 0
vendor_id	: GenuineIntel
model name	: Intel(R) Xeon(R) Processor
flags		: fpu vme sse sse2 avx avx2 avx512f avx512dq
processor	: 1
model name	: Intel(R) Xeon(R) Processor
flags		: fpu vme sse sse2 avx avx2 avx512f avx512dq
"""
EPYC = """processor	: 0
model name	: AMD EPYC 7B12
flags		: fpu sse sse2 avx avx2 fma
"""
GRAVITON = """processor	: 0
BogoMIPS	: 243.75
Features	: fp asimd evtstrm aes pmull sha1 sha2 crc32
"""


def manifest(out):
    return json.loads((out / "_manifest.json").read_text())


@pytest.mark.parametrize("text, cpu, vector", [
    (XEON, "Intel(R) Xeon(R) Processor", "AVX-512"),
    (EPYC, "AMD EPYC 7B12", "AVX2"),
    (GRAVITON, None, "NEON"),
    ("", None, "unknown"),
])
def test_the_machine_is_read_from_cpuinfo(text, cpu, vector):
    m = _machine(text)
    assert m["vector"] == vector and m["cores"] >= 1 and m["cores_total"] >= m["cores"]
    if cpu is not None:
        assert m["cpu"] == cpu
    assert _vector_width({"avx2", "avx512f"}) == "AVX-512" and _vector_width({"sse2"}) == "SSE2"


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out = tmp_path_factory.mktemp("made") / "small"
    t0 = time.perf_counter()
    run_sweep(parse_spec(SMALL), out)
    return out, time.perf_counter() - t0


def test_a_sweep_records_its_wall_time_machine_and_jax(made):
    out, elapsed = made
    doc = manifest(out)["made"]
    (call,) = doc["calls"]
    assert 0 < doc["wall_s"] == call["wall_s"] <= elapsed + 0.05
    assert call["chunks"] == [0, 1, 2] and call["runs"] == 9 and call["executor"] == "local"
    assert call["jax_version"] == jax.__version__ and call["machine"] == _machine()
    assert call["started_utc"].endswith("+00:00")
    meta = pq.read_schema(out / "chunk-000000.parquet").metadata
    assert json.loads(meta[b"machine"]) == _machine() and meta[b"jax_version"].decode() == jax.__version__


def test_a_resumed_sweep_adds_its_call_and_keeps_the_rest_of_the_manifest(made, tmp_path):
    out, _ = made
    ds = tmp_path / "ds"
    run_sweep(parse_spec(SMALL), ds)
    first = manifest(ds)
    (ds / "chunk-000001.parquet").unlink()
    assert run_sweep(parse_spec(SMALL), ds, resume=True).chunks_run == [1]
    second = manifest(ds)
    calls = second["made"]["calls"]
    assert [s["chunks"] for s in calls] == [[0, 1, 2], [1]] and calls[0] == first["made"]["calls"][0]
    assert calls[1]["runs"] == 4
    assert second["made"]["wall_s"] == pytest.approx(calls[0]["wall_s"] + calls[1]["wall_s"], abs=0.051)
    # what the sweep is does not depend on how it was made: another run of the spec has the same manifest without it
    other = manifest(out)
    for doc in (second, other):
        doc.pop("made"), doc.pop("chunks")
    assert second == other
    before = (ds / "_manifest.json").read_bytes()
    assert run_sweep(parse_spec(SMALL), ds, resume=True).chunks_run == []
    assert (ds / "_manifest.json").read_bytes() == before  # nothing to do: no call recorded, nothing changes
