"""The closed loop and what every stepping loop shares: its state, the logged row, the result, blocks of runs.

:func:`closed_loop` is the field every loop integrates (the fixed-step scan of funnel_jax.sim.rollout,
the sampled loop of funnel_jax.sim.sampled, the error-controlled loop of funnel_jax.sim.adaptive);
:class:`LogRecord` and :class:`RolloutResult` are what every loop returns, rows at t = 0, Δ, …, tf.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax.config import RunConfig
from funnel_jax.model.controllers.base import ControlOutput, Measurement, Reference
from funnel_jax.model.fastmath import libm_sincos
from funnel_jax.model.plants.base import PlantState
from funnel_jax.params import Params, batch_size, funnel_width, leaf_axes
from funnel_jax.sim.components import Components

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
