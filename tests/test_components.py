"""Components as plug-ins: the registries, domains, and a contract every registered component keeps."""
import importlib
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref
from helpers import as_dicts

import funnel_jax as fj
from funnel_jax import registry
from funnel_jax.model.controllers.base import Measurement, Reference
from funnel_jax.sim.components import components, default_params
from funnel_jax.sim.rollout import _rollout_jit, simulate
from funnel_jax.sim.validate import ParamError, apply_overrides, check_read, unread, validate_params

CONTROLLERS = registry.controllers.names()
PLANTS = registry.plants.names()
INTEGRATORS = registry.integrators.names()
SCENARIOS = registry.scenarios.names()
SHORT = dict(tf=0.2, log_interval=0.1, norm_times=(0.1,))
# The golden variants' settings (below, and test_rollout's oracle test): runs that use them share one
# compiled program with those tests, through the in-process and the persistent cache (conftest.py).
GOLDEN_RUN = dict(dt=1e-3, tf=0.4, log_interval=0.1)


def _all_param_classes():
    for reg, names in ((registry.controllers, CONTROLLERS), (registry.plants, PLANTS), (registry.scenarios, SCENARIOS)):
        for n in names:
            yield f"{reg.kind} {n}", type(reg.get(n).params)
    yield "metrics (the task)", fj.MetricParams


def test_the_paper_components_are_registered_with_the_baselines():
    assert {"paper", "no-funnel", "lookahead", "pid", "los"} <= set(CONTROLLERS)
    assert {"vessel", "design-model"} <= set(PLANTS)
    assert {"euler", "rk4", "heun", "midpoint"} <= set(INTEGRATORS) and "simulation-a" in SCENARIOS


@pytest.mark.parametrize("what, cls", list(_all_param_classes()), ids=lambda x: x if isinstance(x, str) else "")
def test_every_field_of_every_component_declares_a_domain_its_default_lies_in(what, cls):
    missing = set(cls._fields) - set(cls.DOMAINS)
    assert set(cls.DOMAINS) == set(cls._fields), f"{what}: fields without a domain {missing}"
    for field, dom in cls.DOMAINS.items():
        lo, hi, lo_in, hi_in = dom
        v = np.asarray(getattr(cls(), field), dtype=np.float64)
        if lo is not None:
            assert np.all(v >= lo if lo_in else v > lo), (what, field)
        if hi is not None:
            assert np.all(v <= hi if hi_in else v < hi), (what, field)


def test_unknown_names_suggest_the_closest_registered_one():
    with pytest.raises(ValueError, match="did you mean 'lookahead'"):
        fj.RunConfig(controller="lookahed")
    with pytest.raises(ValueError, match="did you mean 'rk4'"):
        fj.RunConfig(integrator="rk5")
    with pytest.raises(ValueError, match="cannot import module 'no_such_mod'"):
        fj.RunConfig(controller="no_such_mod:law")
    with pytest.raises(ValueError, match="already registered"):
        registry.controllers.register("paper", lambda: None)


def test_module_qualified_name_and_entry_point_find_a_factory(tmp_path, monkeypatch):
    (tmp_path / "extctl.py").write_text(
        "from funnel_jax.model.controllers.funnel import funnel\n"
        "def law(**opts):\n    return funnel(variant='lookahead', **opts)\n")
    dist = tmp_path / "extctl-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: extctl\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[funnel_jax.controllers]\next-law = extctl:law\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    assert "ext-law" in registry.controllers.names()
    cfg = fj.RunConfig(**GOLDEN_RUN)
    want = simulate(fj.Params(), cfg.replace(controller="lookahead")).final
    for name in ("extctl:law", "ext-law"):  # both run the look-ahead law, bit for bit
        got = simulate(fj.Params(), cfg.replace(controller=name)).final
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            assert np.array_equal(np.asarray(a), np.asarray(b))


def test_names_resolve_among_the_selected_components_and_unread_ones_are_errors():
    pid = fj.RunConfig(controller="pid", **SHORT)
    p = apply_overrides(default_params(pid), {"kp": 2.0, "controller.ki": [0.1, 0.3]})
    assert np.all(p.controller.kp == 2.0) and p.controller.ki.tolist() == [0.1, 0.3]
    with pytest.raises(ParamError, match="unknown parameter 'k1'"):  # the funnel law's gain is not the PID's
        apply_overrides(default_params(pid), {"k1": 2.0})
    # Read by the law or the task, or not: found from the traced rollout, not from a list.
    dead = unread(fj.Params(), fj.RunConfig(controller="paper"))  # the sampled loop's groups are unread here
    assert {n for n in dead if not n.startswith(("sensor.", "actuator."))} == {"controller.lookahead"}
    assert "controller.lookahead" not in unread(fj.Params(), fj.RunConfig(controller="lookahead"))
    none = fj.RunConfig(current_layout="none")
    assert {"scenario.current_u", "scenario.current_scale"} <= unread(fj.Params(), none)
    with pytest.raises(ParamError, match="never read"):
        check_read(["lookahead"], fj.Params(), fj.RunConfig(controller="no-funnel"))
    check_read(["k1", "beta", "x0"], fj.Params(), fj.RunConfig())  # all read: no error


