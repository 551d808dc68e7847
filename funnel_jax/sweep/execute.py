"""Run a sweep in fixed-size chunks, one vmapped call each, into a parquet dataset directory.

Dataset layout (``results/<name>/`` by default)::

    _manifest.json         what sweep this is (spec sha256, runs, chunks, chunk size, each chunk's sha256)
                           and how it was made ("made": wall time, machine, JAX, per call)
    _spec.toml             the spec text
    chunk-000000.parquet   one file per chunk, written atomically (temp file + rename)

pandas, polars, pyarrow and DuckDB read the directory as one table (files starting
with ``_`` or ``.`` are skipped by their dataset readers). A chunk file exists only
once complete, so an interrupted sweep keeps every finished chunk and ``resume``
skips them. ``shard=(i, n)`` runs the chunks j with j mod n = i; shards write into
the same directory and so merge by construction.

Who computes the chunks is an *executor*: ``"local"`` (this process, one chunk after
another) or ``"ray"`` (one Ray task per chunk, :mod:`funnel_jax.sweep.ray_executor`).
Everything else — plan, validation, output checks, manifest, metadata, which chunks are
left to do, and the writing of each chunk file (by this process, once per chunk) — is
shared, so a dataset is the same whichever executor made it.
"""
from __future__ import annotations

import contextlib
import dataclasses
import datetime
import hashlib
import json
import os
import pathlib
import platform
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager as ContextManager

import numpy as np
import pandas as pd

from funnel_jax import __version__
from funnel_jax.sim.io import WriteError, write_parquet_atomic, write_text_atomic
from funnel_jax.sweep import integrity
from funnel_jax.sweep.chunk import (  # noqa: F401  (re-exported: the chunk / executor interface)
    ChunksFailed,
    Executor,
    ExecutorError,
    Progress,
    process_info,
    run_chunk,
)
from funnel_jax.sweep.integrity import chunk_file
from funnel_jax.sweep.plan import check_plan, plan_table, pset_hashes
from funnel_jax.sweep.spec import SpecError, SweepSpec, parsed_digest

MANIFEST = "_manifest.json"
SPEC_COPY = "_spec.toml"
# Throughput used by the dry run's time estimate when no bench result exists: `funnel-jax bench`
# on the 2-core x86-64 CI machine, float64 Euler, batch 64, 2 host devices (run-steps per second).
DEFAULT_THROUGHPUT = 7.2e6
EXECUTORS = ("local", "ray")

@dataclasses.dataclass
class SweepResult:
    """What a sweep call did."""

    out: pathlib.Path
    n_runs: int
    n_chunks: int
    chunks_run: list[int]
    chunks_skipped: list[int]
    wall_s: float
    complete: bool = True  # False: a refined sweep's level waits for chunks of other shards
    levels: list[dict] | None = None  # a refined sweep: each level's record (runs, chunks, cells split)


def n_chunks(spec: SweepSpec) -> int:
    return -(-spec.n_runs // spec.chunk_size)


def shard_chunks(spec: SweepSpec, shard: tuple[int, int] | None) -> list[int]:
    """The chunk indices a shard (i, n) runs: j mod n = i."""
    i, n = shard or (0, 1)
    return [j for j in range(n_chunks(spec)) if j % n == i]


def _manifest(spec: SweepSpec, old: dict | None = None) -> dict:
    """The manifest of ``spec``'s dataset: which sweep it is and, under ``"made"``, how it was made so far.

    ``old`` is the manifest already in the directory: when it is the same sweep its ``"made"`` record is
    kept, so that a resumed sweep adds its call to the ones before (:func:`_record_call`). Everything
    but ``"made"`` (and the chunk records) depends on the spec alone, so two runs of one spec compare equal
    without it.
    """
    doc = {"spec_sha256": spec.digest, "params_sha256": spec.params_digest, "name": spec.name, "n_runs": spec.n_runs,
           "chunk_size": spec.chunk_size, "n_chunks": n_chunks(spec), "columns": list(spec.columns),
           "funnel_jax_version": __version__}
    if old and old.get("spec_sha256") == spec.digest and isinstance(old.get("made"), dict):
        doc["made"] = old["made"]
    return doc


def _vector_width(flags: set[str]) -> str:
    """The widest SIMD extension among the CPU's feature flags (/proc/cpuinfo ``flags`` or ``Features``)."""
    for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"), ("sse2", "SSE2"),
                       ("sve", "SVE"), ("asimd", "NEON")):
        if flag in flags:
            return name
    return "unknown"


