"""Integrators (funnel_jax/sim/solvers/): the observed order of every registered scheme, and the plug-in forms.

Two checks: on a linear ODE with a known exact solution (nothing but the scheme's own
``increment``), and on the smooth closed loop (lookahead law, Table 2 gains, no current
zones, a start near the path) against a very fine RK4 run of the same field.
"""
import functools
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import expm

import funnel_jax as fj
from funnel_jax import registry
from funnel_jax.sim.components import components
from funnel_jax.sim.loop import closed_loop, initial_state
from funnel_jax.sim.solvers import Integrator, Solver, axpy, fixed_step

ORDERS = {"euler": 1, "heun": 2, "midpoint": 2, "rk4": 4}


REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_the_built_in_integrators_declare_their_orders():
    assert set(ORDERS) <= set(registry.integrators.names())
    for name, order in ORDERS.items():
        assert registry.integrators.get(name).order == order


@functools.partial(jax.jit, static_argnums=(0, 1))
def _integrate(name, field, x0, dt, n):
    """x(n dt) by ``n`` steps of the integrator ``name`` (dt and n traced: one compile per scheme)."""
    inc = registry.integrators.get(name).increment

    def step(i, x):
        d, _ = inc(field, i * dt, x, dt)
        return axpy(dt, d, x)

    return jax.lax.fori_loop(0, n, step, x0)


def _slope(dts, errs):
    """Least-squares slope of log err against log dt (the observed order)."""
    return float(np.polyfit(np.log(dts), np.log(errs), 1)[0])


# x' = A x (a damped oscillator) and y' = cos(t) y (non-autonomous: the stage times matter).
A = np.array([[0.0, 1.0], [-4.0, -0.4]])


def _linear(t, s, trig=None):
    return {"x": jnp.asarray(A) @ s["x"], "y": jnp.cos(t) * s["y"]}, None


def _linear_order(name):
    """Observed order of ``name`` on x' = A x, y' = cos(t) y over 2 s, against the exact solution."""
    T, x0, y0 = 2.0, np.array([1.0, 0.5]), 1.5
    exact = np.concatenate([expm(A * T) @ x0, [y0 * np.exp(np.sin(T))]])
    s0 = {"x": jnp.asarray(x0), "y": jnp.asarray(y0)}
    ns = np.array([40, 80, 160, 320])
    errs = []
    for n in ns:
        s = _integrate(name, _linear, s0, T / n, int(n))
        errs.append(np.max(np.abs(np.concatenate([np.asarray(s["x"]), [float(s["y"])]]) - exact)))
    return _slope(T / ns, errs), errs


@pytest.mark.parametrize("name", registry.integrators.names())
def test_order_on_a_linear_ode_with_its_exact_solution(name):
    """Every registered scheme has the order it declares."""
    order, errs = _linear_order(name)
    assert abs(order - registry.integrators.get(name).order) < 0.3, (name, errs, order)


def test_the_documented_integrator_from_outside_the_package(tmp_path):
    """docs/examples/myint.py (Kutta's 3rd-order method), named `myint:kutta3`: order 3, and it runs the loop."""
    with open(os.path.join(REPO, "docs", "examples", "myint.py"), encoding="utf-8") as f:
        (tmp_path / "myint.py").write_text(f.read())
    sys.path.insert(0, str(tmp_path))
    try:
        order, errs = _linear_order("myint:kutta3")
        assert registry.integrators.get("myint:kutta3").order == 3 and abs(order - 3) < 0.3, (errs, order)
        cfg = CFG.replace(integrator="myint:kutta3", dt=0.01)
        final = np.array([float(a) for a in fj.simulate(PARAMS, cfg).final.plant])
        # At dt = 10 ms: 3.1e-5 (heun 1.2e-4, midpoint 4.0e-4, rk4 1.6e-6).
        assert np.max(np.abs(final - _closed_loop_reference())) < 1e-4
    finally:
        sys.path.remove(str(tmp_path))


def _plain_heun(f, t, x, dt, trig=None):
    """Heun's step written as a plug-in would: no ``keep``."""
    k1, out = f(t, x, trig)
    k2, _ = f(t + dt, axpy(dt, k1, x))
    return jax.tree_util.tree_map(lambda a, b: (a + b) / 2.0, k1, k2), out


