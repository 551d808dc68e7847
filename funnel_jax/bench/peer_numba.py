"""Numba peer: a compiled scalar loop over time per run, ``prange`` over the runs.

Written from the paper (vessel eqs 1-2, controller eqs 8-26, Simulation A of
Section 5.1, Euler or RK4), with funnel_jax's metric definitions, for the bench only.
One run is a plain scalar loop (what a careful C or Fortran port would be); the
batch is spread over all cores with ``numba.prange``. Supports the vessel plant,
the ``paper`` and ``lookahead`` controllers and the ``sectors`` current layout.
"""
from __future__ import annotations

import math

import numpy as np

try:
    import numba
except ImportError as e:  # pragma: no cover - the bench reports it
    raise ImportError("the Numba peer needs numba: pip install 'funnel-jax[bench]'") from e

from funnel_jax.bench.pack import ACC, col, init_acc, n_acc

# Parameter columns (compile-time constants for Numba).
M_U, M_V, M_R = col("vessel.m_u"), col("vessel.m_v"), col("vessel.m_r")
D_U, D_V, D_R = col("vessel.d_u"), col("vessel.d_v"), col("vessel.d_r")
RHO0, RHOINF, BETA = col("metrics.rho_0"), col("metrics.rho_inf"), col("metrics.beta")
ZETA, K1, K2 = col("controller.zeta"), col("controller.k1"), col("controller.k2")
DELTA_R, SIGMA_R = col("controller.delta_r"), col("controller.sigma_r")
BETA_TH, SIGMA_TH = col("controller.beta_theta"), col("controller.sigma_theta")
ALPHA_RHO, SIGMA_RHO = col("controller.alpha_rho"), col("controller.sigma_rho")
L_EXP, L_FLOOR, M_HAT = col("controller.l"), col("controller.l_floor"), col("controller.m_hat")
MF_W, LOOK, TAU_MAX = col("controller.mf_width"), col("controller.lookahead"), col("controller.tau_max")
V_LINE, T_C1, T_C2, W_C = col("scenario.v_line"), col("scenario.t_c1"), col("scenario.t_c2"), col("scenario.w_c")
R_A, R_SHRINK, X_END, VY_END = (col("scenario.r_a"), col("scenario.r_shrink"), col("scenario.x_end"),
                                col("scenario.vy_end"))
CUR_U, CUR_V, CUR_F, CUR_S = (col("scenario.current_u"), col("scenario.current_v"), col("scenario.current_freq"),
                              col("scenario.current_scale"))
DIST_F, DIST_P = col("scenario.dist_freq"), col("scenario.dist_phase")
KIN_A, DYN_A, KIN_S, DYN_S = (col("scenario.kin_amp"), col("scenario.dyn_amp"), col("scenario.kin_scale"),
                              col("scenario.dyn_scale"))
X0 = col("scenario.x0")  # x0, y0, psi0, u0, v0, r0 are consecutive
CONV_EPS, BLOWUP = col("metrics.conv_eps"), col("metrics.blowup")
S_MARGIN, S_SHARP, B_SOFT = col("metrics.safety_margin"), col("metrics.safety_sharpness"), col("metrics.band_softness")
A_MAXR, A_FV, A_TO, A_TOA, A_LE = (ACC["max_ratio"], ACC["first_violation"], ACC["time_outside"],
                                   ACC["time_outside_any"], ACC["last_exceed"])
A_IAE, A_ISE, A_EFF, A_MT, A_MR, A_MV = (ACC["iae"], ACC["ise"], ACC["effort"], ACC["max_tau"], ACC["max_r"],
                                        ACC["max_v"])
A_DIV, A_DT, A_SAFE, A_BAND, A_NORM = (ACC["diverged"], ACC["divergence_time"], ACC["safety"], ACC["band_time"],
                                       ACC["norm_at"])
N_STATE = 28  # [x y ψ u v r | ∫(2) | θ̂ (2×9) | ρ̂ (2)]

jit = numba.njit(cache=False, fastmath=False, error_model="numpy")


