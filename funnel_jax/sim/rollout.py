"""Closed-loop rollout: plant + controller stepped with ``lax.scan``, vmapped over batches.

The plant, controller, scenario, integrator, sensor and actuator are the components ``RunConfig``
names, resolved once per rollout into a :class:`~funnel_jax.sim.components.Components` value
(funnel_jax.sim.components) that every stage below is handed; this module only wires them together.

Structure (two nested scans, so memory is O(batch), not O(steps)):
  outer scan over the ``n_logs`` log intervals  → emits one :class:`LogRecord`
    inner scan over ``steps_per_log`` steps     → integrates and folds metrics
The trajectory has ``n_logs + 1`` rows at t = 0, Δ, …, tf.

A step whose new state is non-finite or beyond ``MetricParams.blowup`` (or whose
τ is non-finite) is rejected: the run freezes at its last good state and is
flagged with the time. This is element-wise, so one diverging member never
touches another. A batch (:func:`rollout_batch`) runs in lock-step on one clock;
see :class:`Carry` for why the check is applied at the start of the next step.

Every entry point here (:func:`rollout`, :func:`rollout_batch`, :func:`simulate`,
:func:`simulate_batch`) runs ``stepsize="pi"`` through the error-controlled loop
(funnel_jax.sim.adaptive), as funnel_jax.sim.driver.run does.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax.config import RunConfig, specialise
from funnel_jax.model.controllers.base import ControlOutput
from funnel_jax.model.fastmath import heading_trig, libm_sincos
from funnel_jax.model.layout import trailing_params
from funnel_jax.params import Params, as_dtype, batch_axes, funnel_width
from funnel_jax.sim import adaptive, sampled
from funnel_jax.sim.components import Components, components
from funnel_jax.sim.devices import jit
from funnel_jax.sim.loop import (
    LogRecord,
    RolloutResult,
    SimState,
    append_row,
    closed_loop,
    in_blocks,
    initial_state,
    log_row,
)
from funnel_jax.sim.metrics import (
    MetricsAcc,
    finalize,
    init_metrics,
    mark_divergence,
    update_metrics,
)
from funnel_jax.sim.solvers.base import axpy as _axpy
from funnel_jax.sim.solvers.base import materialise
from funnel_jax.sim.zones import split_at_crossing

Array = jax.Array


def increment(
    t: Array, x: SimState, params: Params, cfg: RunConfig, comps: Components, trig: tuple[Array, Array] | None = None
) -> tuple[SimState, ControlOutput]:
    """The step's increment Δ (new state = x + dt Δ) and the controller output at (t, x).

    The scheme is the resolved integrator ``comps.integrator`` (funnel_jax.sim.solvers); trig:
    (cos ψ, sin ψ) of x, as in closed_loop. The later stages of a multi-stage scheme get
    their heading's trig from heading_trig, as the first stage does, and every stage
    derivative a later stage reads is materialised (the increment's ``keep``,
    funnel_jax.sim.solvers.base.materialise). A scheme whose increment takes no ``keep``
    (``Solver.takes_keep``) gets its later stages' states materialised instead (slower:
    results/bench/NOTES.md, "RK stages").
    """
    integ = comps.integrator
    with_keep = integ.takes_keep

    def field(at):
        def f(tt, xx, tr=None):
            if tr is None:  # a later stage, at x + a dt k
                if not with_keep:
                    xx = materialise(tt, xx)
                tr = heading_trig(xx.plant.psi)
            return closed_loop(tt, xx, params, cfg, comps, tr, at)
        return f

    def step(t0, x0, h, tr, at=None):
        if with_keep:
            return integ.increment(field(at), t0, x0, h, tr, keep=lambda k: materialise(t0, k))
        return integ.increment(field(at), t0, x0, h, tr)

    if cfg.current_switch != "located":
        return step(t, x, cfg.dt, trig)
    # The zone of the step's start held; a step that ends in another zone is redone in two parts at the located
    # crossing (funnel_jax.sim.zones; components() checked the scenario allows it). The output at (t, x) is the
    # first stage's, in x's own zone either way.
    dt = jnp.asarray(cfg.dt, jnp.result_type(t))
    start = (x.plant.x, x.plant.y)
    incr, out = step(t, x, dt, trig, start)
    x1 = _axpy(dt, incr, x)

    def advance(x0, s0, h, at):
        return _axpy(h, step(t + s0, x0, h, heading_trig(x0.plant.psi), at)[0], x0)

    position = lambda xx: (xx.plant.x, xx.plant.y)  # noqa: E731
    zone = lambda xx: comps.scenario.zone(xx.plant.x, xx.plant.y, cfg.current_layout)  # noqa: E731
    x_end = split_at_crossing(advance, x, x1, dt, zone, position)
    return jax.tree_util.tree_map(lambda a, b: (a - b) / dt, x_end, x), out


def _healthy(x: SimState, blowup: Array, batch_ndim: int = 0) -> Array:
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


def _norm_steps(cfg: RunConfig) -> np.ndarray:
    """Step index of each norm time (-1 if beyond tf, so it is never matched)."""
    idx = np.round(np.asarray(cfg.norm_times, dtype=np.float64) / cfg.dt).astype(np.int64)
    return np.where(idx <= cfg.n_steps, idx, -1).astype(np.int32)


def _log_row_sampled(t, k, x: SimState, hold, params: Params, cfg: RunConfig, comps: Components, trig=None,
                     with_hw: bool = False):
    """The logged row of the sampled loop at step k: the true ξ, the τ applied from t on, the held command."""
    trig = libm_sincos(x.plant.psi) if trig is None else trig
    out, _, h, _, sat = sampled.control(t, k, x, hold, params, cfg, comps, trig)
    zone = comps.scenario.zone(x.plant.x, x.plant.y, cfg.current_layout)
    ref = comps.scenario.reference(t, params.scenario)
    row = LogRecord(t, x.plant, ref.p, funnel_width(t, params.metrics), sampled.log_signals(out, h.tau_cmd),
                    jnp.asarray(zone, jnp.int32))
    if with_hw:  # the final sample counts for the maxima (weight 0)
        return row, sampled.update_hw(hold.acc, hold.tau_cmd, h.tau_cmd, sat, jnp.zeros((), jnp.result_type(t)),
                                      sampled.hw_scale(params, cfg, k))
    return row


class Carry(NamedTuple):
    """Scan carry of a rollout: the shared clock, closed-loop state, metric accumulators.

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
    aux: object = None  # per run: the sampled loop's sampled.Hold (None in the continuous loop)