def _machine(cpuinfo: str | None = None) -> dict:
    """What computes here: CPU model, vector width (AVX-512, AVX2, …), cores this process may use, cores in all.

    ``cpuinfo`` is the text of /proc/cpuinfo (read when None; empty where there is none). The vector width sets
    how many float64 runs one instruction steps (8 with AVX-512, 4 with AVX2), hence a sweep's speed.
    """
    if cpuinfo is None:
        try:
            cpuinfo = pathlib.Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
        except OSError:
            cpuinfo = ""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())  # the first processor's entry
    cpu = fields.get("model name") or fields.get("Model") or fields.get("Hardware") or platform.processor() or "unknown"
    flags = set((fields.get("flags") or fields.get("Features") or "").split())
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count() or 1
    return {"cpu": cpu, "vector": _vector_width(flags), "cores": usable, "cores_total": os.cpu_count() or usable}


def _call_record(spec: SweepSpec, started: str, wall_s: float, chunks: list[int], executor: str, runs: int) -> dict:
    """The record of one ``run_sweep`` call that computed ``chunks`` (``runs`` runs): when, how long, where, with
    what."""
    here = process_info()
    return {"started_utc": started, "wall_s": round(wall_s, 1), "chunks": sorted(chunks), "runs": runs,
            "executor": executor, "machine": _machine(), "jax_version": here["jax_version"],
            "device": here["device"], "funnel_jax_version": __version__, "git_commit": _git_commit()}


def _record_call(out: pathlib.Path, call: dict) -> None:
    """Add ``call`` to the manifest's ``"made"`` record, whose ``wall_s`` is the sum over its calls.

    Under the directory's manifest lock, as the chunk records are, so that shards finishing together keep
    each other's records.
    """
    with integrity._mutex(out):  # the lock integrity.record_chunk takes
        doc = integrity.read_manifest(out) or {}
        made = doc.get("made") if isinstance(doc.get("made"), dict) else {}
        calls = [*made.get("calls", []), call]
        doc["made"] = {"wall_s": round(sum(float(c.get("wall_s", 0.0)) for c in calls), 1), "calls": calls}
        write_text_atomic(json.dumps(doc, indent=2) + "\n", out / MANIFEST)


def stray_chunks(out: pathlib.Path, n: int) -> list[str]:
    """Names of the chunk-*.parquet files in ``out`` that are not chunk 0 … n-1 of a sweep of ``n`` chunks."""
    expected = {chunk_file(out, j).name for j in range(n)}
    return sorted(f.name for f in out.glob("chunk-*.parquet") if f.name not in expected)


