"""NumPy peer: the closed loop vectorised over the runs, a Python loop over time.

Written from the paper (vessel eqs 1-2, controller eqs 8-26, Simulation A of
Section 5.1, Euler) with funnel_jax's metric definitions, for the bench only.
With one run it is what a direct port of a MATLAB script does (a loop over time
of small array operations); with many runs each operation works on (B,) arrays.
Supports the vessel plant, the ``paper`` and ``lookahead`` controllers and the
``sectors`` current layout.
"""
from __future__ import annotations

import numpy as np

from funnel_jax.bench.pack import ACC, col, init_acc


def _p(P: np.ndarray, name: str, i: int = 0) -> np.ndarray:
    return P[:, col(name) + i]


def _zone(x, y):
    """Current zone 0..3 of φ = atan2(y, x) by exact comparisons.

    As funnel_jax.model.scenarios.simulation_a.zone_index.
    """
    origin = (x == 0) & (y == 0)
    z1 = (x > np.abs(y)) | (origin & ~np.signbit(x))
    z3 = ((x < 0) & (np.abs(y) <= -x)) | (origin & np.signbit(x))
    return np.where(z1, 0, np.where(z3, 2, np.where(y > 0, 1, 3)))


def _spow(a, p, one):
    return a if one else np.sign(a) * np.abs(a) ** p


def _mu(a, w):
    k = -0.5 / w**2
    return (np.where(a < -1.0, 1.0, np.exp(k * (a + 1.0) ** 2)), np.exp(k * a * a),
            np.where(a >= 1.0, 1.0, np.exp(k * (a - 1.0) ** 2)))


def _softplus(x):
    return np.maximum(x, 0.0) + np.log1p(np.exp(-np.abs(x)))


def _sigmoid(x):
    return 0.5 * (1.0 + np.tanh(0.5 * x))


class _Params:
    """Column views of P, looked up once (names as in funnel_jax.params)."""

    def __init__(self, P: np.ndarray, lookahead: bool):
        def g(n, i=0):
            return _p(P, n, i)

        self.m_u, self.m_v, self.m_r = g("vessel.m_u"), g("vessel.m_v"), g("vessel.m_r")
        self.d_u, self.d_v, self.d_r = g("vessel.d_u"), g("vessel.d_v"), g("vessel.d_r")
        # the task's funnel
        self.rho_0, self.rho_inf, self.beta = g("metrics.rho_0"), g("metrics.rho_inf"), g("metrics.beta")

        def pair(n):
            return g("controller." + n, 0), g("controller." + n, 1)

        self.zeta, self.k1, self.k2 = pair("zeta"), pair("k1"), pair("k2")
        self.delta_r, self.sigma_r = pair("delta_r"), pair("sigma_r")
        self.beta_th, self.sigma_th = pair("beta_theta"), pair("sigma_theta")
        self.alpha_rho, self.sigma_rho, self.tau_max = pair("alpha_rho"), pair("sigma_rho"), pair("tau_max")
        self.l, self.l_floor, self.w = g("controller.l"), g("controller.l_floor"), g("controller.mf_width")
        self.one = bool(np.all(self.l == 1.0))
        self.L = g("controller.lookahead")
        mh = pair("m_hat")
        self.d_hat = (mh[0], mh[1] / self.L if lookahead else mh[1])

        def s(n, i=0):
            return g("scenario." + n, i)

        self.v_line, self.t_c1, self.t_c2, self.w_c = s("v_line"), s("t_c1"), s("t_c2"), s("w_c")
        self.r_a, self.r_shrink, self.x_end, self.vy_end = s("r_a"), s("r_shrink"), s("x_end"), s("vy_end")
        self.cu = P[:, col("scenario.current_u"):col("scenario.current_u") + 4]
        self.cv = P[:, col("scenario.current_v"):col("scenario.current_v") + 4]
        self.cf, self.cs = s("current_freq"), s("current_scale")
        self.df, self.dp = s("dist_freq"), s("dist_phase")
        self.kin = [s("kin_scale") * s("kin_amp", i) for i in range(3)]
        self.dyn = [s("dyn_scale") * s("dyn_amp", i) for i in range(3)]
        self.x0 = P[:, col("scenario.x0"):col("scenario.x0") + 6]

        def m(n):
            return g("metrics." + n)

        self.eps = np.where(m("conv_eps") > 0, m("conv_eps"), 2.0 * self.rho_inf)
        self.blowup, self.margin, self.kappa, self.soft = (m("blowup"), m("safety_margin"), m("safety_sharpness"),
                                                           m("band_softness"))
        self.lookahead = lookahead


