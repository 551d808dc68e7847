"""Safe robust adaptive funnel backstepping controller, eqs (8)-(26): ``paper``, ``no-funnel``, ``lookahead``.

The law is the value :func:`funnel` returns (a :class:`~funnel_jax.model.controllers.base.Controller`);
the paper's law, the law without the funnel gain and the look-ahead-point law are its
``variant`` option, registered as three names. It sees x, y, ψ, u_r, r and the
earth-fixed velocity ṗ (GNSS) through :class:`Measurement`, which has no sway-velocity
field: v_r cannot be read. The funnel width ν(t) of eq (10) is the task's
(``Reference.nu``, from :class:`~funnel_jax.params.MetricParams`): the law reads it.

Stages of one evaluation (each a small function below):
  tracking error ξ, ξ̇ (eq 8) → funnel gain tanh(χ²) (eq 9) → sliding surface
  x1 = S, x2 = Ṡ (eq 11) → fuzzy regressor γ (eqs 22-26) → control law τ
  (eqs 18-19) → adaptation θ̂̇, ρ̂̇ (eqs 20-21) and the integral state.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.domains import NONNEG, POS, POS_OR_INF
from funnel_jax.model.controllers.base import (
    Controller,
    ControlOutput,
    Measurement,
    Reference,
    trig_of,
    vessel_position,
)
from funnel_jax.model.layout import stack

Array = jax.Array

N_RULES = 9  # 3 memberships (N, Z, P) per input, 2 inputs (S_i, Ṡ_i)


def _pair(a, b=None):
    return np.array([a, a if b is None else b], dtype=np.float64)


class ControllerParams(NamedTuple):
    """Funnel backstepping controller parameters, eqs (11)-(26), defaults from Table 2.

    Shapes: fields marked (2,) are per task-space axis i = 1, 2; others scalar. The funnel
    ϱ0, ϱ∞, β of eq (10) is the task's (:class:`~funnel_jax.params.MetricParams`).

    Attributes:
      zeta: (2,) sliding-surface integral gain ζ_i, eq (11), 1/s.
      k1: (2,) gain k_1i (= K_1i) of eqs (18)-(21), 1/s.
      k2: (2,) gain k_2i (= K_2i) of eq (18), 1/s.
      delta_r: (2,) robust-term offset δ_ri, eq (19).
      sigma_r: (2,) robust-term offset decay σ_ri, eq (19), 1/s.
      beta_theta: (2,) fuzzy-weight learning rates β_1, β_2, eq (20).
      sigma_theta: (2,) fuzzy-weight leakage σ_θi, eq (20), 1/s.
      alpha_rho: (2,) robust-bound learning rate α_i, eq (21).
      sigma_rho: (2,) robust-bound leakage σ_ρi, eq (21), 1/s.
      l: exponent l of eqs (18)-(21); l = 1 is linear (not in Table 2).
      l_floor: floor on |x_1i| inside |x_1i|^(2l-2) when l < 1 (avoids 0^negative).
      m_hat: (2,) nominal masses (m̂_u, m̂_r) forming D̂ = diag(m̂_u, m̂_r) of eq (5);
        the `lookahead` variant uses D̂ = diag(m̂_u, m̂_r / L).
      mf_width: standard deviation of the Gaussian memberships, eqs (24)-(26) (paper: 0.5).
      lookahead: look-ahead distance L of the `lookahead` variant, m.
      tau_max: (2,) actuator limits |τ_u| ≤ τ_u,max (N), |τ_r| ≤ τ_r,max (N m); inf = none.
    """

    zeta: Array = _pair(0.8)
    k1: Array = _pair(8.0)
    k2: Array = _pair(39.5)
    delta_r: Array = _pair(0.1)
    sigma_r: Array = _pair(0.2)
    beta_theta: Array = _pair(20.0, 8.0)
    sigma_theta: Array = _pair(0.0005)
    alpha_rho: Array = _pair(0.1)
    sigma_rho: Array = _pair(0.1)
    l: Array | float = 1.0  # noqa: E741  (the paper's exponent l of eqs 18-21; a public field name)
    l_floor: Array | float = 1e-6
    m_hat: Array = _pair(47.52, 13.38)
    mf_width: Array | float = 0.5
    lookahead: Array | float = 1.0
    tau_max: Array = _pair(math.inf)

    DOMAINS = dict(
        zeta=POS, k1=POS, k2=POS, delta_r=POS, sigma_r=NONNEG, beta_theta=NONNEG, sigma_theta=NONNEG,
        alpha_rho=NONNEG, sigma_rho=NONNEG, l=(0.5, None, False, False), l_floor=POS, m_hat=POS,
        mf_width=POS, lookahead=POS, tau_max=POS_OR_INF,
    )


class ControllerState(NamedTuple):
    """Internal states of the controller (one run)."""

    integral: Array  # (2,) ∫ tanh(χ_i²) ξ_i dt of eq (11), m s
    theta: Array  # (2, 9) fuzzy weights θ̂_i, eq (20)
    rho: Array  # (2,) robust-bound estimates ρ̂_i, eq (21)


def initial_controller_state(dtype) -> ControllerState:
    """θ̂ = 0, ρ̂ = 0, integral 0 (Section 5.1 gives no other values)."""
    return ControllerState(jnp.zeros(2, dtype), jnp.zeros((2, N_RULES), dtype), jnp.zeros(2, dtype))


def tracking_error(meas: Measurement, ref: Reference, cp: ControllerParams, variant: str):
    """ξ = Rᵀ(p - p_d), eq (8), and ξ̇ = -r S ξ + Rᵀ(ṗ - ṗ_d); shapes (2,), (2,).

    For `lookahead` the point is p_h = p + L (cos ψ, sin ψ) with
    ṗ_h = ṗ + L r (-sin ψ, cos ψ). r stands in for ψ̇ (the heading disturbance
    τ_dkψ is unknown to the controller). (cos ψ, sin ψ) come with the measurement.
    Rᵀ is applied entry by entry (no 2 × 2 matrix product; see plants.vessel.earth_velocity).
    """
    c, s = trig_of(meas)
    px, py, vx, vy = meas.x, meas.y, meas.x_dot, meas.y_dot
    if variant == "lookahead":
        px, py = px + cp.lookahead * c, py + cp.lookahead * s
        vx, vy = vx - cp.lookahead * meas.r * s, vy + cp.lookahead * meas.r * c
    ex, ey = px - ref.p[0], py - ref.p[1]
    ex_dot, ey_dot = vx - ref.p_dot[0], vy - ref.p_dot[1]
    xi0, xi1 = c * ex + s * ey, -s * ex + c * ey  # Rᵀ e
    # S ξ with S = [[0, -1], [1, 0]], d/dt Rᵀ = -ψ̇ S Rᵀ
    xi_dot = stack([meas.r * xi1 + (c * ex_dot + s * ey_dot), -meas.r * xi0 + (-s * ex_dot + c * ey_dot)])
    return stack([xi0, xi1]), xi_dot


def funnel_gain(xi: Array, nu: Array) -> Array:
    """tanh(χ_i²) with χ_i = ξ_i² (ν² - ξ_i²)⁻¹, eq (9); shape of xi, in [0, 1].

    Outside the funnel χ changes sign but χ² stays large, so the gain stays ≈ 1;
    at |ξ| = ν exactly χ = ±inf and tanh gives 1. The double-where keeps the
    gradient finite there.
    """
    gap = nu**2 - xi**2
    safe_gap = jnp.where(gap == 0.0, 1.0, gap)
    chi = xi**2 / safe_gap
    return jnp.where(gap == 0.0, 1.0, jnp.tanh(chi**2))


def memberships(a: Array, width: Array) -> Array:
    """(μ_N, μ_Z, μ_P)(a), eqs (24)-(26): Gaussians at -1, 0, 1, saturated at 1 outside; (3, ...)."""
    k = -0.5 / width**2
    mu_n = jnp.where(a < -1.0, 1.0, jnp.exp(k * (a + 1.0) ** 2))
    mu_z = jnp.exp(k * a**2)
    mu_p = jnp.where(a >= 1.0, 1.0, jnp.exp(k * (a - 1.0) ** 2))
    return stack([mu_n, mu_z, mu_p])


def fuzzy_regressor(x1: Array, x2: Array, width: Array) -> Array:
    """Normalised rule strengths γ of eq (22) for inputs (S_i, Ṡ_i) of any shape S: (9, *S).

    Rule j = 3 m + n fires with μ_m(x1) μ_n(x2), m, n over (N, Z, P); product
    inference, centre-average defuzzification. μ_Z > 0 everywhere, so the sum is > 0.
    The rule axis comes first (the controller moves it behind the axis of θ̂_i).
    """
    m1, m2 = memberships(x1, width), memberships(x2, width)  # (3, *S)
    w = m1[:, None] * m2[None, :]  # (3, 3, *S)
    w = w.reshape((N_RULES,) + w.shape[2:])
    return w / _sum_rules(w, axis=0)


def _sum_rules(a: Array, axis: int = 1) -> Array:
    """Σ_j over the rule axis ``axis`` (a leading axis) as explicit adds in index order.

    Same value as jnp.sum for these 9-term sums, but XLA:CPU fuses adds into the
    surrounding loop, while a reduce over a length-9 axis becomes a separate,
    slow library call (results/bench/NOTES.md).
    """

    def pick(j):
        return a[(slice(None),) * axis + (j,)]

    total = pick(0)
    for j in range(1, a.shape[axis]):
        total = total + pick(j)
    return total


def signed_power(a: Array, p: Array) -> Array:
    """|a|^p sign(a): the sign-preserving power used for x^(2l-1) when l is not an integer."""
    return jnp.sign(a) * jnp.abs(a) ** p


def nominal_inertia(cp: ControllerParams, variant: str) -> Array:
    """D̂ of eq (5), (2,): (m̂_u, m̂_r), or (m̂_u, m̂_r / L) for `lookahead`."""
    if variant == "lookahead":
        return stack([cp.m_hat[0], cp.m_hat[1] / cp.lookahead])
    return cp.m_hat


def control(
    t: Array, meas: Measurement, ref: Reference, cs: ControllerState, cp: ControllerParams, variant: str,
    l_is_one: bool = False,
) -> tuple[ControlOutput, ControllerState]:
    """Evaluate the controller: τ (eqs 18-19) and the controller-state derivative.

    Args:
      t: time, s.
      meas: measurement (no v_r).
      ref: reference position and velocity at t, and the task's funnel width ν (eq 10).
      cs: controller state.
      cp: controller parameters.
      variant: "paper", "no-funnel" (tanh(χ²) ≡ 1) or "lookahead".
      l_is_one: static promise that cp.l == 1: x^(2l-1) → x and (2l-1)|x|^(2l-2) → 1
        exactly, without the pow calls (RunConfig.l_is_one).
    Returns:
      (output, d/dt of the controller state); output.signals holds S, Ṡ, z, ρ̂, θ̂.
    """
    xi, xi_dot = tracking_error(meas, ref, cp, variant)
    g = jnp.ones_like(xi) if variant == "no-funnel" else funnel_gain(xi, ref.nu)
    # Sliding surface, eq (11), and its derivative (the second input of eq 23).
    x1 = xi + cp.zeta * cs.integral
    x2 = xi_dot + cp.zeta * g * xi
    # Backstepping variable z = x2 + k1 x1^(2l-1), eq (38); d/dt x1^(2l-1) = (2l-1)|x1|^(2l-2) x2.
    two_l = 2.0 * cp.l
    power = (lambda a, p: a) if l_is_one else signed_power
    x1_pow = power(x1, two_l - 1.0)
    if l_is_one:
        dpow = jnp.ones_like(x1)
    else:
        x1_abs = jnp.where(cp.l < 1.0, jnp.maximum(jnp.abs(x1), cp.l_floor), jnp.abs(x1))
        dpow = (two_l - 1.0) * x1_abs ** (two_l - 2.0)
    z = x2 + cp.k1 * x1_pow
    # Fuzzy estimate θ̂ᵀγ of the lumped uncertainty μ̄, eqs (22)-(26).
    gamma = jnp.moveaxis(fuzzy_regressor(x1, x2, cp.mf_width), 0, 1)  # (2, 9, ...)
    mu_hat = _sum_rules(cs.theta * gamma)
    # Robust term, eq (19), with the per-axis bound ρ̂_i.
    tau_robust = -z * cs.rho**2 / (jnp.abs(z) * cs.rho + cp.delta_r * jnp.exp(-cp.sigma_r * t))
    # Control law, eq (18), with K_1i = k_1i and K_2i = k_2i.
    d_hat = nominal_inertia(cp, variant)
    tau = -d_hat * (x1 + cp.k1 * dpow * x2 + cp.k2 * power(z, two_l - 1.0)) + d_hat * (tau_robust - mu_hat)
    tau = jnp.clip(tau, -cp.tau_max, cp.tau_max)
    # Adaptation laws, eqs (20)-(21), and the integral of eq (11).
    d_theta = cp.beta_theta[:, None] * z[:, None] * gamma - cp.sigma_theta[:, None] * cs.theta
    d_rho = cp.alpha_rho * jnp.abs(z) - cp.sigma_rho * cs.rho
    d_state = ControllerState(g * xi, d_theta, d_rho)
    signals = {"s": x1, "s_dot": x2, "z": z, "rho": cs.rho, "theta": cs.theta}
    return ControlOutput(tau, xi, xi_dot, signals), d_state


def _lookahead_point(x, y, c, s, cp):
    """p_h = p + L (cos ψ, sin ψ), the look-ahead point of the `lookahead` variant."""
    return x + cp.lookahead * c, y + cp.lookahead * s


VARIANTS = ("paper", "no-funnel", "lookahead")


def funnel(*, variant: str = "paper", l_is_one: bool = False) -> Controller:
    """The funnel backstepping law of eqs (8)-(26) as a :class:`Controller`.

    Args:
      variant: "paper" (eqs 8-26), "no-funnel" (tanh(χ²) → 1), "lookahead" (ξ of the
        point L ahead of the vessel, D̂ = diag(m̂_u, m̂_r / L)).
      l_is_one: static promise l = 1 (RunConfig.l_is_one; funnel_jax.config.specialise sets it).
    """
    if variant not in VARIANTS:
        raise ValueError(f"funnel variant {variant!r} is not one of {', '.join(VARIANTS)}")

    def apply(t, meas, ref, state, params):
        return control(t, meas, ref, state, params, variant, l_is_one)

    point = _lookahead_point if variant == "lookahead" else vessel_position
    return Controller(ControllerParams(), lambda params, dtype: initial_controller_state(dtype), apply, point)


registry.controllers.register("paper", functools.partial(funnel, variant="paper"))
registry.controllers.register("no-funnel", functools.partial(funnel, variant="no-funnel"))
registry.controllers.register("lookahead", functools.partial(funnel, variant="lookahead"))
