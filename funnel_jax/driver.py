"""Run a rollout in jitted segments so that long runs show progress and can be stopped.

:func:`run` gives the same numbers as :func:`funnel_jax.rollout.rollout`; it only
splits the outer log scan into segments (at most two compiled lengths) and
drives them from Python, with a tqdm progress bar when asked.
"""
from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
from tqdm import tqdm

from funnel_jax.config import RunConfig
from funnel_jax.params import Params, as_dtype, batch_axes, batch_size
from funnel_jax.rollout import Carry, RolloutResult, advance, finish, init_carry


def _maybe_vmap(fn, batched: bool, in_axes):
    return jax.vmap(fn, in_axes=in_axes) if batched else fn


@functools.partial(jax.jit, static_argnums=(1, 2))
def _init(params: Params, cfg: RunConfig, batched: bool) -> Carry:
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    return _maybe_vmap(lambda p: init_carry(p, cfg), batched, (batch_axes(params),))(params)


@functools.partial(jax.jit, static_argnums=(2, 3, 4))
def _advance(carry: Carry, params: Params, cfg: RunConfig, n_blocks: int, batched: bool):
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    fn = lambda c, p: advance(c, p, cfg, n_blocks)  # noqa: E731
    return _maybe_vmap(fn, batched, (0, batch_axes(params)))(carry, params)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _finish(carry: Carry, params: Params, cfg: RunConfig, batched: bool):
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    fn = lambda c, p: finish(c, p, cfg)  # noqa: E731
    return _maybe_vmap(fn, batched, (0, batch_axes(params)))(carry, params)


def run(
    params: Params,
    cfg: RunConfig,
    *,
    segments: int = 20,
    progress: bool = False,
    desc: str = "simulate",
    on_segment: Callable[[float], None] | None = None,
    stop_when_all_diverged: bool = False,
) -> RolloutResult:
    """Simulate one run or a batch (any leaf with a leading batch axis), in segments.

    Args:
      params: parameters; batched leaves make a batch run.
      cfg: static settings.
      segments: number of outer-scan pieces (progress granularity).
      progress: show a tqdm bar (simulated seconds).
      desc: bar label.
      on_segment: called after each segment with the fraction of the horizon done.
      stop_when_all_diverged: skip the remaining segments once every run has diverged.
        The metrics are exactly those of the full horizon (a diverged run's metrics are
        frozen); the log then ends at the time of the stop. Sweeps use it.
    Returns:
      RolloutResult (leading batch axis on every leaf for a batch).
    """
    batched = batch_size(params) is not None
    n = cfg.n_logs
    seg = max(1, -(-n // max(1, segments)))
    carry = _init(params, cfg, batched)
    pieces = []
    axis = 1 if batched else 0
    with tqdm(total=cfg.tf, unit="sim-s", desc=desc, disable=not progress, leave=False) as bar:
        done = 0
        while done < n:
            m = min(seg, n - done)
            carry, rows = _advance(carry, params, cfg, m, batched)
            jax.block_until_ready(carry)
            pieces.append(rows)
            done += m
            bar.update(m * cfg.log_interval)
            if on_segment is not None:
                on_segment(done / n)
            if stop_when_all_diverged and done < n and bool(jnp.all(carry.acc.diverged)):
                bar.update((n - done) * cfg.log_interval)
                if on_segment is not None:
                    on_segment(1.0)
                break
    last, metrics = _finish(carry, params, cfg, batched)
    last = jax.tree_util.tree_map(lambda a: jnp.expand_dims(a, axis), last)
    log = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a, axis=axis), *pieces, last)
    return RolloutResult(log, metrics, carry.x)