def _per_run(fn, axes, n_shared: int, n_state: int, state_axis: int = 0):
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

    def move(tree):
        return jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, src, dst), tree)

    return Carry(c.k, *move((c.x, c.acc, c.x_prev, c.tau_bad, c.aux)))


def init_carry(params: Params, cfg: RunConfig, comps: Components, axes=None) -> Carry:
    """Carry at t = 0 (params already cast to cfg.dtype); axes as in :func:`advance`."""
    dtype = jnp.dtype(cfg.dtype)

    def one(p):
        aux = sampled.init_hold(p, cfg, comps) if cfg.control == "sampled" else None
        return initial_state(p, comps), init_metrics(dtype, len(cfg.norm_times)), aux

    x, acc, aux = one(params) if axes is None else jax.vmap(one, in_axes=(axes,))(params)
    return Carry(jnp.zeros((), jnp.int32), x, acc, x, jnp.zeros_like(acc.diverged), aux)


def _settle(c: Carry, params: Params, cfg: RunConfig) -> Carry:
    """Apply the deferred divergence check to ``c.x`` (see :class:`Carry`); idempotent.

    One run, or a batch in the trailing layout (batch axes last, params by
    layout.trailing_params).
    """
    dtype = jnp.dtype(cfg.dtype)
    t = c.k.astype(dtype) * jnp.asarray(cfg.dt, dtype)
    unhealthy = ~_healthy(c.x, params.metrics.blowup, np.ndim(c.tau_bad)) | c.tau_bad
    bad = unhealthy & ~c.acc.diverged & (c.k > 0)  # x(0) is the user's, never rejected

    def reject(c: Carry) -> Carry:
        x = jax.tree_util.tree_map(lambda a, o: jnp.where(bad, o, a), c.x, c.x_prev)
        return c._replace(x=x, acc=mark_divergence(c.acc, bad, t), tau_bad=jnp.zeros_like(c.tau_bad))

    return jax.lax.cond(jnp.any(bad), reject, lambda c: c, c)


