"""Reference path (eqs 64-65), zones, currents and disturbances against the NumPy oracle."""
import numpy as np
import pytest
import reference_numpy as ref
from helpers import as_dicts

import funnel_jax as fj
from funnel_jax.model.scenarios.simulation_a import current_body, disturbances, reference, zone_index
from funnel_jax.params import ScenarioParams


@pytest.mark.parametrize("t_switch", [200.0, 1400.0])
def test_reference_position_is_continuous_at_switches(t_switch):
    sc = ScenarioParams()
    before = np.asarray(reference(np.float64(t_switch - 1e-9), sc).p)
    after = np.asarray(reference(np.float64(t_switch), sc).p)
    np.testing.assert_allclose(before, after, atol=1e-6)


def test_reference_derivative_matches_central_difference():
    sc = ScenarioParams()
    h = 1e-5
    for t in [10.0, 199.0, 250.0, 800.0, 1399.0, 1500.0]:
        fd = (np.asarray(reference(t + h, sc).p) - np.asarray(reference(t - h, sc).p)) / (2 * h)
        np.testing.assert_allclose(np.asarray(reference(np.float64(t), sc).p_dot), fd, rtol=1e-6, atol=1e-8)


def test_reference_matches_oracle_and_paper_endpoints():
    sc = ScenarioParams()
    _, _, scd = as_dicts(fj.Params())
    for t in np.linspace(0, 1800, 37):
        p, v = reference(np.float64(t), sc)
        p0, v0 = ref.reference(t, scd)
        np.testing.assert_allclose(np.asarray(p), p0, atol=1e-10)
        np.testing.assert_allclose(np.asarray(v), v0, atol=1e-10)
    # eq (64)-(65) literal values: x_d(t ≥ T_c2) = -80, y_d = -0.4 (t - T_c2).
    np.testing.assert_allclose(np.asarray(reference(np.float64(1600.0), sc).p), [-80.0, -80.0])


def test_zones_are_sectors_and_currents_match_oracle():
    rng = np.random.default_rng(0)
    _, _, scd = as_dicts(fj.Params())
    sc = ScenarioParams()
    for _ in range(200):
        x, y, t = rng.normal(0, 50), rng.normal(0, 50), rng.uniform(0, 1800)
        assert int(zone_index(x, y)) == ref.zone_index(x, y)
        for layout in ("sectors", "uniform", "none"):
            np.testing.assert_allclose(np.asarray(current_body(np.float64(t), x, y, sc, layout)),
                                       ref.current_body(t, x, y, scd, layout), atol=1e-14)
    assert ([int(zone_index(np.cos(a), np.sin(a))) for a in np.radians([0, 90, 180, -90, 44, 46, -46])]
            == [0, 1, 2, 3, 0, 1, 3])


def test_disturbances_are_the_papers():
    d = disturbances(np.float64(50.0), ScenarioParams())
    w = np.sin(0.1 * 50 - 10)
    np.testing.assert_allclose(np.asarray(d.kin), 0.05 * w * np.ones(3))
    np.testing.assert_allclose(np.asarray(d.dyn), [10 * w, 0.2 * w, 0.2 * w])


def test_zone_boundaries_follow_the_angle_convention_exactly():
    """Exact comparisons give atan2's sectors, diagonals and signed zeros included."""
    pts = [(1, 1), (-1, 1), (-1, -1), (1, -1), (0, 0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0),
           (1, 0), (-1, 0), (0, 1), (0, -1), (1e-300, -1e-300), (-3.5, 3.5)]
    pts += [tuple(v) for v in np.random.default_rng(3).normal(size=(2000, 2))]
    x, y = np.array(pts).T
    got = np.asarray(zone_index(x, y))
    assert got[:4].tolist() == [1, 2, 2, 3]  # φ = 45° → Z2, 135° → Z3, -135° → Z3, -45° → Z4
    assert got.tolist() == [ref.zone_index(a, b) for a, b in pts]
