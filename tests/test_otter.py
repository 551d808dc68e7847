"""The Otter USV plant (funnel_jax.model.plants.otter) against independent derivations.

The NumPy oracle here builds Fossen's 6-DOF matrices (M_RB = Hᵀ M_CG H, C_RB from the
CG form, C_A from Kirchhoff's formula) and takes rows/columns (u, v, r); the module
reduces them to 3 DOF by hand. Allocation here solves B T = τ and saturates n; the
module clips thrust. Kinematics and disturbances come from tests/reference_numpy.py.
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref
from helpers import as_dicts, in_simulation_a
from scipy import optimize

import funnel_jax as fj
from funnel_jax.model.layout import trailing_params
from funnel_jax.model.plants.base import PlantState
from funnel_jax.model.plants.otter import (
    OtterParams,
    otter_coriolis,
    otter_delivered_tau,
    otter_mass_matrices,
    otter_nominal_inertia,
    otter_nu_dot,
    otter_thrust,
)
from funnel_jax.model.plants.otter import otter_derivative as _otter_derivative

G = 9.81
IDX = [0, 1, 5]  # (u, v, r) in Fossen's 6-DOF ordering

otter_derivative = in_simulation_a(_otter_derivative)  # called with Simulation A's environment

QUIET = fj.ScenarioParams(current_scale=0.0, kin_scale=0.0, dyn_scale=0.0)  # no current, no disturbances


# ---------------------------------------------------------------- NumPy oracle (6-DOF, reduced)
def _S(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _H(r):
    h = np.eye(6)
    h[:3, 3:] = _S(r).T
    return h


def np_model(op):
    """6-DOF M_RB, M_A, I_g, r_g of Fossen's Otter for the parameter dict ``op``."""
    mh, mp = op["m_hull"], op["m_payload"]
    m = mh + mp
    rp = np.array([op["x_payload"], op["y_payload"], -0.35])
    rg = (mh * np.array([op["x_g_hull"], op["y_g_hull"], -0.2]) + mp * rp) / m
    ig = mh * np.diag([0.432**2, 0.5**2, op["r_yaw"] ** 2]) - mh * _S(rg) @ _S(rg) - mp * _S(rp) @ _S(rp)
    mcg = np.zeros((6, 6))
    mcg[:3, :3], mcg[3:, 3:] = m * np.eye(3), ig
    mrb = _H(rg).T @ mcg @ _H(rg)
    ma = np.diag([op["added_surge"] * mh, op["added_sway"] * mh, mh, 0.2 * ig[0, 0], 0.8 * ig[1, 1],
                  op["added_yaw"] * ig[2, 2]])
    return mrb, ma, ig, rg, m


def np_thrust(n, op):
    return np.where(n > 0, op["k_pos"], op["k_neg"]) * n * np.abs(n)


def np_allocate(tau, op):
    """(τ delivered, n): solve B T = τ, invert n|n| by the sign of T, saturate n, thrust, B T."""
    b = np.array([[1.0, 1.0], [op["y_prop"], -op["y_prop"]]])
    t = np.linalg.solve(b, tau)
    n = np.sign(t) * np.sqrt(np.abs(t) / np.where(t > 0, op["k_pos"], op["k_neg"]))
    n = np.clip(n, op["n_min"], op["n_max"])
    return b @ np_thrust(n, op), n


def np_forces(nu, op, damping=True):
    """(M₃, C(ν)ν + D(ν)ν) for ν = (u, v, r)."""
    mrb, ma, ig, rg, m = np_model(op)
    nu6 = np.array([nu[0], nu[1], 0.0, 0.0, 0.0, nu[2]])
    w = nu6[3:]
    ccg = np.zeros((6, 6))
    ccg[:3, :3], ccg[3:, 3:] = m * _S(w), -_S(ig @ w)
    a1, a2 = ma[:3, :3] @ nu6[:3] + ma[:3, 3:] @ w, ma[3:, :3] @ nu6[:3] + ma[3:, 3:] @ w
    ca = np.block([[np.zeros((3, 3)), -_S(a1)], [-_S(a1), -_S(a2)]])
    cnu = ((_H(rg).T @ ccg @ _H(rg) + ca) @ nu6)[IDX]
    m3 = (mrb + ma)[np.ix_(IDX, IDX)]
    if not damping:
        return m3, cnu
    d = np.array([2 * op["k_pos"] * op["n_max"] ** 2 / op["u_max"], m3[1, 1] / op["t_sway"], m3[2, 2] / op["t_yaw"]])
    dnu = d * nu
    dnu[2] += op["yaw_quad"] * d[2] * abs(nu[2]) * nu[2]
    x = -op["length"] / 2 + np.arange(21) * op["length"] / 20
    w = nu[1] + x * nu[2]
    f = 0.5 * op["rho"] * op["draft"] * op["cd_2d"] * np.abs(w) * w * op["length"] / 20
    dnu[1] += f.sum()
    dnu[2] += (x * f).sum()
    return m3, cnu + dnu


