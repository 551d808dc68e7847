"""Sweeps on a Ray cluster: ``funnel-jax sweep SPEC --executor ray [--address ADDR]``.

Each chunk of the plan is one Ray task. A worker process runs the same jitted chunk
function as the local executor (:func:`funnel_jax.sweep.chunk.run_chunk`; it compiles once
per worker process and chunk shape) and returns the chunk's metrics; the driver writes the
chunk file atomically, once, into the dataset directory on its own machine. So workers need
no shared filesystem, a retried task cannot write a chunk twice, and ``--resume``, metadata
and rows are those of the local executor. The metadata's ``device`` and ``jax_version`` are
the worker's.

A task asks for one CPU, and for one GPU when the cluster has GPUs. Tasks that raise or whose
worker or node dies are retried (``max_retries``); a chunk that still fails is reported by
:class:`~funnel_jax.sweep.chunk.ChunksFailed` after every other chunk is written. An
interrupt (Ctrl-C) on the driver cancels the unfinished tasks and is re-raised; written
chunks stay. Every node needs funnel-jax (the driver's version) and its dependencies installed.

Ray is optional (``pip install 'funnel-jax[ray]'``); this module is imported only when the Ray
executor is chosen.

Test hook: with ``FUNNEL_JAX_TEST_KILL_WORKER_ONCE=DIR`` in the driver's environment, the first
attempt of every chunk kills its worker process (``os._exit``) after the chunk's first segment,
leaving a marker ``DIR/chunk-NNNNNN.killed`` (DIR must be visible to the workers); the retry,
seeing the marker, runs normally. The tests use it to check that lost tasks are retried.
"""
from __future__ import annotations

import contextlib
import os
import pathlib
import warnings
from collections.abc import Iterator
from contextlib import AbstractContextManager as ContextManager

import pandas as pd

from funnel_jax import __version__
from funnel_jax.sweep.chunk import (
    ChunksFailed,
    ExecutorError,
    Progress,
    process_info,
    run_chunk,
)
from funnel_jax.sweep.spec import SweepSpec

try:
    import ray
except ModuleNotFoundError as e:
    if e.name != "ray":
        raise
    raise ExecutorError("the Ray executor needs Ray, which is not installed: pip install 'funnel-jax[ray]'") from None

KILL_HOOK = "FUNNEL_JAX_TEST_KILL_WORKER_ONCE"
POLL_S = 0.5  # how often the driver looks at finished tasks and progress


@ray.remote(num_cpus=0)
class _ProgressBoard:
    """Latest number of simulated runs of each running chunk, reported by the workers."""

    def __init__(self):
        self.runs: dict[int, float] = {}

    def report(self, j: int, runs: float) -> None:
        self.runs[j] = runs

    def read(self) -> dict[int, float]:
        return dict(self.runs)


def _die_once(kill_dir: str, j: int) -> None:
    marker = pathlib.Path(kill_dir) / f"chunk-{j:06d}.killed"
    if not marker.exists():
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(f"{os.getpid()}\n")
        os._exit(1)


def _chunk_task(spec: SweepSpec, rows: pd.DataFrame, j: int, board, kill_dir: str | None):
    """Worker body: the chunk's metrics and what ran them."""
    report = None
    if board is not None or kill_dir:
        def report(runs: float) -> None:
            if kill_dir:
                _die_once(kill_dir, j)
            if board is not None:
                board.report.remote(j, runs)
    metrics = run_chunk(spec, rows, on_progress=report)
    return metrics, {**process_info(), "funnel_jax_version": __version__}


class RayExecutor:
    """Each chunk a Ray task; the driver (this process) writes the results.

    Args:
      address: the cluster, as for ``ray.init`` ("auto", "HOST:PORT", "local" for a new local instance);
        None: ``RAY_ADDRESS``, else a cluster started by ``ray start`` on this machine, else a new
        local instance (stopped again at the end). Ignored if Ray is already initialised here.
      max_retries: further attempts of a chunk whose task raised or whose worker died.
    """

    def __init__(self, address: str | None = None, max_retries: int = 3):
        if max_retries < 0:
            raise ValueError(f"max_retries={max_retries} must be ≥ 0")
        self.address = address
        self.max_retries = max_retries

    @contextlib.contextmanager
    def _session(self):
        if ray.is_initialized():  # e.g. a notebook or a test that set Ray up itself
            yield
            return
        kwargs = {"include_dashboard": False} if self.address in (None, "local") else {}
        try:
            with warnings.catch_warnings():
                # Ray starts its processes with fork + exec (subprocess), which JAX's fork hook flags
                # as a risk for its threads; nothing runs between the two, so the warning is moot.
                warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
                ray.init(address=self.address, **kwargs)
        except (ConnectionError, ValueError) as e:
            where = f"at {self.address!r}" if self.address else "(no --address)"
            raise ExecutorError(f"cannot start or reach a Ray cluster {where}: {e}") from None
        try:
            yield
        finally:
            ray.shutdown()

    def session(self) -> ContextManager:
        return self._session()

    def run(self, spec: SweepSpec, jobs: list[tuple[int, pd.DataFrame]],
            progress: Progress | None) -> Iterator[tuple[int, pd.DataFrame, dict]]:
        if not jobs:
            return
        gpu = ray.cluster_resources().get("GPU", 0) >= 1
        task = ray.remote(_chunk_task)
        opts = {"num_cpus": 1, "num_gpus": 1 if gpu else 0, "max_retries": self.max_retries, "retry_exceptions": True}
        board = _ProgressBoard.remote() if progress else None
        kill_dir = os.environ.get(KILL_HOOK) or None
        spec_ref = ray.put(spec)
        chunk_of = {
            task.options(name=f"{spec.name}/chunk-{j:06d}", **opts).remote(spec_ref, rows, j, board, kill_dir): j
            for j, rows in jobs}
        pending = list(chunk_of)
        failed: dict[int, str] = {}
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=len(pending), timeout=POLL_S, fetch_local=True)
                for ref in ready:
                    j = chunk_of.pop(ref)
                    try:
                        metrics, where = ray.get(ref)
                    except ray.exceptions.RayError as e:
                        failed[j] = f"failed after {self.max_retries} retries: {e}"
                        continue
                    if where.pop("funnel_jax_version") != __version__:
                        failed[j] = (f"the worker runs another funnel-jax version than the driver ({__version__}); "
                                     "install the same one on every node")
                        continue
                    yield j, metrics, where
                if board is not None and pending:
                    running = set(chunk_of.values())
                    for j, runs in ray.get(board.read.remote()).items():
                        if j in running:
                            progress(j, runs)
        finally:
            for ref in pending:  # an interrupt, or the caller stopped: cancel what is left
                ray.cancel(ref, force=True)
            if board is not None:
                ray.kill(board)
        if failed:
            raise ChunksFailed(failed)
