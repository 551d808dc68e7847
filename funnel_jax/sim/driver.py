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
from jax.sharding import NamedSharding, PartitionSpec
from tqdm import tqdm

from funnel_jax.config import RunConfig, specialise
from funnel_jax.params import Params, as_dtype, batch_axes, batch_size
from funnel_jax.sim.components import components
from funnel_jax.sim.devices import (
    AXIS,
    gather,
    jit,
    leading_specs,
    on_each_device,
    param_specs,
    shard_batch,
    split_batch,
)
from funnel_jax.sim.loop import Carry, RolloutResult, SimState, frozen_rows, in_blocks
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


@functools.partial(jit, static_argnums=(2, 3))
def _frozen_rows(carry: Carry, params: Params, cfg: RunConfig, m, frozen):
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    comps = components(cfg)
    return _spmd(lambda c, p, f: frozen_rows(c, p, cfg, comps, stage_of(cfg), batch_axes(p), f), m, carry, params,
                 frozen)


# How far a compacted batch shrinks (driver.run(compact=True)): its live runs go to a batch of half the size,
# at most this many times, so that at most this many more programs are compiled. A step of the trailing layout
# has a cost per step besides its cost per run, so a batch of an eighth saves little over a quarter.
COMPACT_HALVINGS = 2


def compact_sizes(n_local: int) -> list[int]:
    """The runs per device a compacted batch of ``n_local`` per device steps: n_local, then halved (≥ 2 each)."""
    sizes = [n_local]
    for _ in range(COMPACT_HALVINGS):
        half = -(-sizes[-1] // 2)
        if half < 2 or half == sizes[-1]:
            break
        sizes.append(half)
    return sizes


def _place(c: Carry, m) -> Carry:
    """A host carry on the mesh ``m`` as _advance's outputs lie: runs split over the devices, the clock on each."""
    if m is None:
        return jax.tree_util.tree_map(jnp.asarray, c)
    split, shared = NamedSharding(m, PartitionSpec(AXIS)), NamedSharding(m, PartitionSpec())
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, split if np.ndim(a) else shared), c)


def _runs(params: Params, idx: np.ndarray) -> Params:
    """The runs ``idx`` of a host batch: batched leaves taken, shared leaves as they are."""
    return jax.tree_util.tree_map(lambda a, ax: np.asarray(a)[idx] if ax == 0 else a, params, batch_axes(params))


def _write(store: Carry, idx: np.ndarray, c: Carry, sel: np.ndarray) -> Carry:
    """The host carry ``store`` with its runs ``idx`` set to the runs ``sel`` of ``c`` (the clock c's)."""
    def put(b, v):
        b = np.array(b)
        b[idx] = np.asarray(v)[sel]
        return b

    return Carry(np.asarray(c.k), *jax.tree_util.tree_map(put, tuple(store)[1:], tuple(c)[1:]))


