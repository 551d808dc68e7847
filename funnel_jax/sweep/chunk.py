"""The chunk / executor interface: what an executor computes and how one chunk is simulated.

Both the sweep driver (:mod:`funnel_jax.sweep.execute`) and the executors (the local one there,
:mod:`funnel_jax.sweep.ray_executor`) import this module; neither imports the other at load time.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager as ContextManager
from typing import Protocol

import jax
import numpy as np
import pandas as pd

from funnel_jax.sim.driver import run as run_rollout
from funnel_jax.sweep.plan import batch_params
from funnel_jax.sweep.spec import SweepSpec, segmented

# (chunk index, runs of it simulated so far): partial progress reported by an executor.
Progress = Callable[[int, float], None]


class ExecutorError(RuntimeError):
    """The chosen executor cannot run (Ray not installed, cluster unreachable): nothing was written."""


class ChunksFailed(RuntimeError):
    """Some chunks failed (after the executor's retries); every other chunk of the call is written."""

    def __init__(self, failed: dict[int, str]):
        self.failed = dict(sorted(failed.items()))
        j, why = next(iter(self.failed.items()))
        super().__init__(f"{len(failed)} chunk(s) failed ({', '.join(map(str, self.failed))}); the others are "
                         f"written, rerun with --resume to retry the failed ones. Chunk {j}: {why}")


class Executor(Protocol):
    """Computes chunks; :func:`run_sweep` does everything else.

    ``session()`` connects to (or starts) the compute resources, raising :class:`ExecutorError`
    before anything is written. ``run(spec, jobs, progress)`` computes the ``(chunk index, plan
    rows)`` jobs and yields ``(chunk index, metrics DataFrame, where)`` as each finishes, in any
    order, each chunk once; ``where`` holds the metadata entries that describe the process that
    ran it (``device``, ``jax_version``). It may raise :class:`ChunksFailed` once the others are
    yielded. ``progress``, if given, is called with partial progress of unfinished chunks.
    """

    def session(self) -> ContextManager: ...

    def run(self, spec: SweepSpec, jobs: list[tuple[int, pd.DataFrame]],
            progress: Progress | None) -> Iterator[tuple[int, pd.DataFrame, dict]]: ...


def process_info() -> dict:
    """The metadata entries that describe this process's JAX: ``jax_version`` and ``device``."""
    dev = jax.devices()[0]
    return {"jax_version": jax.__version__, "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}"}


def _segments(spec: SweepSpec) -> tuple:
    """RunConfig with ~20 log intervals when they divide the steps (spec.segmented).

    The log intervals set the granularity of progress and early stop.
    """
    return segmented(spec.cfg)


def run_chunk(spec: SweepSpec, rows: pd.DataFrame, on_progress: Callable[[float], None] | None = None) -> pd.DataFrame:
    """Simulate one chunk (padded to min(chunk_size, n_runs) by repeating its last row); metrics of the real rows."""
    n_real = len(rows)
    pad = min(spec.chunk_size, spec.n_runs) - n_real  # never pad beyond the sweep's own size
    padded = pd.concat([rows, rows.iloc[[-1] * pad]], ignore_index=True) if pad > 0 else rows
    cfg, k = _segments(spec)
    kw = dict(segments=k, stop_when_all_diverged=True, compact=spec.compact,
              on_segment=(lambda f: on_progress(f * n_real)) if on_progress else None)
    params = batch_params(spec, padded)
    if spec.verify is None:
        metrics = run_rollout(params, cfg, **kw).metrics
    else:  # the primary's numbers are those of the plain run; the checks add columns (funnel_jax.sim.verify)
        from funnel_jax.sim.verify import run_verified

        res, checks = run_verified(params, cfg, spec.verify, run=run_rollout, **kw)
        metrics = {**res.metrics, **checks}
    if "control_period" not in spec.columns:  # a spec that sweeps T_c under that name has it as its axis column
        metrics["control_period"] = control_period(params, cfg, len(padded))
    return pd.DataFrame({name: np.asarray(v)[:n_real] for name, v in metrics.items()})


def control_period(params, cfg, n: int) -> np.ndarray:
    """T_c of each of ``n`` runs, s: the sampled loop's controller period (0 means every plant step: dt); NaN
    for continuous control, which has none. A dataset's rows thus name the controller rate they were made at."""
    if cfg.control != "sampled":
        return np.full(n, np.nan)
    tc = np.broadcast_to(np.asarray(params.sensor.control_period, np.float64), (n,))
    return np.where(tc > 0, tc, cfg.dt)
