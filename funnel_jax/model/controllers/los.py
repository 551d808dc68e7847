"""Baseline ``los``: line-of-sight guidance with surge-speed and heading PID loops (common small-USV practice).

Guidance (Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, 2nd ed.,
ch. 12, LOS for a moving target): with t̂ = ṗ_d / |ṗ_d| the reference's direction of
travel, the vessel steers at the point Δ ahead of p_d along t̂ and sets its speed from
the along-track error:
  ψ_d = atan2(p_los - p),  p_los = p_d + Δ t̂,
  u_d = sat_[0, u_max](|ṗ_d| + k_s t̂ᵀ(p_d - p)).
Loops (no model beyond the nominal inertias m̂_u, m̂_r; no v_r):
  τ_u = m̂_u (k_pu (u_d - u) + k_iu ∫(u_d - u) dt),
  τ_r = m̂_r (k_pψ e_ψ - k_dψ r + k_iψ ∫e_ψ dt),  e_ψ = ψ_d - ψ wrapped to (-π, π].
The logged ξ is that of eq (8) for the vessel's position p (the paper's tracked point).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.model.controllers.base import ControlOutput, Controller, trig_of, vessel_position
from funnel_jax.domains import NONNEG, POS, POS_OR_INF
from funnel_jax.model.layout import stack

Array = jax.Array


class LOSParams(NamedTuple):
    """LOS guidance and PID loop gains.

    Attributes:
      delta: LOS look-ahead distance Δ along the path, m.
      k_s: along-track speed gain, 1/s.
      u_max: cap on the commanded surge speed, m/s.
      kp_u: surge-speed proportional gain, 1/s.
      ki_u: surge-speed integral gain, 1/s².
      kp_psi: heading proportional gain, 1/s².
      kd_psi: heading derivative (yaw-rate) gain, 1/s.
      ki_psi: heading integral gain, 1/s³.
      m_hat: (2,) nominal (m̂_u kg, m̂_r kg m²).
      tau_max: (2,) |τ_u| ≤ τ_u,max (N), |τ_r| ≤ τ_r,max (N m); inf = none.
    """

    delta: Array | float = 5.0
    k_s: Array | float = 0.2
    u_max: Array | float = 2.0
    kp_u: Array | float = 2.0
    ki_u: Array | float = 0.2
    kp_psi: Array | float = 1.0
    kd_psi: Array | float = 1.0
    ki_psi: Array | float = 0.05
    m_hat: Array = np.array([47.52, 13.38])
    tau_max: Array = np.array([np.inf, np.inf])

    DOMAINS = dict(delta=POS, k_s=NONNEG, u_max=POS, kp_u=POS, ki_u=NONNEG, kp_psi=POS, kd_psi=NONNEG,
                   ki_psi=NONNEG, m_hat=POS, tau_max=POS_OR_INF)


def los() -> Controller:
    """LOS guidance + surge-speed PI + heading PID (module docstring)."""

    def init(p, dtype):
        return jnp.zeros(2, dtype)  # (∫(u_d - u) dt m, ∫e_ψ dt rad s)

    def apply(t, meas, ref, integral, p):
        c, s = trig_of(meas)
        ex, ey = meas.x - ref.p[0], meas.y - ref.p[1]
        speed = jnp.hypot(ref.p_dot[0], ref.p_dot[1])
        safe = jnp.where(speed > 1e-9, speed, 1.0)
        tx, ty = jnp.where(speed > 1e-9, ref.p_dot[0] / safe, 0.0), jnp.where(speed > 1e-9, ref.p_dot[1] / safe, 0.0)
        psi_d = jnp.arctan2(-ey + p.delta * ty, -ex + p.delta * tx)
        u_d = jnp.clip(speed - p.k_s * (tx * ex + ty * ey), 0.0, p.u_max)
        e_psi = psi_d - meas.psi
        e_psi = jnp.arctan2(jnp.sin(e_psi), jnp.cos(e_psi))
        e_u = u_d - meas.u
        tau = stack([p.m_hat[0] * (p.kp_u * e_u + p.ki_u * integral[0]),
                     p.m_hat[1] * (p.kp_psi * e_psi - p.kd_psi * meas.r + p.ki_psi * integral[1])])
        tau = jnp.clip(tau, -p.tau_max, p.tau_max)
        xi = stack([c * ex + s * ey, -s * ex + c * ey])
        dex, dey = meas.x_dot - ref.p_dot[0], meas.y_dot - ref.p_dot[1]
        xi_dot = stack([meas.r * xi[1] + (c * dex + s * dey), -meas.r * xi[0] + (-s * dex + c * dey)])
        return ControlOutput(tau, xi, xi_dot, {"psi_d": psi_d, "u_d": u_d}), stack([e_u, e_psi])

    return Controller(LOSParams(), init, apply, vessel_position)


registry.controllers.register("los", los)