# ---- the contract, over every registered controller / plant / integrator ----------------------

def _cfg(controller="paper", plant="vessel", integrator="euler"):
    return fj.RunConfig(controller=controller, plant=plant, integrator=integrator, **GOLDEN_RUN)


def _first_array_field(cls):
    """A float field of a params class and a second value for it (10 % larger)."""
    for f in cls._fields:
        v = np.asarray(getattr(cls(), f), np.float64)
        if np.all(np.isfinite(v)) and np.all(v != 0):
            return f, v
    raise AssertionError(f"{cls.__name__} has no finite nonzero field")


# Every controller, plant and integrator once (rk4 is in the bit-identity test below). The second-order
# schemes' contract runs in the slow set (their order and stages: tests/test_integrators.py, not slow).
COMBOS = [c if c[2] == "euler" else pytest.param(*c, marks=pytest.mark.slow)
          for c in sorted({(c, "vessel", "euler") for c in CONTROLLERS} | {("paper", p, "euler") for p in PLANTS}
                          | {("lookahead", "vessel", i) for i in INTEGRATORS if i != "rk4"})]


@pytest.mark.parametrize("controller, plant, integrator", COMBOS)
def test_contract_finite_batch_equals_one_by_one_no_recompile_finite_gradient(controller, plant, integrator):
    cfg = _cfg(controller, plant, integrator)
    base = default_params(cfg)
    validate_params(base)
    field, v = _first_array_field(type(base.controller))
    res = simulate(base, cfg)
    assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(res.final))
    assert np.all(np.isfinite(np.asarray(res.log.out.tau))) and not bool(res.metrics["diverged"])
    # A batch of two values equals the two runs one by one (the batch path is the trailing layout).
    vals = np.stack([v, 1.1 * v])
    batch = base._replace(controller=base.controller._replace(**{field: vals}))
    rb = fj.simulate_batch(batch, cfg)
    for i in range(2):
        solo = simulate(base._replace(controller=base.controller._replace(**{field: vals[i]})), cfg)
        for a, b in zip(jax.tree_util.tree_leaves(rb), jax.tree_util.tree_leaves(solo)):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=1e-12, atol=1e-12)
    # New values of a parameter do not recompile.
    n = _rollout_jit._cache_size()
    simulate(base._replace(controller=base.controller._replace(**{field: 1.2 * v})), cfg)
    assert _rollout_jit._cache_size() == n
    # Gradients of one integration step w.r.t. every controller and plant parameter are finite.
    from funnel_jax.sim.loop import initial_state
    from funnel_jax.sim.rollout import increment

    def step_norm(q):
        comps = components(cfg)
        x = initial_state(q, comps)
        d, out = increment(jnp.float64(1.0), x, q, cfg, comps)
        return sum(jnp.sum(a**2) for a in jax.tree_util.tree_leaves(d)) + jnp.sum(out.tau**2)

    q = jax.tree_util.tree_map(jnp.asarray, base)
    g = jax.jit(jax.grad(step_norm))(q)
    for name in ("controller", "vessel"):
        assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(getattr(g, name))), name
    assert any(np.any(np.asarray(a) != 0) for a in jax.tree_util.tree_leaves(g.controller))


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_no_controller_reads_the_sway_velocity_except_through_gnss(controller):
    """v_r reaches τ only through the measured ṗ: ∂τ/∂v_r = ∂τ/∂ṗ · ∂ṗ/∂v_r with ∂ṗ/∂v_r = (-sin ψ, cos ψ), eq (1)."""
    import inspect

    from funnel_jax.model.plants.base import earth_velocity
    from funnel_jax.model.scenarios.simulation_a import reference
    from funnel_jax.params import funnel_width
    from funnel_jax.sim.loop import closed_loop, initial_state

    assert "v" not in Measurement._fields
    law = registry.controllers.get(controller)
    sig = inspect.signature(law.apply).parameters
    assert list(sig)[1] == "meas" or len(sig) == 5
    cfg = _cfg(controller)
    p = jax.tree_util.tree_map(jnp.asarray, default_params(cfg))
    comps = components(cfg)
    x = initial_state(p, comps)
    x = x._replace(plant=x.plant._replace(u=jnp.float64(0.4), r=jnp.float64(0.1)))
    t = jnp.float64(3.0)

    def via_loop(v):
        return closed_loop(t, x._replace(plant=x.plant._replace(v=v)), p, cfg, comps)[1].tau

    def via_meas(pdot):
        s = x.plant
        meas = Measurement(s.x, s.y, s.psi, s.u, s.r, pdot[0], pdot[1])
        r = Reference(*reference(t, p.scenario), funnel_width(t, p.metrics))
        return law.apply(t, meas, r, x.ctrl, p.controller)[0].tau

    v0 = jnp.float64(0.3)
    s0 = x.plant._replace(v=v0)
    pdot0 = earth_velocity(s0, comps.scenario.environment(t, s0.x, s0.y, p.scenario, cfg.current_layout))
    np.testing.assert_allclose(np.asarray(jax.jit(via_loop)(v0)), np.asarray(jax.jit(via_meas)(pdot0)), rtol=1e-12)
    psi = float(x.plant.psi)
    chain = np.asarray(jax.jit(jax.jacfwd(via_meas))(pdot0)) @ np.array([-np.sin(psi), np.cos(psi)])
    np.testing.assert_allclose(np.asarray(jax.jit(jax.jacfwd(via_loop))(v0)), chain, rtol=1e-9, atol=1e-12)


