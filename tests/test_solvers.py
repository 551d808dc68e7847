"""Solvers with an error estimate (funnel_jax/sim/solvers/), the PI controller (solvers/stepsize.py), RunConfig fields.

On a forced harmonic oscillator with a known solution: each embedded pair has the order it
declares, and so has its error estimate (err ~ h^error_order); FSAL hands the last stage on; the
fixed-step schemes go through the same contract unchanged.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import funnel_jax as fj
from funnel_jax import registry
from funnel_jax.config import PIController
from funnel_jax.sim.solvers import erk, hermite, stepsize

W = np.array([[0.0, 1.0], [-1.0, 0.0]])


def _field(t, y, trig=None):
    """y'' = -y + cos 2t as a first-order system (non-autonomous: the stage times matter)."""
    return jnp.asarray(W) @ y + jnp.stack([0.0 * t, jnp.cos(2.0 * t)]), {"y": y}


def _exact(t):
    """y(0) = 1, y'(0) = 0: y = (4/3) cos t - (1/3) cos 2t."""
    return np.array([4 / 3 * np.cos(t) - np.cos(2 * t) / 3, -4 / 3 * np.sin(t) + 2 * np.sin(2 * t) / 3])


def _slope(hs, errs):
    return float(np.polyfit(np.log(hs), np.log(errs), 1)[0])


@pytest.mark.parametrize("name", erk.PAIRS)
def test_each_pair_has_its_order_and_so_has_its_error_estimate(name):
    sv = registry.integrators.get(name)
    step = jax.jit(lambda t, y, h, m: sv.step(_field, t, y, h, None, m))
    T, ns = 2.0, np.array([16, 32, 64, 128])
    glob, est, loc = [], [], []
    for n in ns:
        h, y = T / n, jnp.array([1.0, 0.0])
        m = sv.init(_field, 0.0, y)
        for i in range(n):
            r = step(i * h, y, h, m)
            y, m = r.x, r.state
        glob.append(np.max(np.abs(np.asarray(y) - _exact(T))))
        r = step(0.0, jnp.array([1.0, 0.0]), h, sv.init(_field, 0.0, jnp.array([1.0, 0.0])))
        est.append(float(jnp.max(jnp.abs(r.error))))
        loc.append(np.max(np.abs(np.asarray(r.x) - _exact(h))))
    assert abs(_slope(T / ns, glob) - sv.order) < 0.35, glob
    assert abs(_slope(T / ns, est) - sv.error_order) < 0.35, est
    # The estimate is the local error of the lower-order solution, larger than the propagated one's.
    assert np.all(np.array(est) > np.array(loc)), (est, loc)


@pytest.mark.parametrize("name", erk.PAIRS)
def test_fsal_hands_the_last_stage_to_the_next_step(name):
    sv = registry.integrators.get(name)

    def f(t, y, trig=None):
        return _field(t, y)[0], {"y": y, "t": t}

    y0 = jnp.array([1.0, 0.0])
    m = sv.init(f, 0.0, y0)
    r = sv.step(f, 0.0, y0, 0.1, None, m)
    assert float(r.out["t"]) == 0.0 and r.dense.f0 is m.k  # the first stage is the memory's
    k1, out1 = f(0.1, r.x)
    np.testing.assert_array_equal(np.asarray(r.state.k), np.asarray(k1))
    np.testing.assert_array_equal(np.asarray(r.state.out["y"]), np.asarray(out1["y"]))
    np.testing.assert_array_equal(np.asarray(r.dense.f1), np.asarray(k1))
    # t_end moves the c = 1 stages only (a step ending on a switch sees the piece before it).
    r = sv.step(f, 0.0, y0, 0.1, None, m, t_end=0.0999)
    assert float(r.dense.out1["t"]) == 0.0999


@pytest.mark.parametrize("name", ["euler", "heun", "midpoint", "rk4"])
def test_fixed_step_schemes_through_the_solver_contract_are_unchanged(name):
    sv = registry.integrators.get(name)
    y0 = jnp.array([0.7, -0.2])
    incr, out = sv.increment(_field, 0.3, y0, 0.05)
    r = sv.step(_field, 0.3, y0, 0.05, None, sv.init(_field, 0.3, y0))
    assert r.error is None and r.dense is None and sv.error_order is None
    np.testing.assert_array_equal(np.asarray(r.x), np.asarray(y0 + 0.05 * incr))
    np.testing.assert_array_equal(np.asarray(r.out["y"]), np.asarray(out["y"]))