def test_a_plug_in_returning_the_one_function_integrator_is_wrapped_once(monkeypatch):
    """A factory returning Integrator(increment, order) resolves to the full solver value, once, for every caller."""
    made = []
    monkeypatch.setitem(registry.integrators._factories, "plain-heun",
                        lambda: made.append(1) or Integrator(_plain_heun, 2))
    sv = registry.integrators.get("plain-heun")
    assert isinstance(sv, Solver) and (sv.order, sv.stages, sv.error_order) == (2, 2, None)
    assert sv.splittable and not sv.takes_keep and registry.integrators.get("heun").takes_keep
    assert components(CFG.replace(integrator="plain-heun")).integrator is sv and made == [1]
    # its step is the increment's, as fixed_step makes it, and Heun's own
    y0 = {"x": jnp.array([1.0, 0.5]), "y": jnp.array(1.5)}
    d, _ = _plain_heun(_linear, 0.2, y0, 0.1)
    for st in (sv.step(_linear, 0.2, y0, 0.1), fixed_step(_plain_heun, 2).step(_linear, 0.2, y0, 0.1),
               registry.integrators.get("heun").step(_linear, 0.2, y0, 0.1)):
        assert st.error is None and st.dense is None
        for a, b in zip(jax.tree_util.tree_leaves(st.x), jax.tree_util.tree_leaves(axpy(0.1, d, y0))):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert fj.Integrator is Integrator and fj.fixed_step is fixed_step


def test_a_factory_returning_something_else_is_refused_by_name(monkeypatch):
    monkeypatch.setitem(registry.integrators._factories, "not-a-scheme", lambda: (lambda f, t, x, dt: None))
    with pytest.raises(ValueError, match="integrator 'not-a-scheme': an integrator factory must return a Solver"):
        registry.integrators.get("not-a-scheme")
    with pytest.raises(ValueError, match="order=0 must be an integer"):
        fixed_step(_plain_heun, 0)


CFG = fj.RunConfig(plant="vessel", controller="lookahead", current_layout="none", tf=2.0, log_interval=2.0)
PARAMS = fj.Params(scenario=fj.ScenarioParams(x0=-1.0, y0=0.3, psi0=0.0))  # near the path: a smooth transient
COMPS = components(CFG)


def _loop(t, x, trig=None):
    return closed_loop(t, x, PARAMS, CFG, COMPS, trig)


def _plant_final(name, n):
    x = _integrate(name, _loop, initial_state(PARAMS, COMPS), CFG.tf / n, int(n))
    return np.array([float(a) for a in x.plant])  # (x, y, ψ, u, v, r)


@functools.lru_cache(maxsize=None)
def _closed_loop_reference():
    return _plant_final("rk4", 16384)  # dt = 0.12 ms; RK4's error there is far below the coarse runs'


# Steps over the 2 s per scheme, each where its leading term dominates (measured: halving dt from
# 20 ms, Euler's ratio is 2^2.4 then 2^1.3, RK4's 2^3.56 down to 5 ms; Heun's dt² error constant
# is small on this loop, so its dt³ term shows down to ≈ 1 ms: 2^2.9 at 10 ms, 2^2.4 at 1.25 ms).
STEPS = {"euler": (200, 400, 800), "heun": (1600, 3200, 6400), "midpoint": (100, 200, 400), "rk4": (400, 800, 1600)}


@pytest.mark.parametrize("name", sorted(ORDERS))
def test_order_on_the_smooth_closed_loop(name):
    ns = np.array(STEPS[name])
    exact = _closed_loop_reference()
    errs = [np.max(np.abs(_plant_final(name, n) - exact)) for n in ns]
    order = _slope(CFG.tf / ns, errs)
    assert abs(order - ORDERS[name]) < 0.3, (name, errs, order)


def test_the_loop_here_is_the_rollouts():
    """The fori_loop above steps the field exactly as the rollout does (same final state)."""
    cfg = CFG.replace(integrator="heun", dt=0.01)
    res = fj.simulate(PARAMS, cfg)
    want = np.array([float(a) for a in res.final.plant])
    np.testing.assert_allclose(_plant_final("heun", 200), want, rtol=1e-12, atol=1e-12)
