"""Independent plain-NumPy (float64, scalar) reference implementation of the
closed loop of

    "Safe Robust Adaptive Motion Control for Underactuated Marine Robots"
    (preprint 202405.2020.v1), Sections 2, 3 and 5.1,

used as a test oracle for the JAX implementation.  It deliberately imports
nothing from ``funnel_jax``: it was written only from the paper and from the
project's binding interpretation rules.  Clarity is preferred over speed: the
code is scalar, with explicit loops, and cites the paper's equation numbers.

State layouts
-------------
plant state      s = [x, y, psi, u, v, r]          (u, v, r = u_r, v_r, r)
controller state integral I (2,), theta (2, 9), rho (2,)
closed loop      X = [s(6), I(2), theta.ravel()(18), rho(2)]  -> (28,)
                 (theta row-major: X[8:17] = theta of axis 1, X[17:26] = axis 2)

Plants:   "vessel" (eqs 1-2) and "design-model" (heading frozen, see
          ``plant_derivative``).
Variants: "paper", "no-funnel" (tanh(chi^2) replaced by 1), "lookahead"
          (hand point p_h = p + L [cos psi, sin psi]).
Current layouts: "sectors", "uniform", "none".
"""

import math

import numpy as np

# ---------------------------------------------------------------------------
# Parameter containers (plain dicts).  Use the default_*() functions for
# fresh, independent copies.
# ---------------------------------------------------------------------------


def default_vessel():
    """Table 1 of the paper."""
    return dict(
        m_u=47.52,
        m_v=104.05,
        m_r=13.38,
        d_u=13.5,
        d_v=44.96,
        d_r=27.2,
    )


def default_controller():
    """Table 2 of the paper plus the implementation parameters of the rules."""
    return dict(
        rho_0=25.0,
        rho_inf=0.25,
        beta=0.06,
        zeta=(0.8, 0.8),
        k1=(8.0, 8.0),
        k2=(39.5, 39.5),
        delta_r=(0.1, 0.1),
        sigma_r=(0.2, 0.2),
        beta_theta=(20.0, 8.0),
        sigma_theta=(5e-4, 5e-4),
        alpha_rho=(0.1, 0.1),
        sigma_rho=(0.1, 0.1),
        l=1.0,
        l_floor=1e-6,
        m_hat=(47.52, 13.38),
        mf_width=0.5,
        lookahead=1.0,
        tau_max=(math.inf, math.inf),
    )


def default_scenario():
    """Section 5.1: disturbances, water current, reference (64)-(65), initial state."""
    return dict(
        # disturbances, Section 5.1:  amp * sin(0.1 t - 10)
        dist_freq=0.1,
        dist_phase=-10.0,
        kin_amp=(0.05, 0.05, 0.05),   # (tdkx, tdky, tdkpsi)
        dyn_amp=(10.0, 0.2, 0.2),     # (tdu, tdv, tdr)
        kin_scale=1.0,
        dyn_scale=1.0,
        # water current, Section 5.1 (zones Z1..Z4)
        current_u=(-0.1, 0.2, 0.4, 0.3),
        current_v=(0.2, -0.1, 0.2, -0.1),
        current_freq=0.1,
        current_scale=1.0,
        # reference, eqs (64)-(65)
        v_line=0.5,
        t_c1=200.0,
        t_c2=1400.0,
        w_c=400.0,
        r_a=310.0 / 3.0,
        r_shrink=1.0 / 60.0,
        x_end=-80.0,
        vy_end=-0.4,
        # initial plant state (Section 5.1); controller states start at zero
        x0=-1.2,
        y0=-8.0,
        psi0=math.pi / 6.0,
        u0=0.0,
        v0=0.0,
        r0=0.0,
    )


VESSEL = default_vessel()
CONTROLLER = default_controller()
SCENARIO = default_scenario()

PLANTS = ("vessel", "design-model")
VARIANTS = ("paper", "no-funnel", "lookahead")
LAYOUTS = ("sectors", "uniform", "none")


# ---------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------