def _closed_loop(t: float, X: np.ndarray, p: _Params):
    """(dX (B, 28), τ (2, B), ξ (2, B), ν (B,)) at time t."""
    x, y, psi, u, v, r = X[:, 0], X[:, 1], X[:, 2], X[:, 3], X[:, 4], X[:, 5]
    c, s = np.cos(psi), np.sin(psi)
    wd = np.sin(p.df * t + p.dp)
    z = _zone(x, y)
    rows = np.arange(X.shape[0])
    uc = p.cs * p.cu[rows, z] * np.cos(p.cf * t)
    vc = p.cs * p.cv[rows, z] * np.sin(p.cf * t)
    xd = c * (u + uc) - s * (v + vc) + p.kin[0] * wd  # eq (1)
    yd = s * (u + uc) + c * (v + vc) + p.kin[1] * wd
    # Reference, eqs (64)-(65).
    rad = p.r_a - p.r_shrink * t
    om = np.pi / p.w_c
    ca, sa = np.cos(om * (t - p.t_c1)), np.sin(om * (t - p.t_c1))
    first, last = t < p.t_c1, t >= p.t_c2
    pdx = np.where(first, p.v_line * t, np.where(last, p.x_end, rad * ca))
    pdy = np.where(first, 0.0, np.where(last, p.vy_end * (t - p.t_c2), rad * sa))
    vdx = np.where(first, p.v_line, np.where(last, 0.0, -p.r_shrink * ca - rad * om * sa))
    vdy = np.where(first, 0.0, np.where(last, p.vy_end, -p.r_shrink * sa + rad * om * ca))
    px, py, pxd, pyd = x, y, xd, yd
    if p.lookahead:
        px, py, pxd, pyd = x + p.L * c, y + p.L * s, xd - p.L * r * s, yd + p.L * r * c
    ex, ey, fx, fy = px - pdx, py - pdy, pxd - vdx, pyd - vdy
    xi = (c * ex + s * ey, -s * ex + c * ey)  # eq (8)
    xi_dot = (r * xi[1] + c * fx + s * fy, -r * xi[0] - s * fx + c * fy)
    nu = (p.rho_0 - p.rho_inf) / (1.0 + p.beta * t) + p.rho_inf  # eq (10)
    dX = np.empty_like(X)
    tau = []
    two_l = 2.0 * p.l
    for i in range(2):
        e, ed = xi[i], xi_dot[i]
        gap = nu * nu - e * e
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(gap == 0.0, 1.0, np.tanh((e * e / np.where(gap == 0.0, 1.0, gap)) ** 2))  # eq (9)
        x1 = e + p.zeta[i] * X[:, 6 + i]  # eq (11)
        x2 = ed + p.zeta[i] * g * e
        if p.one:
            dpow = 1.0
        else:
            a1 = np.where(p.l < 1.0, np.maximum(np.abs(x1), p.l_floor), np.abs(x1))
            dpow = (two_l - 1.0) * a1 ** (two_l - 2.0)
        zz = x2 + p.k1[i] * _spow(x1, two_l - 1.0, p.one)  # eq (38)
        m1, m2 = _mu(x1, p.w), _mu(x2, p.w)  # eqs (24)-(26)
        w = np.stack([a * b for a in m1 for b in m2], axis=1)  # (B, 9), rule j = 3 m + n
        gamma = w / w.sum(axis=1, keepdims=True)  # eq (22)
        th = X[:, 8 + 9 * i:17 + 9 * i]
        mu_hat = np.einsum("bj,bj->b", th, gamma)
        rho = X[:, 26 + i]
        tr = -zz * rho**2 / (np.abs(zz) * rho + p.delta_r[i] * np.exp(-p.sigma_r[i] * t))  # eq (19)
        dh = p.d_hat[i]
        ti = -dh * (x1 + p.k1[i] * dpow * x2 + p.k2[i] * _spow(zz, two_l - 1.0, p.one)) + dh * (tr - mu_hat)  # eq (18)
        tau.append(np.clip(ti, -p.tau_max[i], p.tau_max[i]))
        dX[:, 8 + 9 * i:17 + 9 * i] = (p.beta_th[i] * zz)[:, None] * gamma - p.sigma_th[i][:, None] * th  # eq (20)
        dX[:, 26 + i] = p.alpha_rho[i] * np.abs(zz) - p.sigma_rho[i] * rho  # eq (21)
        dX[:, 6 + i] = g * e
    dX[:, 0], dX[:, 1], dX[:, 2] = xd, yd, r + p.kin[2] * wd
    dX[:, 3] = (tau[0] + p.m_v * v * r - p.d_u * u + p.dyn[0] * wd) / p.m_u  # eq (2)
    dX[:, 4] = (-p.m_u * u * r - p.d_v * v + p.dyn[1] * wd) / p.m_v
    dX[:, 5] = (tau[1] + (p.m_u - p.m_v) * u * v - p.d_r * r + p.dyn[2] * wd) / p.m_r
    return dX, np.stack(tau), np.stack(xi), nu