@jit
def _zone(x, y):
    """Current zone 0..3 of φ = atan2(y, x) by exact comparisons.

    As funnel_jax.model.scenarios.simulation_a.zone_index.
    """
    if x == 0.0 and y == 0.0:
        return 2 if math.copysign(1.0, x) < 0.0 else 0
    if x > abs(y):
        return 0
    if x < 0.0 and abs(y) <= -x:
        return 2
    return 1 if y > 0.0 else 3


@jit
def _spow(a, p):
    """|a|^p sign(a); p = 1 short-cut (l = 1) as in funnel_jax.model.controllers.funnel."""
    if p == 1.0:
        return a
    return math.copysign(abs(a) ** p, a) if a != 0.0 else 0.0


@jit
def _mu(a, w):
    k = -0.5 / (w * w)
    mn = 1.0 if a < -1.0 else math.exp(k * (a + 1.0) ** 2)
    mz = math.exp(k * a * a)
    mp = 1.0 if a >= 1.0 else math.exp(k * (a - 1.0) ** 2)
    return mn, mz, mp


@jit
def _softplus(x):
    return max(x, 0.0) + math.log1p(math.exp(-abs(x)))


@jit
def _sigmoid(x):
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


@jit
def _closed_loop(t, X, p, look, dX, out):
    """dX = d/dt of the closed loop at (t, X); out = (τ_u, τ_r, ξ_1, ξ_2, ν)."""
    x, y, psi, u, v, r = X[0], X[1], X[2], X[3], X[4], X[5]
    c, s = math.cos(psi), math.sin(psi)
    # Disturbances and current, Section 5.1.
    wd = math.sin(p[DIST_F] * t + p[DIST_P])
    z = _zone(x, y)
    wc = p[CUR_F] * t
    uc = p[CUR_S] * p[CUR_U + z] * math.cos(wc)
    vc = p[CUR_S] * p[CUR_V + z] * math.sin(wc)
    kx, ky, kpsi = p[KIN_S] * p[KIN_A] * wd, p[KIN_S] * p[KIN_A + 1] * wd, p[KIN_S] * p[KIN_A + 2] * wd
    xd = c * (u + uc) - s * (v + vc) + kx  # eq (1)
    yd = s * (u + uc) + c * (v + vc) + ky
    # Reference, eqs (64)-(65).
    if t < p[T_C1]:
        pdx, pdy, vdx, vdy = p[V_LINE] * t, 0.0, p[V_LINE], 0.0
    elif t >= p[T_C2]:
        pdx, pdy, vdx, vdy = p[X_END], p[VY_END] * (t - p[T_C2]), 0.0, p[VY_END]
    else:
        rad = p[R_A] - p[R_SHRINK] * t
        om = math.pi / p[W_C]
        ca, sa = math.cos(om * (t - p[T_C1])), math.sin(om * (t - p[T_C1]))
        pdx, pdy = rad * ca, rad * sa
        vdx, vdy = -p[R_SHRINK] * ca - rad * om * sa, -p[R_SHRINK] * sa + rad * om * ca
    px, py, pxd, pyd = x, y, xd, yd
    mh1 = p[M_HAT + 1]
    if look:
        L = p[LOOK]
        px, py, pxd, pyd = x + L * c, y + L * s, xd - L * r * s, yd + L * r * c
        mh1 = mh1 / L
    # Tracking error, eq (8).
    ex, ey, fx, fy = px - pdx, py - pdy, pxd - vdx, pyd - vdy
    e1, e2 = c * ex + s * ey, -s * ex + c * ey
    ed1, ed2 = r * e2 + c * fx + s * fy, -r * e1 - s * fx + c * fy
    nu = (p[RHO0] - p[RHOINF]) / (1.0 + p[BETA] * t) + p[RHOINF]  # eq (10)
    two_l = 2.0 * p[L_EXP]
    taus = (0.0, 0.0)
    for i in range(2):
        e, ed = (e1, ed1) if i == 0 else (e2, ed2)
        gap = nu * nu - e * e
        g = 1.0 if gap == 0.0 else math.tanh((e * e / gap) ** 2)  # eq (9)
        x1 = e + p[ZETA + i] * X[6 + i]  # eq (11)
        x2 = ed + p[ZETA + i] * g * e
        a1 = abs(x1)
        if p[L_EXP] < 1.0:
            a1 = max(a1, p[L_FLOOR])
        dpow = 1.0 if two_l == 2.0 else (two_l - 1.0) * a1 ** (two_l - 2.0)
        zz = x2 + p[K1 + i] * _spow(x1, two_l - 1.0)  # eq (38)
        n1, z1, p1 = _mu(x1, p[MF_W])  # eqs (24)-(26)
        n2, z2, p2 = _mu(x2, p[MF_W])
        w = (n1 * n2, n1 * z2, n1 * p2, z1 * n2, z1 * z2, z1 * p2, p1 * n2, p1 * z2, p1 * p2)
        tot = 0.0
        for j in range(9):
            tot += w[j]
        th0 = 8 + 9 * i
        mu_hat = 0.0
        for j in range(9):
            mu_hat += X[th0 + j] * (w[j] / tot)  # eq (22)
        rho = X[26 + i]
        tr = -zz * rho * rho / (abs(zz) * rho + p[DELTA_R + i] * math.exp(-p[SIGMA_R + i] * t))  # eq (19)
        dh = p[M_HAT] if i == 0 else mh1
        tau = -dh * (x1 + p[K1 + i] * dpow * x2 + p[K2 + i] * _spow(zz, two_l - 1.0)) + dh * (tr - mu_hat)  # eq (18)
        tau = min(max(tau, -p[TAU_MAX + i]), p[TAU_MAX + i])
        for j in range(9):  # eq (20)
            dX[th0 + j] = p[BETA_TH + i] * zz * (w[j] / tot) - p[SIGMA_TH + i] * X[th0 + j]
        dX[26 + i] = p[ALPHA_RHO + i] * abs(zz) - p[SIGMA_RHO + i] * rho  # eq (21)
        dX[6 + i] = g * e
        taus = (tau, taus[1]) if i == 0 else (taus[0], tau)
    tu, trr = taus
    dX[0], dX[1], dX[2] = xd, yd, r + kpsi
    dX[3] = (tu + p[M_V] * v * r - p[D_U] * u + p[DYN_S] * p[DYN_A] * wd) / p[M_U]  # eq (2)
    dX[4] = (-p[M_U] * u * r - p[D_V] * v + p[DYN_S] * p[DYN_A + 1] * wd) / p[M_V]
    dX[5] = (trr + (p[M_U] - p[M_V]) * u * v - p[D_R] * r + p[DYN_S] * p[DYN_A + 2] * wd) / p[M_R]
    out[0], out[1], out[2], out[3], out[4] = tu, trr, e1, e2, nu


