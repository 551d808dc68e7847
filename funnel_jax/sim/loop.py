"""The closed loop and the stepping loop: the state, the logged row, the result, the fixed-step scan, blocks of runs.

:func:`closed_loop` is the field every loop integrates (the fixed-step scan below, its sampled stage in
funnel_jax.sim.sampled, the error-controlled loop of funnel_jax.sim.adaptive); :class:`LogRecord` and
:class:`RolloutResult` are what every loop returns, rows at t = 0, Δ, …, tf.

The fixed-step loop (:func:`init_carry`, :func:`advance`, :func:`finish`) is one scan for either
control: a :class:`Stage`, chosen once from ``RunConfig.control`` (funnel_jax.sim.rollout.stage_of),
gives its step, its logged row and its end. Structure (two nested scans, so memory is O(batch), not
O(steps)):

  outer scan over the ``n_logs`` log intervals  → emits one :class:`LogRecord`
    inner scan over ``steps_per_log`` steps     → integrates and folds metrics

The trajectory has ``n_logs + 1`` rows at t = 0, Δ, …, tf. A step whose new state is non-finite or
beyond ``MetricParams.blowup`` (or whose τ is non-finite) is rejected: the run freezes at its last good
state and is flagged with the time. This is element-wise, so one diverging member never touches another.
A batch runs in lock-step on one clock; see :class:`Carry` for why the check is applied at the start of
the next step.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax.config import RunConfig
from funnel_jax.model.controllers.base import ControlOutput, Measurement, Reference
from funnel_jax.model.fastmath import heading_trig, libm_sincos
from funnel_jax.model.layout import trailing_params
from funnel_jax.model.plants.base import PlantState
from funnel_jax.params import Params, batch_size, funnel_width, leaf_axes
from funnel_jax.sim.components import Components
from funnel_jax.sim.metrics import MetricsAcc, finalize, init_metrics, mark_divergence, update_metrics

Array = jax.Array


class SimState(NamedTuple):
    """Closed-loop state: plant (6 scalars) and the controller's own state pytree (the paper's: 2 + 18 + 2)."""

    plant: PlantState
    ctrl: object  # the controller's state (funnel law: funnel_jax.model.controllers.funnel.ControllerState)


class LogRecord(NamedTuple):
    """One logged row (one run); stacked along time by the scan."""

    t: Array  # s
    plant: PlantState
    p_d: Array  # (2,) reference, m
    nu: Array  # () the task's funnel width ν, eq (10), m
    out: ControlOutput  # τ, ξ, ξ̇ and the law's signals (funnel law: S, Ṡ, z, ρ̂, θ̂)
    zone: Array  # int, 1..4 (0 when currents are off)


class RolloutResult(NamedTuple):
    """What a rollout returns: logged trajectory, metrics, final state."""

    log: LogRecord  # leaves with leading axis n_logs + 1 (after any batch axis)
    metrics: dict  # name -> scalar (or (B,) for a batch)
    final: SimState


def initial_state(params: Params, comps: Components) -> SimState:
    """Plant at the scenario's initial condition (the plant's own rule), controller at its ``init``."""
    c = comps
    s = c.plant.initial_state(params.scenario, params.vessel)
    dtype = jnp.result_type(params.scenario.x0)
    return SimState(s, c.controller.init(params.controller, dtype))


def closed_loop(
    t: Array, x: SimState, params: Params, cfg: RunConfig, comps: Components, trig: tuple[Array, Array] | None = None,
    at: tuple[Array, Array] | None = None,
) -> tuple[SimState, ControlOutput]:
    """d/dt of the closed-loop state and the controller output at (t, x).

    Order matters only for causality: ṗ (GNSS) does not depend on τ, so it is
    measured first, then the controller acts, then the plant responds. The scenario gives
    the environment (current, disturbances) at (t, x, y); the plant turns it into ṗ and ds/dt.
    comps: the resolved components of cfg (funnel_jax.sim.components.components).
    trig: (cos ψ, sin ψ) of x if the caller has them (trig.heading_trig for a
    whole batch); otherwise jnp.cos / jnp.sin. They reach the controller with the measurement.
    at: a position (x, y) whose zone's current is taken instead of x's own (``current_switch="located"``
    holds the zone of a step's start; funnel_jax.sim.zones). None: x's position.
    """
    c = comps
    sc, s = params.scenario, x.plant
    trig = libm_sincos(s.psi) if trig is None else trig
    px, py = (s.x, s.y) if at is None else at
    env = c.scenario.environment(t, px, py, sc, cfg.current_layout)
    p_dot = c.plant.earth_velocity(s, env, trig)
    meas = Measurement(s.x, s.y, s.psi, s.u, s.r, p_dot[0], p_dot[1], trig[0], trig[1])
    ref = Reference(*c.scenario.reference(t, sc), funnel_width(t, params.metrics))
    out, d_ctrl = c.controller.apply(t, meas, ref, x.ctrl, params.controller)
    d_plant = c.plant.derivative(t, s, out.tau, params.vessel, env, p_dot)
    return SimState(d_plant, d_ctrl), out


def log_row(t: Array, x: SimState, params: Params, cfg: RunConfig, comps: Components, trig=None) -> LogRecord:
    """The logged row of the continuous loop at (t, x): state, reference, funnel width, output and zone (one run)."""
    _, out = closed_loop(t, x, params, cfg, comps, trig)
    scenario = comps.scenario
    zone = scenario.zone(x.plant.x, x.plant.y, cfg.current_layout)
    ref = scenario.reference(t, params.scenario)
    return LogRecord(t, x.plant, ref.p, funnel_width(t, params.metrics), out, jnp.asarray(zone, jnp.int32))



# Runs simulated together by one scan on a CPU; larger batches go through in blocks (lax.map).
# In the trailing layout blocks of 64 … 4096 run at the same rate (results/bench/NOTES.md);
# blocks bound a scan's working set. Accelerators take the whole batch at once.
BLOCK = 512


def in_blocks(fn, params: Params, *per_run, block: int | None = None):
    """``fn(params, *per_run)`` over consecutive blocks of ``block`` runs (``lax.map``), re-joined.

    Batched parameter leaves and every ``per_run`` leaf with a leading axis are cut
    into blocks; shared leaves and scalars (the clock) pass whole. Output leaves
    come back with the batch axis first (a scalar output is taken from the first
    block: it must not depend on the block). Runs when the batch is a multiple of
    ``block`` larger than it; otherwise — and on accelerators, unless ``block`` is
    given — fn is called on the whole batch.
    """
    n = batch_size(params)
    block = block or (BLOCK if jax.default_backend() == "cpu" else None)
    if n is None or block is None or n <= block or n % block:
        return fn(params, *per_run)
    nb = n // block
    p_leaves, p_def = jax.tree_util.tree_flatten(params)
    p_cut = [ax == 0 for ax in leaf_axes(params)]
    r_leaves, r_def = jax.tree_util.tree_flatten(per_run)
    r_cut = [np.ndim(a) > 0 for a in r_leaves]
    split = lambda a: a.reshape((nb, block) + a.shape[1:])  # noqa: E731
    xs = ([split(a) for a, c in zip(p_leaves, p_cut) if c], [split(a) for a, c in zip(r_leaves, r_cut) if c])

    def one(blk):
        pb, rb = iter(blk[0]), iter(blk[1])
        p = jax.tree_util.tree_unflatten(p_def, [next(pb) if c else a for a, c in zip(p_leaves, p_cut)])
        r = jax.tree_util.tree_unflatten(r_def, [next(rb) if c else a for a, c in zip(r_leaves, r_cut)])
        return fn(p, *r)

    out = jax.lax.map(one, xs)
    return jax.tree_util.tree_map(lambda a: a[0] if a.ndim == 1 else a.reshape((n,) + a.shape[2:]), out)


def append_row(rows: LogRecord, last: LogRecord, batched: bool) -> LogRecord:
    """Rows (time leading; the scan's axis) + last row → time axis after any batch axis."""
    if batched:  # the scan stacked time in front of the batch axis
        return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([jnp.moveaxis(a, 0, 1), b[:, None]], 1), rows, last)
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]]), rows, last)


