"""The ``los`` baseline at path switches: rate-limited heading command, anti-windup,
and the old law when they are off."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import funnel_jax as fj
from funnel_jax.model.controllers.base import (
    Controller,
    ControlOutput,
    Measurement,
    Reference,
    trig_of,
    vessel_position,
)
from funnel_jax.model.controllers.los import LOSParams, LOSState, los
from funnel_jax.model.layout import stack
from funnel_jax.sim.components import default_params

INF = math.inf
OFF = dict(psi_rate_max=INF, k_psi_filter=INF, e_psi_int_max=INF)  # the filter and the heading freeze off
OLD_GAINS = dict(kp_psi=1.0, kd_psi=1.0, u_max=2.0)  # the law's former defaults


def old_los() -> Controller:
    """The law as it was before its switch handling, written out: ψ_d tracked directly, -k_dψ r, integrals always on."""

    def init(p, dtype):
        return jnp.zeros(2, dtype)

    def apply(t, meas, ref, integral, p):
        c, s = trig_of(meas)
        ex, ey = meas.x - ref.p[0], meas.y - ref.p[1]
        speed = jnp.hypot(ref.p_dot[0], ref.p_dot[1])
        safe = jnp.where(speed > 1e-9, speed, 1.0)
        tx, ty = jnp.where(speed > 1e-9, ref.p_dot[0] / safe, 0.0), jnp.where(speed > 1e-9, ref.p_dot[1] / safe, 0.0)
        psi_d = jnp.arctan2(-ey + p.delta * ty, -ex + p.delta * tx)
        u_d = jnp.clip(speed - p.k_s * (tx * ex + ty * ey), 0.0, p.u_max)
        e_psi = psi_d - meas.psi
        e_psi = jnp.arctan2(jnp.sin(e_psi), jnp.cos(e_psi))
        e_u = u_d - meas.u
        tau = stack([p.m_hat[0] * (p.kp_u * e_u + p.ki_u * integral[0]),
                     p.m_hat[1] * (p.kp_psi * e_psi - p.kd_psi * meas.r + p.ki_psi * integral[1])])
        tau = jnp.clip(tau, -p.tau_max, p.tau_max)
        xi = stack([c * ex + s * ey, -s * ex + c * ey])
        dex, dey = meas.x_dot - ref.p_dot[0], meas.y_dot - ref.p_dot[1]
        xi_dot = stack([meas.r * xi[1] + (c * dex + s * dey), -meas.r * xi[0] + (-s * dex + c * dey)])
        return ControlOutput(tau, xi, xi_dot, {"psi_d": psi_d, "u_d": u_d}), stack([e_u, e_psi])

    return Controller(LOSParams(), init, apply, vessel_position)


def _with(p: fj.Params, **kw) -> fj.Params:
    return p._replace(controller=p.controller._replace(**kw))


def _batch(p: fj.Params, variants: list[dict]) -> fj.Params:
    """p with its controller batched over ``variants`` (field -> value; the default elsewhere)."""
    c = p.controller
    keys = sorted({k for v in variants for k in v})
    return _with(p, **{k: np.stack([np.broadcast_to(np.asarray(v.get(k, getattr(c, k)), float),
                                                    np.shape(getattr(c, k))) for v in variants]) for k in keys})


# One short Euler program for the two run-based tests below (a batch of 2, these fields batched): one compile.
SHORT = fj.RunConfig(controller="los", tf=4.0, log_interval=0.01, norm_times=(1.0,))
SHORT_KEYS = ("psi_rate_max", "tau_max")


def _short_pair(a: dict, b: dict, **shared):
    """The SHORT run of the defaults (with ``shared``) at two values of SHORT_KEYS (a and b; defaults elsewhere)."""
    p = _with(default_params(SHORT), **shared)
    c = p.controller
    return fj.simulate_batch(_batch(p, [{k: v.get(k, getattr(c, k)) for k in SHORT_KEYS} for v in (a, b)]), SHORT)


@pytest.mark.slow
def test_no_spin_at_the_switch_to_the_arc_and_the_old_law_spins():
    """Simulation A from its default start, RK4 1 ms (the comparison uses RK4 0.5 ms) to 260 s.

    The old law (old gains, limits off) spins after the 200 s switch (|r| ≈ 2 rad/s, the heading
    makes a full turn and more); the new gains without the rate limit turn at ≈ 0.9 rad/s; the defaults
    keep |r| < 0.5 rad/s and the heading within one half-turn of its range.
    """
    cfg = fj.RunConfig(controller="los", integrator="rk4", dt=1e-3, tf=260.0, log_interval=0.1, norm_times=(100.0,))
    p = default_params(cfg)
    res = fj.simulate_batch(_batch(p, [{}, OFF, {**OFF, **OLD_GAINS}]), cfg)
    t = np.asarray(res.log.t)[0]
    after = t >= 195.0
    r = np.abs(np.asarray(res.log.plant.r))[:, after].max(axis=1)
    psi = np.asarray(res.log.plant.psi)[:, after]
    turned = psi.max(axis=1) - psi.min(axis=1)
    assert not np.any(np.asarray(res.metrics["diverged"]))
    assert r[0] < 0.5 and turned[0] < math.pi, (r, turned)  # the defaults: no spin
    assert r[1] > 1.5 * LOSParams().psi_rate_max, r  # the rate limit is what bounds the turn
    assert r[2] > 1.0 and turned[2] > 2 * math.pi, (r, turned)  # the old law spins (a full turn): the test can fail


def test_the_heading_command_rate_is_bounded_on_a_logged_run():
    """A command that starts 2.9 rad off ψ_d turns at exactly r_max, never faster (logged ψ̇_c and Δψ_c/Δt)."""
    r_max = LOSParams().psi_rate_max
    res = _short_pair({}, {"psi_rate_max": INF}, psi_c0=-2.0)
    rate = np.asarray(res.log.out.signals["psi_c_dot"])
    psi_c = np.asarray(res.log.out.signals["psi_c"])
    assert np.max(np.abs(rate[0])) <= r_max * (1 + 1e-12)
    assert np.isclose(np.max(np.abs(rate[0])), r_max, rtol=1e-12)  # the limit is active on this run
    assert np.max(np.abs(np.diff(psi_c[0]))) / 0.01 <= r_max * (1 + 1e-9)  # the state, not only the signal
    assert np.max(np.abs(rate[1])) > 2 * r_max  # unlimited, the same start turns faster


def _apply(p: LOSParams, state: LOSState, *, x=0.0, y=0.0, psi=0.0, u=0.0, r=0.0, ref=(10.0, 0.0), vel=(0.5, 0.0)):
    meas = Measurement(*(jnp.float64(a) for a in (x, y, psi, u, r, u, 0.0)))
    return los().apply(jnp.float64(0.0), meas, Reference(jnp.array(ref), jnp.array(vel)), state, p)


def test_integrals_stop_while_saturated_in_their_direction_and_the_heading_one_on_large_errors():
    """Conditional integration (module docstring): each case on the law itself, then on a run."""
    p = LOSParams(tau_max=np.array([10.0, 1.0]))
    z = LOSState(jnp.zeros(2), jnp.float64(0.3))  # ψ_d = 0 here: e_ψ = 0.3
    out, d = _apply(p, z, r=-1.0)  # u = 0: e_u = u_max, τ_u far beyond +τ_max; τ_r = 13.38·4 N m > 1 N m
    assert float(out.tau[0]) == 10.0 and float(d.integral[0]) == 0.0
    assert float(out.tau[1]) == 1.0 and float(d.integral[1]) == 0.0
    _, d = _apply(LOSParams(tau_max=np.array([10.0, 100.0])), z, r=-1.0)
    assert float(d.integral[1]) == pytest.approx(0.3)  # τ_r unsaturated: e_ψ integrates
    _, d = _apply(p, z._replace(integral=jnp.array([100.0, 0.0])), u=2.0)  # τ_u beyond +τ_max but e_u < 0
    assert float(d.integral[0]) == pytest.approx(p.u_max - 2.0)  # unwinds
    _, d = _apply(LOSParams(), z._replace(psi_c=jnp.float64(0.6)))  # |e_ψ| = 0.6 > e_int,max = 0.5
    assert float(d.integral[1]) == 0.0
    # A run with thrust limits far below what the start asks: τ_u sits at +τ_max, ∫e_u stays 0; the same
    # run with room (τ_max = 1e3 N, never reached) integrates e_u > 0: the freeze is the limit's.
    res = _short_pair({"tau_max": np.array([1.0, 1.0])}, {"tau_max": np.array([1e3, 1e3])})
    assert np.all(np.asarray(res.log.out.tau)[0, :, 0] == 1.0)
    assert float(res.final.ctrl.integral[0, 0]) == 0.0
    assert float(res.final.ctrl.integral[1, 0]) > 0.1


def test_limits_off_and_the_old_gains_are_the_old_law():
    """Written-out old formulas vs the law with k_f = r_max = e_int,max = inf, at random states."""
    rng = np.random.default_rng(0)
    new = LOSParams(**OFF, **OLD_GAINS)
    old_apply, new_apply = jax.jit(old_los().apply), jax.jit(los().apply)
    for _ in range(20):
        x, y, psi, u, r = (rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-7, 7), rng.uniform(-1, 3),
                           rng.normal())
        integ = jnp.asarray(rng.normal(size=2) * 10)
        meas = Measurement(*(jnp.float64(a) for a in (x, y, psi, u, r, rng.normal(), rng.normal())))
        ref = Reference(jnp.asarray(rng.uniform(-20, 20, 2)), jnp.asarray(rng.normal(size=2)))
        o1, d1 = old_apply(0.0, meas, ref, integ, new)
        o2, d2 = new_apply(0.0, meas, ref, LOSState(integ, jnp.float64(rng.normal())), new)
        np.testing.assert_allclose(o2.tau, o1.tau, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(d2.integral, d1, rtol=1e-12, atol=1e-12)
        assert float(d2.psi_c) == 0.0 and float(o2.signals["psi_c"]) == float(o1.signals["psi_d"])


@pytest.mark.slow
def test_limits_off_and_the_old_gains_run_as_the_old_law():
    """The same through a 20 s rollout (two compiles, hence slow): τ, the final state and the metrics."""
    cfg = fj.RunConfig(controller="los", tf=20.0, log_interval=0.5, norm_times=(10.0,))
    p = _with(default_params(cfg), **OFF, **OLD_GAINS)  # the old law reads only the fields it had
    a = fj.simulate(p, cfg)
    b = fj.simulate(p, cfg.replace(controller="test_los:old_los"))
    np.testing.assert_allclose(np.asarray(a.log.out.tau), np.asarray(b.log.out.tau), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(a.final.ctrl.integral), np.asarray(b.final.ctrl), rtol=1e-12, atol=1e-12)
    for la, lb in zip(a.final.plant, b.final.plant):
        np.testing.assert_allclose(np.asarray(la), np.asarray(lb), rtol=1e-12, atol=1e-12)
    for k in ("iae_1", "iae_2", "max_ratio", "effort"):
        np.testing.assert_allclose(float(a.metrics[k]), float(b.metrics[k]), rtol=1e-12)