@jit
def _update(acc, t, k, out, X, p, weight, norm_steps):
    """Fold one sample into the accumulators (funnel_jax.sim.metrics.update_metrics)."""
    if acc[A_DIV] > 0.5:
        return
    eps = p[CONV_EPS] if p[CONV_EPS] > 0 else 2.0 * p[RHOINF]
    kap = p[S_SHARP]
    nu = out[4]
    any_out = False
    sq = 0.0
    for i in range(2):
        a = abs(out[2 + i])
        ratio = a / nu
        outside = ratio >= 1.0
        any_out = any_out or outside
        acc[A_MAXR + i] = max(acc[A_MAXR + i], ratio)
        if outside and math.isnan(acc[A_FV + i]):
            acc[A_FV + i] = t
        if outside:
            acc[A_TO + i] += weight
        if a >= eps:
            acc[A_LE + i] = t
        acc[A_IAE + i] += weight * a
        acc[A_ISE + i] += weight * out[2 + i] ** 2
        acc[A_MT + i] = max(acc[A_MT + i], abs(out[i]))
        acc[A_SAFE] += weight * _softplus(kap * (ratio - 1.0 + p[S_MARGIN])) / kap
        acc[A_BAND] += weight * _sigmoid((a - eps) / (p[B_SOFT] * eps))
        sq += out[2 + i] ** 2
    if any_out:
        acc[A_TOA] += weight
    acc[A_EFF] += weight * (out[0] ** 2 + out[1] ** 2)
    acc[A_MR] = max(acc[A_MR], abs(X[5]))
    acc[A_MV] = max(acc[A_MV], abs(X[4]))
    for j in range(norm_steps.shape[0]):
        if k == norm_steps[j]:
            acc[A_NORM + j] = math.sqrt(sq)


