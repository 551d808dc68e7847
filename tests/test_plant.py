"""Plants against the NumPy oracle, and the input matrices of ξ̈ by finite differences."""
import jax
import numpy as np
import pytest
import reference_numpy as ref
from helpers import as_dicts, environment, in_simulation_a, random_params

import funnel_jax as fj
from funnel_jax.model.plants.base import PlantState, earth_velocity
from funnel_jax.model.plants.vessel import design_model_derivative, vessel_derivative
from funnel_jax.model.scenarios.simulation_a import reference

PLANT_DERIVATIVES = {"vessel": in_simulation_a(vessel_derivative),
                     "design-model": in_simulation_a(design_model_derivative)}


def _random_state(rng):
    return np.array([rng.normal(0, 40), rng.normal(0, 40), rng.uniform(-7, 7), rng.normal(0, 2), rng.normal(0, 1),
                     rng.normal(0, 1)])


@pytest.mark.parametrize("plant", ["vessel", "design-model"])
@pytest.mark.parametrize("layout", ["sectors", "uniform", "none"])
def test_plant_matches_numpy_oracle_on_random_states(plant, layout):
    rng = np.random.default_rng(1)
    for _ in range(50):
        params = random_params(rng)
        vd, _, scd = as_dicts(params)
        s, tau, t = _random_state(rng), rng.normal(0, 200, 2), rng.uniform(0, 1800)
        got = PLANT_DERIVATIVES[plant](np.float64(t), PlantState(*s), tau, params.vessel, params.scenario, layout)
        want = ref.plant_derivative(t, s, tau, vd, scd, plant=plant, layout=layout)
        np.testing.assert_allclose(np.array(got), want, rtol=1e-12, atol=1e-12)


def _flow(plant, s, tau, t, h, params, layout):
    """RK4 step of the plant with constant τ (float64)."""

    def f(tt, ss):
        return np.array(PLANT_DERIVATIVES[plant](tt, PlantState(*ss), tau, params.vessel, params.scenario, layout))

    k1 = f(t, s)
    k2 = f(t + h / 2, s + h / 2 * k1)
    k3 = f(t + h / 2, s + h / 2 * k2)
    k4 = f(t + h, s + h * k3)
    return s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _xi(s, t, params, L=0.0):
    p = s[:2] + L * np.array([np.cos(s[2]), np.sin(s[2])])
    c, sn = np.cos(s[2]), np.sin(s[2])
    return np.array([[c, sn], [-sn, c]]) @ (p - np.asarray(reference(np.float64(t), params.scenario).p))


def _xi_ddot(plant, s, tau, t, params, L, layout, h=1e-3):
    """ξ̈ at (t, s) under constant τ by a central second difference in time."""
    fwd, bwd = _flow(plant, s, tau, t, h, params, layout), _flow(plant, s, tau, t, -h, params, layout)
    return (_xi(fwd, t + h, params, L) - 2 * _xi(s, t, params, L) + _xi(bwd, t - h, params, L)) / h**2


def _input_matrix(plant, s, t, params, L=0.0, layout="sectors"):
    cols = []
    for j in range(2):
        e = np.zeros(2)
        e[j] = 50.0
        cols.append((_xi_ddot(plant, s, e, t, params, L, layout) - _xi_ddot(plant, s, -e, t, params, L, layout))
                    / 100.0)
    return np.stack(cols, axis=1)


def test_vessel_error_input_matrix_is_B_of_xi():
    """For ξ = Rᵀ(p - p_d): ∂ξ̈/∂τ = [[1/m_u, ξ2/m_r], [0, -ξ1/m_r]], not D̂⁻¹ (eq 5)."""
    rng = np.random.default_rng(2)
    params = fj.Params()
    vp = params.vessel
    for _ in range(5):
        s, t = _random_state(rng) * [0.2, 0.2, 1, 1, 1, 1], rng.uniform(0, 150)
        xi = _xi(s, t, params)
        want = np.array([[1 / vp.m_u, xi[1] / vp.m_r], [0.0, -xi[0] / vp.m_r]])
        np.testing.assert_allclose(_input_matrix("vessel", s, t, params, layout="none"), want, rtol=1e-4, atol=1e-6)


def test_lookahead_input_matrices():
    """Rᵀ p̈_h has input matrix diag(1/m_u, L/m_r); ξ_h = Rᵀ(p_h - p_d) adds the ψ̈ S ξ_h coupling."""
    rng = np.random.default_rng(3)
    params = fj.Params()
    vp = params.vessel
    for L in (0.5, 1.0, 2.0):
        s, t = _random_state(rng) * [0.2, 0.2, 1, 1, 1, 1], rng.uniform(0, 150)
        # With p_d ≡ 0 and ξ measured at the origin-shifted point, test Rᵀp̈_h directly:
        def rt_p_ddot(tau, h=1e-3):
            def ph(ss):
                return ss[:2] + L * np.array([np.cos(ss[2]), np.sin(ss[2])])
            fwd, bwd = _flow("vessel", s, tau, t, h, params, "none"), _flow("vessel", s, tau, t, -h, params, "none")
            acc = (ph(fwd) - 2 * ph(s) + ph(bwd)) / h**2
            c, sn = np.cos(s[2]), np.sin(s[2])
            return np.array([[c, sn], [-sn, c]]) @ acc
        cols = [(rt_p_ddot(e) - rt_p_ddot(-e)) / 100.0 for e in (np.array([50.0, 0]), np.array([0, 50.0]))]
        np.testing.assert_allclose(np.stack(cols, 1), np.diag([1 / vp.m_u, L / vp.m_r]), rtol=1e-4, atol=1e-6)
        xi = _xi(s, t, params, L)
        want = np.array([[1 / vp.m_u, xi[1] / vp.m_r], [0.0, (L - xi[0]) / vp.m_r]])
        np.testing.assert_allclose(_input_matrix("vessel", s, t, params, L, "none"), want, rtol=1e-4, atol=1e-6)


def test_design_model_satisfies_eq5_with_D_inverse():
    rng = np.random.default_rng(4)
    params = fj.Params()
    vp = params.vessel
    for _ in range(3):
        s, t = _random_state(rng), rng.uniform(0, 1800)
        s[5] = 0.0
        np.testing.assert_allclose(_input_matrix("design-model", s, t, params), np.diag([1 / vp.m_u, 1 / vp.m_r]),
                                   rtol=1e-4, atol=1e-7)


def test_earth_velocity_does_not_depend_on_tau_and_matches_oracle():
    rng = np.random.default_rng(5)
    params = fj.Params()
    _, _, scd = as_dicts(params)
    for _ in range(20):
        s, t = _random_state(rng), rng.uniform(0, 1800)
        got = np.asarray(earth_velocity(PlantState(*s),
                                        environment(np.float64(t), PlantState(*s), params.scenario, "sectors")))
        np.testing.assert_allclose(got, ref.earth_velocity(t, s, scd), rtol=1e-12, atol=1e-13)
        g = jax.grad(lambda tau: PLANT_DERIVATIVES["vessel"](t, PlantState(*s), tau, params.vessel, params.scenario,
                                                             "sectors").x)(np.zeros(2))
        np.testing.assert_array_equal(np.asarray(g), 0.0)
