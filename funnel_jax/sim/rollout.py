"""Closed-loop rollout: plant + controller stepped with ``lax.scan``, vmapped over batches.

The plant, controller, scenario, integrator, sensor and actuator are the components ``RunConfig``
names, resolved once per rollout into a :class:`~funnel_jax.sim.components.Components` value
(funnel_jax.sim.components) that every stage below is handed; this module only wires them together.

The stepping loop is funnel_jax.sim.loop's fixed-step scan; this module gives it the continuous
loop's stage (:data:`CONTINUOUS`: the controller evaluated at every integrator stage, its states
integrated with the plant's), and :func:`stage_of` chooses that or the sampled loop's
(funnel_jax.sim.sampled.STAGE) once from ``RunConfig.control``. A batch (:func:`rollout_batch`)
runs in lock-step on one clock (funnel_jax.sim.loop.Carry).

Every entry point here (:func:`rollout`, :func:`rollout_batch`, :func:`simulate`,
:func:`simulate_batch`) runs a ``step_control`` (``stepsize="pi"``) through the error-controlled
loop (funnel_jax.sim.adaptive), as funnel_jax.sim.driver.run does.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from funnel_jax.config import RunConfig, specialise
from funnel_jax.model.controllers.base import ControlOutput
from funnel_jax.model.fastmath import heading_trig
from funnel_jax.params import Params, as_dtype, batch_axes
from funnel_jax.sim import adaptive, loop, sampled
from funnel_jax.sim.components import Components, components
from funnel_jax.sim.devices import jit
from funnel_jax.sim.loop import (
    Carry,
    LogRecord,
    RolloutResult,
    SimState,
    Stage,
    append_row,
    closed_loop,
    final_metrics,
    fold_step,
    in_blocks,
    log_row,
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


def _step(c: Carry, t, hot: Params, cfg: RunConfig, comps: Components, dt, norms) -> Carry:
    """One step of the continuous loop from the settled carry (funnel_jax.sim.loop.Stage.step)."""
    incr, out = increment(t, c.x, hot, cfg, comps, heading_trig(c.x.plant.psi))
    x_stepped = _axpy(dt, incr, c.x)
    # The branch is real (masks only once a run has diverged), and its operands are
    # materialised once: XLA:CPU would otherwise recompute the controller inside
    # every fused consumer of τ, ξ and the new state (NOTES: results/bench/NOTES.md).
    out = out._replace(signals={})  # the metrics read τ and ξ only; the law's signals are for the log
    mp = hot.metrics
    x_new, acc, tau_bad = jax.lax.cond(
        jnp.any(c.acc.diverged), lambda *a: fold_step(True, t, c.k, *a, mp, dt, norms),
        lambda *a: fold_step(False, t, c.k, *a, mp, dt, norms), c.x, x_stepped, out, c.acc)
    return Carry(c.k + 1, x_new, acc, c.x, tau_bad)


def _row(t, k, x: SimState, aux, p: Params, cfg: RunConfig, comps: Components, trig=None) -> LogRecord:
    return log_row(t, x, p, cfg, comps, trig)


def _final(t, k, x: SimState, trig, acc, aux, p: Params, cfg: RunConfig, comps: Components, norms):
    last = log_row(t, x, p, cfg, comps, trig)
    return last, final_metrics(acc, t, k, last, x, p.metrics, cfg, norms)


CONTINUOUS = Stage(lambda p, cfg, comps: None, _step, _row, _final)
"""The continuous loop's stage of the fixed-step loop (``RunConfig(control="continuous")``)."""


def stage_of(cfg: RunConfig) -> Stage:
    """The stage of the fixed-step loop that ``cfg.control`` selects: :data:`CONTINUOUS` or sampled.STAGE."""
    return sampled.STAGE if cfg.control == "sampled" else CONTINUOUS


def init_carry(params: Params, cfg: RunConfig, comps: Components, axes=None) -> Carry:
    """The fixed-step loop's carry at t = 0 for ``cfg`` (funnel_jax.sim.loop.init_carry of its stage)."""
    return loop.init_carry(params, cfg, comps, stage_of(cfg), axes)


def advance(carry: Carry, params: Params, cfg: RunConfig, comps: Components, n_blocks: int,
            axes=None) -> tuple[Carry, LogRecord]:
    """``n_blocks`` log intervals of the fixed-step loop for ``cfg`` (funnel_jax.sim.loop.advance of its stage)."""
    return loop.advance(carry, params, cfg, comps, stage_of(cfg), n_blocks, axes)


