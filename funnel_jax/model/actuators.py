"""Actuators: what the thrusters deliver of the commanded τ, registered with
:data:`funnel_jax.registry.actuators`.

An :class:`Actuator` is a value: default parameters (:class:`ActuatorParams`, with
``DOMAINS``), ``init(params, dtype) -> state``, ``apply(tau_cmd, state, params, dt) ->
(tau_applied, state)`` (called once per integration step; the applied τ is held over the step)
and ``saturated(tau_cmd, params) -> (2,) bool``. Used only by the sampled loop
(``RunConfig(control="sampled")``, :mod:`funnel_jax.sim.sampled`).

  ideal   τ_applied = τ_commanded (the continuous path's behaviour)
  lag     saturation |τ_i| ≤ τ_sat,i, then a first-order lag T_a,i τ̇_a = τ_c - τ_a whose rate is
          limited, |τ̇_a,i| ≤ τ̇_max,i. The lag is discretised exactly over a step dt (zero-order hold
          of the command): Δ = (1 - e^(-dt/T_a))(sat(τ_c) - τ_a), clipped to ±τ̇_max dt, so the
          response to a step is 1 - e^(-t/T_a) at every step time and the rate limit holds
          exactly. T_a = 0 gives no lag (Δ = the whole difference). The state τ_a is the
          thrusters' output, a plant-side state (zero at t = 0).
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


def ideal() -> Actuator:
    """τ_applied = τ_commanded; never saturated."""
    return Actuator(ActuatorParams(), lambda p, dtype: (), lambda tau, state, p, dt: (tau, state),
                    lambda tau, p: jnp.zeros(jnp.shape(tau), bool))


def lag_step(tau_cmd: Array, tau_a: Array, p: ActuatorParams, dt) -> Array:
    """τ_a after one step dt: saturation, exact first-order lag, rate limit."""
    target = jnp.clip(tau_cmd, -p.tau_sat, p.tau_sat)
    lagged = p.t_a > 0
    gain = jnp.where(lagged, -jnp.expm1(-dt / jnp.where(lagged, p.t_a, 1.0)), 1.0)  # 1 - e^(-dt/T_a); T_a = 0: 1
    step = jnp.clip(gain * (target - tau_a), -p.rate_max * dt, p.rate_max * dt)
    return tau_a + step


def lag() -> Actuator:
    """Saturation, rate limit and first-order lag (see the module docstring)."""
    def init(p, dtype):
        return jnp.zeros(2, dtype)

    def apply(tau_cmd, tau_a, p, dt):
        new = lag_step(tau_cmd, tau_a, p, dt)
        return new, new  # applied over the step: the lag's output at its end (exact ZOH discretisation)

    return Actuator(ActuatorParams(), init, apply, lambda tau, p: jnp.abs(tau) > p.tau_sat)


registry.actuators.register("ideal", ideal)
registry.actuators.register("lag", lag)