def prepare_output(spec: SweepSpec, out: pathlib.Path, resume: bool, shard) -> SweepSpec:
    """Refuse an output directory that holds something else (before any compute).

    Returns the spec to run: ``spec`` itself, or, when the directory holds the same sweep written
    from a text that differs only in comments or layout (:func:`~funnel_jax.sweep.spec.parsed_digest`),
    ``spec`` carrying the dataset's own text, so that its manifest and chunk records stay valid.

    Raises:
      SpecError: the directory holds no sweep or another one, or this one without --resume.
      integrity.DatasetError: an unreadable or malformed manifest, or a chunk file that belongs to no
        chunk of this sweep (a stray copy): named, nothing is computed.
    """
    if not out.exists() or not any(out.iterdir()):
        return spec
    man = out / MANIFEST
    if not man.exists():
        raise SpecError(f"output directory {out} is not empty and holds no funnel-jax sweep; choose another --out")
    try:
        old = integrity.read_manifest(out)
    except integrity.DatasetError as e:
        raise integrity.DatasetError(f"{e}; choose another --out (or remove the directory to start afresh)") from None
    if old.get("spec_sha256") != spec.digest:
        try:
            held = (out / SPEC_COPY).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            held = None
        if held is not None and hashlib.sha256(held.encode()).hexdigest() == old.get("spec_sha256") \
                and parsed_digest(held) == spec.parsed_digest:
            spec = dataclasses.replace(spec, text=held)  # same sweep, other comments: keep the dataset's text
        else:
            raise SpecError(f"output directory {out} holds another sweep ({old.get('name')!r}, spec sha256 "
                            f"{str(old.get('spec_sha256'))[:12]}…, its spec in {out / SPEC_COPY}); --resume needs the "
                            "same spec (comments and layout may differ); choose another --out")
    # the same text, other numbers: a params_file changed
    if old.get("params_sha256") not in (None, spec.params_digest):
        raise SpecError(f"output directory {out} holds this sweep run with other base parameters (params sha256 "
                        f"{str(old.get('params_sha256'))[:12]}…): a file its spec reads (params_file) has changed "
                        "since; choose another --out, or remove the directory to run it afresh")
    total = planned_chunks(spec, old)
    stray = stray_chunks(out, total)
    if stray:
        raise integrity.DatasetError(
            f"{out / stray[0]} is not a chunk of this sweep (it has {total} chunks, chunk-000000 … "
            f"{chunk_file(out, total - 1).stem}){f' (and {len(stray) - 1} more)' if len(stray) > 1 else ''}; "
            "move it out of the dataset directory, then rerun")
    done = sum(chunk_file(out, j).exists() for j in range(total))
    if spec.refine is not None:  # a refined sweep is complete once its last level is written
        if not resume and shard is None and not (old.get("refine") or {}).get("complete"):
            raise SpecError(f"output directory {out} already holds this refined sweep, unfinished ({done} chunks of "
                            f"the levels planned so far); pass --resume to continue it")
        return spec
    if not resume and shard is None and done < total:  # a complete sweep is simply left as it is
        raise SpecError(f"output directory {out} already holds this sweep ({done} of {total} chunks); "
                        "pass --resume to continue it")
    return spec


def planned_chunks(spec: SweepSpec, manifest: dict | None) -> int:
    """The chunks of ``spec``'s dataset: all of a grid's; of a refined sweep, those of the levels its manifest
    has planned so far (its coarse grid's before)."""
    if spec.refine is not None and manifest:
        return max(int(manifest.get("n_chunks", 0)), n_chunks(spec))
    return n_chunks(spec)


class SweepWriteError(WriteError):
    """A sweep stopped because a file could not be written (disk full, quota, I/O error); finished chunks are kept."""


def _git_commit() -> str:
    try:
        here = pathlib.Path(__file__).resolve().parent
        return subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _metadata(spec: SweepSpec) -> dict:
    """The parquet metadata of each chunk this process writes: the spec, the code, JAX and the machine."""
    here = process_info()
    return {"sweep_spec": spec.text, "spec_sha256": spec.digest, "funnel_jax_version": __version__,
            "git_commit": _git_commit(), "jax_version": here["jax_version"],
            "device": here["device"], "machine": _machine(), "dtype": spec.cfg.dtype,
            "created_utc": _utc_now()}


def _utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


class LocalExecutor:
    """Every chunk in this process, one after another (the default executor)."""

    def session(self) -> ContextManager:
        return contextlib.nullcontext()

    def run(self, spec: SweepSpec, jobs: list[tuple[int, pd.DataFrame]],
            progress: Progress | None) -> Iterator[tuple[int, pd.DataFrame, dict]]:
        here = process_info()
        for j, rows in jobs:
            report = (lambda r, j=j: progress(j, r)) if progress else None
            yield j, run_chunk(spec, rows, on_progress=report), here


