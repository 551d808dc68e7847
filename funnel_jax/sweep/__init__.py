"""Declarative parameter sweeps: TOML spec → plan → chunked, resumable runs → parquet dataset.

May import the contract, ``model`` and ``sim``; never ``tune``, ``analysis``, ``study``, ``bench`` or ``cli``.
"""
from funnel_jax.sweep.execute import (
    ChunksFailed,
    ExecutorError,
    SweepResult,
    get_executor,
    load_dataset,
    run_sweep,
)
from funnel_jax.sweep.integrity import DatasetError
from funnel_jax.sweep.plan import batch_params, plan_table, pset_hashes
from funnel_jax.sweep.spec import SpecError, SweepSpec, parse_spec

__all__ = [
    "ChunksFailed", "DatasetError", "ExecutorError", "SpecError", "SweepResult", "SweepSpec", "batch_params",
    "get_executor", "load_dataset", "parse_spec", "plan_table", "pset_hashes", "run_sweep",
]
