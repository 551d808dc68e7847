"""Simulation A of Section 5.1 (``simulation-a``): reference path, water current, disturbances.

All functions are pure, scalar (one run) and jit/vmap/grad friendly; they also take
trailing batch axes (funnel_jax.model.layout).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.domains import ANY, NONNEG, POS
from funnel_jax.model.layout import stack
from funnel_jax.model.scenarios.base import Disturbances, Scenario, Target

Array = jax.Array


class ScenarioParams(NamedTuple):
    """Simulation A scenario of Section 5.1: reference, currents, disturbances, initial state.

    Reference, eqs (64)-(65) (read "Ra - Ts/60" as Ra - t/60):
      v_line: speed of the first straight segment x_d = v_line t, m/s.
      t_c1, t_c2: segment switching times T_c1, T_c2, s.
      w_c: arc time scale W_c of cos(π (t - T_c1)/W_c), s.
      r_a: arc radius offset Ra (310/3 m makes x_d continuous at T_c1), m.
      r_shrink: radius shrink rate (1/60 in the paper), m/s.
      x_end: constant x_d after T_c2 (−80 m), m.
      vy_end: y_d slope after T_c2 (−0.4 m/s), m/s.
    Water current (zones Z1..Z4 by φ = atan2(y, x); body-frame components):
      current_u: (4,) u_c amplitude per zone, u_c = current_u[z] cos(current_freq t), m/s.
      current_v: (4,) v_c amplitude per zone, v_c = current_v[z] sin(current_freq t), m/s.
      current_freq: rad/s.  current_scale: multiplies all currents (0 = no current).
    Disturbances, all amp * sin(dist_freq t + dist_phase):
      kin_amp: (3,) τ_dkx (m/s), τ_dky (m/s), τ_dkψ (rad/s) amplitudes.
      dyn_amp: (3,) τ_dur (N), τ_dvr (N), τ_dr (N m) amplitudes.
      kin_scale, dyn_scale: multipliers of kin_amp and dyn_amp.
    Initial condition: x0, y0 (m), psi0 (rad), u0, v0 (m/s), r0 (rad/s).
    """

    v_line: Array | float = 0.5
    t_c1: Array | float = 200.0
    t_c2: Array | float = 1400.0
    w_c: Array | float = 400.0
    r_a: Array | float = 310.0 / 3.0
    r_shrink: Array | float = 1.0 / 60.0
    x_end: Array | float = -80.0
    vy_end: Array | float = -0.4
    current_u: Array = np.array([-0.1, 0.2, 0.4, 0.3])
    current_v: Array = np.array([0.2, -0.1, 0.2, -0.1])
    current_freq: Array | float = 0.1
    current_scale: Array | float = 1.0
    dist_freq: Array | float = 0.1
    dist_phase: Array | float = -10.0
    kin_amp: Array = np.array([0.05, 0.05, 0.05])
    dyn_amp: Array = np.array([10.0, 0.2, 0.2])
    kin_scale: Array | float = 1.0
    dyn_scale: Array | float = 1.0
    x0: Array | float = -1.2
    y0: Array | float = -8.0
    psi0: Array | float = math.pi / 6.0
    u0: Array | float = 0.0
    v0: Array | float = 0.0
    r0: Array | float = 0.0

    DOMAINS = {
        **dict.fromkeys(("v_line", "r_a", "r_shrink", "x_end", "vy_end", "current_u", "current_v", "current_freq",
                         "dist_freq", "dist_phase", "kin_amp", "dyn_amp", "x0", "y0", "psi0", "u0", "v0", "r0"), ANY),
        "t_c1": NONNEG, "t_c2": NONNEG, "w_c": POS, "current_scale": NONNEG, "kin_scale": NONNEG, "dyn_scale": NONNEG,
    }

    @staticmethod
    def check(sc) -> str | None:
        """Cross-field rule: the arc cannot end before it starts (a message, or None)."""
        if np.any(np.asarray(sc.t_c2) < np.asarray(sc.t_c1)):
            return "scenario.t_c2 must be ≥ scenario.t_c1"
        return None




def reference(t: Array, sc: ScenarioParams) -> Target:
    """Reference trajectory of eqs (64)-(65), with "Ra - Ts/60" read as Ra - t/60.

    Three pieces: a straight line x_d = v t (t < T_c1), an arc of shrinking radius
    Ra - t/60 (T_c1 ≤ t < T_c2), and a straight line x_d = -80, y_d = -0.4 (t - T_c2).
    With Ra = 310/3 the position is continuous at both switches; the velocity is not
    (by design in the paper). ṗ_d is the derivative of the active piece.
    """
    # Arc piece, eqs (64)-(65), middle rows.
    radius = sc.r_a - sc.r_shrink * t
    ang_rate = jnp.pi / sc.w_c
    ang = ang_rate * (t - sc.t_c1)
    c, s = jnp.cos(ang), jnp.sin(ang)
    arc_p = stack([radius * c, radius * s])
    arc_v = stack(
        [-sc.r_shrink * c - radius * ang_rate * s, -sc.r_shrink * s + radius * ang_rate * c]
    )
    zero = jnp.zeros_like(t)
    line1_p = stack([sc.v_line * t, zero])
    line1_v = stack([sc.v_line + zero, zero])
    line3_p = stack([sc.x_end + zero, sc.vy_end * (t - sc.t_c2)])
    line3_v = stack([zero, sc.vy_end + zero])
    first, last = t < sc.t_c1, t >= sc.t_c2
    p = jnp.where(first, line1_p, jnp.where(last, line3_p, arc_p))
    v = jnp.where(first, line1_v, jnp.where(last, line3_v, arc_v))
    return Target(p, v)


def zone_index(x: Array, y: Array) -> Array:
    """Current zone 0..3 (Z1..Z4) as sectors of φ = atan2(y, x) about the origin.

    Z1: |φ| < 45°, Z2: 45° ≤ φ < 135°, Z3: |φ| ≥ 135°, Z4: -135° < φ < -45°
    (the boundary φ = -45° belongs to Z4). Section 5.1 names the zones without
    drawing them; this sector layout is our reading (README, "Ambiguities").
    The sectors are decided by exact comparisons of x and y (φ = ±45°, ±135° are the
    diagonals |x| = |y|), with no rounded angle: the same sets, a third of the cost.
    """
    origin = (x == 0) & (y == 0)  # atan2(±0, +0) = ±0 (Z1), atan2(±0, -0) = ±π (Z3)
    z1 = (x > jnp.abs(y)) | (origin & ~jnp.signbit(x))  # |φ| < 45°
    z3 = ((x < 0) & (jnp.abs(y) <= -x)) | (origin & jnp.signbit(x))  # |φ| ≥ 135°
    z2 = (y > 0) & ~z1 & ~z3  # 45° ≤ φ < 135°
    return jnp.where(z1, 0, jnp.where(z2, 1, jnp.where(z3, 2, 3)))


def current_body(t: Array, x: Array, y: Array, sc: ScenarioParams, layout: str) -> Array:
    """Water current (u_c, v_c) in body surge/sway axes, Section 5.1 zone table, m/s.

    layout: "sectors" (zones by :func:`zone_index`), "uniform" (Z1 everywhere), "none".
    """
    if layout == "none":
        return jnp.zeros(2, dtype=jnp.result_type(t))
    z = zone_index(x, y) if layout == "sectors" else 0
    w = sc.current_freq * t
    return sc.current_scale * stack([_zone_value(sc.current_u, z) * jnp.cos(w),
                                     _zone_value(sc.current_v, z) * jnp.sin(w)])


def _zone_value(table: Array, z) -> Array:
    """table[z] for a (4, ...) table and zone index z, by selects (a batch of z and tables alike)."""
    if isinstance(z, int):
        return table[z]
    return jnp.where(z == 0, table[0], jnp.where(z == 1, table[1], jnp.where(z == 2, table[2], table[3])))


def disturbances(t: Array, sc: ScenarioParams) -> Disturbances:
    """τ_dk = 0.05 sin(0.1t - 10); τ_dur = 10 sin(.), τ_dvr = τ_dr = 0.2 sin(.) (defaults)."""
    w = jnp.sin(sc.dist_freq * t + sc.dist_phase)
    return Disturbances(sc.kin_scale * sc.kin_amp * w, sc.dyn_scale * sc.dyn_amp * w)


def zone_label(x: Array, y: Array, layout: str) -> Array:
    """Logged zone 1..4 (Z1..Z4; 1 everywhere for a uniform current, 0 with none)."""
    return zone_index(x, y) + 1 if layout == "sectors" else (1 if layout == "uniform" else 0)


def switch_times(sc: ScenarioParams) -> Array:
    """(T_c1, T_c2), s: where the reference of eqs (64)-(65) changes piece (ṗ_d jumps there)."""
    return stack([sc.t_c1, sc.t_c2])


def simulation_a() -> Scenario:
    """Simulation A: eqs (64)-(65), the zone currents and the sinusoidal disturbances of Section 5.1."""
    return Scenario(ScenarioParams(), reference, current_body, disturbances, zone_label, switch_times,
                    current_by_zone=True)  # current_body reads (x, y) only through zone_index


registry.scenarios.register("simulation-a", simulation_a)