def get_executor(name: str, **options) -> Executor:
    """The executor called ``name`` (``"local"`` or ``"ray"``, see :data:`EXECUTORS`).

    ``options`` go to the Ray executor (``address``, ``max_retries``); the local one takes none.

    Raises:
      ExecutorError: ``"ray"`` without Ray installed.
      ValueError: an unknown name, or options for the local executor.
    """
    if name == "local":
        if options:
            raise ValueError(f"the local executor takes no options (got {sorted(options)})")
        return LocalExecutor()
    if name == "ray":
        # Imported only now; raises ExecutorError if Ray is not installed.
        from funnel_jax.sweep.ray_executor import RayExecutor

        return RayExecutor(**options)
    raise ValueError(f"unknown executor {name!r}; choose one of {', '.join(EXECUTORS)}")


def run_sweep(
    spec: SweepSpec,
    out: str | pathlib.Path,
    *,
    resume: bool = False,
    shard: tuple[int, int] | None = None,
    progress: bool = False,
    log: Callable[[str], None] = lambda s: None,
    executor: str | Executor = "local",
    on_runs: Callable[[float, int], None] | None = None,
) -> SweepResult:
    """Run (the shard of) a sweep into ``out``; finished chunks survive an interrupt.

    ``executor``: ``"local"`` (this process), ``"ray"`` (a Ray task per chunk on the cluster of
    ``RAY_ADDRESS`` or of ``ray start`` on this machine, else a new local Ray instance) or an
    executor object such as ``RayExecutor(address="auto")``. Each finished chunk is written here,
    by this process, once; the dataset does not depend on the executor.

    ``progress`` shows a tqdm bar; ``on_runs(done, total)``, if given, is called with the runs
    simulated so far whenever that changes (plain progress lines, :class:`funnel_jax.cli.common.PlainProgress`).

    Raises:
      SpecError: the output directory holds another sweep, or a swept value is invalid
        (both before anything is written or computed).
      ExecutorError: the executor cannot run (before anything is written or computed).
      ChunksFailed: chunks that failed after the executor's retries (the others are written).
      SweepWriteError: a file could not be written (disk full, quota, I/O error): its path, the
        chunks complete, and that ``resume`` continues (every chunk written before is intact).
    """
    runner = get_executor(executor) if isinstance(executor, str) else executor
    out = pathlib.Path(out)
    plan = plan_table(spec)
    inside = check_plan(spec, plan)
    spec = prepare_output(spec, out, resume, shard)
    go = _run_sweep if spec.refine is None else _run_refined
    try:
        return go(spec, out, plan, inside, shard, progress, log, runner, on_runs)
    except WriteError as e:
        total = planned_chunks(spec, integrity.read_manifest(out) if out.is_dir() else None)
        done = sum(chunk_file(out, j).exists() for j in range(total)) if out.is_dir() else 0
        raise SweepWriteError(e.errno, e.reason, e.path,
                              f"{done} of {total} chunks are complete in {out}; free space (or fix the "
                              "file system), then rerun with --resume to continue") from e


def _run_sweep(spec, out, plan, inside, shard, progress, log, runner, on_runs) -> SweepResult:
    started, clock = _utc_now(), time.perf_counter()
    _prepare_plan(spec, plan, inside, log)
    mine = shard_chunks(spec, shard)
    with runner.session(), contextlib.ExitStack() as stack:
        out.mkdir(parents=True, exist_ok=True)
        call = _Call(spec, out, runner, started, clock)
        stack.callback(call.record)
        t0 = time.perf_counter()
        skipped = call.compute(mine, lambda j: plan.iloc[j * spec.chunk_size:(j + 1) * spec.chunk_size],
                               lambda: _manifest(spec, integrity.read_manifest(out)), progress, log, on_runs)
    return SweepResult(out, spec.n_runs, n_chunks(spec), sorted(call.done), skipped, time.perf_counter() - t0)


