"""Actuators: what the thrusters deliver of the commanded τ, registered with
:data:`funnel_jax.registry.actuators`.

An :class:`Actuator` is a value: default parameters (:class:`ActuatorParams`, with
``DOMAINS``), ``init(params, dtype) -> state``, ``apply(tau_cmd, state, params, dt) ->
(tau_applied, state)`` (called once per integration step; the applied τ is held over the step),
``saturated(tau_cmd, params) -> (2,) bool`` and, for ``RunConfig(actuator_output="stagewise")``,
``output(tau_cmd, state, params, s) -> (tau, state)``: the actuator's output and state s ∈ [0, dt]
seconds into a step that starts in ``state`` with the command held, from its continuous-time
dynamics solved exactly (each integrator stage gets the output at its own time, and the state at
the step's end is that at s = dt); ``None`` for an actuator that offers only the held output.
Used only by the sampled loop (``RunConfig(control="sampled")``, :mod:`funnel_jax.sim.sampled`).

  ideal   τ_applied = τ_commanded (the continuous path's behaviour)
  lag     saturation |τ_i| ≤ τ_sat,i, then a first-order lag T_a,i τ̇_a = τ_c - τ_a whose rate is
          limited, |τ̇_a,i| ≤ τ̇_max,i. T_a = 0 gives no lag (a pure rate limiter, or τ_a = τ_c).
          The state τ_a is the thrusters' output, a plant-side state (zero at t = 0).
          held (``apply``, :func:`lag_step`): over a step dt, Δ = (1 - e^(-dt/T_a))(sat(τ_c) - τ_a),
          clipped to ±τ̇_max dt, applied over the whole step. Exact at the step times for the lag
          alone and for the rate limit alone; where both act, the switch from the ramp to the
          exponential comes at |e| = τ̇_max dt / (1 - e^(-dt/T_a)) = τ̇_max T_a (1 + dt / 2T_a + …)
          instead of τ̇_max T_a, an O(dt) error, and the held output is a staircase: the loop
          converges at first order in dt (docs/guide/verification.md).
          stagewise (``output``, :func:`lag_exact`): τ̇_a = clip((sat(τ_c) - τ_a)/T_a, ±τ̇_max)
          solved in closed form: a ramp at ±τ̇_max until |e| = τ̇_max T_a, then e decays as
          e^(-t/T_a) (C¹ at the switch); no dt in the model, so the loop converges at the scheme's
          order between control samples, up to the plant's own non-smooth terms.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.domains import NONNEG, POS_OR_INF

Array = jax.Array


def _pair(a):
    return np.array([a, a], dtype=np.float64)


class ActuatorParams(NamedTuple):
    """Thruster limits and dynamics, per input (τ_u N, τ_r N m).

    Attributes:
      tau_sat: (2,) saturation of the applied τ, |τ_u| ≤ τ_sat,u (N), |τ_r| ≤ τ_sat,r (N m); inf = none.
      rate_max: (2,) rate limit |τ̇_u| (N/s), |τ̇_r| (N m/s); inf = none.
      t_a: (2,) first-order lag time constants T_a, s; 0 = no lag.
    """

    tau_sat: Array = _pair(math.inf)
    rate_max: Array = _pair(math.inf)
    t_a: Array = _pair(0.0)

    DOMAINS = dict(tau_sat=POS_OR_INF, rate_max=POS_OR_INF, t_a=NONNEG)


class Actuator(NamedTuple):
    """An actuator model as a value (see the module docstring)."""

    params: Any
    init: Callable[[Any, Any], Any]
    apply: Callable[..., tuple[Array, Any]]
    saturated: Callable[[Array, Any], Array]
    output: Callable[..., tuple[Array, Any]] | None = None


def ideal() -> Actuator:
    """τ_applied = τ_commanded; never saturated."""
    return Actuator(ActuatorParams(), lambda p, dtype: (), lambda tau, state, p, dt: (tau, state),
                    lambda tau, p: jnp.zeros(jnp.shape(tau), bool), lambda tau, state, p, s: (tau, state))


def lag_step(tau_cmd: Array, tau_a: Array, p: ActuatorParams, dt) -> Array:
    """τ_a after one step dt (s) with tau_cmd held: saturation, first-order lag, rate limit (the held model)."""
    target = jnp.clip(tau_cmd, -p.tau_sat, p.tau_sat)
    lagged = p.t_a > 0
    gain = jnp.where(lagged, -jnp.expm1(-dt / jnp.where(lagged, p.t_a, 1.0)), 1.0)  # 1 - e^(-dt/T_a); T_a = 0: 1
    step = jnp.clip(gain * (target - tau_a), -p.rate_max * dt, p.rate_max * dt)
    return tau_a + step


def lag_exact(tau_cmd: Array, tau_a: Array, p: ActuatorParams, s) -> Array:
    """τ_a a time s (s) after a state tau_a with tau_cmd held: the rate-limited lag solved exactly.

    τ̇_a = clip((sat(τ_c) - τ_a) / T_a, ±τ̇_max): with e = sat(τ_c) - τ_a, |e| falls at the rate
    limit until |e| = τ̇_max T_a (after s1 = (|e0| - τ̇_max T_a) / τ̇_max), then as e^(-(s - s1)/T_a).
    T_a = 0: the ramp down to e = 0 (τ̇_max = inf: τ_c at once, its limit from the right at s = 0).
    """
    target = jnp.clip(tau_cmd, -p.tau_sat, p.tau_sat)
    e0 = target - tau_a
    a, sign = jnp.abs(e0), jnp.sign(e0)
    lagged, limited = p.t_a > 0, jnp.isfinite(p.rate_max)
    t_a = jnp.where(lagged, p.t_a, 1.0)
    rate = jnp.where(limited, p.rate_max, 1.0)
    knee = jnp.where(lagged, rate * t_a, 0.0)  # |e| where the lag's own rate falls below the limit
    s1 = jnp.where(limited, jnp.maximum(a - knee, 0.0) / rate, 0.0)  # end of the ramp
    ramp = a - rate * s
    tail = jnp.where(lagged,
                     jnp.where(limited, jnp.minimum(a, knee), a) * jnp.exp(-jnp.maximum(s - s1, 0.0) / t_a), 0.0)
    return target - sign * jnp.where(s < s1, ramp, tail)


def lag() -> Actuator:
    """Saturation, rate limit and first-order lag (see the module docstring)."""
    def init(p, dtype):
        return jnp.zeros(2, dtype)

    def apply(tau_cmd, tau_a, p, dt):
        new = lag_step(tau_cmd, tau_a, p, dt)
        return new, new  # applied over the step: the lag's output at its end (the held model)

    def output(tau_cmd, tau_a, p, s):
        new = lag_exact(tau_cmd, tau_a, p, s)
        return new, new

    return Actuator(ActuatorParams(), init, apply, lambda tau, p: jnp.abs(tau) > p.tau_sat, output)


registry.actuators.register("ideal", ideal)
registry.actuators.register("lag", lag)
