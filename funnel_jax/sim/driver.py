"""Run a rollout in jitted segments so that long runs show progress and can be stopped.

:func:`run` gives the same numbers as :func:`funnel_jax.sim.rollout.rollout`; it only
splits the outer log scan into segments (at most two compiled lengths; a kick, which
ends a segment at its time, can add two more) and drives them from Python, with a tqdm
progress bar when asked.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from funnel_jax.config import RunConfig, specialise
from funnel_jax.params import Params, as_dtype, batch_axes, batch_size
from funnel_jax.sim.components import components
from funnel_jax.sim.devices import (
    gather,
    jit,
    leading_specs,
    on_each_device,
    param_specs,
    split_batch,
)
from funnel_jax.sim.loop import Carry, RolloutResult, SimState, advance_live, in_blocks
from funnel_jax.sim.rollout import advance, finish, init_carry, stage_of


def _axes(params: Params, batched: bool):
    return batch_axes(params) if batched else None


def _spmd(fn, m, *args):
    """fn(*args) as is, or on every device of mesh ``m`` on its slice of the batch (funnel_jax.sim.devices)."""
    if m is None:
        return fn(*args)
    specs = [param_specs(a) if isinstance(a, Params) else leading_specs(a) for a in args]
    return on_each_device(fn, m, tuple(specs))(*args)


@functools.partial(jit, static_argnums=(1, 2, 3))
def _init(params: Params, cfg: RunConfig, batched: bool, m) -> Carry:
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    comps = components(cfg)  # resolved once per trace, handed to every stage
    return _spmd(lambda p: init_carry(p, cfg, comps, _axes(p, batched)), m, params)


@functools.partial(jit, static_argnums=(2, 3, 4, 5))
def _advance(carry: Carry, params: Params, cfg: RunConfig, n_blocks: int, batched: bool, m):
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    comps = components(cfg)

    def local(c, p):
        c, rows = advance(c, p, cfg, comps, n_blocks, _axes(p, batched))
        if batched:  # the scan stacks time first; results put the batch axis first
            rows = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, 1), rows)
        return c, rows

    if batched:  # large batches in blocks of loop.BLOCK runs (loop.in_blocks)
        return _spmd(lambda c, p: in_blocks(lambda q, d: local(d, q), p, c), m, carry, params)
    return _spmd(local, m, carry, params)


@functools.partial(jit, static_argnums=(2, 3, 4, 5))
def _advance_live(carry: Carry, params: Params, cfg: RunConfig, n_blocks: int, block: int, m):
    """_advance of a batch, stepping only its runs not yet diverged (loop.advance_live)."""
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    comps = components(cfg)

    def local(c, p):
        c, rows = advance_live(c, p, cfg, comps, stage_of(cfg), n_blocks, block)
        return c, jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, 1), rows)

    return _spmd(local, m, carry, params)


# Runs per block of a batch that leaves its diverged runs behind (driver.run(compact=True)): the work of a
# segment is that of the blocks holding a live run, so smaller blocks leave less behind; below about 32 runs
# the trailing layout's step costs more per run.
COMPACT_BLOCK = 32


@functools.partial(jit, static_argnums=(2, 3, 4))
def _finish(carry: Carry, params: Params, cfg: RunConfig, batched: bool, m):
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    comps = components(cfg)
    return _spmd(lambda c, p: finish(c, p, cfg, comps, _axes(p, batched)), m, carry, params)


def _kick_index(kick, cfg: RunConfig) -> int | None:
    """The log index at which ``kick`` applies (checked before any compute)."""
    if kick is None:
        return None
    if cfg.stepsize != "constant":
        raise ValueError("kick: a mid-run perturbation needs fixed steps (stepsize = 'constant')")
    t_kick = kick[0]
    if isinstance(t_kick, bool) or not isinstance(t_kick, (int, float)) or not 0.0 <= t_kick < cfg.tf:
        raise ValueError(f"kick time {t_kick!r} must be a number in [0, tf) = [0, {cfg.tf:g}) s")
    k = kick_log_index(t_kick, cfg)
    if k >= cfg.n_logs:
        raise ValueError(f"kick time {t_kick:g} s: the run logs every {cfg.log_interval:g} s, so its first log time "
                         f"at or after it is tf = {cfg.tf:g} s, where nothing is left to kick; choose an earlier "
                         "time or a shorter log_interval")
    return k


def kick_log_index(t_kick: float, cfg: RunConfig) -> int:
    """Index of the first log time ≥ t_kick (the log time k · log_interval at which a kick applies)."""
    return math.ceil(t_kick / cfg.log_interval - 1e-9)


@functools.partial(jit, static_argnums=1)
def _kicked(carry: Carry, fn) -> Carry:
    """The carry with its state replaced by fn(state) (the settled state it came from too)."""
    x = fn(carry.x)
    return carry._replace(x=x, x_prev=fn(carry.x_prev))


def run(
    params: Params,
    cfg: RunConfig,
    *,
    segments: int = 20,
    progress: bool = False,
    desc: str = "simulate",
    on_segment: Callable[[float], None] | None = None,
    stop_when_all_diverged: bool = False,
    kick: tuple[float, Callable[[SimState], SimState]] | None = None,
    compact: bool = False,
    block: int | None = None,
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
      kick: ``(t_kick, fn)``: the closed-loop state at the first log time ≥ t_kick (s, 0 ≤ t_kick
        < tf) is replaced by ``fn(state)`` before the run goes on (the mid-run chaos probe of
        funnel_jax.sim.verify). Up to that time the numbers are the unkicked run's, bit for bit;
        the metrics are not touched by the kick itself. Fixed-step runs only.
      compact: a fixed-step batch leaves its diverged runs behind: each segment steps its runs not yet
        diverged, gathered into the first blocks of ``block`` runs, and logs the others from their frozen
        state (funnel_jax.sim.loop.advance_live). Every number is the same as without, bit for bit; the
        steps of the diverged runs after their divergence are saved. No effect on one run or on
        error-controlled steps (whose loop lets a decided run go by itself).
      block: runs per block with ``compact`` (≥ 1; default :data:`COMPACT_BLOCK`).
    Returns:
      RolloutResult (leading batch axis on every leaf for a batch).
    """
    if block is not None and (isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1):
        raise ValueError(f"block={block!r} must be an integer ≥ 1 (runs per block of a compacted batch)")
    batched = batch_size(params) is not None
    cfg = specialise(cfg, params)
    k_kick = _kick_index(kick, cfg)
    if cfg.stepsize != "constant":  # error-controlled steps (funnel_jax.sim.adaptive): one jitted call
        from funnel_jax.sim import adaptive

        if on_segment is not None:
            on_segment(0.0)
        res = adaptive.run(params, cfg)
        if on_segment is not None:
            on_segment(1.0)
        return res
    # over the devices (funnel_jax.sim.devices), unless the scheme must stay on one (Solver.splittable)
    params, m, n_real = split_batch(params, components(cfg).integrator.splittable)
    n = cfg.n_logs
    seg = max(1, -(-n // max(1, segments)))
    carry = _init(params, cfg, batched, m)
    pieces = []
    axis = 1 if batched else 0
    with tqdm(total=cfg.tf, unit="sim-s", desc=desc, disable=not progress, leave=False) as bar:
        done = 0
        while done < n:
            n_seg = min(seg, n - done)
            if k_kick is not None and done < k_kick < done + n_seg:  # a segment ends at the kick
                n_seg = k_kick - done
            if k_kick is not None and done == k_kick:
                carry = _kicked(carry, kick[1])
            if compact and batched:
                carry, rows = _advance_live(carry, params, cfg, n_seg, int(block or COMPACT_BLOCK), m)
            else:
                carry, rows = _advance(carry, params, cfg, n_seg, batched, m)
            jax.block_until_ready(carry)
            pieces.append(rows)
            done += n_seg
            bar.update(n_seg * cfg.log_interval)
            if on_segment is not None:
                on_segment(done / n)
            if stop_when_all_diverged and done < n and bool(jnp.all(carry.acc.diverged)):
                bar.update((n - done) * cfg.log_interval)
                if on_segment is not None:
                    on_segment(1.0)
                break
    last, metrics, final = _finish(carry, params, cfg, batched, m)
    last = jax.tree_util.tree_map(lambda a: jnp.expand_dims(a, axis), last)
    log = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a, axis=axis), *pieces, last)
    res = RolloutResult(log, metrics, final)
    if m is not None:  # drop the padding, gather to one device
        res = gather(res, n_real)
    return res