def _update(A, t, k, tau, xi, nu, X, p: _Params, weight, norm_steps):
    """Fold one sample into the accumulators of the live runs (funnel_jax.sim.metrics.update_metrics)."""
    live = A[:, ACC["diverged"]] < 0.5
    a = np.abs(xi)  # (2, B)
    ratio = a / nu
    outside = ratio >= 1.0
    new = A.copy()

    def sl(n, k=2):
        return slice(ACC[n], ACC[n] + k)

    new[:, sl("max_ratio")] = np.maximum(A[:, sl("max_ratio")], ratio.T)
    fv = A[:, sl("first_violation")]
    new[:, sl("first_violation")] = np.where(outside.T & np.isnan(fv), t, fv)
    new[:, sl("time_outside")] += weight * outside.T
    new[:, ACC["time_outside_any"]] += weight * outside.any(axis=0)
    new[:, sl("last_exceed")] = np.where(a.T >= p.eps[:, None], t, A[:, sl("last_exceed")])
    new[:, sl("iae")] += weight * a.T
    new[:, sl("ise")] += weight * (xi**2).T
    new[:, ACC["effort"]] += weight * (tau**2).sum(axis=0)
    new[:, sl("max_tau")] = np.maximum(A[:, sl("max_tau")], np.abs(tau).T)
    new[:, ACC["max_r"]] = np.maximum(A[:, ACC["max_r"]], np.abs(X[:, 5]))
    new[:, ACC["max_v"]] = np.maximum(A[:, ACC["max_v"]], np.abs(X[:, 4]))
    new[:, ACC["safety"]] += weight * (_softplus(p.kappa * (ratio - 1.0 + p.margin)) / p.kappa).sum(axis=0)
    new[:, ACC["band_time"]] += weight * _sigmoid((a - p.eps) / (p.soft * p.eps)).sum(axis=0)
    for j, ks in enumerate(norm_steps):
        if k == ks:
            new[:, ACC["norm_at"] + j] = np.sqrt((xi**2).sum(axis=0))
    A[live] = new[live]


def rollout(P: np.ndarray, n_steps: int, dt: float, controller: str, norm_steps: np.ndarray):
    """Simulate the runs of P (B, N_PARAMS); returns final states (B, 28) and accumulators."""
    if controller not in ("paper", "lookahead"):
        raise ValueError(f"the NumPy peer supports controller paper or lookahead, not {controller!r}")
    p = _Params(P, controller == "lookahead")
    B = P.shape[0]
    X = np.zeros((B, 28))
    X[:, :6] = p.x0
    A = init_acc(B, len(norm_steps))
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n_steps):
            t = k * dt
            dX, tau, xi, nu = _closed_loop(t, X, p)
            Xn = X + dt * dX
            ok = np.all(np.abs(Xn) < p.blowup[:, None], axis=1) & np.all(np.isfinite(tau), axis=0)
            ok &= A[:, ACC["diverged"]] < 0.5
            _update(A, t, k, tau, xi, nu, X, p, dt, norm_steps)
            first = ~ok & (A[:, ACC["diverged"]] < 0.5)
            A[first, ACC["diverged"]] = 1.0
            A[first, ACC["divergence_time"]] = t + dt
            X = np.where(ok[:, None], Xn, X)
        t_end = n_steps * dt
        _, tau, xi, nu = _closed_loop(t_end, X, p)
        _update(A, t_end, n_steps, tau, xi, nu, X, p, 0.0, norm_steps)
    return X, A