def advance(carry: Carry, params: Params, cfg: RunConfig, comps: Components, n_blocks: int,
            axes=None) -> tuple[Carry, LogRecord]:
    """Run ``n_blocks`` log intervals; return the new carry and one row per interval start.

    The inner scan takes ``cfg.steps_per_log`` integration steps; metrics are
    folded in at every step from the controller output at the step's start.

    Args:
      axes: None for one run; ``batch_axes(params)`` for a batch (state and
        accumulators then carry a leading batch axis, the clock is shared; rows
        have time first, then the batch axis).
    """
    dtype = jnp.dtype(cfg.dtype)
    dt = jnp.asarray(cfg.dt, dtype)
    norm_steps = jnp.asarray(_norm_steps(cfg))
    # Inside the scan a batch runs in the trailing layout (funnel_jax.model.layout): every
    # per-run quantity is a contiguous row of B values, with no vmap, so no transposes.
    hot = params if axes is None else trailing_params(params)
    if cfg.control == "sampled":
        row_of = _per_run(lambda t, k, x, aux, trig, p: _log_row_sampled(t, k, x, aux, p, cfg, comps, trig),
                          axes, 2, 3, -1)
    else:
        row_of = _per_run(lambda t, x, trig, p: log_row(t, x, p, cfg, comps, trig), axes, 1, 2, -1)

    def fold(frozen: bool):
        """State update and metrics of one step; ``frozen``: some runs have diverged (mask them)."""
        def apply(t, k, x, x_stepped, out, acc):
            new_acc = update_metrics(acc, t, k, out, funnel_width(t, hot.metrics), x.plant, hot.metrics, dt, norm_steps,
                                     not frozen)
            tau_bad = ~(jnp.isfinite(out.tau[0]) & jnp.isfinite(out.tau[1]))
            if not frozen:  # every run live: no masks
                return x_stepped, new_acc, tau_bad
            live = ~acc.diverged  # a diverged run keeps its state exactly
            x_new = jax.tree_util.tree_map(lambda a, b: jnp.where(live, b, a), x, x_stepped)
            return x_new, new_acc, live & tau_bad

        return apply

    def step(c: Carry, _):
        c = _settle(c, hot, cfg)
        t = c.k.astype(dtype) * dt
        incr, out = increment(t, c.x, hot, cfg, comps, heading_trig(c.x.plant.psi))
        x_stepped = _axpy(dt, incr, c.x)
        # The branch is real (masks only once a run has diverged), and its operands are
        # materialised once: XLA:CPU would otherwise recompute the controller inside
        # every fused consumer of τ, ξ and the new state (NOTES: results/bench/NOTES.md).
        out = out._replace(signals={})  # the metrics read τ and ξ only; the law's signals are for the log
        x_new, acc, tau_bad = jax.lax.cond(
            jnp.any(c.acc.diverged), lambda *a: fold(True)(t, c.k, *a), lambda *a: fold(False)(t, c.k, *a),
            c.x, x_stepped, out, c.acc)
        return Carry(c.k + 1, x_new, acc, c.x, tau_bad), None

    def step_sampled(c: Carry, _):
        """One step of the sampled loop (funnel_jax.sim.sampled): sample if due, hold, actuate, integrate the plant."""
        c = _settle(c, hot, cfg)
        t = c.k.astype(dtype) * dt
        trig = heading_trig(c.x.plant.psi)
        out, p_dot, hold, ctrl, sat = sampled.control(t, c.k, c.x, c.aux, hot, cfg, comps, trig)
        incr = sampled.plant_increment(t, c.x, out.tau, hot, cfg, comps, p_dot, trig, (hold.tau_cmd, c.aux.actuator))
        x_stepped = SimState(_axpy(dt, incr, c.x.plant), ctrl)
        out = out._replace(signals={})

        def fold_s(frozen: bool):
            def apply(x, x_stepped, out, acc, old, new, sat):
                x_new, new_acc, tau_bad = fold(frozen)(t, c.k, x, x_stepped, out, acc)
                live = ~acc.diverged if frozen else None
                scale = sampled.hw_scale(hot, cfg, c.k)
                hw = sampled.update_hw(old.acc, old.tau_cmd, new.tau_cmd, sat, dt, scale, live)
                h = new if not frozen else jax.tree_util.tree_map(lambda a, b: jnp.where(live, a, b), new, old)
                return x_new, new_acc, tau_bad, h._replace(acc=hw)
            return apply

        x_new, acc, tau_bad, hold = jax.lax.cond(
            jnp.any(c.acc.diverged), fold_s(True), fold_s(False), c.x, x_stepped, out, c.acc, c.aux, hold, sat)
        return Carry(c.k + 1, x_new, acc, c.x, tau_bad, hold), None

    if cfg.control == "sampled":
        step = step_sampled  # noqa: F811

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

    def block(c: Carry, _):
        c = _settle(c, hot, cfg)
        if cfg.control == "sampled":
            row = row_of(c.k.astype(dtype) * dt, c.k, c.x, c.aux, heading_trig(c.x.plant.psi), params)
        else:
            row = row_of(c.k.astype(dtype) * dt, c.x, heading_trig(c.x.plant.psi), params)
        if axes is not None:  # rows are returned with the batch axis first
            row = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, -1, 0), row)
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


