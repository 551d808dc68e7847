"""The Otter USV (Maritime Robotics; L = 2 m, 55 kg hull + 25 kg payload) as a 3-DOF plant.

Surge, sway and yaw of T. I. Fossen's Otter model, written from the equations of
Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2nd ed., Wiley
2021 (cited "F21" with the chapter or topic; the printed equation numbers were not
available to check, so none are quoted), with the parameters of his MIT-licensed
PythonVehicleSimulator, ``vehicles/otter.py`` and ``lib/gnc.py`` at commit 61a8f41 ("PVS"):

    ṗ = R(ψ)(ν_r + ν_c) + τ_dk,  ψ̇ = r + τ_dkψ                     paper eq (1)
    M ν̇_r + C_RB(ν_r) ν_r + C_A(ν_r) ν_r + D(ν_r) ν_r = τ + τ_d     paper eq (2), F21 Ch. 6

with ν_r = (u, v, r) the velocity relative to the water (PlantState's u, v, r), τ the
thrust the two propellers deliver and τ_d = (τ_dur, τ_dvr, τ_dr) of the scenario. The
3-DOF reduction keeps rows/columns (1, 2, 6) of Fossen's 6-DOF matrices with
w = p = q = 0 (heave, roll and pitch and the hydrostatics G η are dropped).

Current. The paper's state is already the relative velocity, so ν_r is integrated
directly. C_RB is written in Fossen's form that is independent of the linear
velocity (it depends on r only), for which M_RB ν̇ + C_RB(ν) ν = M_RB ν̇_r + C_RB(ν_r) ν_r
holds exactly when the current is irrotational and constant in the earth frame
(F21, ocean currents: irrotational constant current; M_RB ν̇_c + C_RB ν_c = 0). The
scenario's current is slowly varying and given in body axes: its acceleration term is
neglected, the approximation the paper's eq (2) makes too. The current enters the
kinematics only (``funnel_jax.model.plants.base.earth_velocity``, eq 1).

Batch: every function is elementwise in the state and parameter fields, so a field
may carry trailing batch axes (funnel_jax.model.layout); matrices are tuples of rows.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from funnel_jax import registry
from funnel_jax.domains import ANY, NONNEG, POS, POS_OR_INF
from funnel_jax.model.environment import Environment
from funnel_jax.model.layout import stack
from funnel_jax.model.plants.base import Plant, PlantState, earth_velocity, initial_plant_state

Array = jax.Array
G = 9.81  # m/s², PVS otter.py
N_STRIPS = 20  # cross-flow strips: PVS gnc.crossFlowDrag sums N + 1 = 21 stations, weight L/N each

_M_TOTAL, _RHO_HULL = 55.0 + 25.0, 1025.0  # kg; kg/m³ (PVS uses 1025 for the displaced volume)
# Draft T = ∇ / (2 C_b B_pont L), ∇ = m_total / ρ, C_b = 0.4, B_pont = 0.25 m (PVS otter.py).
_DRAFT = _M_TOTAL / _RHO_HULL / (2.0 * 0.4 * 0.25 * 2.0)
# Hoerner's 2-D cross-flow coefficient at B_pont / (2 T) = 0.6406: linear interpolation
# between the digitised points (0.5585, 1.0836) and (0.6464, 0.9986) (PVS gnc.Hoerner).
_CD_2D = 1.0836 + (0.25 / (2.0 * _DRAFT) - 0.5585) * (0.9986 - 1.0836) / (0.6464 - 0.5585)
_K_POS, _K_NEG = 0.02216 / 2.0, 0.01289 / 2.0  # N s²/rad², one propeller (PVS: bollard tests)


class OtterParams(NamedTuple):
    """Physical parameters of the Otter (PVS otter.py defaults). Every field is a sweepable leaf.

    draft, cd_2d, n_max and n_min are Fossen's derived values, stored as numbers: they are
    not recomputed when m_payload or k_pos is swept.
    """

    m_hull: Array | float = 55.0  # kg, hull mass `m`; added masses scale with it (PVS)
    m_payload: Array | float = 25.0  # kg, payload `mp` (PVS default)
    x_g_hull: Array | float = 0.2  # m, hull CG forward of CO, rg[0] (PVS)
    y_g_hull: Array | float = 0.0  # m, hull CG to starboard, rg[1] (PVS)
    x_payload: Array | float = 0.05  # m, payload location rp[0] (PVS)
    y_payload: Array | float = 0.0  # m, rp[1] (PVS)
    r_yaw: Array | float = 0.5  # m, hull yaw radius of gyration R66 = 0.25 L (PVS)
    added_surge: Array | float = 0.1  # -X_u̇ / m_hull (PVS "best practice")
    added_sway: Array | float = 1.5  # -Y_v̇ / m_hull (PVS)
    added_yaw: Array | float = 1.7  # -N_ṙ / I_z, I_z = PVS's Ig[2, 2] (see otter_mass_matrices)
    u_max: Array | float = 6 * 0.5144  # m/s, 6 kn top speed: X_u = -(full thrust) / u_max (PVS)
    t_sway: Array | float = 1.0  # s, sway time constant: Y_v = -M22 / T_sway (PVS)
    t_yaw: Array | float = 1.0  # s, yaw time constant: N_r = -M33 / T_yaw (PVS)
    yaw_quad: Array | float = 10.0  # s/rad, N_|r|r = yaw_quad · N_r (PVS "nonlinear yaw damping")
    length: Array | float = 2.0  # m, strip-theory length L (PVS)
    draft: Array | float = _DRAFT  # m, 0.1951, from m_total = 80 kg (PVS formula, see _DRAFT)
    rho: Array | float = 1026.0  # kg/m³, water density in cross-flow drag (PVS gnc.crossFlowDrag)
    cd_2d: Array | float = _CD_2D  # -, 1.0042, Hoerner cross-flow coefficient (PVS gnc.Hoerner)
    y_prop: Array | float = 0.395  # m, propeller lever arm, ±y_pont (PVS l1 = -y_pont, l2 = y_pont)
    k_pos: Array | float = _K_POS  # N s²/rad², thrust coefficient n > 0 (PVS 0.02216 / 2)
    k_neg: Array | float = _K_NEG  # N s²/rad², thrust coefficient n < 0 (PVS 0.01289 / 2)
    n_max: Array | float = math.sqrt(0.5 * 24.4 * G / _K_POS)  # rad/s, 103.9: 24.4 kgf bollard pull, 2 props
    n_min: Array | float = -math.sqrt(0.5 * 13.6 * G / _K_NEG)  # rad/s, -101.7: 13.6 kgf reverse pull

    DOMAINS = {
        **dict.fromkeys(("m_hull", "r_yaw", "length", "draft", "rho", "y_prop", "k_pos", "k_neg", "n_max"), POS),
        **dict.fromkeys(("m_payload", "added_surge", "added_sway", "added_yaw", "yaw_quad", "cd_2d"), NONNEG),
        **dict.fromkeys(("x_g_hull", "y_g_hull", "x_payload", "y_payload"), ANY),
        **dict.fromkeys(("u_max", "t_sway", "t_yaw"), POS_OR_INF),  # inf: no linear damping on that axis
        "n_min": (None, 0.0, False, False),  # reverse propeller speed limit, < 0
    }


def otter_mass_matrices(op: OtterParams):
    """(M_RB, M_A) about the CO, 3 × 3 as tuples of rows; M = M_RB + M_A.

    M_RB = Hᵀ(r_g) diag(m I₃, I_g) H(r_g) reduced to (u, v, r) (F21 Ch. 3, CG → CO):
      [[m, 0, -m y_g], [0, m, m x_g], [-m y_g, m x_g, I_z + m (x_g² + y_g²)]],
    m = hull + payload, r_g their joint CG, and I_z = m_h R66² + m_h |r_g|²_xy + m_p |r_p|²_xy
    (PVS's Ig = Ig_CG - m S(r_g)² - m_p S(r_p)², zz entry). M_A = diag(-X_u̇, -Y_v̇, -N_ṙ) (F21 Ch. 6).
    """
    m = op.m_hull + op.m_payload
    xg = (op.m_hull * op.x_g_hull + op.m_payload * op.x_payload) / m
    yg = (op.m_hull * op.y_g_hull + op.m_payload * op.y_payload) / m
    iz = op.m_hull * (op.r_yaw**2 + xg**2 + yg**2) + op.m_payload * (op.x_payload**2 + op.y_payload**2)
    z = jnp.zeros_like(m)
    mrb = ((m, z, -m * yg), (z, m, m * xg), (-m * yg, m * xg, iz + m * (xg**2 + yg**2)))
    ma = ((op.added_surge * op.m_hull, z, z), (z, op.added_sway * op.m_hull, z), (z, z, op.added_yaw * iz))
    return mrb, ma


def _mass(op: OtterParams):
    mrb, ma = otter_mass_matrices(op)
    return tuple(tuple(a + b for a, b in zip(ra, rb)) for ra, rb in zip(mrb, ma))


def _inv3(a):
    """Inverse of a 3 × 3 matrix (tuples of rows) by the adjugate, elementwise over batch axes."""
    (a11, a12, a13), (a21, a22, a23), (a31, a32, a33) = a
    c11, c12, c13 = a22 * a33 - a23 * a32, a23 * a31 - a21 * a33, a21 * a32 - a22 * a31
    det = a11 * c11 + a12 * c12 + a13 * c13
    adj = ((c11, a13 * a32 - a12 * a33, a12 * a23 - a13 * a22),
           (c12, a11 * a33 - a13 * a31, a13 * a21 - a11 * a23),
           (c13, a12 * a31 - a11 * a32, a11 * a22 - a12 * a21))
    return tuple(tuple(e / det for e in row) for row in adj)


def otter_nominal_inertia(op: OtterParams) -> Array:
    """(m̂_u, m̂_r) = (M11, M33), shape (2, ...): the diagonal D̂ of eq (5) for the Otter (85.5 kg, 42.65 kg m²)."""
    m = _mass(op)
    return stack([m[0][0], m[2][2]])


def otter_coriolis(nu, op: OtterParams):
    """C(ν_r) = C_RB + C_A, 3 × 3 tuples of rows; both skew-symmetric, so ν_rᵀ C ν_r = 0.

    C_RB = Hᵀ diag(m S(ω), -S(I_g ω)) H reduced to 3 DOF with ω = (0, 0, r) (F21 Ch. 3, the
    linear-velocity-independent form): [[0, -m r, -m x_g r], [m r, 0, -m y_g r], [m x_g r, m y_g r, 0]].
    C_A from M_A (F21 Ch. 3, the theorem giving C from M; 3-DOF form):
    [[0, 0, -A22 v], [0, 0, A11 u], [A22 v, -A11 u, 0]], with the Munk moment (A22 - A11) u v (PVS keeps it).
    """
    u, v, r = nu
    mrb, ma = otter_mass_matrices(op)
    m, mxg, myg = mrb[0][0], mrb[1][2], -mrb[0][2]
    a11, a22 = ma[0][0], ma[1][1]
    z = jnp.zeros_like(u * r * m)
    return ((z, -m * r, -mxg * r - a22 * v),
            (m * r, z, -myg * r + a11 * u),
            (mxg * r + a22 * v, myg * r - a11 * u, z))


def otter_damping(nu, op: OtterParams):
    """D(ν_r) ν_r as a 3-tuple (N, N, N m): linear, quadratic yaw and cross-flow drag (PVS).

    Linear (F21 Ch. 6, from time constants / top speed): d_u = (2 k_pos n_max²) / u_max, so full
    thrust holds u = u_max; d_v = M22 / T_sway; d_r = M33 / T_yaw; plus yaw_quad · d_r |r| r.
    Cross-flow drag by strip theory (F21 Ch. 6): Y = -½ ρ T C_d ∫ |v + x r| (v + x r) dx,
    N = -½ ρ T C_d ∫ x |v + x r| (v + x r) dx over x ∈ [-L/2, L/2], evaluated as PVS does:
    N_STRIPS + 1 stations x_k = -L/2 + k L/N, each of weight L/N (so a pure sway drag
    is (N + 1)/N = 1.05 of the exact integral). Returned with D ν's sign (+ = dissipative).
    """
    u, v, r = nu
    m = _mass(op)
    d_u = 2.0 * op.k_pos * op.n_max**2 / op.u_max
    d_v, d_r = m[1][1] / op.t_sway, m[2][2] / op.t_yaw
    c, dx = 0.5 * op.rho * op.draft * op.cd_2d, op.length / N_STRIPS
    y_cf = n_cf = 0.0
    for k in range(N_STRIPS + 1):
        x = op.length * (k / N_STRIPS - 0.5)
        w = v + x * r
        f = c * jnp.abs(w) * w * dx
        y_cf, n_cf = y_cf + f, n_cf + x * f
    return d_u * u, d_v * v + y_cf, d_r * r + op.yaw_quad * d_r * jnp.abs(r) * r + n_cf


def otter_thrust(n: Array, op: OtterParams) -> Array:
    """Propeller thrust T = k n|n|, k = k_pos for n > 0 and k_neg otherwise, N (PVS; F21, propeller thrust)."""
    return jnp.where(n > 0, op.k_pos, op.k_neg) * n * jnp.abs(n)


def otter_delivered_tau(tau_cmd: Array, op: OtterParams) -> tuple[Array, Array]:
    """Allocate (τ_u N, τ_r N m) to the two propellers, saturate, and return (τ delivered, n).

    Thrust configuration (PVS; F21, control allocation): τ_u = T1 + T2, τ_r = y_p (T1 - T2) (T1: port at
    y = -y_p, T2: starboard), inverted exactly: T1,2 = (τ_u ± τ_r / y_p) / 2. Each T is then
    limited to [T(n_min), T(n_max)]: T(n) is strictly increasing, so this is the same as
    saturating n to [n_min, n_max] and keeps the gradient (1 inside, 0 where clipped, as for
    jnp.clip). n = sign(T) √(|T| / k(T)) inverts the n|n| map with k by the sign of T
    (PVS's allocation uses k_pos for both signs). No propeller lag. Shapes: tau_cmd (2, ...),
    both outputs (2, ...).
    """
    half = 0.5 * tau_cmd[1] / op.y_prop
    t_cmd = stack([0.5 * tau_cmd[0] + half, 0.5 * tau_cmd[0] - half])
    t = jnp.clip(t_cmd, otter_thrust(op.n_min, op), otter_thrust(op.n_max, op))
    a = jnp.abs(t) / jnp.where(t > 0, op.k_pos, op.k_neg)
    pos = a > 0
    n = jnp.where(pos, jnp.sign(t) * jnp.sqrt(jnp.where(pos, a, 1.0)), 0.0)  # √ has no finite slope at 0
    return stack([t[0] + t[1], op.y_prop * (t[0] - t[1])]), n


def otter_nu_dot(nu, tau3, op: OtterParams):
    """ν̇_r = M⁻¹ (τ₃ - C(ν_r) ν_r - D(ν_r) ν_r) for a body force τ₃ = (X, Y, N), as a 3-tuple."""
    cm = otter_coriolis(nu, op)
    dn = otter_damping(nu, op)
    rhs = [tau3[i] - (cm[i][0] * nu[0] + cm[i][1] * nu[1] + cm[i][2] * nu[2]) - dn[i] for i in range(3)]
    mi = _inv3(_mass(op))
    return tuple(mi[i][0] * rhs[0] + mi[i][1] * rhs[1] + mi[i][2] * rhs[2] for i in range(3))


def otter_derivative(
    t: Array, s: PlantState, tau: Array, op: OtterParams, env: Environment, p_dot: Array | None = None
) -> PlantState:
    """Time derivative of the Otter; tau = commanded (τ_u N, τ_r N m), allocated and saturated here.

    Kinematics: paper eq (1) (earth_velocity: current and τ_dk). Dynamics: the module
    docstring's equation with τ = (τ_u, 0, τ_r) delivered and τ_d = scenario τ_dur, τ_dvr, τ_dr.
    p_dot: ṗ at (t, s) if already computed.
    """
    d = env.dist
    p_dot = earth_velocity(s, env) if p_dot is None else p_dot
    tau_del, _ = otter_delivered_tau(tau, op)
    tau3 = (tau_del[0] + d.dyn[0], d.dyn[1] + jnp.zeros_like(s.v), tau_del[1] + d.dyn[2])
    u_dot, v_dot, r_dot = otter_nu_dot((s.u, s.v, s.r), tau3, op)
    return PlantState(p_dot[0], p_dot[1], s.r + d.kin[2], u_dot, v_dot, r_dot)


def otter() -> Plant:
    """Fossen's Otter as plant ``otter``.

    τ is allocated to the propellers and saturated inside (otter_delivered_tau).
    """
    return Plant(OtterParams(), initial_plant_state, otter_derivative)


registry.plants.register("otter", otter)