@pytest.mark.parametrize("name", ["euler", "heun", "midpoint", "rk4", *erk.PAIRS])
def test_a_solver_declares_the_evaluations_of_f_its_step_makes(name):
    """``stages`` (what the sweep's cost estimate and verify's read) counts f's calls: a fixed step's increment,
    or an FSAL pair's first step with its init; and only ros23 (the LU inside the loop) stays on one device."""
    sv = registry.integrators.get(name)
    calls = []

    def f(t, y, trig=None):
        jax.debug.callback(lambda: calls.append(1))
        return _field(t, y)

    y0 = jnp.array([1.0, 0.0])
    if sv.error_order is None:
        sv.increment(f, 0.0, y0, 0.1)
    else:
        sv.step(f, 0.0, y0, 0.1, None, sv.init(f, 0.0, y0))
    jax.effects_barrier()
    assert len(calls) == sv.stages
    assert sv.splittable and not registry.integrators.get("ros23").splittable


@pytest.mark.parametrize("name", erk.PAIRS)
def test_a_pair_as_a_fixed_step_integrator_is_its_propagated_solution(name):
    sv = registry.integrators.get(name)
    y0 = jnp.array([0.7, -0.2])
    incr, _ = sv.increment(_field, 0.3, y0, 0.05)
    r = sv.step(_field, 0.3, y0, 0.05)
    np.testing.assert_allclose(np.asarray(y0 + 0.05 * incr), np.asarray(r.x), rtol=0, atol=1e-15)


def test_hermite_is_exact_for_cubics():
    p = np.poly1d([0.7, -1.3, 0.4, 2.0])
    t0, h = 0.4, 0.9
    th = np.linspace(0, 1, 7)
    got = hermite(th, h, p(t0), p(t0 + h), p.deriv()(t0), p.deriv()(t0 + h))
    np.testing.assert_allclose(got, p(t0 + th * h), rtol=1e-13)


def test_pi_factors_shrink_on_rejection_and_never_grow_right_after_one():
    ctl = stepsize.pi_controller(PIController(), 5)
    acc, rej = stepsize.factors(ctl, jnp.array([0.01, 4.0, jnp.nan]), jnp.ones(3), jnp.array([False, False, False]))
    assert 1.0 < float(acc[0]) <= ctl.factor_max and float(rej[1]) < 1.0 and float(rej[2]) == ctl.factor_min
    acc, _ = stepsize.factors(ctl, jnp.array(0.01), jnp.array(1.0), jnp.array(True))
    assert float(acc) <= 1.0


def test_the_pairs_are_selectable_by_name_and_the_mode_is_validated():
    for name in erk.PAIRS:
        assert fj.RunConfig(integrator=name, step_control=PIController()).integrator == name
    hash(fj.RunConfig(integrator="tsit5", step_control=PIController(rtol=1e-8)))
    for bad, field in ((dict(integrator="rk4"), "error estimate"), (dict(integrator="tsit5", control="sampled"),
                                                                     "control='continuous'"),
                       (dict(integrator="tsit5", checkpoint=True), "checkpoint")):
        with pytest.raises(ValueError, match=field):
            fj.RunConfig(step_control=PIController(), **bad)
    for bad, field in ((dict(rtol=1.5), "rtol"), (dict(atol=-1.0), "atol"), (dict(dtmin=0.0), "dtmin"),
                       (dict(dtmax=1e-12), "dtmax"), (dict(max_steps=0), "max_steps"), (dict(safety=1.2), "safety"),
                       (dict(factor_min=1.0), "factor_min"), (dict(factor_max=0.5), "factor_max")):
        with pytest.raises(ValueError, match=field):
            PIController(**bad)


# ---- ros23: the linearly implicit Rosenbrock 2(3) (funnel_jax/sim/solvers/rosenbrock.py) ----

from typing import NamedTuple  # noqa: E402

from funnel_jax.sim.solvers.rosenbrock import ros23  # noqa: E402

LAM = -1000.0  # a stiff eigenvalue: explicit RK4 needs h < 2.8 ms here, the steps below are up to 50 ms


class _Plant(NamedTuple):
    x: jax.Array


class _State(NamedTuple):  # the closed loop's shape: .plant (scalars per run) and a controller state
    plant: _Plant
    ctrl: jax.Array


def _stiff(t, s, trig=None):
    """x' = λ (x − cos t) − sin t (exact x = cos t + (x0 − 1) e^{λt}), y' = −2 y + x: non-autonomous, stiff."""
    x, y = s.plant.x, s.ctrl
    return _State(_Plant(LAM * (x - jnp.cos(t)) - jnp.sin(t)), -2.0 * y + x), x


def _stiff_exact(t, x0=1.5, y0=1.0):
    """x and y of _stiff: y solves y' = -2y + cos t + (x0 - 1) e^{λt}."""
    c = x0 - 1.0
    yp = (2 * np.cos(t) + np.sin(t)) / 5 + c * np.exp(LAM * t) / (LAM + 2)  # a particular solution
    y = yp + (y0 - (2 / 5 + c / (LAM + 2))) * np.exp(-2 * t)
    return np.cos(t) + c * np.exp(LAM * t), y


