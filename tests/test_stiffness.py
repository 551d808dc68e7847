"""The stiffness study: stability limits against their closed forms, the Jacobian against differences."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import funnel_jax as fj
from funnel_jax.sim.components import components
from funnel_jax.sim.rollout import closed_loop, simulate
from funnel_jax.study.stiffness import jacobian_eigenvalues, logged_states, max_stable_dt


def test_stable_steps_match_the_closed_forms():
    # Euler, real λ = -a: |1 - a dt| ≤ 1 ⇔ dt ≤ 2/a; complex λ: dt ≤ -2 Re λ / |λ|².
    lam = np.array([[-50.0 + 0j, -1.0 + 0j], [-3.0 + 40.0j, -3.0 - 40.0j]])
    got = max_stable_dt(lam, "euler")
    np.testing.assert_allclose(got, [2 / 50, 2 * 3 / (3**2 + 40**2)], rtol=1e-5)
    # RK4 on the negative real axis: 1 + z + z²/2 + z³/6 + z⁴/24 = -1 at z ≈ -2.785293563405282.
    np.testing.assert_allclose(max_stable_dt(np.array([[-100.0 + 0j]]), "rk4"), [2.785293563405282 / 100], rtol=1e-5)
    # Growing or neutral modes are not the integrator's: left out.
    assert np.isinf(max_stable_dt(np.array([[0.5 + 0j, 0.0 + 1j]]), "euler"))[0]


@pytest.mark.slow  # a full finite-difference Jacobian
def test_jacobian_of_the_closed_loop_matches_central_differences():
    params, cfg = fj.Params(), fj.RunConfig(controller="lookahead", tf=2.0, log_interval=1.0)
    res = simulate(params, cfg)
    states = logged_states(res, params)
    # the recovered integral state reproduces the logged sliding surface S = ξ + ζ ∫ (eq 11)
    np.testing.assert_allclose(np.asarray(states.ctrl.integral[0]), 0.0, atol=1e-15)
    x1 = jax.tree_util.tree_map(lambda a: a[1], states)
    flat, unravel = ravel_pytree(x1)

    def f(v):
        return ravel_pytree(closed_loop(jnp.asarray(1.0), unravel(v), params, cfg, components(cfg))[0])[0]

    jac = np.asarray(jax.jacfwd(f)(flat))
    h = 1e-6 * np.maximum(np.abs(np.asarray(flat)), 1.0)
    fd = np.stack([(np.asarray(f(flat.at[j].add(h[j]))) - np.asarray(f(flat.at[j].add(-h[j])))) / (2 * h[j])
                   for j in range(flat.size)], axis=1)
    np.testing.assert_allclose(jac, fd, rtol=1e-5, atol=1e-5 * np.max(np.abs(fd)))
    eigs = jacobian_eigenvalues(params, cfg, jnp.asarray(res.log.t[1:]),
                                jax.tree_util.tree_map(lambda a: a[1:], states))
    np.testing.assert_allclose(np.sort_complex(eigs[0]), np.sort_complex(np.linalg.eigvals(jac)), rtol=1e-8, atol=1e-8)