def finish(carry: Carry, params: Params, cfg: RunConfig, comps: Components, axes=None) -> tuple[LogRecord, dict]:
    """Final logged row (t = k dt) and the named metrics; axes as in :func:`advance`.

    The final state counts for maxima, crossings and convergence, not for integrals.
    """
    dtype = jnp.dtype(cfg.dtype)
    if axes is None:
        carry = _settle(carry, params, cfg)
    else:
        carry = _move_batch(_settle(_move_batch(carry, 0, -1), trailing_params(params), cfg), -1, 0)
    t_end = carry.k.astype(dtype) * jnp.asarray(cfg.dt, dtype)
    norm_steps = jnp.asarray(_norm_steps(cfg))

    if cfg.control == "sampled":
        def one_s(t, k, x, trig, acc, aux, p):
            last, hw = _log_row_sampled(t, k, x, aux, p, cfg, comps, trig, with_hw=True)
            acc = update_metrics(acc, t, k, last.out, last.nu, x.plant, p.metrics, jnp.zeros((), dtype), norm_steps)
            return last, {**finalize(acc, t, cfg.norm_times), **sampled.finalize_hw(hw)}

        last, metrics = _per_run(one_s, axes, 2, 4)(t_end, carry.k, carry.x, heading_trig(carry.x.plant.psi),
                                                     carry.acc, carry.aux, params)
        return last, metrics, carry.x

    def one(t, k, x, trig, acc, p):
        last = log_row(t, x, p, cfg, comps, trig)
        acc = update_metrics(acc, t, k, last.out, last.nu, x.plant, p.metrics, jnp.zeros((), dtype), norm_steps)
        return last, finalize(acc, t, cfg.norm_times)

    trig = heading_trig(carry.x.plant.psi)
    last, metrics = _per_run(one, axes, 2, 3)(t_end, carry.k, carry.x, trig, carry.acc, params)
    return last, metrics, carry.x


def _rollout(params: Params, cfg: RunConfig, axes) -> RolloutResult:
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    comps = components(cfg)  # resolved once; every stage below is handed this value
    carry, rows = advance(init_carry(params, cfg, comps, axes), params, cfg, comps, cfg.n_logs, axes)
    last, metrics, final = finish(carry, params, cfg, comps, axes)
    return RolloutResult(append_row(rows, last, axes is not None), metrics, final)


