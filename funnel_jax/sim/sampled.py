"""Sampled-data control: the controller evaluated every T_c, τ held (zero-order hold), sensors and thrusters.

With ``RunConfig(control="sampled")`` the fixed-step loop (funnel_jax.sim.loop.advance) steps this
loop instead of the continuous one: :data:`STAGE` gives its step, its logged row and its end. Per
integration step k (t = k dt), with N = T_c / dt (``sensor.control_period``; 0 = every step):

1. the true measurement at t (the same ṗ, trig and reference as the continuous loop);
2. if k is a multiple of N (control sample j = k / N): the sensor turns it into the measured one
   (:mod:`funnel_jax.model.sensors`), the controller is evaluated on that, its τ becomes the held
   command, and the controller's own states are advanced by forward Euler over the period,
   x_c ← x_c + T_c ẋ_c (a discrete-time controller; eqs 11, 20, 21 integrated at T_c);
3. the actuator turns the held command into the applied τ (:mod:`funnel_jax.model.actuators`);
4. the plant is integrated over dt: with ``actuator_output="held"`` (the default) every stage of
   the integrator sees the actuator's output at the step's end; with ``"stagewise"`` each stage
   sees the output at its own time (``Actuator.output``), so that RK4 keeps its order between
   control samples (the held output is a staircase: first order in dt).

The metrics measure the *true* error ξ at every step: the controller's tracking error evaluated
on the true measurement (only ξ is used, the rest is dead code), and the applied τ. With T_c =
dt, exact sensors, ideal actuators and Euler this is the continuous loop, bit for bit (tested).

Extra metrics (this loop only, so every existing dataset keeps its columns): the commanded
maxima ``max_abs_tau_cmd_u``, ``max_abs_tau_cmd_r``, and the time the command exceeds the
actuator's saturation ``time_saturated_1``, ``_2``, ``time_saturated`` (either); the existing
``max_abs_tau_u``, ``max_abs_tau_r`` are then the applied maxima. Three smooth ones for the
tuning loss (docs/reference/metrics.md; funnel_jax.sweep.tune), integrals by the rectangle rule
like the others, with τ_c the held command and s = ``metrics.band_softness``:

  time_saturated_soft = ∫ Σ_i σ((|τ_c,i| - τ_sat,i)/(s τ_sat,i)) dt,  s (→ time_saturated_1 + _2 as s → 0)
  tau_excess          = ∫ Σ_i (max(|τ_c,i| - τ_sat,i, 0)/τ_sat,i)² dt,  s (C¹: a slope where σ has none)
  tau_rate_use        = ∫ Σ_i (τ̇_c,i / r_i)² dt,  s

τ̇_c is the command's difference quotient (τ_c,j - τ_c,j-1)/T_c, held over the period after sample j
(0 after the first sample, which has no predecessor); r_i = ``rate_max_i``, or τ_sat,i/T_c where the
rate is not limited (then the term is (Δτ_c/τ_sat)² per sample: full scale in one period counts 1).
An axis with τ_sat,i = inf adds nothing to the first two, one with neither limit nothing to the third;
with the ``ideal`` actuator (no limits, never saturated) all three are 0.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax.model.controllers.base import ControlOutput, Measurement, Reference
from funnel_jax.model.fastmath import heading_trig, libm_sincos
from funnel_jax.model.sensors import steps_per_sample
from funnel_jax.params import funnel_width
from funnel_jax.sim.loop import Carry, LogRecord, SimState, Stage, final_metrics, fold_step
from funnel_jax.sim.solvers.base import axpy, materialise
from funnel_jax.sim.zones import split_at_crossing

Array = jax.Array


class HwAcc(NamedTuple):
    """Accumulators of the sampled loop's extra metrics (one run; module docstring)."""

    max_tau_cmd: Array  # (2,) max |τ_commanded|, N, N m
    time_saturated: Array  # (2,) time with |τ_c,i| > τ_sat,i, s
    time_saturated_any: Array  # () time with either saturated, s
    saturated_soft: Array  # () ∫ Σ_i σ((|τ_c,i| - τ_sat,i)/(s τ_sat,i)) dt, s
    excess: Array  # () ∫ Σ_i (max(|τ_c,i| - τ_sat,i, 0)/τ_sat,i)² dt, s
    rate_use: Array  # () ∫ Σ_i (τ̇_c,i / r_i)² dt, s
    rate: Array  # (2,) τ̇_c held since the last sample, N/s, N m/s