def np_derivative(t, s, tau, op, scd, layout):
    kin, dyn = ref.disturbances(t, scd)
    td, _ = np_allocate(np.asarray(tau, float), op)
    m3, cd = np_forces(s[3:], op)
    nu_dot = np.linalg.solve(m3, np.array([td[0] + dyn[0], dyn[1], td[1] + dyn[2]]) - cd)
    pdot = ref.earth_velocity(t, s, scd, "vessel", layout)
    return np.concatenate([pdot[:2], [s[5] + kin[2]], nu_dot])


def _d(op):
    return {k: float(v) for k, v in op._asdict().items()}


def _random_op(rng):
    d = OtterParams()
    op = d._replace(**{k: v * rng.uniform(0.7, 1.3) for k, v in d._asdict().items()})
    return op._replace(y_g_hull=rng.uniform(-0.05, 0.05), y_payload=rng.uniform(-0.1, 0.1))


# ---------------------------------------------------------------- mass matrices
def test_mass_matrices_match_fossens_numbers():
    mrb, ma = (np.array(a, dtype=float) for a in otter_mass_matrices(OtterParams()))
    xg = (55 * 0.2 + 25 * 0.05) / 80  # 0.153125 m, joint CG
    iz = 55 * 0.5**2 + 55 * xg**2 + 25 * 0.05**2  # 15.1021 kg m², Fossen's Ig[2, 2]
    np.testing.assert_allclose(mrb, [[80, 0, 0], [0, 80, 80 * xg], [0, 80 * xg, iz + 80 * xg**2]], rtol=1e-14)
    np.testing.assert_allclose(ma, np.diag([5.5, 82.5, 1.7 * iz]), rtol=1e-14)
    np.testing.assert_allclose(mrb + ma, [[85.5, 0, 0], [0, 162.5, 12.25], [0, 12.25, 42.6515]], atol=5e-5)
    np.testing.assert_allclose(otter_nominal_inertia(OtterParams()), [85.5, 42.6515], atol=5e-5)
    # PVS's heading autopilot quotes "m = 41.4" for the yaw inertia incl. added mass, from the
    # earlier payload position rp = (0, 0, -0.35):
    m33 = float(otter_nominal_inertia(OtterParams(x_payload=0.0))[1])  # 41.44
    assert abs(m33 - 41.4) < 0.05
    # Other published PVS numbers: draft, Hoerner coefficient, propeller speed limits.
    op = OtterParams()
    assert abs(op.draft - 80 / 1025 / 0.4) < 1e-15 and abs(op.cd_2d - 1.0042) < 1e-4
    assert abs(op.n_max - 103.93) < 0.01 and abs(op.n_min + 101.74) < 0.01