# ---- the fixed-step loop: one scan for either control stage (continuous: funnel_jax.sim.rollout; sampled:
# funnel_jax.sim.sampled), which supplies what a step, a row and the end do ----


class Stage(NamedTuple):
    """What the fixed-step loop does at a step, a logged row and the end; chosen once from ``RunConfig.control``.

    Every function is of one run (``row``, ``final``; the loop maps them over a batch) or of the carry
    in the trailing layout (``step``).

    Attributes:
      init: ``init(p, cfg, comps) -> aux``, the stage's own per-run state at t = 0 (None: none).
      step: ``step(c, t, hot, cfg, comps, dt, norm_steps) -> Carry``: one step from the settled carry ``c``
        at t = k dt, its metrics folded (:func:`fold_step`); ``hot`` the params in the trailing layout.
      row: ``row(t, k, x, aux, p, cfg, comps, trig) -> LogRecord`` at step k.
      final: ``final(t, k, x, trig, acc, aux, p, cfg, comps, norm_steps) -> (LogRecord, metrics dict)``: the
        last row and the named metrics (:func:`final_metrics` and the stage's own).
    """

    init: Callable[..., Any]
    step: Callable[..., Any]
    row: Callable[..., LogRecord]
    final: Callable[..., tuple[LogRecord, dict]]