def _run_compacted(params: Params, cfg: RunConfig, seg: int, bar, on_segment,
                   stop_when_all_diverged: bool) -> RolloutResult:
    """:func:`run` of a batch whose diverged runs leave it (``compact=True``); the same numbers.

    The batch steps in lock-step as :func:`run`'s. After a segment whose live runs fit the next smaller
    size of :func:`compact_sizes`, they go on as a batch of that size (padded with copies of one of them)
    and the others leave with their frozen carry; with no live run left nothing more is stepped. A
    lock-step batch's numbers for a run do not depend on its other runs, so each run's carry is that of
    the whole batch; the rows a run that left would have logged are those of its frozen state
    (loop.frozen_rows).
    """
    params, m, n_real = split_batch(params, components(cfg).integrator.splittable)
    host = jax.device_get(params)
    d = 1 if m is None else m.devices.size
    n, n_logs = batch_size(params), cfg.n_logs
    sizes = compact_sizes(n // d)
    carry, sub = _init(params, cfg, True, m), params
    active, real = np.arange(n), np.ones(n, bool)  # the batch's runs stepped, and which of them are not padding
    store = jax.device_get(carry)  # every run's carry where it was last stepped
    left = np.full(n, n_logs)  # the log index from which a run's rows are its frozen state's
    pieces, done = [], 0
    while carry is not None and done < n_logs:
        n_seg = min(seg, n_logs - done)
        carry, rows = _advance(carry, sub, cfg, n_seg, True, m)
        pieces.append((active[real], real, rows, done))
        done += n_seg
        bar.update(n_seg * cfg.log_interval)
        if on_segment is not None:
            on_segment(done / n_logs)
        live = real & ~np.asarray(carry.acc.diverged)
        n_live = int(live.sum())
        if done == n_logs:
            break
        if n_live == 0 and stop_when_all_diverged:
            bar.update((n_logs - done) * cfg.log_interval)
            if on_segment is not None:
                on_segment(1.0)
            break
        if sizes[0] < 2:  # one run per device: a lock-step batch of one has numbers of its own, leave it whole
            continue
        size = next((s for s in reversed(sizes) if s * d >= n_live), sizes[0])
        if n_live and size * d >= len(active):
            continue
        c = jax.device_get(carry)  # the runs that leave: their carry kept, their later rows their frozen state's
        store = _write(store, active[real], c, real)
        left[active[real & ~live]] = done
        if n_live == 0:  # nothing left to step: every later row is a frozen state's, the end is at tf
            store = store._replace(k=np.asarray(n_logs * cfg.steps_per_log, np.int32))
            carry, done = None, n_logs
            break
        keep = np.flatnonzero(live)
        pos = np.concatenate([keep, np.repeat(keep[:1], size * d - len(keep))])
        active, real = active[pos], np.arange(size * d) < len(keep)
        carry = _place(jax.tree_util.tree_map(lambda a: a[pos] if np.ndim(a) else a, c), m)
        sub = _runs(host, active) if m is None else shard_batch(_runs(host, active), m)
    if carry is not None:
        store = _write(store, active[real], jax.device_get(carry), real)
    store = _place(store, m)
    last, metrics, final = _finish(store, params, cfg, True, m)
    log = _assemble(pieces, left, done, store, params, cfg, m, last)
    res = RolloutResult(log, metrics, final)
    return res if m is None else gather(res, n_real)


def _assemble(pieces, left: np.ndarray, done: int, store: Carry, params: Params, cfg: RunConfig, m, last):
    """The log of a compacted batch: each piece's rows at its runs, a run that left from its frozen state on."""
    n = len(left)
    log = None
    for runs, real, rows, j0 in pieces:
        r = jax.device_get(rows)
        if log is None:
            log = jax.tree_util.tree_map(lambda a: np.zeros((n, done) + a.shape[2:], a.dtype), r)
        for b, v in zip(jax.tree_util.tree_leaves(log), jax.tree_util.tree_leaves(r)):
            b[runs, j0:j0 + v.shape[1]] = v[real]
    gone = np.flatnonzero(left < done)
    if gone.size:
        fz = jax.device_get(_frozen_rows(store, params, cfg, m, left < done))
        for b, v in zip(jax.tree_util.tree_leaves(log), jax.tree_util.tree_leaves(fz)):
            for r in gone:
                b[r, left[r]:done] = v[r, left[r]:done]
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([jnp.asarray(a), jnp.expand_dims(b, 1)], 1), log, last)


@functools.partial(jit, static_argnums=(2, 3, 4))
def _finish(carry: Carry, params: Params, cfg: RunConfig, batched: bool, m):
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    comps = components(cfg)
    return _spmd(lambda c, p: finish(c, p, cfg, comps, _axes(p, batched)), m, carry, params)


def _kick_index(kick, cfg: RunConfig) -> int | None:
    """The log index at which ``kick`` applies (checked before any compute)."""
    if kick is None:
        return None
    if cfg.step_control is not None:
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
      compact: a fixed-step batch's diverged runs leave it: once its live runs fit a batch of half the
        size (at most :data:`COMPACT_HALVINGS` times), they go on as one, and once none is left nothing
        more is stepped. Every number is the same as without (the rows of a run that left are those of
        its frozen state), bit for bit; the steps saved are those of the runs that left. No effect on one
        run, on error-controlled steps (whose loop lets a decided run go by itself) or with a kick.
    Returns:
      RolloutResult (leading batch axis on every leaf for a batch).
    """
    batched = batch_size(params) is not None
    cfg = specialise(cfg, params)
    k_kick = _kick_index(kick, cfg)
    if cfg.step_control is not None:  # error-controlled steps (funnel_jax.sim.adaptive): one jitted call
        from funnel_jax.sim import adaptive

        if on_segment is not None:
            on_segment(0.0)
        res = adaptive.run(params, cfg)
        if on_segment is not None:
            on_segment(1.0)
        return res
    n = cfg.n_logs
    seg = max(1, -(-n // max(1, segments)))
    if compact and batched and kick is None:
        with tqdm(total=cfg.tf, unit="sim-s", desc=desc, disable=not progress, leave=False) as bar:
            return _run_compacted(params, cfg, seg, bar, on_segment, stop_when_all_diverged)
    # over the devices (funnel_jax.sim.devices), unless the scheme must stay on one (Solver.splittable)
    params, m, n_real = split_batch(params, components(cfg).integrator.splittable)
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
