"""Baseline ``pid``: PID on the look-ahead point with feedback linearisation (a ref. [15]-style law).

The point p_h = p + L (cos ψ, sin ψ) ahead of the vessel is fully actuated: with
ξ = Rᵀ(p_h - p_d) (eq 8 for p_h), its body-frame acceleration is
  a = (u̇ - r v - L r², v̇ + L ṙ + r u) ≈ D̂⁻¹ τ + (-L r², r u) + (unmodelled: damping, v, currents),
D̂ = diag(m̂_u, m̂_r / L) as for the `lookahead` funnel law. The law cancels the measured
kinematic terms and imposes, per axis i, the PID error dynamics of the earth-frame error
e = p_h - p_d seen in the body frame:
  a_d = -k_p ξ - k_d Rᵀė - k_i ∫ξ dt,   Rᵀė = ξ̇ + r S ξ  (S = [[0, -1], [1, 0]]),
  τ = sat(D̂ (a_d + (L r², -r u))).
It reads no v_r (the Measurement has none) and knows no damping: the integral takes up
the steady part. No funnel: ν is only what the task measures it against.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.domains import NONNEG, POS, POS_OR_INF
from funnel_jax.model.controllers.base import Controller, ControlOutput, trig_of
from funnel_jax.model.layout import stack

Array = jax.Array


class PIDParams(NamedTuple):
    """Gains of the look-ahead-point PID (per task axis i = 1, 2: shapes (2,)).

    Attributes:
      kp: (2,) proportional gain k_p, 1/s² (ω_n² of the nominal error dynamics).
      kd: (2,) derivative gain k_d, 1/s (2 ζ ω_n).
      ki: (2,) integral gain k_i, 1/s³ (stable for k_i < k_p k_d).
      lookahead: L, m.
      m_hat: (2,) nominal (m̂_u kg, m̂_r kg m²) of D̂ = diag(m̂_u, m̂_r / L).
      tau_max: (2,) |τ_u| ≤ τ_u,max (N), |τ_r| ≤ τ_r,max (N m); inf = none.
    """

    kp: Array = np.array([1.0, 1.0])
    kd: Array = np.array([2.0, 2.0])
    ki: Array = np.array([0.2, 0.2])
    lookahead: Array | float = 1.0
    m_hat: Array = np.array([47.52, 13.38])
    tau_max: Array = np.array([np.inf, np.inf])

    DOMAINS = dict(kp=POS, kd=POS, ki=NONNEG, lookahead=POS, m_hat=POS, tau_max=POS_OR_INF)


def _point(x, y, c, s, p):
    return x + p.lookahead * c, y + p.lookahead * s


def pid() -> Controller:
    """The look-ahead-point PID with feedback linearisation (module docstring)."""

    def init(p, dtype):
        return jnp.zeros(2, dtype)  # ∫ξ dt, m s

    def apply(t, meas, ref, integral, p):
        c, s = trig_of(meas)
        L = p.lookahead
        px, py = _point(meas.x, meas.y, c, s, p)
        vx, vy = meas.x_dot - L * meas.r * s, meas.y_dot + L * meas.r * c
        ex, ey = px - ref.p[0], py - ref.p[1]
        dex, dey = vx - ref.p_dot[0], vy - ref.p_dot[1]
        xi = stack([c * ex + s * ey, -s * ex + c * ey])  # Rᵀ e
        rde = stack([c * dex + s * dey, -s * dex + c * dey])  # Rᵀ ė
        xi_dot = stack([meas.r * xi[1] + rde[0], -meas.r * xi[0] + rde[1]])
        a_d = -p.kp * xi - p.kd * rde - p.ki * integral
        d_hat = stack([p.m_hat[0], p.m_hat[1] / L])
        comp = stack([L * meas.r**2, -meas.r * meas.u])
        tau = jnp.clip(d_hat * (a_d + comp), -p.tau_max, p.tau_max)
        return ControlOutput(tau, xi, xi_dot, {"a_d": a_d}), xi

    return Controller(PIDParams(), init, apply, _point)


registry.controllers.register("pid", pid)