class HwScale(NamedTuple):
    """What the smooth hardware terms of one step need besides the command (one run; :func:`hw_scale`)."""

    tau_sat: Array  # (2,) τ_sat, N, N m (inf = none)
    softness: Array  # () s of the saturation indicator
    rate_ref: Array  # (2,) r_i, N/s, N m/s (inf = the axis is not counted)
    t_c: Array  # () control period T_c, s
    due: Array  # bool: a control sample at this step
    first: Array  # bool: the first sample (k = 0), which has no predecessor
    limited: bool  # static: the actuator has limits (False for "ideal": every term 0)


class Hold(NamedTuple):
    """What the sampled loop carries besides the closed-loop state (one run)."""

    tau_cmd: Array  # (2,) the command held since the last control sample (ZOH)
    sensor: object  # the sensor's state (the held GNSS fix)
    actuator: object  # the actuator's state (the thrusters' output)
    acc: HwAcc


def init_hold(p, cfg, comps) -> Hold:
    """Hold at t = 0 (one run); overwritten at sample 0 but for the actuator's state."""
    dtype = jnp.dtype(cfg.dtype)
    z2, z = jnp.zeros(2, dtype), jnp.zeros((), dtype)
    return Hold(z2, comps.sensor.init(p.sensor, dtype), comps.actuator.init(p.actuator, dtype),
                HwAcc(z2, z2, z, z, z, z, z2))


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
    dt = jnp.asarray(cfg.dt, dtype)
    if cfg.actuator_output == "stagewise":  # the output at t itself; the stages take theirs (plant_increment)
        out_at = comps.actuator.output
        if out_at is None:
            raise ValueError(f"actuator_output='stagewise': actuator {cfg.actuator!r} has no output(tau_cmd, state, "
                             "params, s); use actuator_output='held' or give the actuator one")
        tau_a, _ = out_at(hold2.tau_cmd, hold2.actuator, p.actuator, jnp.zeros((), dtype))
        _, act = out_at(hold2.tau_cmd, hold2.actuator, p.actuator, dt)  # the state at the step's end
    else:
        tau_a, act = comps.actuator.apply(hold2.tau_cmd, hold2.actuator, p.actuator, dt)
    sat = comps.actuator.saturated(hold2.tau_cmd, p.actuator)
    hold2 = hold2._replace(actuator=act)
    return true_out._replace(tau=tau_a), p_dot, hold2, ctrl, sat