class Carry(NamedTuple):
    """Scan carry of the fixed-step loop: the shared clock, closed-loop state, metric accumulators.

    All runs of a batch advance in lock-step, so the step counter is one scalar:
    whatever depends only on time and unbatched parameters (the reference path,
    disturbances, current phase, funnel width) is computed once per step for the
    whole batch instead of once per run.

    The divergence check is deferred by one step: a step writes its new state
    unchecked into ``x`` (keeping the state it started from in ``x_prev``), and the
    next step first *settles* it — a state that is non-finite or beyond
    ``blowup``, or that came from a non-finite τ, marks its run diverged at that
    time and is replaced by ``x_prev``. The numbers are those of checking at once;
    the check then reads the stored state instead of recomputing it (docs/reference/numerics.md).
    """

    k: Array  # () int32 step index; t = k dt
    x: SimState  # per run (a leading batch axis for a batch; last inside advance's scan); state at t, not yet settled
    acc: MetricsAcc  # per run
    x_prev: SimState  # per run: the settled state x was stepped from
    tau_bad: Array  # per run, bool: τ of the step that produced x was non-finite
    aux: object = None  # per run: the stage's own state (the sampled loop's sampled.Hold; None in the continuous loop)


def healthy(x: SimState, blowup: Array, batch_ndim: int = 0) -> Array:
    """Finite state within ±blowup (one run, or ``batch_ndim`` trailing batch axes).

    max |x_j| < blowup is that test in one comparison: the maximum propagates NaN and
    inf, and either compares False. Written as a chain of maxima (no reduce op) so
    that XLA:CPU fuses it into one loop.
    """
    parts = [jnp.abs(a[idx]) for a in jax.tree_util.tree_leaves(x)
             for idx in np.ndindex(np.shape(a)[:np.ndim(a) - batch_ndim])]
    m = parts[0]
    for p in parts[1:]:
        m = jnp.maximum(m, p)
    return m < blowup


def norm_steps(cfg: RunConfig) -> np.ndarray:
    """Step index of each norm time (-1 if beyond tf, so it is never matched)."""
    idx = np.round(np.asarray(cfg.norm_times, dtype=np.float64) / cfg.dt).astype(np.int64)
    return np.where(idx <= cfg.n_steps, idx, -1).astype(np.int32)


def per_run(fn, axes, n_shared: int, n_state: int, state_axis: int = 0):
    """``fn(*shared, *state, params)`` mapped over the runs of a batch (``axes`` = batch_axes(params)).

    The first ``n_shared`` arguments (time, step index) are shared; the next
    ``n_state`` carry the batch axis at ``state_axis`` (0, or -1 inside the scan, see
    :func:`advance`), and so do the results. For one run (axes None) fn is returned as is.
    """
    if axes is None:
        return fn
    return jax.vmap(fn, in_axes=(None,) * n_shared + (state_axis,) * n_state + (axes,), out_axes=state_axis)


def _move_batch(c: Carry, src: int, dst: int) -> Carry:
    """The carry with its per-run leaves' batch axis moved from ``src`` to ``dst`` (the clock has none)."""
    move = lambda tree: jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, src, dst), tree)  # noqa: E731
    return Carry(c.k, *move((c.x, c.acc, c.x_prev, c.tau_bad, c.aux)))


def init_carry(params: Params, cfg: RunConfig, comps: Components, stage: Stage, axes=None) -> Carry:
    """Carry at t = 0 (params already cast to cfg.dtype); axes as in :func:`advance`."""
    dtype = jnp.dtype(cfg.dtype)

    def one(p):
        return initial_state(p, comps), init_metrics(dtype, len(cfg.norm_times)), stage.init(p, cfg, comps)

    x, acc, aux = one(params) if axes is None else jax.vmap(one, in_axes=(axes,))(params)
    return Carry(jnp.zeros((), jnp.int32), x, acc, x, jnp.zeros_like(acc.diverged), aux)


