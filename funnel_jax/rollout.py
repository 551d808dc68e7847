"""Closed-loop rollout: plant + controller stepped with ``lax.scan``, vmapped over batches.

Structure (two nested scans, so memory is O(batch), not O(steps)):
  outer scan over the ``n_logs`` log intervals  → emits one :class:`LogRecord`
    inner scan over ``steps_per_log`` steps     → integrates and folds metrics
The trajectory has ``n_logs + 1`` rows at t = 0, Δ, …, tf.

A step whose new state is non-finite or beyond ``MetricParams.blowup`` is
rejected: the run freezes at its last good state and is flagged with the time.
Under ``vmap`` this is element-wise, so one diverging member never touches another.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax.config import RunConfig
from funnel_jax.controller import (
    ControlOutput,
    ControllerState,
    Measurement,
    control,
    initial_controller_state,
)
from funnel_jax.metrics import MetricsAcc, finalize, init_metrics, mark_divergence, update_metrics
from funnel_jax.params import Params, as_dtype, batch_axes
from funnel_jax.plant import PLANT_DERIVATIVES, PlantState, earth_velocity, initial_plant_state
from funnel_jax.scenario import reference, zone_index

Array = jax.Array


class SimState(NamedTuple):
    """Closed-loop state: plant (6 scalars) and controller (2 + 18 + 2)."""

    plant: PlantState
    ctrl: ControllerState


class LogRecord(NamedTuple):
    """One logged row (one run); stacked along time by the scan."""

    t: Array  # s
    plant: PlantState
    p_d: Array  # (2,) reference, m
    out: ControlOutput
    theta: Array  # (2, 9)
    rho: Array  # (2,)
    zone: Array  # int, 1..4 (0 when currents are off)


class RolloutResult(NamedTuple):
    """What a rollout returns: logged trajectory, metrics, final state."""

    log: LogRecord  # leaves with leading axis n_logs + 1 (after any batch axis)
    metrics: dict  # name -> scalar (or (B,) for a batch)
    final: SimState


def initial_state(params: Params, cfg: RunConfig) -> SimState:
    """Plant at the scenario's initial condition, controller states zero."""
    s = initial_plant_state(params.scenario)
    if cfg.plant == "design-model":  # heading is frozen: the yaw rate must be 0 too
        s = s._replace(r=jnp.zeros_like(s.r))
    dtype = jnp.result_type(params.scenario.x0)
    return SimState(s, initial_controller_state(dtype))


def closed_loop(t: Array, x: SimState, params: Params, cfg: RunConfig) -> tuple[SimState, ControlOutput]:
    """d/dt of the closed-loop state and the controller output at (t, x).

    Order matters only for causality: ṗ (GNSS) does not depend on τ, so it is
    measured first, then the controller acts, then the plant responds.
    """
    sc, s = params.scenario, x.plant
    p_dot = earth_velocity(t, s, sc, cfg.current_layout)
    meas = Measurement(s.x, s.y, s.psi, s.u, s.r, p_dot[0], p_dot[1])
    out, d_ctrl = control(t, meas, reference(t, sc), x.ctrl, params.controller, cfg.controller)
    d_plant = PLANT_DERIVATIVES[cfg.plant](t, s, out.tau, params.vessel, sc, cfg.current_layout)
    return SimState(d_plant, d_ctrl), out


def _axpy(a, dx: SimState, x: SimState) -> SimState:
    return jax.tree_util.tree_map(lambda xi, di: xi + a * di, x, dx)


def integrate(t: Array, x: SimState, params: Params, cfg: RunConfig) -> tuple[SimState, ControlOutput]:
    """One step of size cfg.dt; returns the new state and the output at (t, x).

    RK4 re-evaluates the controller at every stage; its states are integrated
    with the plant's.
    """
    dt = cfg.dt
    k1, out = closed_loop(t, x, params, cfg)
    if cfg.integrator == "euler":
        return _axpy(dt, k1, x), out
    k2, _ = closed_loop(t + 0.5 * dt, _axpy(0.5 * dt, k1, x), params, cfg)
    k3, _ = closed_loop(t + 0.5 * dt, _axpy(0.5 * dt, k2, x), params, cfg)
    k4, _ = closed_loop(t + dt, _axpy(dt, k3, x), params, cfg)
    incr = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2.0 * b + 2.0 * c + d) / 6.0, k1, k2, k3, k4)
    return _axpy(dt, incr, x), out


def _healthy(x: SimState, out: ControlOutput, blowup: Array) -> Array:
    """Finite state within ±blowup and a finite control (large τ alone is not divergence)."""
    ok = [jnp.all(jnp.isfinite(a) & (jnp.abs(a) < blowup)) for a in jax.tree_util.tree_leaves(x)]
    return jnp.all(jnp.stack(ok + [jnp.all(jnp.isfinite(out.tau))]))


def _norm_steps(cfg: RunConfig) -> np.ndarray:
    """Step index of each norm time (-1 if beyond tf, so it is never matched)."""
    idx = np.round(np.asarray(cfg.norm_times, dtype=np.float64) / cfg.dt).astype(np.int64)
    return np.where(idx <= cfg.n_steps, idx, -1).astype(np.int32)


