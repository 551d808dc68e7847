"""Sampled-data control: the controller evaluated every T_c, τ held (zero-order hold), sensors and thrusters.

With ``RunConfig(control="sampled")`` the rollout (funnel_jax.sim.rollout.advance) steps this loop
instead of the continuous one. Per integration step k (t = k dt), with N = T_c / dt
(``sensor.control_period``; 0 = every step):

1. the true measurement at t (the same ṗ, trig and reference as the continuous loop);
2. if k is a multiple of N (control sample j = k / N): the sensor turns it into the measured one
   (:mod:`funnel_jax.model.sensors`), the controller is evaluated on that, its τ becomes the held
   command, and the controller's own states are advanced by forward Euler over the period,
   x_c ← x_c + T_c ẋ_c (a discrete-time controller; eqs 11, 20, 21 integrated at T_c);
3. the actuator turns the held command into the applied τ (:mod:`funnel_jax.model.actuators`);
4. the plant is integrated over dt with that τ held (the integrator's stages all see it).

The metrics measure the *true* error ξ at every step: the controller's tracking error evaluated
on the true measurement (only ξ is used, the rest is dead code), and the applied τ. With T_c =
dt, exact sensors, ideal actuators and Euler this is the continuous loop, bit for bit (tested).

Extra metrics (this loop only, so every existing dataset keeps its columns): the commanded
maxima ``max_abs_tau_cmd_u``, ``max_abs_tau_cmd_r``, and the time the command exceeds the
actuator's saturation ``time_saturated_1``, ``_2``, ``time_saturated`` (either); the existing
``max_abs_tau_u``, ``max_abs_tau_r`` are then the applied maxima.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax.model.controllers.base import ControlOutput, Measurement, Reference
from funnel_jax.sim.integrators import axpy
from funnel_jax.params import funnel_width
from funnel_jax.model.sensors import steps_per_sample

Array = jax.Array


class HwAcc(NamedTuple):
    """Accumulators of the sampled loop's extra metrics (one run)."""

    max_tau_cmd: Array  # (2,) max |τ_commanded|, N, N m
    time_saturated: Array  # (2,) time with |τ_c,i| > τ_sat,i, s
    time_saturated_any: Array  # () time with either saturated, s


class Hold(NamedTuple):
    """What the sampled loop carries besides the closed-loop state (one run)."""

    tau_cmd: Array  # (2,) the command held since the last control sample (ZOH)
    sensor: object  # the sensor's state (the held GNSS fix)
    actuator: object  # the actuator's state (the thrusters' output)
    acc: HwAcc


def init_hold(p, cfg, comps) -> Hold:
    """Hold at t = 0 (one run); overwritten at sample 0 but for the actuator's state."""
    dtype = jnp.dtype(cfg.dtype)
    z2 = jnp.zeros(2, dtype)
    return Hold(z2, comps.sensor.init(p.sensor, dtype), comps.actuator.init(p.actuator, dtype),
                HwAcc(z2, z2, jnp.zeros((), dtype)))


def _select(mask, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(mask, x, y), a, b)


def control(t, k, x, hold: Hold, p, cfg, comps, trig):
    """Steps 1–3 at step k: (true output with τ applied, p_dot, new hold, new controller state, τ_cmd, saturated).

    x: the closed-loop SimState at t; p: params (one run, or the trailing layout).
    """
    dtype = jnp.dtype(cfg.dtype)
    sc, s = p.scenario, x.plant
    env = comps.scenario.environment(t, s.x, s.y, sc, cfg.current_layout)
    p_dot = comps.plant.earth_velocity(s, env, trig)
    meas = Measurement(s.x, s.y, s.psi, s.u, s.r, p_dot[0], p_dot[1], trig[0], trig[1])
    ref = Reference(*comps.scenario.reference(t, sc), funnel_width(t, p.metrics))
    true_out, d_true = comps.controller.apply(t, meas, ref, x.ctrl, p.controller)
    n = steps_per_sample(p.sensor.control_period, cfg.dt)
    t_c = n.astype(dtype) * jnp.asarray(cfg.dt, dtype)
    exact = cfg.sensor == "exact"

    def sample(h: Hold, ctrl, j, tc):
        if exact:  # the controller sees the truth: reuse its evaluation
            out, d = true_out, d_true
            sens = h.sensor
        else:
            m, sens = comps.sensor.measure(j, meas, h.sensor, p.sensor)
            out, d = comps.controller.apply(t, m, ref, ctrl, p.controller)
        return h._replace(tau_cmd=out.tau, sensor=sens), axpy(tc, d, ctrl)

    if np.size(n) == 1:  # one period for all runs: a real branch, taken once per period
        n0, tc0 = n.reshape(()), t_c.reshape(())
        hold2, ctrl = jax.lax.cond(k % n0 == 0, lambda h, c: sample(h, c, k // n0, tc0), lambda h, c: (h, c),
                                   hold, x.ctrl)
    else:  # per-run periods (a swept T_c): evaluate for all, keep where due
        due = k % n == 0
        hs, cs = sample(hold, x.ctrl, k // n, t_c)
        hold2 = _select(due, hs, hold)
        ctrl = _select(due, cs, x.ctrl)
    tau_a, act = comps.actuator.apply(hold2.tau_cmd, hold2.actuator, p.actuator, jnp.asarray(cfg.dt, dtype))
    sat = comps.actuator.saturated(hold2.tau_cmd, p.actuator)
    hold2 = hold2._replace(actuator=act)
    return true_out._replace(tau=tau_a), p_dot, hold2, ctrl, sat


def plant_increment(t, x, tau, p, cfg, comps, p_dot, trig):
    """The plant's increment over dt with τ held (the integrator ``cfg.integrator``)."""
    def f(tt, s, tr=None):
        pd = p_dot if tr is not None else None  # the first stage is at (t, x): ṗ already measured
        env = comps.scenario.environment(tt, s.x, s.y, p.scenario, cfg.current_layout)
        return comps.plant.derivative(tt, s, tau, p.vessel, env, pd), None

    incr, _ = comps.integrator.increment(f, t, x.plant, cfg.dt, trig)
    return incr


def update_hw(acc: HwAcc, tau_cmd, sat, weight, live=None) -> HwAcc:
    new = HwAcc(jnp.maximum(acc.max_tau_cmd, jnp.abs(tau_cmd)), acc.time_saturated + weight * sat,
                acc.time_saturated_any + weight * (sat[0] | sat[1]))
    return new if live is None else _select(live, new, acc)


def finalize_hw(acc: HwAcc) -> dict:
    return {"max_abs_tau_cmd_u": acc.max_tau_cmd[0], "max_abs_tau_cmd_r": acc.max_tau_cmd[1],
            "time_saturated_1": acc.time_saturated[0], "time_saturated_2": acc.time_saturated[1],
            "time_saturated": acc.time_saturated_any}


def log_signals(out: ControlOutput, tau_cmd) -> ControlOutput:
    """The logged output: τ applied, plus the commanded τ as signal ``tau_cmd``."""
    return out._replace(signals={**out.signals, "tau_cmd": tau_cmd})