def _prepare_plan(spec: SweepSpec, plan: pd.DataFrame, inside: np.ndarray, log, what: str = "") -> None:
    """Add the bookkeeping columns (``_pset_hash`` second, ``_initially_inside``) to ``plan``; warn of outside
    starts."""
    if not inside.all():
        log(f"warning: {int((~inside).sum())} of {len(plan)} runs{what} start outside the funnel "
            "(|ξ_i(0)| ≥ ϱ0); see the _initially_inside column")
    plan.insert(1, "_pset_hash", pset_hashes(spec, plan))
    plan["_initially_inside"] = inside


class _Call:
    """One ``run_sweep`` call: computes chunks (:meth:`compute`, once or once per refinement level) and records
    itself, the call that wrote them, in the manifest's ``made`` record when it ends (:meth:`record`)."""

    def __init__(self, spec: SweepSpec, out: pathlib.Path, runner, started: str, clock: float):
        self.spec, self.out, self.runner, self.started, self.clock = spec, out, runner, started, clock
        self.done: list[int] = []
        self.runs = 0
        self.compiled = False
        self.meta = _metadata(spec)

    def record(self) -> None:  # a call that wrote chunks is recorded however it ends; a resume adds its own
        if self.done:
            kind = "local" if isinstance(self.runner, LocalExecutor) else type(self.runner).__name__
            _record_call(self.out, _call_record(self.spec, self.started, time.perf_counter() - self.clock, self.done,
                                               kind, self.runs))

    def compute(self, mine: list[int], rows_of: Callable[[int], pd.DataFrame], manifest: Callable[[], dict],
                progress: bool, log, on_runs, desc: str = "") -> list[int]:
        """Compute the chunks among ``mine`` not yet intact (chunk j's plan rows: ``rows_of(j)``); the intact ones.

        Under a claim on them (integrity.claim). Only when there is something to compute is ``manifest()``
        written and the spec copied; each chunk file is written here, atomically, and recorded.
        """
        spec, out = self.spec, self.out
        found: dict[str, list[int]] = {}

        def decide() -> list[int]:  # under the claims lock: what is intact, what is left to compute
            good, bad = integrity.verify(out, mine, integrity.read_manifest(out))
            for j, why in bad.items():
                log(f"chunk {j} ({chunk_file(out, j).name}) is damaged: {why}; recomputing it")
            found["good"] = good
            return [j for j in mine if j not in good]

        with integrity.claim(out, decide) as todo:
            skipped = found["good"]
            if todo:  # with nothing to do, a dataset is left exactly as it is (its manifest too)
                integrity.write_manifest(out, manifest())
                recorded = (integrity.read_manifest(out) or {}).get("chunks", {})
                for j in skipped:  # intact chunks from before checksums: record them now
                    if str(j) not in recorded:
                        integrity.record_chunk(out, j)
                write_text_atomic(spec.text, out / SPEC_COPY)
                if not self.compiled:
                    log(f"compiling the chunk program ({min(spec.chunk_size, spec.n_runs)} runs, "
                        f"{spec.cfg.integrator}{', sampled control' if spec.cfg.control == 'sampled' else ''}); the "
                        "first chunk compiles, tens of seconds")
                    self.compiled = True
            self._run(todo, rows_of, progress, on_runs, desc)
        return skipped

    def _run(self, todo: list[int], rows_of, progress: bool, on_runs, desc: str) -> None:
        from tqdm import tqdm

        spec, out = self.spec, self.out
        jobs = {j: rows_of(j).reset_index(drop=True) for j in todo}
        written: set[int] = set()
        finished = 0  # runs of the chunks written
        partial: dict[int, float] = {}  # runs simulated so far of unfinished chunks
        total = sum(map(len, jobs.values()))
        with tqdm(total=total, unit="run", desc=spec.name + desc, disable=not progress, smoothing=0.1) as bar:

            def on_progress(j: int, runs: float) -> None:
                partial[j] = runs
                bar.update(int(finished + sum(partial.values())) - bar.n)  # whole runs: the count stays "n/N"
                if on_runs is not None:
                    on_runs(int(finished + sum(partial.values())), total)

            watch = progress or on_runs is not None
            with contextlib.closing(self.runner.run(spec, list(jobs.items()),
                                                    on_progress if watch else None)) as chunks:
                for j, metrics, where in chunks:
                    if j in written:
                        raise RuntimeError(f"executor returned chunk {j} twice")
                    rows = jobs[j]
                    table = pd.concat([rows, metrics], axis=1)
                    table["_chunk"] = np.int32(j)
                    write_parquet_atomic(table, chunk_file(out, j), metadata={**self.meta, **where})
                    integrity.record_chunk(out, j)
                    partial.pop(j, None)
                    finished += len(rows)
                    bar.update(int(finished + sum(partial.values())) - bar.n)  # whole runs: the count stays "n/N"
                    if on_runs is not None:
                        on_runs(int(finished + sum(partial.values())), total)
                    written.add(j)
                    self.done.append(j)
                    self.runs += len(rows)