def settle(c: Carry, params: Params, cfg: RunConfig) -> Carry:
    """Apply the deferred divergence check to ``c.x`` (see :class:`Carry`); idempotent.

    One run, or a batch in the trailing layout (batch axes last, params by
    layout.trailing_params).
    """
    dtype = jnp.dtype(cfg.dtype)
    t = c.k.astype(dtype) * jnp.asarray(cfg.dt, dtype)
    unhealthy = ~healthy(c.x, params.metrics.blowup, np.ndim(c.tau_bad)) | c.tau_bad
    bad = unhealthy & ~c.acc.diverged & (c.k > 0)  # x(0) is the user's, never rejected

    def reject(c: Carry) -> Carry:
        x = jax.tree_util.tree_map(lambda a, o: jnp.where(bad, o, a), c.x, c.x_prev)
        return c._replace(x=x, acc=mark_divergence(c.acc, bad, t), tau_bad=jnp.zeros_like(c.tau_bad))

    return jax.lax.cond(jnp.any(bad), reject, lambda c: c, c)


def fold_step(frozen: bool, t, k, x, x_stepped, out, acc, mp, dt, norms):
    """State update and metrics of one step from (t, x) with output ``out``: (new x, new acc, τ non-finite).

    ``frozen``: some runs have diverged (mask them: a diverged run keeps its state exactly); otherwise
    every run is live and nothing is masked. mp: MetricParams (trailing layout); norms: :func:`norm_steps`.
    """
    new_acc = update_metrics(acc, t, k, out, funnel_width(t, mp), x.plant, mp, dt, norms, not frozen)
    tau_bad = ~(jnp.isfinite(out.tau[0]) & jnp.isfinite(out.tau[1]))
    if not frozen:  # every run live: no masks
        return x_stepped, new_acc, tau_bad
    live = ~acc.diverged  # a diverged run keeps its state exactly
    x_new = jax.tree_util.tree_map(lambda a, b: jnp.where(live, b, a), x, x_stepped)
    return x_new, new_acc, live & tau_bad


def final_metrics(acc: MetricsAcc, t, k, last: LogRecord, x: SimState, mp, cfg: RunConfig, norms) -> dict:
    """The named metrics of one run at its end (t = k dt): the final sample folded with weight 0, then finalised.

    The final state counts for maxima, crossings and convergence, not for integrals.
    """
    acc = update_metrics(acc, t, k, last.out, last.nu, x.plant, mp, jnp.zeros((), jnp.dtype(cfg.dtype)), norms)
    return finalize(acc, t, cfg.norm_times)


def _interval(hot: Params, params: Params, cfg: RunConfig, comps: Components, stage: Stage, axes):
    """(row, inner): the logged row at a settled carry's time, and the ``cfg.steps_per_log`` steps after it.

    hot: ``params`` in the layout of the scan (the trailing layout for a batch); axes as in :func:`advance`.
    ``row`` returns the batch axis first.
    """
    dtype = jnp.dtype(cfg.dtype)
    dt = jnp.asarray(cfg.dt, dtype)
    norms = jnp.asarray(norm_steps(cfg))
    row_of = per_run(lambda t, k, x, aux, trig, p: stage.row(t, k, x, aux, p, cfg, comps, trig), axes, 2, 3, -1)

    def step(c: Carry, _):
        c = settle(c, hot, cfg)
        t = c.k.astype(dtype) * dt
        return stage.step(c, t, hot, cfg, comps, dt, norms), None

    # A checkpointed (gradient) program compiles the step into the forward, recomputed and transposed
    # scans: one step per iteration there compiles in 3/4 of the time and runs as fast. Each step is
    # rematerialised too (two-level checkpointing): the backward pass of a block stores only the
    # per-step carries and recomputes each step's intermediates just before transposing it, which
    # keeps them in cache; 20 % less CPU time per gradient than storing every step's residuals
    # (results/bench/NOTES.md). Values are unchanged; gradients agree to rounding.
    unroll = GRAD_UNROLL if cfg.checkpoint else UNROLL
    block_step = jax.checkpoint(step) if cfg.checkpoint else step

    def inner(c: Carry) -> Carry:
        return jax.lax.scan(block_step, c, None, length=cfg.steps_per_log, unroll=unroll)[0]

    if cfg.checkpoint:  # backward pass recomputes each block from its starting carry
        inner = jax.checkpoint(inner)

    def row(c: Carry) -> LogRecord:
        r = row_of(c.k.astype(dtype) * dt, c.k, c.x, c.aux, heading_trig(c.x.plant.psi), params)
        if axes is not None:  # rows are returned with the batch axis first
            r = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, -1, 0), r)
        return r

    return row, inner