def test_mass_matrix_symmetric_positive_definite_and_matches_6dof_reduction():
    rng = np.random.default_rng(0)
    for op in [OtterParams()] + [_random_op(rng) for _ in range(20)]:
        mrb, ma = (np.array(a, dtype=float) for a in otter_mass_matrices(op))
        m = mrb + ma
        np.testing.assert_array_equal(ma, ma.T)
        np.testing.assert_array_equal(m, m.T)
        assert np.linalg.eigvalsh(m).min() > 0
        mrb6, ma6, *_ = np_model(_d(op))
        np.testing.assert_allclose(mrb, mrb6[np.ix_(IDX, IDX)], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(ma, ma6[np.ix_(IDX, IDX)], rtol=1e-13, atol=1e-13)


# ---------------------------------------------------------------- energy
def test_coriolis_is_skew_symmetric():
    rng = np.random.default_rng(1)
    for _ in range(50):
        op, nu = _random_op(rng), tuple(rng.normal(0, 2, 3))
        c = np.array(otter_coriolis(nu, op), dtype=float)
        np.testing.assert_allclose(c, -c.T, atol=1e-13)
        assert abs(np.array(nu) @ c @ np.array(nu)) < 1e-12 * (1 + np.abs(c).max())
        # and C ν is Fossen's 6-DOF C_RB + C_A restricted to (u, v, r)
        _, cnu = np_forces(np.array(nu), _d(op), damping=False)
        np.testing.assert_allclose(c @ np.array(nu), cnu, rtol=1e-12, atol=1e-12)


def test_constant_irrotational_current_drops_out_of_the_rigid_body_terms():
    """M_RB ν̇_c + C_RB(r) ν_c = 0 for ν_c = Rᵀ v_c, v_c constant in NED: ν̇_c = (r v_c, -r u_c, 0)."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        op = _random_op(rng)._replace(added_surge=0.0, added_sway=0.0, added_yaw=0.0)  # C = C_RB alone
        uc, vc, r = rng.normal(0, 1, 3)
        mrb = np.array(otter_mass_matrices(op)[0], float)
        crb = np.array(otter_coriolis((0.0, 0.0, r), op), float)
        np.testing.assert_allclose(mrb @ [r * vc, -r * uc, 0.0] + crb @ [uc, vc, 0.0], 0.0, atol=1e-12)


def _energy_trace(op, nu0, dt, steps):
    m3, _ = np_forces(np.zeros(3), _d(op), damping=False)

    def rk4(nu, _):
        def f(x):
            return jnp.stack(otter_nu_dot(tuple(x), (0.0, 0.0, 0.0), op))

        k1 = f(nu)
        k2 = f(nu + dt / 2 * k1)
        k3 = f(nu + dt / 2 * k2)
        k4 = f(nu + dt * k3)
        nxt = nu + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return nxt, nxt

    _, traj = jax.jit(lambda x: jax.lax.scan(rk4, x, None, length=steps))(jnp.asarray(nu0))
    traj = np.vstack([nu0, np.asarray(traj)])
    return 0.5 * np.einsum("ti,ij,tj->t", traj, m3, traj), traj


def test_kinetic_energy_conserved_without_damping_and_forcing():
    op = OtterParams(u_max=math.inf, t_sway=math.inf, t_yaw=math.inf, cd_2d=0.0, y_g_hull=0.03)
    e, traj = _energy_trace(op, np.array([1.5, -0.4, 0.6]), 1e-3, 20000)  # 20 s
    assert np.ptp(traj, axis=0).min() > 0.1  # the velocities do exchange energy
    np.testing.assert_allclose(e, e[0], rtol=1e-10)


def test_kinetic_energy_decreases_with_damping():
    e, _ = _energy_trace(OtterParams(), np.array([1.5, -0.4, 0.6]), 1e-3, 10000)
    assert (np.diff(e) < 0).all() and e[-1] < 1e-3 * e[0]


# ---------------------------------------------------------------- propellers
def test_allocation_inverts_the_thrust_map_inside_the_limits():
    op = OtterParams()
    d = _d(op)
    rng = np.random.default_rng(2)
    t = rng.uniform(np_thrust(op.n_min, d) * 0.999, np_thrust(op.n_max, d) * 0.999, (200, 2))  # both signs
    tau = np.stack([t[:, 0] + t[:, 1], op.y_prop * (t[:, 0] - t[:, 1])])  # (2, 200)
    got, n = otter_delivered_tau(jnp.asarray(tau), op)
    np.testing.assert_allclose(got, tau, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np_thrust(np.asarray(n), d), t.T, rtol=1e-12, atol=1e-12)
    assert (np.sign(n) == np.sign(t.T)).all() and (n < 0).any() and (n > 0).any()
    # n|n| inverse over the whole range, and the module's thrust map is the test's
    ns = np.linspace(op.n_min, op.n_max, 101)
    np.testing.assert_allclose(otter_thrust(jnp.asarray(ns), op), np_thrust(ns, d), rtol=1e-15)
    tn = np_thrust(ns, d)
    _, back = otter_delivered_tau(jnp.asarray(np.stack([tn + tn[::-1], op.y_prop * (tn - tn[::-1])])), op)
    np.testing.assert_allclose(back[0], ns, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("tau", [(1000.0, 0.0), (-1000.0, 0.0), (0.0, 200.0), (150.0, -80.0), (-30.0, 60.0)])
def test_allocation_saturates_like_clipped_propeller_speeds(tau):
    op = OtterParams()
    got, n = otter_delivered_tau(jnp.asarray(tau), op)
    want, n_want = np_allocate(np.asarray(tau), _d(op))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(n, n_want, rtol=1e-12)
    assert (n <= op.n_max + 1e-12).all() and (n >= op.n_min - 1e-12).all()
    if tau == (1000.0, 0.0):
        np.testing.assert_allclose(got, [24.4 * G, 0.0], rtol=1e-12)  # Fossen's 24.4 kgf bollard pull
    if tau == (-1000.0, 0.0):
        np.testing.assert_allclose(got, [-13.6 * G, 0.0], rtol=1e-12)


def test_allocation_gradient_is_identity_inside_and_zero_when_saturated():
    op = OtterParams()
    jac = jax.jacobian(lambda x: otter_delivered_tau(x, op)[0])
    np.testing.assert_allclose(jac(jnp.array([50.0, 5.0])), np.eye(2), atol=1e-12)
    np.testing.assert_allclose(jac(jnp.array([0.0, 0.0])), np.eye(2), atol=1e-12)
    np.testing.assert_allclose(jac(jnp.array([2000.0, 0.0])), np.zeros((2, 2)), atol=1e-12)
    assert np.isfinite(jax.jacobian(lambda x: otter_delivered_tau(x, op)[1])(jnp.zeros(2))).all()


# ---------------------------------------------------------------- steady state
def _simulate(op, tau, seconds, dt=0.01):
    s0 = PlantState(*[jnp.float64(0.0)] * 6)

    def f(s):
        return otter_derivative(0.0, s, jnp.asarray(tau), op, QUIET, "none")

    def add(s, k, h):
        return jax.tree_util.tree_map(lambda a, b: a + h * b, s, k)

    def rk4(s, _):
        k1 = f(s)
        k2 = f(add(s, k1, dt / 2))
        k3 = f(add(s, k2, dt / 2))
        k4 = f(add(s, k3, dt))

        def step(a, b, c, d, e):
            return a + dt / 6 * (b + 2 * c + 2 * d + e)

        return jax.tree_util.tree_map(step, s, k1, k2, k3, k4), None

    s, _ = jax.jit(lambda s: jax.lax.scan(rk4, s, None, length=int(seconds / dt)))(s0)
    return np.array([s.u, s.v, s.r])


@pytest.mark.parametrize("tau_u", [150.0, -60.0, 5000.0])
def test_straight_run_reaches_thrust_equals_drag(tau_u):
    op = OtterParams()
    d = _d(op)
    thrust = np_allocate(np.array([tau_u, 0.0]), d)[0][0]
    u_star = optimize.brentq(lambda u: thrust - np_forces(np.array([u, 0.0, 0.0]), d)[1][0], -10, 10, xtol=1e-14)
    got = _simulate(op, (tau_u, 0.0), 40.0)
    np.testing.assert_allclose(got, [u_star, 0, 0], atol=1e-9)
    if tau_u == 5000.0:  # full throttle holds Fossen's top speed, 6 knots
        assert abs(u_star - 6 * 0.5144) < 1e-12


def test_steady_turn_is_the_equilibrium_of_the_oracle():
    op, tau = OtterParams(), np.array([120.0, 15.0])
    d = _d(op)
    td = np_allocate(tau, d)[0]
    star = optimize.fsolve(lambda nu: np_forces(nu, d)[1] - [td[0], 0.0, td[1]], [1.0, 0.0, 0.3], xtol=1e-13)
    assert abs(star[2]) > 0.05 and abs(star[1]) > 1e-3  # a real turn, with sideslip
    np.testing.assert_allclose(_simulate(op, tau, 60.0), star, atol=1e-8)


# ---------------------------------------------------------------- oracle, batch, dtypes, gradients
@pytest.mark.parametrize("layout", ["sectors", "uniform", "none"])
def test_derivative_matches_numpy_oracle_on_random_states(layout):
    rng = np.random.default_rng(3)
    for _ in range(40):
        op = _random_op(rng)
        sc = fj.ScenarioParams(current_scale=rng.uniform(0, 2), dyn_scale=rng.uniform(0, 20))
        _, _, scd = as_dicts(fj.Params(scenario=sc))
        s = np.array([rng.normal(0, 40), rng.normal(0, 40), rng.uniform(-7, 7),
                      rng.normal(0, 1.5), rng.normal(0, 0.5), rng.normal(0, 0.5)])
        tau, t = rng.normal(0, 150, 2), rng.uniform(0, 1800)
        got = np.array(otter_derivative(np.float64(t), PlantState(*s), jnp.asarray(tau), op, sc, layout))
        want = np_derivative(t, s, tau, _d(op), scd, layout)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_batch_equals_one_by_one():
    rng = np.random.default_rng(4)
    b = 6
    s = PlantState(*[jnp.asarray(rng.normal(0, 1, b)) for _ in range(6)])
    tau = jnp.asarray(rng.normal(0, 150, (2, b)))  # batch axis last
    op = OtterParams(m_payload=jnp.asarray(rng.uniform(0, 40, b)), k_pos=jnp.asarray(rng.uniform(0.008, 0.013, b)),
                     cd_2d=jnp.asarray(rng.uniform(0.5, 1.5, b)))
    scale = rng.uniform(0, 2, b)
    sc = trailing_params(fj.Params(scenario=fj.ScenarioParams(current_scale=scale))).scenario  # project layout
    t = jnp.asarray(rng.uniform(0, 300, b))
    got = jax.jit(otter_derivative, static_argnums=5)(t, s, tau, op, sc, "sectors")
    for i in range(b):
        def pick(tree):
            return jax.tree_util.tree_map(lambda a: a[i] if np.shape(a) == (b,) else a, tree)

        one = otter_derivative(t[i], pick(s), tau[:, i], pick(op), fj.ScenarioParams(current_scale=scale[i]), "sectors")
        np.testing.assert_allclose(np.array(got)[:, i], np.array(one), rtol=1e-13, atol=1e-13)


def test_float32_stays_float32_and_close_to_float64():
    s = PlantState(*[jnp.float32(a) for a in (1.0, 2.0, 0.3, 0.8, -0.2, 0.3)])
    tau = jnp.array([90.0, 12.0], jnp.float32)
    op32 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), OtterParams())
    sc32 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), fj.ScenarioParams())
    got = otter_derivative(jnp.float32(3.0), s, tau, op32, sc32, "sectors")
    assert all(a.dtype == jnp.float32 for a in got)
    # Python-float defaults are weakly typed: they keep a float32 run in float32 too.
    weak = otter_derivative(jnp.float32(3.0), s, tau, OtterParams(), sc32, "sectors")
    assert all(a.dtype == jnp.float32 for a in weak)
    assert all(a.dtype == jnp.float32 for a in otter_delivered_tau(tau, OtterParams()))
    want = otter_derivative(3.0, PlantState(*[jnp.float64(a) for a in s]), tau.astype(jnp.float64), OtterParams(),
                            fj.ScenarioParams(), "sectors")
    np.testing.assert_allclose(np.array(got, float), np.array(want), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("state", [(0.0,) * 6, (1.0, -2.0, 0.4, 1.2, -0.1, 0.2)])
def test_gradients_are_finite_including_at_rest(state):
    s = PlantState(*[jnp.float64(a) for a in state])

    def loss(op, s, tau):
        out = otter_derivative(1.0, s, tau, op, fj.ScenarioParams(), "sectors")
        return sum(jnp.sum(a**2) for a in out)

    grads = jax.grad(loss, argnums=(0, 1, 2))(OtterParams(), s, jnp.zeros(2))
    assert all(np.isfinite(np.asarray(g)).all() for g in jax.tree_util.tree_leaves(grads))