def finish(carry: Carry, params: Params, cfg: RunConfig, comps: Components, axes=None):
    """The last row, the metrics and the final state (funnel_jax.sim.loop.finish of the stage of ``cfg``)."""
    return loop.finish(carry, params, cfg, comps, stage_of(cfg), axes)


def _rollout(params: Params, cfg: RunConfig, axes) -> RolloutResult:
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    comps = components(cfg)  # resolved once; every stage below is handed this value
    stage = stage_of(cfg)  # chosen once
    carry, rows = loop.advance(loop.init_carry(params, cfg, comps, stage, axes), params, cfg, comps, stage, cfg.n_logs,
                               axes)
    last, metrics, final = loop.finish(carry, params, cfg, comps, stage, axes)
    return RolloutResult(append_row(rows, last, axes is not None), metrics, final)


def _error_controlled(params: Params, cfg: RunConfig) -> RolloutResult:
    """The run of a ``step_control``: funnel_jax.sim.adaptive's, the same program as driver.run's.

    Concrete values run adaptive.run (jitted, over the devices); traced ones (inside a user's jit, vmap or
    jvp) adaptive.rollout, its traceable form. Forward mode only (a while loop): reverse mode is refused
    here when the parameters carry JAX's linearisation tracer (grad or vjp of a function that calls this
    one); where a jit stands between them, JAX's own ValueError on the while loop's transpose says the
    same, before any compute.
    """
    leaves = jax.tree_util.tree_leaves(params)
    if any(type(a).__name__ == "LinearizeTracer" for a in leaves):
        raise ValueError("stepsize='pi' runs the error-controlled loop (funnel_jax.sim.adaptive), a "
                         "while loop, which has no reverse-mode derivative (grad, vjp): differentiate with "
                         "stepsize='constant', or in forward mode (jax.jvp, jax.jacfwd)")
    if any(isinstance(a, jax.core.Tracer) for a in leaves):
        return adaptive.rollout(params, cfg)
    return adaptive.run(params, cfg)


def rollout(params: Params, cfg: RunConfig) -> RolloutResult:
    """Simulate one closed-loop run from t = 0 to cfg.tf (pure; jit/vmap/grad it).

    A ``step_control`` (``stepsize="pi"``) runs the error-controlled loop (funnel_jax.sim.adaptive.run, as driver.run):
    jit, vmap and forward-mode derivatives work, reverse mode is refused (ValueError).

    Args:
      params: one run's parameters (every leaf canonical shape); cast to cfg.dtype.
      cfg: static settings.
    Returns:
      RolloutResult whose log leaves have leading length cfg.n_logs + 1.
    """
    if cfg.step_control is not None:
        return _error_controlled(params, cfg)
    return _rollout(params, cfg, None)


def rollout_batch(params: Params, cfg: RunConfig) -> RolloutResult:
    """Simulate a batch in lock-step (pure; jit/grad it): any leaf may carry a leading batch axis.

    Same numbers as ``jax.vmap(rollout)`` but faster: the clock and everything
    that depends only on time and shared parameters is computed once per step.
    Leaves without a batch axis are shared by all members; every result leaf gets
    a leading batch axis. Batches of several ``loop.BLOCK`` runs go through in blocks.
    A ``step_control`` (``stepsize="pi"``) runs the error-controlled loop, as :func:`rollout`.
    """
    if cfg.step_control is not None:
        return _error_controlled(params, cfg)
    return in_blocks(lambda p: _rollout(p, cfg, batch_axes(p)), params)


_rollout_jit = jit(rollout, static_argnums=1)
_rollout_batch_jit = jit(rollout_batch, static_argnums=1)


def simulate(params: Params, cfg: RunConfig) -> RolloutResult:
    """Jitted :func:`rollout` of one run (cfg specialised to the values, see config.specialise).

    A ``step_control`` (``stepsize="pi"``): the error-controlled run (funnel_jax.sim.adaptive.run, as driver.run).
    """
    if cfg.step_control is not None:
        return _error_controlled(params, cfg)
    return _rollout_jit(params, specialise(cfg, params))


def simulate_batch(params: Params, cfg: RunConfig) -> RolloutResult:
    """Jitted :func:`rollout_batch`: any leaf of ``params`` may carry a leading batch axis.

    Leaves without a batch axis are shared by all members. Every result leaf gets
    a leading batch axis. Sharded inputs (funnel_jax.sim.devices.shard_batch) run sharded.
    A ``step_control`` (``stepsize="pi"``): the error-controlled run (funnel_jax.sim.adaptive.run, as driver.run).
    """
    if cfg.step_control is not None:
        return _error_controlled(params, cfg)
    return _rollout_batch_jit(params, specialise(cfg, params))