def _rot(psi):
    """Rotation matrix R(psi) of eqs (1) and (3)."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]], dtype=np.float64)


_S = np.array([[0.0, -1.0], [1.0, 0.0]], dtype=np.float64)  # skew matrix


def _sig(a, p):
    """sig(a, p) = |a|^p * sign(a), with sig(0, p) = 0."""
    a = float(a)
    if a == 0.0:
        return 0.0
    return math.copysign(abs(a) ** p, a)


def _check(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"unknown {name} {value!r}; expected one of {allowed}")


# ---------------------------------------------------------------------------
# Scenario: reference, current, disturbances
# ---------------------------------------------------------------------------


def reference(t, sc):
    """Desired position p_d and its analytic time derivative, eqs (64)-(65).

    "Ra - Ts/60" is read as r_a - r_shrink * t (radius shrinking in time); with
    the defaults this makes p_d continuous at t_c1 (radius 100 = 0.5*200) and
    at t_c2 (radius 80, angle 3*pi -> (-80, 0)).  The derivative returned is
    that of the active piece (it jumps at t_c1 and t_c2).
    """
    t = float(t)
    if t < sc["t_c1"]:
        p = np.array([sc["v_line"] * t, 0.0])
        pdot = np.array([sc["v_line"], 0.0])
    elif t < sc["t_c2"]:
        rad = sc["r_a"] - sc["r_shrink"] * t
        rad_dot = -sc["r_shrink"]
        omega = math.pi / sc["w_c"]
        ang = omega * (t - sc["t_c1"])
        c, s = math.cos(ang), math.sin(ang)
        p = np.array([rad * c, rad * s])
        pdot = np.array([rad_dot * c - rad * omega * s,
                         rad_dot * s + rad * omega * c])
    else:
        p = np.array([sc["x_end"], sc["vy_end"] * (t - sc["t_c2"])])
        pdot = np.array([0.0, sc["vy_end"]])
    return p.astype(np.float64), pdot.astype(np.float64)


def zone_index(x, y):
    """Zone of the water current (Section 5.1) from phi = atan2(y, x) in degrees.

    0: Z1 |phi| < 45;  1: Z2 45 <= phi < 135;  2: Z3 |phi| >= 135;
    3: Z4 otherwise (-135 < phi <= -45).
    """
    phi = math.degrees(math.atan2(float(y), float(x)))
    if abs(phi) < 45.0:
        return 0
    if 45.0 <= phi < 135.0:
        return 1
    if abs(phi) >= 135.0:
        return 2
    return 3


def current_body(t, x, y, sc, layout="sectors"):
    """Body-frame water current (u_c, v_c) entering eq (1).

    u_c = scale * current_u[z] * cos(f t),  v_c = scale * current_v[z] * sin(f t).
    """
    _check("layout", layout, LAYOUTS)
    if layout == "none":
        return np.zeros(2, dtype=np.float64)
    z = zone_index(x, y) if layout == "sectors" else 0
    w = sc["current_freq"] * float(t)
    k = sc["current_scale"]
    return np.array([k * sc["current_u"][z] * math.cos(w),
                     k * sc["current_v"][z] * math.sin(w)], dtype=np.float64)


def disturbances(t, sc):
    """Kinematic (tdkx, tdky, tdkpsi) and dynamic (tdu, tdv, tdr) disturbances.

    Section 5.1: amp * sin(dist_freq * t + dist_phase).
    """
    s = math.sin(sc["dist_freq"] * float(t) + sc["dist_phase"])
    kin = np.array([sc["kin_scale"] * a * s for a in sc["kin_amp"]], dtype=np.float64)
    dyn = np.array([sc["dyn_scale"] * a * s for a in sc["dyn_amp"]], dtype=np.float64)
    return kin, dyn


# ---------------------------------------------------------------------------
# Plant
# ---------------------------------------------------------------------------


def earth_velocity(t, s, sc, plant="vessel", layout="sectors"):
    """pdot = [xdot, ydot] from eq (1): R(psi) [u + u_c, v + v_c] + [tdkx, tdky].

    For the design model r = 0 and psi is frozen, but the translational part
    of eq (1) is the same (current and kinematic disturbance included).
    """
    _check("plant", plant, PLANTS)
    x, y, psi, u, v = (float(s[0]), float(s[1]), float(s[2]), float(s[3]), float(s[4]))
    uc, vc = current_body(t, x, y, sc, layout)
    kin, _ = disturbances(t, sc)
    return _rot(psi) @ np.array([u + uc, v + vc]) + kin[:2]


def plant_derivative(t, s, tau, vessel, sc, plant="vessel", layout="sectors"):
    """sdot for s = [x, y, psi, u, v, r] under control tau = [tau_u, tau_r].

    "vessel":  eq (1) and eqs (2a)-(2c).
    "design-model": heading frozen (psidot = 0, rdot = 0), translational
        kinematics of eq (1), and the decoupled design dynamics
        qddot = D^{-1}(tau + tau_dD - C w), D = diag(m_u, m_r), C = diag(d_u, d_r),
        w = [u, v], tau_dD = [tdu, tdr]  (cf. eqs (3)-(5) with the coupling
        terms dropped); the sway channel is driven by tau_r, uses m_r, d_r, tdr.
    """
    _check("plant", plant, PLANTS)
    m_u, m_v, m_r = vessel["m_u"], vessel["m_v"], vessel["m_r"]
    d_u, d_v, d_r = vessel["d_u"], vessel["d_v"], vessel["d_r"]
    u, v, r = float(s[3]), float(s[4]), float(s[5])
    tau_u, tau_r = float(tau[0]), float(tau[1])
    kin, dyn = disturbances(t, sc)
    tdu, tdv, tdr = float(dyn[0]), float(dyn[1]), float(dyn[2])
    pdot = earth_velocity(t, s, sc, plant, layout)

    out = np.zeros(6, dtype=np.float64)
    out[0], out[1] = pdot[0], pdot[1]
    if plant == "vessel":
        out[2] = r + kin[2]                                             # eq (1)
        out[3] = (tau_u + m_v * v * r - d_u * u + tdu) / m_u            # eq (2a)
        out[4] = (-m_u * u * r - d_v * v + tdv) / m_v                   # eq (2b)
        out[5] = (tau_r + (m_u - m_v) * u * v - d_r * r + tdr) / m_r    # eq (2c)
    else:  # design-model
        out[2] = 0.0
        out[3] = (tau_u + tdu - d_u * u) / m_u
        out[4] = (tau_r + tdr - d_r * v) / m_r
        out[5] = 0.0
    return out


# ---------------------------------------------------------------------------
# Controller pieces
# ---------------------------------------------------------------------------


def fuzzy_regressor(x1, x2, width=0.5):
    """Normalised fuzzy basis gamma (9,) of eqs (22)-(26).

    Memberships N, Z, P (centres -1, 0, +1, width w; N saturates to 1 below
    -1, P saturates to 1 above +1), product inference, rule j = 3*m + n with
    m the set of x1 and n the set of x2, each in order (N, Z, P).
    """
    w2 = 2.0 * width * width

    def mems(a):
        a = float(a)
        mu_n = 1.0 if a < -1.0 else math.exp(-(a + 1.0) ** 2 / w2)   # eq (24)
        mu_z = math.exp(-a * a / w2)                                # eq (25)
        mu_p = math.exp(-(a - 1.0) ** 2 / w2) if a < 1.0 else 1.0    # eq (26)
        return (mu_n, mu_z, mu_p)

    m1, m2 = mems(x1), mems(x2)
    prod = np.zeros(9, dtype=np.float64)
    for m in range(3):
        for n in range(3):
            prod[3 * m + n] = m1[m] * m2[n]
    total = 0.0
    for j in range(9):
        total += prod[j]
    return prod / total                                              # eq (22)


def funnel_width(t, ctrl):
    """nu(t) of eq (10), the same for both axes."""
    return (ctrl["rho_0"] - ctrl["rho_inf"]) / (1.0 + ctrl["beta"] * float(t)) + ctrl["rho_inf"]


def _funnel_gain(xi_i, nu):
    """chi_i of eq (9) and g_i = tanh(chi_i^2) (eq 11 integrand factor).

    On the funnel boundary (nu^2 == xi^2) chi is +inf and g = 1.
    """
    den = nu * nu - xi_i * xi_i
    if den == 0.0:
        chi = math.inf if xi_i != 0.0 else 0.0
    else:
        chi = xi_i * xi_i / den
    g = math.tanh(chi * chi)
    return chi, g



def controller(t, meas, integral, theta, rho, ctrl, variant="paper", sc=None):
    """Funnel backstepping fuzzy-adaptive controller, eqs (8)-(11), (18)-(26), (38).

    meas: dict with x, y, psi, u, r, xdot, ydot (v is never used; r is the
    estimate of psidot; xdot, ydot are the GNSS velocity of eq (1)).
    integral (2,), theta (2, 9), rho (2,).

    The reference p_d, pdot_d (eqs 64-65) is taken from meas["p_d"],
    meas["pdot_d"] when present, otherwise computed with ``reference(t, sc)``
    (sc defaults to the module-level SCENARIO).  The extra keyword ``sc`` is
    an addition to the agreed signature, needed because the reference
    depends on scenario parameters.

    Returns dict(tau, dI, dtheta, drho, xi, xidot, nu, x1, x2) plus the
    diagnostic extras z, gamma, chi, g, tau_rob, tau_unsat, fuzzy.
    """
    _check("variant", variant, VARIANTS)
    t = float(t)
    psi, r = float(meas["psi"]), float(meas["r"])
    p = np.array([float(meas["x"]), float(meas["y"])])
    pdot = np.array([float(meas["xdot"]), float(meas["ydot"])])
    integral = np.asarray(integral, dtype=np.float64).reshape(2)
    theta = np.asarray(theta, dtype=np.float64).reshape(2, 9)
    rho = np.asarray(rho, dtype=np.float64).reshape(2)

    if "p_d" in meas and "pdot_d" in meas:
        p_d = np.asarray(meas["p_d"], dtype=np.float64).reshape(2)
        pdot_d = np.asarray(meas["pdot_d"], dtype=np.float64).reshape(2)
    else:
        p_d, pdot_d = reference(t, SCENARIO if sc is None else sc)

    # Estimated inertias D_hat_i of eq (16b)/(18).
    d_hat = [float(ctrl["m_hat"][0]), float(ctrl["m_hat"][1])]
    if variant == "lookahead":
        # Hand point p_h = p + L [cos psi, sin psi]; its velocity with r as psidot.
        L = float(ctrl["lookahead"])
        p = p + L * np.array([math.cos(psi), math.sin(psi)])
        pdot = pdot + L * r * np.array([-math.sin(psi), math.cos(psi)])
        d_hat[1] = d_hat[1] / L

    # Eq (8): xi = R^T (p - p_d).
    RT = _rot(psi).T
    xi = RT @ (p - p_d)
    # d/dt R^T = -psidot S R^T  (R = exp(psi S), S^T = -S), psidot ~ r:
    # xidot = -r S xi + R^T (pdot - pdot_d).
    xidot = -r * (_S @ xi) + RT @ (pdot - pdot_d)

    nu = funnel_width(t, ctrl)                                       # eq (10)
    l = float(ctrl["l"])  # noqa: E741  (the exponent l of eqs 18-21, as the paper writes it)
    width = float(ctrl["mf_width"])

    tau = np.zeros(2)
    tau_unsat = np.zeros(2)
    dI = np.zeros(2)
    dtheta = np.zeros((2, 9))
    drho = np.zeros(2)
    x1 = np.zeros(2)
    x2 = np.zeros(2)
    zz = np.zeros(2)
    chis = np.zeros(2)
    gs = np.zeros(2)
    gammas = np.zeros((2, 9))
    tau_robs = np.zeros(2)
    fuzzy_out = np.zeros(2)

    for i in range(2):
        zeta = float(ctrl["zeta"][i])
        k1 = float(ctrl["k1"][i])
        k2 = float(ctrl["k2"][i])

        chi, g = _funnel_gain(float(xi[i]), nu)                       # eq (9)
        if variant == "no-funnel":
            g = 1.0

        # Eq (11): S_i = xi_i + zeta_i * int g_i xi_i ;  x1 = S, x2 = Sdot.
        dI[i] = g * xi[i]
        x1[i] = xi[i] + zeta * integral[i]
        x2[i] = xidot[i] + zeta * g * xi[i]

        # Eq (38): z_i = x2 + k1 x1^(2l-1)   (signed power).
        z = x2[i] + k1 * _sig(x1[i], 2.0 * l - 1.0)
        # x1^(2l-2) read as |x1|^(2l-2), |x1| floored at l_floor only when l < 1.
        ax1 = abs(float(x1[i]))
        if l < 1.0:
            ax1 = max(ax1, float(ctrl["l_floor"]))
        pow_2l2 = ax1 ** (2.0 * l - 2.0)

        # Fuzzy estimator, eqs (22)-(26): theta_i^T gamma_i(x1, x2).
        gamma = fuzzy_regressor(x1[i], x2[i], width)
        fz = 0.0
        for j in range(9):
            fz += theta[i, j] * gamma[j]

        # Robust term, eq (19).
        den = abs(z) * rho[i] + float(ctrl["delta_r"][i]) * math.exp(-float(ctrl["sigma_r"][i]) * t)
        tau_rob = -z * rho[i] ** 2 / den

        # Control law, eq (18)  (K1 = k1, K2 = k2).
        bracket = x1[i] + k1 * (2.0 * l - 1.0) * x2[i] * pow_2l2 + k2 * _sig(z, 2.0 * l - 1.0)
        u_i = -d_hat[i] * bracket + d_hat[i] * (tau_rob - fz)
        tau_unsat[i] = u_i
        tmax = float(ctrl["tau_max"][i])
        tau[i] = min(max(u_i, -tmax), tmax)

        # Adaptation laws, eqs (20)-(21).
        for j in range(9):
            dtheta[i, j] = float(ctrl["beta_theta"][i]) * z * gamma[j] \
                - float(ctrl["sigma_theta"][i]) * theta[i, j]
        drho[i] = float(ctrl["alpha_rho"][i]) * abs(z) - float(ctrl["sigma_rho"][i]) * rho[i]

        zz[i] = z
        chis[i] = chi
        gs[i] = g
        gammas[i] = gamma
        tau_robs[i] = tau_rob
        fuzzy_out[i] = fz

    return dict(
        tau=tau, dI=dI, dtheta=dtheta, drho=drho, xi=xi, xidot=xidot, nu=float(nu),
        x1=x1, x2=x2,
        # diagnostics (not part of the agreed interface)
        z=zz, gamma=gammas, chi=chis, g=gs, tau_rob=tau_robs,
        tau_unsat=tau_unsat, fuzzy=fuzzy_out, p_d=p_d, pdot_d=pdot_d,
    )


# ---------------------------------------------------------------------------
# Closed loop
# ---------------------------------------------------------------------------


def measurements(t, s, sc, plant="vessel", layout="sectors"):
    """What the controller sees: x, y, psi, u, r and the GNSS velocity (eq 1)."""
    pdot = earth_velocity(t, s, sc, plant, layout)
    return dict(x=float(s[0]), y=float(s[1]), psi=float(s[2]), u=float(s[3]),
                r=float(s[5]), xdot=float(pdot[0]), ydot=float(pdot[1]))


def pack_state(s, integral, theta, rho):
    return np.concatenate([np.asarray(s, dtype=np.float64).reshape(6),
                           np.asarray(integral, dtype=np.float64).reshape(2),
                           np.asarray(theta, dtype=np.float64).reshape(18),
                           np.asarray(rho, dtype=np.float64).reshape(2)])


def unpack_state(X):
    X = np.asarray(X, dtype=np.float64).reshape(28)
    return X[0:6].copy(), X[6:8].copy(), X[8:26].reshape(2, 9).copy(), X[26:28].copy()


def initial_state(sc):
    """Scenario initial plant state, I = 0, theta = 0, rho = 0."""
    s0 = np.array([sc["x0"], sc["y0"], sc["psi0"], sc["u0"], sc["v0"], sc["r0"]],
                  dtype=np.float64)
    return pack_state(s0, np.zeros(2), np.zeros((2, 9)), np.zeros(2))


def closed_loop_derivative(t, X, vessel, ctrl, sc, plant="vessel", variant="paper",
                           layout="sectors"):
    """dX/dt of the closed loop and the controller's output dict."""
    s, integral, theta, rho = unpack_state(X)
    meas = measurements(t, s, sc, plant, layout)
    out = controller(t, meas, integral, theta, rho, ctrl, variant, sc=sc)
    ds = plant_derivative(t, s, out["tau"], vessel, sc, plant, layout)
    dX = pack_state(ds, out["dI"], out["dtheta"], out["drho"])
    return dX, out