@jit
def _run_one(p, n_steps, dt, look, norm_steps, X, acc, rk4=False):
    """One run: Euler (or RK4) steps with divergence freezing (funnel_jax.sim.rollout.advance), then the final sample.

    rk4: the classical RK4 step of funnel_jax.sim.solvers.fixed.rk4, the controller re-evaluated at every
    stage and its states integrated with the plant's; the metrics read the first stage's output.
    """
    dX = np.zeros(N_STATE)
    Xn = np.zeros(N_STATE)
    Xs = np.zeros(N_STATE)  # a later stage's state
    kS = np.zeros(N_STATE)  # a later stage's derivative
    dsum = np.zeros(N_STATE)  # k1 + 2 k2 + 2 k3 + k4
    out = np.zeros(5)
    out_s = np.zeros(5)  # a later stage's controller output (not used)
    for i in range(6):
        X[i] = p[X0 + i]
    blow = p[BLOWUP]
    for k in range(n_steps):
        t = k * dt
        _closed_loop(t, X, p, look, dX, out)
        if rk4:
            for i in range(N_STATE):
                dsum[i] = dX[i]
                Xs[i] = X[i] + 0.5 * dt * dX[i]
            _closed_loop(t + 0.5 * dt, Xs, p, look, kS, out_s)
            for i in range(N_STATE):
                dsum[i] += 2.0 * kS[i]
                Xs[i] = X[i] + 0.5 * dt * kS[i]
            _closed_loop(t + 0.5 * dt, Xs, p, look, kS, out_s)
            for i in range(N_STATE):
                dsum[i] += 2.0 * kS[i]
                Xs[i] = X[i] + dt * kS[i]
            _closed_loop(t + dt, Xs, p, look, kS, out_s)
            for i in range(N_STATE):
                dsum[i] = (dsum[i] + kS[i]) / 6.0
        ok = math.isfinite(out[0]) and math.isfinite(out[1]) and acc[A_DIV] < 0.5
        for i in range(N_STATE):
            Xn[i] = X[i] + dt * (dsum[i] if rk4 else dX[i])
            ok = ok and abs(Xn[i]) < blow  # NaN compares false
        _update(acc, t, k, out, X, p, dt, norm_steps)
        if ok:
            X[:] = Xn
        elif acc[A_DIV] < 0.5:
            acc[A_DIV] = 1.0
            acc[A_DT] = t + dt
    t_end = n_steps * dt
    _closed_loop(t_end, X, p, look, dX, out)
    _update(acc, t_end, n_steps, out, X, p, 0.0, norm_steps)


@numba.njit(parallel=True, cache=False)
def _run_batch(P, n_steps, dt, look, norm_steps, X, A, rk4):
    for b in numba.prange(P.shape[0]):
        _run_one(P[b], n_steps, dt, look, norm_steps, X[b], A[b], rk4)


def rollout(P: np.ndarray, n_steps: int, dt: float, controller: str, norm_steps: np.ndarray, parallel: bool = True,
            integrator: str = "euler"):
    """Simulate the runs of P (B, N_PARAMS); returns final states (B, 28) and accumulators.

    parallel: prange over the runs on all Numba threads; False runs the same
    compiled scalar loop one run after another. integrator: ``euler`` or ``rk4``.
    """
    if controller not in ("paper", "lookahead"):
        raise ValueError(f"the Numba peer supports controller paper or lookahead, not {controller!r}")
    if integrator not in ("euler", "rk4"):
        raise ValueError(f"the Numba peer supports integrator euler or rk4, not {integrator!r}")
    B = P.shape[0]
    X = np.zeros((B, N_STATE))
    A = init_acc(B, len(norm_steps))
    look = controller == "lookahead"
    rk4 = integrator == "rk4"
    if parallel:
        _run_batch(P, n_steps, dt, look, norm_steps, X, A, rk4)
    else:
        for b in range(B):
            _run_one(P[b], n_steps, dt, look, norm_steps, X[b], A[b], rk4)
    return X, A


def n_threads() -> int:
    return numba.get_num_threads()


__all__ = ["n_acc", "n_threads", "rollout"]
