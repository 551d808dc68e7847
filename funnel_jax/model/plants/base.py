"""What a plant is: default parameters, an initial state and a derivative.

A :class:`Plant` is a NamedTuple of pure functions made by a factory registered with
:data:`funnel_jax.registry.plants`; it owns its parameter class (a NamedTuple with
``DOMAINS``), which fills ``Params.vessel``. Every plant shares the state layout
:class:`PlantState`, so controllers, metrics and the log need no change for a new hull.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from funnel_jax.model.environment import Environment
from funnel_jax.model.fastmath import libm_sincos
from funnel_jax.model.layout import stack

Array = jax.Array


class PlantState(NamedTuple):
    """Vessel state (one run: every field a scalar)."""

    x: Array  # earth-frame position, m
    y: Array  # earth-frame position, m
    psi: Array  # heading ψ, rad
    u: Array  # surge velocity u_r relative to the water, m/s
    v: Array  # sway velocity v_r relative to the water, m/s (never measured)
    r: Array  # yaw rate, rad/s


def earth_velocity(s: PlantState, env: Environment, trig: tuple[Array, Array] | None = None) -> Array:
    """ṗ = R(ψ) (u_r + u_c, v_r + v_c) + (τ_dkx, τ_dky), eq (1) rows 1-2, m/s, shape (2,).

    This is also what the controller measures (GNSS velocity); it does not depend on τ.
    R(ψ) = [[cos ψ, -sin ψ], [sin ψ, cos ψ]] (eq 3), applied entry by entry: a 2 × 2
    matrix product is a separate library call on XLA:CPU (results/bench/NOTES.md).
    trig: (cos ψ, sin ψ) if already computed.
    """
    c, sn = libm_sincos(s.psi) if trig is None else trig
    vc, d = env.current, env.dist
    a, b = s.u + vc[0], s.v + vc[1]
    return stack([c * a - sn * b + d.kin[0], sn * a + c * b + d.kin[1]])


class Plant(NamedTuple):
    """A plant as a value.

    Attributes:
      params: default parameters (a NamedTuple whose class has ``DOMAINS``).
      initial_state: ``initial_state(scenario_params, params) -> PlantState`` at t = 0.
      derivative: ``derivative(t, s, tau, params, env, p_dot=None) -> PlantState``: ds/dt for
        the commanded τ = (τ_u N, τ_r N m) (the plant applies its own actuator limits) in the
        :class:`~funnel_jax.model.environment.Environment` ``env`` the scenario gives at
        (t, s.x, s.y); p_dot is ``earth_velocity(s, env)`` if the loop has it.
      earth_velocity: ``earth_velocity(s, env, trig=None) -> (2,)``: ṗ, what GNSS measures; by
        default the paper's kinematics, eq (1) (:func:`earth_velocity`).
    """

    params: Any
    initial_state: Callable[[Any, Any], PlantState]
    derivative: Callable[..., PlantState]
    earth_velocity: Callable[..., Array] = earth_velocity


def initial_plant_state(sc, vp=None) -> PlantState:
    """Initial condition from the scenario (Section 5.1: p0 = (-1.2, -8) m, ψ0 = π/6)."""
    return PlantState(sc.x0, sc.y0, sc.psi0, sc.u0, sc.v0, sc.r0)