def _plan_digest(plan: pd.DataFrame) -> str:
    """sha256 of a level's plan: its columns' names and float64 / int64 bytes (what the level runs, exactly)."""
    h = hashlib.sha256()
    for c in plan.columns:
        h.update(c.encode())
        h.update(np.ascontiguousarray(plan[c].to_numpy()).tobytes())
    return h.hexdigest()


def _refined_manifest(spec: SweepSpec, levels: list[dict], complete: bool, old: dict | None) -> dict:
    """The manifest of a refined sweep: the grid's (:func:`_manifest`) counting the runs and chunks of the levels
    planned so far, and under ``"refine"`` the finest grid, each level's record and whether the last is written."""
    from funnel_jax.sweep.refine import geometry

    doc = _manifest(spec, old)
    doc["n_runs"] = sum(lv["runs"] for lv in levels)
    doc["n_chunks"] = sum(lv["chunks"] for lv in levels)
    doc["refine"] = {**geometry(spec).to_json(), "times": list(spec.refine.times),
                     "time_rtol": spec.refine.time_rtol, "planned": levels, "complete": complete}
    return doc


def _same(a: dict | None, b: dict) -> bool:
    """Whether two manifests say the same, their chunk records and ``made`` records aside."""
    def strip(d):
        return {k: v for k, v in (d or {}).items() if k not in ("chunks", "made")}
    return strip(a) == strip(b)


def _read_level(out: pathlib.Path, chunks: list[int]) -> pd.DataFrame:
    """The rows of a level's chunks (each verified against the manifest), in ``_run_id`` order."""
    man = integrity.read_manifest(out)
    frames = []
    for j in chunks:
        why = integrity.chunk_problem(out, j, man)
        if why is not None:
            raise integrity.DatasetError(f"{chunk_file(out, j)}: damaged: {why}; rerun the sweep with --resume")
        frames.append(pd.read_parquet(chunk_file(out, j)))
    return pd.concat(frames, ignore_index=True).sort_values("_run_id", ignore_index=True)


def _record_unrecorded(out: pathlib.Path, chunks: list[int], rows_of) -> None:
    """Record the checksum of each chunk file of ``chunks`` that holds exactly its planned runs but has no record
    (its writer stopped between the file and the record); integrity's own content check expects a grid's layout."""
    import pyarrow.parquet as pq

    man = integrity.read_manifest(out) or {}
    for j in chunks:
        path = chunk_file(out, j)
        if str(j) in man.get("chunks", {}) or not path.exists():
            continue
        try:
            got = pq.read_table(path, columns=["_run_id", "_chunk"]).to_pandas()
        except Exception:  # pyarrow raises several types for a damaged file: recomputed by integrity.verify
            continue
        if got["_run_id"].tolist() == rows_of(j)["_run_id"].tolist() and (got["_chunk"] == j).all():
            integrity.record_chunk(out, j)


