"""Gradients through the rollout against finite differences; checkpointing; a tuning run."""
import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import funnel_jax as fj
from funnel_jax.sim.validate import apply_overrides
from funnel_jax.tune import (
    apply_values,
    best_toml,
    initial_u,
    make_loss,
    parse_tune_spec,
    run_tune,
    to_unconstrained,
    to_value,
)

SPEC = """
name = "t"
[base]
plant = "vessel"
controller = "lookahead"
tf = 1.0
[tune]
params = ["k1", "k2", "beta"]
learning_rate = 0.2
steps = 6
block_steps = 100
"""


def _fd(loss, u, name, i, h=1e-5):
    def at(d):
        v = dict(u)
        e = np.zeros(np.shape(u[name]))
        if e.ndim:
            e[i] = d
        else:
            e = np.float64(d)
        v[name] = u[name] + e
        return float(loss(v)[0])

    return (at(h) - at(-h)) / (2 * h)


def test_gradient_matches_central_finite_differences():
    spec = parse_tune_spec(SPEC)
    loss = make_loss(spec)
    u = initial_u(spec)
    (_, _), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(u)
    forward = jax.jit(loss)  # compiled once for the 10 evaluations of the differences
    for name, idx in (("k1", 0), ("k1", 1), ("k2", 0), ("k2", 1), ("beta", None)):
        got = float(np.asarray(g[name]) if idx is None else np.asarray(g[name])[idx])
        fd = _fd(forward, u, name, idx)
        assert abs(got - fd) <= 1e-4 * abs(fd) + 1e-12, (name, idx, got, fd)


@pytest.mark.slow  # the finite-difference check above covers the gradient in the quick set
def test_forward_mode_gives_the_reverse_mode_gradient():
    from funnel_jax.tune import value_and_grad

    spec = parse_tune_spec(SPEC.replace("tf = 1.0", "tf = 0.5").replace("block_steps = 100", "block_steps = 50"))
    u = initial_u(spec)
    (l_rev, aux_rev), g_rev = jax.jit(value_and_grad(make_loss(spec), "reverse"))(u)
    (l_fwd, aux_fwd), g_fwd = jax.jit(value_and_grad(make_loss(spec), "forward"))(u)
    assert float(l_rev) == float(l_fwd) and float(aux_rev["tracking"]) == float(aux_fwd["tracking"])
    for n in spec.names:  # two different orders of the same chain rule: equal to rounding
        np.testing.assert_allclose(np.asarray(g_fwd[n]), np.asarray(g_rev[n]), rtol=1e-9, atol=1e-14)
    assert max(float(np.max(np.abs(np.asarray(g_rev[n])))) for n in spec.names) > 1e-6


def test_auto_mode_picks_forward_for_few_parameters_and_reverse_for_many():
    from funnel_jax.tune import FORWARD_MAX_PARAMS, auto_mode, value_and_grad

    assert parse_tune_spec(SPEC).gradient == "auto"  # tune's default
    few = {"k1": np.zeros(2), "beta": np.zeros(())}
    many = {"k1": np.zeros(FORWARD_MAX_PARAMS)}, {"k1": np.zeros(FORWARD_MAX_PARAMS + 1)}
    assert auto_mode(few) == "forward" and auto_mode(many[0]) == "forward" and auto_mode(many[1]) == "reverse"
    # auto traces the mode it picks: the jaxpr of auto equals that mode's, not the other's
    def f(u):
        return jnp.sum(jnp.sin(u["k1"])) * u.get("beta", 1.0), {}

    for u, picked, other in ((few, "forward", "reverse"), (many[1], "reverse", "forward")):
        auto_jaxpr = str(jax.make_jaxpr(value_and_grad(f, "auto"))(u))
        assert auto_jaxpr == str(jax.make_jaxpr(value_and_grad(f, picked))(u))
        assert auto_jaxpr != str(jax.make_jaxpr(value_and_grad(f, other))(u))
    with pytest.raises(ValueError, match="mode='sideways'"):
        value_and_grad(f, "sideways")


@pytest.mark.slow
def test_checkpointed_and_plain_gradients_agree_and_truncation_changes_them():
    spec = parse_tune_spec(SPEC)
    u = initial_u(spec)
    grads = {}
    for label, cfg in (("ckpt", spec.cfg), ("plain", spec.cfg.replace(checkpoint=False)),
                       ("trunc", spec.cfg.replace(truncate_blocks=2))):
        g = jax.grad(lambda v: make_loss(dataclasses.replace(spec, cfg=cfg))(v)[0])(u)
        grads[label] = np.concatenate([np.ravel(g[n]) for n in spec.names])
    np.testing.assert_allclose(grads["ckpt"], grads["plain"], rtol=1e-10, atol=1e-14)
    assert np.all(np.isfinite(grads["trunc"])) and not np.allclose(grads["trunc"], grads["plain"], rtol=1e-3)


def test_reparametrisation_stays_in_bounds_and_inverts():
    for lo, hi in ((0.5, 64.0), (-2.0, 3.0)):
        u = np.linspace(-40, 40, 101)
        v = np.asarray(to_value(u, lo, hi))
        assert np.all(v >= lo) and np.all(v <= hi)
        mid = np.array([lo + 0.3 * (hi - lo), lo + 0.8 * (hi - lo)])
        np.testing.assert_allclose(np.asarray(to_value(to_unconstrained(mid, lo, hi), lo, hi)), mid, rtol=1e-9)