def _error_controlled(params: Params, cfg: RunConfig) -> RolloutResult:
    """The run of ``stepsize != "constant"``: funnel_jax.sim.adaptive's, the same program as driver.run's.

    Concrete values run adaptive.run (jitted, over the devices); traced ones (inside a user's jit, vmap or
    jvp) adaptive.rollout, its traceable form. Forward mode only (a while loop): reverse mode is refused
    here when the parameters carry JAX's linearisation tracer (grad or vjp of a function that calls this
    one); where a jit stands between them, JAX's own ValueError on the while loop's transpose says the
    same, before any compute.
    """
    leaves = jax.tree_util.tree_leaves(params)
    if any(type(a).__name__ == "LinearizeTracer" for a in leaves):
        raise ValueError(f"stepsize={cfg.stepsize!r} runs the error-controlled loop (funnel_jax.sim.adaptive), a "
                         "while loop, which has no reverse-mode derivative (grad, vjp): differentiate with "
                         "stepsize='constant', or in forward mode (jax.jvp, jax.jacfwd)")
    if any(isinstance(a, jax.core.Tracer) for a in leaves):
        return adaptive.rollout(params, cfg)
    return adaptive.run(params, cfg)


def rollout(params: Params, cfg: RunConfig) -> RolloutResult:
    """Simulate one closed-loop run from t = 0 to cfg.tf (pure; jit/vmap/grad it).

    ``stepsize="pi"`` runs the error-controlled loop (funnel_jax.sim.adaptive.run, as driver.run):
    jit, vmap and forward-mode derivatives work, reverse mode is refused (ValueError).

    Args:
      params: one run's parameters (every leaf canonical shape); cast to cfg.dtype.
      cfg: static settings.
    Returns:
      RolloutResult whose log leaves have leading length cfg.n_logs + 1.
    """
    if cfg.stepsize != "constant":
        return _error_controlled(params, cfg)
    return _rollout(params, cfg, None)


# Integration steps per iteration of the inner scan. With one, XLA:CPU copies 34 buffers per step
# (the branches' outputs into the carry, the state into x_prev: a while loop keeps each carry slot
# in one buffer); with two it alternates the buffers and 1 copy per iteration is left. Bit for bit
# the same numbers, 1.2x for a batch, 1.3x for one run; more steps compile slower and run no
# faster (results/bench/NOTES.md).
UNROLL = 2
GRAD_UNROLL = 1  # the same inside a checkpointed (gradient) program, see advance

def rollout_batch(params: Params, cfg: RunConfig) -> RolloutResult:
    """Simulate a batch in lock-step (pure; jit/grad it): any leaf may carry a leading batch axis.

    Same numbers as ``jax.vmap(rollout)`` but faster: the clock and everything
    that depends only on time and shared parameters is computed once per step.
    Leaves without a batch axis are shared by all members; every result leaf gets
    a leading batch axis. Batches of several ``loop.BLOCK`` runs go through in blocks.
    ``stepsize="pi"`` runs the error-controlled loop, as :func:`rollout`.
    """
    if cfg.stepsize != "constant":
        return _error_controlled(params, cfg)
    return in_blocks(lambda p: _rollout(p, cfg, batch_axes(p)), params)


_rollout_jit = jit(rollout, static_argnums=1)
_rollout_batch_jit = jit(rollout_batch, static_argnums=1)


def simulate(params: Params, cfg: RunConfig) -> RolloutResult:
    """Jitted :func:`rollout` of one run (cfg specialised to the values, see config.specialise).

    ``stepsize="pi"``: the error-controlled run (funnel_jax.sim.adaptive.run, as driver.run).
    """
    if cfg.stepsize != "constant":
        return _error_controlled(params, cfg)
    return _rollout_jit(params, specialise(cfg, params))


def simulate_batch(params: Params, cfg: RunConfig) -> RolloutResult:
    """Jitted :func:`rollout_batch`: any leaf of ``params`` may carry a leading batch axis.

    Leaves without a batch axis are shared by all members. Every result leaf gets
    a leading batch axis. Sharded inputs (funnel_jax.sim.devices.shard_batch) run sharded.
    ``stepsize="pi"``: the error-controlled run (funnel_jax.sim.adaptive.run, as driver.run).
    """
    if cfg.stepsize != "constant":
        return _error_controlled(params, cfg)
    return _rollout_batch_jit(params, specialise(cfg, params))