def plant_increment(t, x, tau, p, cfg, comps, p_dot, trig, drive=None):
    """The plant's increment over dt (the integrator ``cfg.integrator``).

    tau: the applied τ, held over the step (actuator_output = "held"). drive: (τ_cmd, actuator
    state at t) of the step, from which each stage takes the actuator's output at its own time
    (actuator_output = "stagewise"; then tau is not used). With current_switch = "located" a step that
    ends in another zone of the current is redone in two parts at the located crossing (RunConfig).
    """
    if cfg.actuator_output != "stagewise" and cfg.current_switch == "stage":
        def f(tt, s, tr=None):
            pd = p_dot if tr is not None else None  # the first stage is at (t, x): ṗ already measured
            env = comps.scenario.environment(tt, s.x, s.y, p.scenario, cfg.current_layout)
            return comps.plant.derivative(tt, s, tau, p.vessel, env, pd), None

        incr, _ = comps.integrator.increment(f, t, x.plant, cfg.dt, trig)
        return incr

    # Stagewise thrusters and/or a located zone switch. The later stages take the vectorised heading trig
    # and are materialised, as the continuous loop's are (funnel_jax.sim.rollout.increment): the held,
    # stagewise-free path above keeps its libm trig and fusions, bit for bit as its datasets were made.
    inc = comps.integrator.increment
    keep = {"keep": lambda k: materialise(t, k)} if comps.integrator.takes_keep else {}
    dt = jnp.asarray(cfg.dt, jnp.result_type(t))

    def advance(x0, s0, h, at=None):
        """x0 (the plant at t + s0) advanced by h; ``at``: a position whose zone's current is held throughout."""
        def f(tt, s, tr=None):
            px, py = (s.x, s.y) if at is None else at
            env = comps.scenario.environment(tt, px, py, p.scenario, cfg.current_layout)
            tr = heading_trig(s.psi) if tr is None else tr
            pd = comps.plant.earth_velocity(s, env, tr)
            stagewise = cfg.actuator_output == "stagewise"
            u = comps.actuator.output(drive[0], drive[1], p.actuator, tt - t)[0] if stagewise else tau
            return comps.plant.derivative(tt, s, u, p.vessel, env, pd), None

        incr, _ = inc(f, t + s0, x0, h, heading_trig(x0.psi), **keep)
        return axpy(h, incr, x0)

    if cfg.current_switch == "stage":
        return jax.tree_util.tree_map(lambda a, b: (a - b) / dt, advance(x.plant, 0.0, dt), x.plant)
    x0 = x.plant
    zone = lambda s: comps.scenario.zone(s.x, s.y, cfg.current_layout)  # noqa: E731
    x1 = advance(x0, 0.0, dt, (x0.x, x0.y))
    x_end = split_at_crossing(advance, x0, x1, dt, zone, lambda s: (s.x, s.y))
    return jax.tree_util.tree_map(lambda a, b: (a - b) / dt, x_end, x0)


def hw_scale(p, cfg, k) -> HwScale:
    """The step's :class:`HwScale` from the actuator limits, ``metrics.band_softness`` and T_c.

    p: params (one run, or the trailing layout); k: the step index (the sampling rule of :func:`control`).
    """
    dtype = jnp.dtype(cfg.dtype)
    n = steps_per_sample(p.sensor.control_period, cfg.dt)
    t_c = n.astype(dtype) * jnp.asarray(cfg.dt, dtype)
    a = p.actuator
    limited = cfg.actuator != "ideal"  # the ideal actuator reads no limit: neither do these terms
    tau_sat = jnp.asarray(a.tau_sat, dtype) if limited else jnp.full(2, jnp.inf, dtype)
    rate_max = jnp.asarray(a.rate_max, dtype) if limited else jnp.full(2, jnp.inf, dtype)
    rate_ref = jnp.where(jnp.isfinite(rate_max), rate_max, tau_sat / t_c)
    return HwScale(tau_sat, jnp.asarray(p.metrics.band_softness, dtype), rate_ref, t_c, k % n == 0, k == 0, limited)


def _sum2(a: Array) -> Array:
    return a[0] + a[1]


def update_hw(acc: HwAcc, tau_prev, tau_cmd, sat, weight, sc: HwScale, live=None) -> HwAcc:
    """Fold one step into the accumulators: tau_prev the command held before it, tau_cmd the one after.

    weight: dt, or 0 for the final state (it counts for the maxima only); live: mask of the runs
    that have not diverged (None: all).
    """
    new = HwAcc(jnp.maximum(acc.max_tau_cmd, jnp.abs(tau_cmd)), acc.time_saturated + weight * sat,
                acc.time_saturated_any + weight * (sat[0] | sat[1]), acc.saturated_soft, acc.excess,
                acc.rate_use, acc.rate)
    if sc.limited:
        fin = jnp.isfinite(sc.tau_sat)
        ts = jnp.where(fin, sc.tau_sat, 1.0)  # an unlimited axis: finite stand-ins, masked out below
        over = (jnp.abs(tau_cmd) - ts) / ts
        soft = jnp.where(fin, jax.nn.sigmoid(over / sc.softness), 0.0)
        excess = jnp.where(fin, jnp.maximum(over, 0.0) ** 2, 0.0)
        rate = jnp.where(sc.due, jnp.where(sc.first, 0.0, (tau_cmd - tau_prev) / sc.t_c), acc.rate)
        use = (rate / sc.rate_ref) ** 2  # r_i = inf: 0 (and a zero gradient)
        new = new._replace(saturated_soft=acc.saturated_soft + weight * _sum2(soft),
                           excess=acc.excess + weight * _sum2(excess), rate_use=acc.rate_use + weight * _sum2(use),
                           rate=rate)
    return new if live is None else _select(live, new, acc)


