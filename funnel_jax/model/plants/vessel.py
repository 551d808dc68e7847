"""Plants ``vessel`` (the underactuated vessel of eqs 1-2) and ``design-model`` (the controller's design model, eq 5).

Both share the state layout :class:`~funnel_jax.model.plants.base.PlantState` and the parameters
:class:`VesselParams` (Table 1).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from funnel_jax import registry
from funnel_jax.domains import POS
from funnel_jax.model.environment import Environment
from funnel_jax.model.plants.base import Plant, PlantState, earth_velocity, initial_plant_state

Array = jax.Array


class VesselParams(NamedTuple):
    """True vessel parameters, eqs (1)-(2), defaults from Table 1.

    Attributes:
      m_u: surge inertia incl. added mass, kg.
      m_v: sway inertia incl. added mass, kg.
      m_r: yaw inertia incl. added mass, kg m^2.
      d_u: surge linear damping, kg/s.
      d_v: sway linear damping, kg/s.
      d_r: yaw linear damping, kg m^2/s.
    """

    m_u: Array | float = 47.52
    m_v: Array | float = 104.05
    m_r: Array | float = 13.38
    d_u: Array | float = 13.5
    d_v: Array | float = 44.96
    d_r: Array | float = 27.2

    DOMAINS = dict(m_u=POS, m_v=POS, m_r=POS, d_u=POS, d_v=POS, d_r=POS)




def vessel_derivative(
    t: Array, s: PlantState, tau: Array, vp: VesselParams, env: Environment, p_dot: Array | None = None
) -> PlantState:
    """Time derivative of the vessel, eqs (1)-(2); tau = (τ_u N, τ_r N m).

    env: current and disturbances at (t, s.x, s.y); p_dot: ṗ at (t, s) if already computed
    (the closed loop measures it first).
    """
    d = env.dist
    p_dot = earth_velocity(s, env) if p_dot is None else p_dot
    psi_dot = s.r + d.kin[2]  # eq (1) row 3, heading disturbance τ_dkψ
    u_dot = (tau[0] + vp.m_v * s.v * s.r - vp.d_u * s.u + d.dyn[0]) / vp.m_u  # eq (2a)
    v_dot = (-vp.m_u * s.u * s.r - vp.d_v * s.v + d.dyn[1]) / vp.m_v  # eq (2b)
    r_dot = (tau[1] + (vp.m_u - vp.m_v) * s.u * s.v - vp.d_r * s.r + d.dyn[2]) / vp.m_r  # eq (2c)
    return PlantState(p_dot[0], p_dot[1], psi_dot, u_dot, v_dot, r_dot)


def design_model_derivative(
    t: Array, s: PlantState, tau: Array, vp: VesselParams, env: Environment, p_dot: Array | None = None
) -> PlantState:
    """A plant for which eq (5) holds exactly, with μ independent of τ.

    Heading frozen (ψ̇ = ṙ = 0, so R is constant); in the body axes the velocity
    w = (u, v) obeys D ẇ = τ + τ_dD - C w with D = diag(m_u, m_r), C = diag(d_u, d_r)
    and τ_dD = (τ_dur, τ_dr) — eq (3) with v_r's coupling removed. Kinematics as
    eq (1) (currents and kinematic disturbances included), so
    ξ̈ = Rᵀ(p̈ - p̈_d) = D⁻¹ τ + μ(t, state) exactly.
    """
    d = env.dist
    p_dot = earth_velocity(s, env) if p_dot is None else p_dot
    zero = jnp.zeros_like(s.r)
    u_dot = (tau[0] + d.dyn[0] - vp.d_u * s.u) / vp.m_u
    v_dot = (tau[1] + d.dyn[2] - vp.d_r * s.v) / vp.m_r
    return PlantState(p_dot[0], p_dot[1], zero, u_dot, v_dot, zero)


def _design_model_initial_state(sc, vp: VesselParams) -> PlantState:
    """The scenario's initial condition with r = 0: the design model's heading is frozen."""
    s = initial_plant_state(sc, vp)
    return s._replace(r=jnp.zeros_like(s.r))


def vessel() -> Plant:
    """The underactuated vessel of eqs (1)-(2), Table 1 parameters."""
    return Plant(VesselParams(), initial_plant_state, vessel_derivative)


def design_model() -> Plant:
    """A plant for which eq (5) holds exactly (heading frozen); see :func:`design_model_derivative`."""
    return Plant(VesselParams(), _design_model_initial_state, design_model_derivative)


registry.plants.register("vessel", vessel)
registry.plants.register("design-model", design_model)