def _log_row(t: Array, x: SimState, params: Params, cfg: RunConfig) -> LogRecord:
    _, out = closed_loop(t, x, params, cfg)
    layout = cfg.current_layout
    zone = zone_index(x.plant.x, x.plant.y) + 1 if layout == "sectors" else (1 if layout == "uniform" else 0)
    ref = reference(t, params.scenario)
    return LogRecord(t, x.plant, ref.p, out, x.ctrl.theta, x.ctrl.rho, jnp.asarray(zone, jnp.int32))


class Carry(NamedTuple):
    """Scan carry of a rollout: step counter, closed-loop state, metric accumulators."""

    k: Array  # int32 step index; t = k dt
    x: SimState
    acc: MetricsAcc


def init_carry(params: Params, cfg: RunConfig) -> Carry:
    """Carry at t = 0 (params already cast to cfg.dtype)."""
    dtype = jnp.dtype(cfg.dtype)
    return Carry(jnp.zeros((), jnp.int32), initial_state(params, cfg), init_metrics(dtype, len(cfg.norm_times)))


def advance(carry: Carry, params: Params, cfg: RunConfig, n_blocks: int) -> tuple[Carry, LogRecord]:
    """Run ``n_blocks`` log intervals; return the new carry and one row per interval start.

    The inner scan takes ``cfg.steps_per_log`` integration steps; metrics are
    folded in at every step from the controller output at the step's start.
    """
    dtype = jnp.dtype(cfg.dtype)
    dt = jnp.asarray(cfg.dt, dtype)
    norm_steps = jnp.asarray(_norm_steps(cfg))

    def step(c: Carry, _):
        t = c.k.astype(dtype) * dt
        x_new, out = integrate(t, c.x, params, cfg)
        ok = _healthy(x_new, out, params.metrics.blowup) & ~c.acc.diverged
        acc = update_metrics(c.acc, t, c.k, out, c.x.plant, params.metrics, params.controller, dt, norm_steps)
        acc = mark_divergence(acc, ~ok, t + dt)
        x = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), x_new, c.x)
        return Carry(c.k + 1, x, acc), None

    def inner(c: Carry) -> Carry:
        return jax.lax.scan(step, c, None, length=cfg.steps_per_log)[0]

    if cfg.checkpoint:  # backward pass recomputes each block from its starting carry
        inner = jax.checkpoint(inner)

    def block(c: Carry, _):
        row = _log_row(c.k.astype(dtype) * dt, c.x, params, cfg)
        if cfg.truncate_blocks:  # truncated backpropagation through time
            cut = (c.k // cfg.steps_per_log) % cfg.truncate_blocks == 0
            c = jax.tree_util.tree_map(lambda a: jnp.where(cut, jax.lax.stop_gradient(a), a), c)
        return inner(c), row

    return jax.lax.scan(block, carry, None, length=n_blocks)


def finish(carry: Carry, params: Params, cfg: RunConfig) -> tuple[LogRecord, dict]:
    """Final logged row (t = k dt) and the named metrics.

    The final state counts for maxima, crossings and convergence, not for integrals.
    """
    dtype = jnp.dtype(cfg.dtype)
    t_end = carry.k.astype(dtype) * jnp.asarray(cfg.dt, dtype)
    last = _log_row(t_end, carry.x, params, cfg)
    zero = jnp.zeros((), dtype)
    acc = update_metrics(
        carry.acc, t_end, carry.k, last.out, carry.x.plant, params.metrics, params.controller, zero,
        jnp.asarray(_norm_steps(cfg)),
    )
    return last, finalize(acc, t_end, cfg.norm_times)


def rollout(params: Params, cfg: RunConfig) -> RolloutResult:
    """Simulate one closed-loop run from t = 0 to cfg.tf (pure; jit/vmap/grad it).

    Args:
      params: one run's parameters (every leaf canonical shape); cast to cfg.dtype.
      cfg: static settings.
    Returns:
      RolloutResult whose log leaves have leading length cfg.n_logs + 1.
    """
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    carry, rows = advance(init_carry(params, cfg), params, cfg, cfg.n_logs)
    last, metrics = finish(carry, params, cfg)
    return RolloutResult(_append(rows, last), metrics, carry.x)


def _append(rows: LogRecord, last: LogRecord) -> LogRecord:
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]]), rows, last)


@functools.partial(jax.jit, static_argnums=1)
def simulate(params: Params, cfg: RunConfig) -> RolloutResult:
    """Jitted :func:`rollout` of one run."""
    return rollout(params, cfg)


@functools.partial(jax.jit, static_argnums=1)
def simulate_batch(params: Params, cfg: RunConfig) -> RolloutResult:
    """Jitted, vmapped rollout: any leaf of ``params`` may carry a leading batch axis.

    Leaves without a batch axis are shared by all members. Every result leaf gets
    a leading batch axis.
    """
    return jax.vmap(rollout, in_axes=(batch_axes(params), None))(params, cfg)
