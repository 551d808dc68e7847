"""Baseline ``los``: line-of-sight guidance with surge-speed and heading PID loops (common small-USV practice).

Guidance (Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, 2nd ed.,
ch. 12, LOS for a moving target): with t̂ = ṗ_d / |ṗ_d| the reference's direction of
travel, the vessel steers at the point Δ ahead of p_d along t̂ and sets its speed from
the along-track error:
  ψ_d = atan2(p_los - p),  p_los = p_d + Δ t̂,
  u_d = sat_[0, u_max](|ṗ_d| + k_s t̂ᵀ(p_d - p)).
Heading command (a first-order reference filter with a saturated rate, as the reference
models of Fossen's guidance chapter bound the desired velocity by a saturation element): ψ_d
jumps where t̂ does (Simulation A's switch to the arc at T_c1 = 200 s turns it by about 1.7 rad
in one step), so the loop tracks
  ψ̇_c = sat_[-r_max, r_max](k_f wrap(ψ_d - ψ_c)),  ψ_c(0) = ψ_c0,
a heading that turns at no more than r_max, and uses ψ̇_c as the yaw-rate feed-forward.
Loops (no model beyond the nominal inertias m̂_u, m̂_r; no v_r):
  τ_u = m̂_u (k_pu e_u + k_iu ∫e_u dt),  e_u = u_d - u,
  τ_r = m̂_r (k_pψ e_ψ + k_dψ (ψ̇_c - r) + k_iψ ∫e_ψ dt),  e_ψ = ψ_c - ψ wrapped to (-π, π],
  τ = sat_[-τ_max, τ_max](τ).
Anti-windup by conditional integration (Åström & Hägglund, Advanced PID Control, ISA 2006,
on integrator windup; Fossen's PID autopilots are given integrator anti-windup too): an integral
stops while its τ_i is beyond ±τ_max,i in the direction its error would push it further, and the
heading integral also stops while |e_ψ| > e_int,max (a large turn is the proportional term's job;
integrating it winds the integral up by ∫e_ψ dt, which the loop then overshoots to unwind).

Speed. The hull's sway-yaw coupling (eqs 2b, 2c: the Munk moment (m_u - m_v) u v, with
m_v ≈ 2.2 m_u) destabilises yaw as u grows. Linearised about a straight run at speed u with
this heading PD (states ψ, v, r; damping d_v, d_r of the vessel), the closed loop is unstable
above u = 1.06 m/s for k_pψ = k_dψ = 1 (1/s², 1/s) and above u = 1.81 m/s for k_pψ = k_dψ = 4.
After Simulation A's switch the vessel falls behind p_d, the along-track term drives u_d to
u_max, and with the old defaults (gains 1, u_max = 2 m/s) the hull spins at |r| ≈ 2-3 rad/s
whether or not the command is filtered; so the defaults are k_pψ = k_dψ = 4 and u_max = 1.5 m/s,
inside that bound (the arc needs 0.79 m/s).

The old law (before the filter, the anti-windup and these defaults): k_f = inf takes ψ_c = ψ_d
with no feed-forward (ψ̇_c := 0: τ_r's damping is -k_dψ r), and e_int,max = inf integrates at
every |e_ψ|; with τ_max = inf (the default) nothing saturates, so the conditional integration
never stops an integral either. Those three, with k_pψ = k_dψ = 1 and u_max = 2, give the old
law's numbers (tests/test_los.py).
The logged ξ is that of eq (8) for the vessel's position p (the paper's tracked point).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.domains import ANY, NONNEG, POS, POS_OR_INF
from funnel_jax.model.controllers.base import Controller, ControlOutput, trig_of, vessel_position
from funnel_jax.model.layout import stack

Array = jax.Array


class LOSParams(NamedTuple):
    """LOS guidance, heading-command filter and PID loop gains.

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
      psi_rate_max: r_max, the heading command's largest rate |ψ̇_c|, rad/s; inf = none.
      k_psi_filter: k_f, the heading command's approach rate to ψ_d, 1/s; inf = no filter (ψ_c = ψ_d).
      e_psi_int_max: e_int,max, the heading integral stops while |e_ψ| exceeds it, rad; inf = never.
      psi_c0: ψ_c(0), the heading command at t = 0, rad (Simulation A's ψ0 = π/6: no initial jump).
    """

    delta: Array | float = 5.0
    k_s: Array | float = 0.2
    # The heading loop is stable only below a speed (module docstring, "Speed"); 1.5 m/s keeps it so.
    u_max: Array | float = 1.5
    kp_u: Array | float = 2.0
    ki_u: Array | float = 0.2
    # ω_n = 2 rad/s, ζ = 1 (nominal m̂_r ψ̈ = τ_r): stiff enough for the sway-yaw coupling up to u_max.
    kp_psi: Array | float = 4.0
    kd_psi: Array | float = 4.0
    ki_psi: Array | float = 0.05
    m_hat: Array = np.array([47.52, 13.38])
    tau_max: Array = np.array([np.inf, np.inf])
    # Turns Simulation A's 1.7 rad switch in ≈ 4 s; slower (0.3) lags the arc by more than ν there.
    psi_rate_max: Array | float = 0.4
    # Half the heading loop's ω_n, so the loop can follow the command it gets.
    k_psi_filter: Array | float = 1.0
    e_psi_int_max: Array | float = 0.5
    psi_c0: Array | float = math.pi / 6.0

    DOMAINS = dict(delta=POS, k_s=NONNEG, u_max=POS, kp_u=POS, ki_u=NONNEG, kp_psi=POS, kd_psi=NONNEG,
                   ki_psi=NONNEG, m_hat=POS, tau_max=POS_OR_INF, psi_rate_max=POS_OR_INF, k_psi_filter=POS_OR_INF,
                   e_psi_int_max=POS_OR_INF, psi_c0=ANY)


class LOSState(NamedTuple):
    """Internal states of the LOS law (one run)."""

    integral: Array  # (2,) (∫e_u dt m, ∫e_ψ dt rad s)
    psi_c: Array  # () heading command ψ_c, rad (not wrapped: it is integrated)


def wrap(a: Array) -> Array:
    """Angle a wrapped to (-π, π] (atan2 of its sine and cosine), rad."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def heading_command(psi_d: Array, psi_c: Array, p: LOSParams) -> tuple[Array, Array]:
    """(ψ_c used by the loop, ψ̇_c): the filter's state and rate, or (ψ_d, 0) when k_f = inf.

    The where's operands are finite for every k_f (inf is replaced by 1 in the unused branch),
    so gradients stay finite either way.
    """
    off = jnp.isinf(p.k_psi_filter)
    k = jnp.where(off, 1.0, p.k_psi_filter)
    rate = jnp.clip(k * wrap(psi_d - psi_c), -p.psi_rate_max, p.psi_rate_max)
    return jnp.where(off, psi_d, psi_c), jnp.where(off, 0.0, rate)


def integrating(e: Array, tau_unsat: Array, tau_max: Array) -> Array:
    """Conditional integration: False where τ is beyond ±τ_max and e would push it further (bool)."""
    return ~(((tau_unsat > tau_max) & (e > 0)) | ((tau_unsat < -tau_max) & (e < 0)))


def los() -> Controller:
    """LOS guidance + heading-command filter + surge-speed PI + heading PID with anti-windup (module docstring)."""

    def init(p, dtype):
        return LOSState(jnp.zeros(2, dtype), jnp.asarray(p.psi_c0, dtype))

    def apply(t, meas, ref, x, p):
        c, s = trig_of(meas)
        ex, ey = meas.x - ref.p[0], meas.y - ref.p[1]
        speed = jnp.hypot(ref.p_dot[0], ref.p_dot[1])
        safe = jnp.where(speed > 1e-9, speed, 1.0)
        tx, ty = jnp.where(speed > 1e-9, ref.p_dot[0] / safe, 0.0), jnp.where(speed > 1e-9, ref.p_dot[1] / safe, 0.0)
        psi_d = jnp.arctan2(-ey + p.delta * ty, -ex + p.delta * tx)
        u_d = jnp.clip(speed - p.k_s * (tx * ex + ty * ey), 0.0, p.u_max)
        psi_c, psi_c_dot = heading_command(psi_d, x.psi_c, p)
        e_psi = wrap(psi_c - meas.psi)
        e_u = u_d - meas.u
        tau_unsat = stack([
            p.m_hat[0] * (p.kp_u * e_u + p.ki_u * x.integral[0]),
            p.m_hat[1] * (p.kp_psi * e_psi + p.kd_psi * (psi_c_dot - meas.r) + p.ki_psi * x.integral[1]),
        ])
        tau = jnp.clip(tau_unsat, -p.tau_max, p.tau_max)
        on = integrating(stack([e_u, e_psi]), tau_unsat, p.tau_max)
        on = stack([on[0], on[1] & (jnp.abs(e_psi) <= p.e_psi_int_max)])
        d_integral = jnp.where(on, stack([e_u, e_psi]), 0.0)
        xi = stack([c * ex + s * ey, -s * ex + c * ey])
        dex, dey = meas.x_dot - ref.p_dot[0], meas.y_dot - ref.p_dot[1]
        xi_dot = stack([meas.r * xi[1] + (c * dex + s * dey), -meas.r * xi[0] + (-s * dex + c * dey)])
        signals = {"psi_d": psi_d, "u_d": u_d, "psi_c": psi_c, "psi_c_dot": psi_c_dot}
        return ControlOutput(tau, xi, xi_dot, signals), LOSState(d_integral, psi_c_dot)

    return Controller(LOSParams(), init, apply, vessel_position)


registry.controllers.register("los", los)