def _ros_run(h, T=1.0, x0=1.5):
    sv = ros23()
    step = jax.jit(lambda t, s, m, hh: sv.step(_stiff, t, s, hh, None, m))
    s = _State(_Plant(jnp.asarray(x0)), jnp.asarray(1.0))
    m = sv.init(_stiff, jnp.asarray(0.0), s)
    for i in range(int(round(T / h))):
        st = step(jnp.asarray(i * h), s, m, h)
        s, m = st.x, st.state
    return s


def test_ros23_is_second_order_and_its_error_estimate_third_on_a_stiff_problem():
    hs = np.array([0.05, 0.025, 0.0125, 0.00625])
    glob = []
    for h in hs:
        s = _ros_run(h)
        x, y = _stiff_exact(1.0)
        glob.append(abs(float(s.plant.x) - x) + abs(float(s.ctrl) - y))
    assert 1.7 < _slope(hs, glob) < 2.4, glob  # order 2 with h λ down to −50: no stability limit
    # One step of the (non-stiff) forced oscillator: the local error of a second-order step and its
    # estimate both go as h³ (with h |λ| ≫ 1 the stiff component is outside that regime: order reduction).

    def osc(t, s, trig=None):
        return _State(_Plant(s.ctrl), -s.plant.x + jnp.cos(2.0 * t)), s.plant.x

    s0 = _State(_Plant(jnp.asarray(1.0)), jnp.asarray(0.0))
    est, loc = [], []
    for h in hs:
        st = ros23().step(osc, jnp.asarray(0.0), s0, h)
        ex = _exact(h)
        est.append(abs(float(st.error.plant.x)) + abs(float(st.error.ctrl)))
        loc.append(abs(float(st.x.plant.x) - ex[0]) + abs(float(st.x.ctrl) - ex[1]))
    assert 2.7 < _slope(hs, est) < 3.3, est
    assert 2.7 < _slope(hs, loc) < 3.3, loc


def test_ros23_is_l_stable_where_an_explicit_step_explodes():
    # x' = λ x with h λ = −10⁶: the step's amplification goes to 0 (ode23s is L-stable), RK4's is ~4 × 10²²
    def f(t, s, trig=None):
        return _State(_Plant(-1e6 * s.plant.x), 0.0 * s.ctrl), s.plant.x

    s = _State(_Plant(jnp.asarray(1.0)), jnp.asarray(0.0))
    st = ros23().step(f, jnp.asarray(0.0), s, 1.0)
    assert abs(float(st.x.plant.x)) < 1e-5
    rk4 = registry.integrators.get("rk4").step(f, jnp.asarray(0.0), s, 1.0)
    assert abs(float(rk4.x.plant.x)) > 1e20


# four compiles of the closed loop's Jacobian inside the attempt loop; the solver tests above stay quick
@pytest.mark.slow
def test_ros23_runs_the_error_controlled_closed_loop_batched_as_one_by_one():
    """The paper law at k1 = 64, k2 = 400 (the stiffest corner) and Table 2's: batch against each run alone."""
    cfg = fj.RunConfig(controller="paper", integrator="ros23", step_control=PIController(rtol=1e-3, atol=1e-5),
                       tf=0.2, log_interval=0.1, norm_times=(0.1,))
    tol = cfg.step_control.rtol
    k = np.array([[64.0, 64.0], [8.0, 8.0]]), np.array([[400.0, 400.0], [39.5, 39.5]])
    batch = fj.Params(controller=fj.ControllerParams(k1=k[0], k2=k[1]))
    from funnel_jax.sim import adaptive

    rb = adaptive.run(batch, cfg)
    assert np.all(np.asarray(rb.metrics["solver_status"]) == 0) and np.all(np.asarray(rb.metrics["n_accepted"]) > 10)
    for i in range(2):
        solo = adaptive.run(fj.Params(controller=fj.ControllerParams(k1=k[0][i], k2=k[1][i])), cfg)
        assert abs(int(rb.metrics["n_accepted"][i]) - int(solo.metrics["n_accepted"])) <= 3
        for a, b in zip(rb.final.plant, solo.final.plant):
            # to the tolerance, as the pairs (test_adaptive: last bits of the layout move accept/reject decisions)
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=tol, atol=tol)
    # and it converges to the trajectory tsit5 gives at a tight tolerance (a second opinion from an explicit pair)
    ref = adaptive.run(batch, cfg.replace(integrator="tsit5", step_control=PIController(rtol=1e-8, atol=1e-10)))
    tight = adaptive.run(batch, cfg.replace(step_control=PIController(rtol=1e-6, atol=1e-8)))

    def gap(r):
        return max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in zip(r.final.plant, ref.final.plant))

    # (the loop's non-smooth terms make the convergence in rtol slow and uneven for every low-order pair: bosh3 alike)
    assert gap(rb) < 1e-2 and gap(tight) < 1e-3 and gap(tight) < gap(rb), (gap(rb), gap(tight))