def simulate(n_steps, dt, vessel, ctrl, sc, plant="vessel", variant="paper",
             layout="sectors", integrator="euler"):
    """Fixed-step simulation from the scenario's initial state.

    Euler: X_{k+1} = X_k + dt f(t_k, X_k), t_k = k dt.
    RK4:   classic four stages, controller re-evaluated at every stage.
    Returns dict(t=(n_steps+1,), X=(n_steps+1, 28)).
    """
    if integrator not in ("euler", "rk4"):
        raise ValueError(f"unknown integrator {integrator!r}")
    n_steps = int(n_steps)
    dt = float(dt)
    ts = np.zeros(n_steps + 1, dtype=np.float64)
    Xs = np.zeros((n_steps + 1, 28), dtype=np.float64)
    X = initial_state(sc)
    Xs[0] = X

    def f(tt, XX):
        return closed_loop_derivative(tt, XX, vessel, ctrl, sc, plant, variant, layout)[0]

    for k in range(n_steps):
        t = k * dt
        if integrator == "euler":
            X = X + dt * f(t, X)
        else:
            k1 = f(t, X)
            k2 = f(t + 0.5 * dt, X + 0.5 * dt * k1)
            k3 = f(t + 0.5 * dt, X + 0.5 * dt * k2)
            k4 = f(t + dt, X + dt * k3)
            X = X + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        ts[k + 1] = (k + 1) * dt
        Xs[k + 1] = X
    return dict(t=ts, X=Xs)