def advance(carry: Carry, params: Params, cfg: RunConfig, comps: Components, stage: Stage, n_blocks: int,
            axes=None) -> tuple[Carry, LogRecord]:
    """Run ``n_blocks`` log intervals of ``stage``; return the new carry and one row per interval start.

    The inner scan takes ``cfg.steps_per_log`` integration steps; metrics are
    folded in at every step from the controller output at the step's start.

    Args:
      axes: None for one run; ``batch_axes(params)`` for a batch (state and
        accumulators then carry a leading batch axis, the clock is shared; rows
        have time first, then the batch axis).
    """
    # Inside the scan a batch runs in the trailing layout (funnel_jax.model.layout): every
    # per-run quantity is a contiguous row of B values, with no vmap, so no transposes.
    hot = params if axes is None else trailing_params(params)
    row_at, inner = _interval(hot, params, cfg, comps, stage, axes)

    def block(c: Carry, _):
        c = settle(c, hot, cfg)
        row = row_at(c)
        if cfg.truncate_blocks:  # truncated backpropagation through time
            cut = (c.k // cfg.steps_per_log) % cfg.truncate_blocks == 0

            def sg(tree):
                return jax.tree_util.tree_map(lambda a: jnp.where(cut, jax.lax.stop_gradient(a), a), tree)

            # Only the closed-loop state is cut. The running loss integrals (acc, and the sampled loop's hardware
            # accumulators) keep their gradient, so that the truncated gradient is the sum over windows of each
            # window's gradient from its starting state held fixed, and not the last window's alone.
            aux = None if c.aux is None else sg(c.aux)._replace(acc=c.aux.acc)
            c = c._replace(x=sg(c.x), x_prev=sg(c.x_prev), aux=aux)
        return inner(c), row

    if axes is None:
        return jax.lax.scan(block, carry, None, length=n_blocks)
    carry, rows = jax.lax.scan(block, _move_batch(carry, 0, -1), None, length=n_blocks)
    return _move_batch(carry, -1, 0), rows


def frozen_rows(carry: Carry, params: Params, cfg: RunConfig, comps: Components, stage: Stage, axes,
                frozen: Array) -> LogRecord:
    """The rows at every log time of the runs ``frozen`` of a batch (leading layout), from their carry as it is.

    A diverged run's state and stage state never change again (:func:`fold_step`), so these are the rows
    the fixed-step loop logs for it at each log time after its divergence: (n, n_logs, ...). The other
    runs' rows are not meaningful; their state is replaced by a frozen run's before any batch-wide
    branch (heading_trig) can see it.
    """
    dtype = jnp.dtype(cfg.dtype)
    dt = jnp.asarray(cfg.dt, dtype)
    first = jnp.argmax(frozen)

    def held(a):
        mask = frozen.reshape(frozen.shape + (1,) * (a.ndim - 1))
        return jnp.where(mask, a, a[first])

    x, aux = jax.tree_util.tree_map(held, (carry.x, carry.aux))
    row_of = per_run(lambda t, k, x, aux, trig, p: stage.row(t, k, x, aux, p, cfg, comps, trig), axes, 2, 3)
    trig = heading_trig(x.plant.psi)

    def at(j):
        k = (j * cfg.steps_per_log).astype(jnp.int32)
        return row_of(k.astype(dtype) * dt, k, x, aux, trig, params)

    return jax.vmap(at, out_axes=1)(jnp.arange(cfg.n_logs, dtype=jnp.int32))


def finish(carry: Carry, params: Params, cfg: RunConfig, comps: Components, stage: Stage,
           axes=None) -> tuple[LogRecord, dict, SimState]:
    """Final logged row (t = k dt), the named metrics (``stage.final``), the final state; axes as in :func:`advance`."""
    dtype = jnp.dtype(cfg.dtype)
    if axes is None:
        carry = settle(carry, params, cfg)
    else:
        carry = _move_batch(settle(_move_batch(carry, 0, -1), trailing_params(params), cfg), -1, 0)
    t_end = carry.k.astype(dtype) * jnp.asarray(cfg.dt, dtype)
    norms = jnp.asarray(norm_steps(cfg))

    def one(t, k, x, trig, acc, aux, p):
        return stage.final(t, k, x, trig, acc, aux, p, cfg, comps, norms)

    last, metrics = per_run(one, axes, 2, 4)(t_end, carry.k, carry.x, heading_trig(carry.x.plant.psi), carry.acc,
                                             carry.aux, params)
    return last, metrics, carry.x


# Integration steps per iteration of the inner scan. With one, XLA:CPU copies 34 buffers per step
# (the branches' outputs into the carry, the state into x_prev: a while loop keeps each carry slot
# in one buffer); with two it alternates the buffers and 1 copy per iteration is left. Bit for bit
# the same numbers, 1.2x for a batch, 1.3x for one run; more steps compile slower and run no
# faster (results/bench/NOTES.md).
UNROLL = 2
GRAD_UNROLL = 1  # the same inside a checkpointed (gradient) program, see advance