# ---- bit-identity with the code before the components refactor, anchored by the NumPy oracle -------

GOLDEN = np.load(__import__("pathlib").Path(__file__).parent / "data" / "golden_af52789.npz")
# Every Euler variant and the vessel's paper and lookahead RK4 in the quick set; the other RK4 ones
# (about 40 s each, the RK4 oracle is slow) in the slow set.
QUICK_RK4 = {("vessel", "paper"), ("vessel", "lookahead")}
VARIANTS = [pytest.param(p, c, i, marks=[] if i == "euler" or (p, c) in QUICK_RK4 else [pytest.mark.slow])
            for p, c, i in itertools.product(["vessel", "design-model"], ["paper", "no-funnel", "lookahead"],
                                             ["euler", "rk4"])]


def _golden_batch():
    return fj.Params(controller=fj.ControllerParams(k1=np.array([[8.0, 8.0], [5.0, 7.0], [10.0, 3.0]])),
                     scenario=fj.ScenarioParams(psi0=np.array([np.pi / 6, 0.0, -1.0])))


@pytest.mark.parametrize("plant, controller, integrator", VARIANTS)
def test_existing_variants_are_bit_identical_to_before_and_match_the_oracle(plant, controller, integrator):
    """Rollouts (one run and a batch of 3) equal those of commit af52789 (tests/data/golden_af52789.npz), bit for bit
    at Euler and to rounding at RK4, and those stored values agree with the independent NumPy oracle
    (tests/reference_numpy.py)."""
    # test_rollout's oracle test runs the Euler variants with this cfg too: one compile serves both
    cfg = fj.RunConfig(plant=plant, controller=controller, integrator=integrator, **GOLDEN_RUN)
    for kind, res in (("one", fj.simulate(fj.Params(), cfg)), ("batch", fj.simulate_batch(_golden_batch(), cfg))):
        key = f"{plant}/{controller}/{integrator}/{kind}"
        f = res.final
        got = {"plant": np.stack([np.asarray(a) for a in f.plant], -1), "integral": f.ctrl.integral,
               "theta": f.ctrl.theta, "rho": f.ctrl.rho, "tau": res.log.out.tau, "xi": res.log.out.xi}
        got.update({"m/" + m: res.metrics[m] for m in ("iae_1", "ise_2", "effort", "max_ratio", "safety_penalty",
                                                        "band_time", "time_outside")})
        for name, a in got.items():
            if integrator == "euler":
                assert np.array_equal(np.asarray(a), GOLDEN[f"{key}/{name}"], equal_nan=True), f"{key}/{name} changed"
            else:  # RK4 materialises its stages (rollout._materialised): rounding-level changes
                np.testing.assert_allclose(np.asarray(a), GOLDEN[f"{key}/{name}"], rtol=1e-11, atol=1e-12,
                                           equal_nan=True, err_msg=f"{key}/{name} changed")
    # The stored one-run state is the oracle's (to its tolerance): the golden values are not just the code's.
    vd, cd, scd = as_dicts(fj.Params())
    X = ref.simulate(400, 1e-3, vd, cd, scd, plant=plant, variant=controller, integrator=integrator)["X"][-1]
    g = f"{plant}/{controller}/{integrator}/one"
    mine = np.concatenate([GOLDEN[g + "/plant"], GOLDEN[g + "/integral"], GOLDEN[g + "/theta"].ravel(),
                           GOLDEN[g + "/rho"]])
    np.testing.assert_allclose(mine, X, rtol=1e-8, atol=1e-9)


def test_a_located_zone_switch_needs_a_scenario_whose_current_goes_by_zone(monkeypatch):
    """Refused when the components are resolved, before any compute, for either loop."""
    from funnel_jax import registry
    from funnel_jax.sim.components import components

    base = registry.scenarios.get("simulation-a")
    monkeypatch.setitem(registry.scenarios._factories, "no-zones", lambda: base._replace(current_by_zone=False))
    for control in ("continuous", "sampled"):
        with pytest.raises(ValueError, match="current_switch='located' needs a scenario .*'no-zones' does not declare"):
            components(fj.RunConfig(scenario="no-zones", control=control, current_switch="located"))
    assert components(fj.RunConfig(scenario="no-zones")).scenario.current_by_zone is False  # "stage" takes it