def _run_refined(spec, out, plan, inside, shard, progress, log, runner, on_runs) -> SweepResult:
    """A sweep with a [refine] table: its coarse grid (``plan``), then each level planned from the rows before.

    Each level's runs are chunks numbered on from the level before (a level starts a chunk) of at most
    min(chunk_size, coarse runs) runs, the size every chunk is padded to (chunk.run_chunk), so one compiled
    program runs them all; this shard computes its chunks of each level, and stops where a level waits for
    chunks of other shards.
    """
    from funnel_jax.sweep.refine import level_plan

    started, clock = _utc_now(), time.perf_counter()
    cs = min(spec.chunk_size, spec.n_runs)
    i, n = shard or (0, 1)
    old = integrity.read_manifest(out) if out.exists() else None
    before = ((old or {}).get("refine") or {}).get("planned", []) if (old or {}).get("spec_sha256") == spec.digest \
        else []
    levels: list[dict] = []
    rows: list[pd.DataFrame] = []
    skipped: list[int] = []
    first_chunk = first_run = 0
    complete = True
    with runner.session(), contextlib.ExitStack() as stack:
        out.mkdir(parents=True, exist_ok=True)
        call = _Call(spec, out, runner, started, clock)
        stack.callback(call.record)
        t0 = time.perf_counter()
        for level in range(spec.refine.levels + 1):
            if level:
                plan = level_plan(spec, pd.concat(rows, ignore_index=True), level)
                if not len(plan):
                    log(f"refinement level {level}: no cell splits; the map is complete")
                    break
                inside = check_plan(spec, plan)
            k = -(-len(plan) // cs)
            rec = {"level": level, "runs": len(plan), "first_run": first_run, "first_chunk": first_chunk,
                   "chunks": k, "plan_sha256": _plan_digest(plan)}
            if level < len(before) and before[level] != rec:
                raise integrity.DatasetError(
                    f"{out}: refinement level {level} was planned otherwise when it was written ({before[level]}, "
                    f"now {rec}); the code that plans it has changed: choose another --out")
            levels.append(rec)
            _prepare_plan(spec, plan, inside, log, f" of refinement level {level}" if level else "")
            ids = list(range(first_chunk, first_chunk + k))

            def rows_of(j, plan=plan, first=first_chunk):
                return plan.iloc[(j - first) * cs:(j - first + 1) * cs]

            doc = _refined_manifest(spec, levels, False, integrity.read_manifest(out))
            if not _same(integrity.read_manifest(out), doc):
                integrity.write_manifest(out, doc)
            log(f"refinement level {level}: {len(plan)} runs in {k} chunk(s)" if level else
                f"refinement: the coarse grid, {len(plan)} runs in {k} chunk(s), then up to {spec.refine.levels} "
                "levels")
            _record_unrecorded(out, ids, rows_of)
            mine = [j for j in ids if j % n == i]
            skipped += call.compute(mine, rows_of, lambda doc=doc: doc, progress, log, on_runs, f" level {level}")
            good, _ = integrity.verify(out, ids, integrity.read_manifest(out))
            missing = [j for j in ids if j not in good]
            if missing:
                log(f"refinement level {level} waits for chunk(s) {', '.join(map(str, missing[:8]))}"
                    f"{'…' if len(missing) > 8 else ''} of other shards; rerun with --resume once they are written "
                    "to plan the next level")
                complete = False
                break
            rows.append(_read_level(out, ids))
            first_chunk, first_run = first_chunk + k, first_run + len(plan)
        if complete:
            doc = _refined_manifest(spec, levels, True, integrity.read_manifest(out))
            if not _same(integrity.read_manifest(out), doc):
                integrity.write_manifest(out, doc)
    total_runs, total_chunks = sum(lv["runs"] for lv in levels), sum(lv["chunks"] for lv in levels)
    return SweepResult(out, total_runs, total_chunks, sorted(call.done), sorted(skipped), time.perf_counter() - t0,
                       complete, levels)


def load_dataset(out: str | pathlib.Path) -> pd.DataFrame:
    """All finished rows of a sweep directory, sorted by ``_run_id``; every chunk verified.

    Raises:
      FileNotFoundError: no chunk files.
      integrity.DatasetError: a damaged chunk or manifest (:func:`funnel_jax.sweep.integrity.load_verified`).
    """
    return integrity.load_verified(out)