def finalize_hw(acc: HwAcc) -> dict:
    return {"max_abs_tau_cmd_u": acc.max_tau_cmd[0], "max_abs_tau_cmd_r": acc.max_tau_cmd[1],
            "time_saturated_1": acc.time_saturated[0], "time_saturated_2": acc.time_saturated[1],
            "time_saturated": acc.time_saturated_any, "time_saturated_soft": acc.saturated_soft,
            "tau_excess": acc.excess, "tau_rate_use": acc.rate_use}


def log_signals(out: ControlOutput, tau_cmd) -> ControlOutput:
    """The logged output: τ applied, plus the commanded τ as signal ``tau_cmd``."""
    return out._replace(signals={**out.signals, "tau_cmd": tau_cmd})


# ---- the sampled loop as a stage of the fixed-step loop (funnel_jax.sim.loop.advance) ----


def log_row(t, k, x: SimState, hold: Hold, p, cfg, comps, trig=None, with_hw: bool = False):
    """The logged row of the sampled loop at step k: the true ξ, the τ applied from t on, the held command.

    with_hw: also the hardware accumulators with the final sample folded in (weight 0: it counts for the maxima).
    """
    trig = libm_sincos(x.plant.psi) if trig is None else trig
    out, _, h, _, sat = control(t, k, x, hold, p, cfg, comps, trig)
    zone = comps.scenario.zone(x.plant.x, x.plant.y, cfg.current_layout)
    ref = comps.scenario.reference(t, p.scenario)
    row = LogRecord(t, x.plant, ref.p, funnel_width(t, p.metrics), log_signals(out, h.tau_cmd),
                    jnp.asarray(zone, jnp.int32))
    if with_hw:  # the final sample counts for the maxima (weight 0)
        return row, update_hw(hold.acc, hold.tau_cmd, h.tau_cmd, sat, jnp.zeros((), jnp.result_type(t)),
                              hw_scale(p, cfg, k))
    return row


def _step(c: Carry, t, hot, cfg, comps, dt, norms) -> Carry:
    """One step of the sampled loop from the settled carry: sample if due, hold, actuate, integrate the plant."""
    trig = heading_trig(c.x.plant.psi)
    out, p_dot, hold, ctrl, sat = control(t, c.k, c.x, c.aux, hot, cfg, comps, trig)
    incr = plant_increment(t, c.x, out.tau, hot, cfg, comps, p_dot, trig, (hold.tau_cmd, c.aux.actuator))
    x_stepped = SimState(axpy(dt, incr, c.x.plant), ctrl)
    out = out._replace(signals={})

    def fold_s(frozen: bool):
        def apply(x, x_stepped, out, acc, old, new, sat):
            x_new, new_acc, tau_bad = fold_step(frozen, t, c.k, x, x_stepped, out, acc, hot.metrics, dt, norms)
            live = ~acc.diverged if frozen else None
            hw = update_hw(old.acc, old.tau_cmd, new.tau_cmd, sat, dt, hw_scale(hot, cfg, c.k), live)
            h = new if not frozen else jax.tree_util.tree_map(lambda a, b: jnp.where(live, a, b), new, old)
            return x_new, new_acc, tau_bad, h._replace(acc=hw)
        return apply

    x_new, acc, tau_bad, hold = jax.lax.cond(
        jnp.any(c.acc.diverged), fold_s(True), fold_s(False), c.x, x_stepped, out, c.acc, c.aux, hold, sat)
    return Carry(c.k + 1, x_new, acc, c.x, tau_bad, hold)


def _final(t, k, x, trig, acc, hold, p, cfg, comps, norms):
    last, hw = log_row(t, k, x, hold, p, cfg, comps, trig, with_hw=True)
    return last, {**final_metrics(acc, t, k, last, x, p.metrics, cfg, norms), **finalize_hw(hw)}


STAGE = Stage(init_hold, _step, log_row, _final)
"""The sampled loop's stage of the fixed-step loop (``RunConfig(control="sampled")``)."""