def test_tuning_lowers_the_loss_and_writes_a_usable_fragment(tmp_path):
    spec = parse_tune_spec(SPEC)
    res = run_tune(spec, log=lambda s: None)
    h = res.history
    assert h.finite.all() and len(h) == spec.steps + 1
    assert res.best_loss < 0.95 * res.initial_loss
    text = best_toml(spec, res)
    frag = tmp_path / "best.toml"
    frag.write_text(text)
    import tomllib

    doc = tomllib.loads(text)
    # every table of the fragment, as `simulate --params` reads it (β is the task's: [metrics])
    p = apply_overrides(fj.Params(), {f"{g}.{k}": v for g, tab in doc.items() if g != "run" for k, v in tab.items()})
    assert "beta" in doc["metrics"]
    np.testing.assert_allclose(p.controller.k1, res.best["k1"])
    tuned = fj.simulate(p, spec.cfg.replace(checkpoint=False)).metrics
    direct = fj.simulate(apply_values(spec.base, res.best), spec.cfg.replace(checkpoint=False)).metrics
    np.testing.assert_allclose(float(tuned["ise_1"]), float(direct["ise_1"]), rtol=1e-12)


def test_non_finite_loss_skips_the_update_and_stops(capsys):
    bad = SPEC.replace('params = ["k1", "k2", "beta"]',
                       'params = ["k2"]\nbounds = { k2 = [2e5, 1e6] }\nmax_bad_steps = 2')
    bad = bad.replace("tf = 1.0", "tf = 1.0\n[base.params]\nblowup = 1e300")  # let the state overflow to inf
    spec = parse_tune_spec(bad)
    msgs = []
    with pytest.raises(RuntimeError, match="no finite loss"):
        run_tune(spec, log=msgs.append)
    assert any("non-finite" in m for m in msgs) and any("stopping" in m for m in msgs)


def test_bad_tune_spec_names_the_key():
    from funnel_jax.sweep import SpecError

    with pytest.raises(SpecError, match="did you mean 'steps'"):
        parse_tune_spec(SPEC.replace("steps = 6", "stepz = 6"))
    with pytest.raises(SpecError, match="tune.gradient = 'sideways' must be one of"):
        parse_tune_spec(SPEC.replace("steps = 6", "steps = 6\ngradient = 'sideways'"))
    with pytest.raises(SpecError, match="not an optax optimiser"):
        parse_tune_spec(SPEC.replace("learning_rate = 0.2", "optimizer = 'adamm'"))
    with pytest.raises(SpecError, match="give bounds for 'delta_r'"):
        parse_tune_spec(SPEC.replace('["k1", "k2", "beta"]', '["delta_r"]'))


def test_example_tune_specs_parse():
    here = os.path.join(os.path.dirname(os.path.dirname(__file__)), "sweeps")
    for f in ("tune_paper.toml", "tune_lookahead.toml"):
        spec = parse_tune_spec(open(os.path.join(here, f)).read())
        assert spec.cfg.checkpoint and spec.cfg.n_steps % spec.cfg.steps_per_log == 0


TRUNC_SPEC = """
name = "t"
[base]
plant = "vessel"
controller = "lookahead"
tf = 10.0
{base}
[tune]
params = ["k1", "k2", "beta"]
block_steps = 1000
[loss]
safety = 0.0
tracking = {tracking}
convergence = 0.0
effort = 0.0
divergence = 0.0
excess = {excess}
"""


@pytest.mark.parametrize("label, base, tracking, excess, tol", [
    # the continuous loop, tracking: the error has converged by the second window, so the state's influence the
    # truncation drops is small (measured 0.4 %; the last window's gradient alone is 100 % off)
    ("continuous", "", 1.0, 0.0, 0.05),
    # the sampled loop's hardware accumulators: the thrust beyond the thrusters, mostly at the start
    # (measured 7 %; the last window's alone 97 % off)
    ("sampled", 'profile = "asv-small"\n[base.params]\nk1 = [1.0, 1.0]\nk2 = [1.0, 1.0]\nbeta_theta = [1.0, 0.4]',
     0.0, 1.0, 0.25),
])
def test_a_truncated_gradient_sums_every_window_not_the_last_alone(label, base, tracking, excess, tol):
    """Truncated backpropagation cuts the closed-loop state every few blocks, never the loss integrals: over two
    windows, with a loss made in the first (the start-up transient), it stays near the full gradient."""
    spec = parse_tune_spec(TRUNC_SPEC.format(base=base, tracking=tracking, excess=excess))
    u = initial_u(spec)

    def grad(cfg):
        g = jax.grad(lambda v: make_loss(dataclasses.replace(spec, cfg=cfg))(v)[0])(u)
        return np.concatenate([np.ravel(g[n]) for n in spec.names])

    full, trunc = grad(spec.cfg), grad(spec.cfg.replace(truncate_blocks=5))  # 10 blocks of 1 s: two windows
    assert np.all(np.isfinite(trunc)) and np.linalg.norm(full) > 0
    assert np.linalg.norm(trunc - full) <= tol * np.linalg.norm(full), label
