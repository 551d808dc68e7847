"""Sampled-data control (funnel_jax.sim.sampled): off by default, T_c = dt is the continuous loop, zero-order hold."""
import json

import jax
import numpy as np
import pandas as pd
import pytest

import funnel_jax as fj
from funnel_jax.model.actuators import ActuatorParams
from funnel_jax.model.sensors import SensorParams
from funnel_jax.sim.validate import ParamError, check_read, validate_params

CFG = fj.RunConfig(controller="lookahead", tf=0.3, log_interval=0.1)


def _batch(**groups):
    return fj.Params(controller=fj.ControllerParams(k1=np.array([[8.0, 8.0], [5.0, 7.0], [10.0, 3.0]])), **groups)


def _equal(a, b):
    assert set(a.metrics) <= set(b.metrics)
    for k in a.metrics:
        assert np.array_equal(np.asarray(a.metrics[k]), np.asarray(b.metrics[k]), equal_nan=True), k
    for la, lb in zip(jax.tree_util.tree_leaves(a.final), jax.tree_util.tree_leaves(b.final)):
        assert np.array_equal(la, lb)
    assert np.array_equal(a.log.out.tau, b.log.out.tau) and np.array_equal(a.log.out.xi, b.log.out.xi)


def test_off_by_default_and_the_new_groups_change_nothing_when_off():
    """Defaults are the continuous loop; sensor/actuator values are not read by it (bit for bit, and unread names)."""
    cfg = fj.RunConfig()
    assert (cfg.control, cfg.sensor, cfg.actuator) == ("continuous", "exact", "ideal")
    base = fj.simulate_batch(_batch(), CFG)
    odd = fj.simulate_batch(_batch(sensor=SensorParams(sigma_p=1.0, seed=3.0, control_period=0.05),
                                   actuator=ActuatorParams(tau_sat=np.array([1.0, 1.0]), t_a=np.array([1.0, 1.0]))),
                            CFG)
    _equal(base, odd)
    assert set(base.metrics) == set(odd.metrics) and "time_saturated" not in base.metrics
    with pytest.raises(ParamError, match="never read"):
        check_read(["sigma_p"], fj.Params(), CFG)
    with pytest.raises(ValueError, match="control='sampled'"):
        fj.RunConfig(sensor="noisy")


def test_committed_dataset_hashes_are_unchanged():
    """The run hash leaves out the sampled loop's settings and groups while off: committed datasets stay valid."""
    from funnel_jax.sweep.plan import plan_table, pset_hashes
    from funnel_jax.sweep.spec import parse_spec

    text = open("sweeps/tuned_neighbourhood.toml").read()
    spec = parse_spec(text, "tuned_neighbourhood")
    df = pd.read_parquet("results/tuned_neighbourhood").sort_values("_run_id")
    assert list(pset_hashes(spec, plan_table(spec))) == df._pset_hash.tolist()
    # A parameter added since (metrics.near_margin) counts once it leaves its default.
    moved = parse_spec(text.replace("[[axis]]", "[base.params]\nnear_margin = 0.02\n\n[[axis]]", 1),
                       "tuned_neighbourhood")
    assert (moved.base.metrics.near_margin == 0.02
            and not set(pset_hashes(moved, plan_table(moved))) & set(df._pset_hash))
    assert moved.params_digest != spec.params_digest
    # The manifest's params digest of a dataset made before near_margin existed still matches its spec.
    man = json.load(open("results/asv_small_tuned/_manifest.json"))
    assert (parse_spec(open("results/asv_small_tuned/_spec.toml").read(), "asv_small_tuned").params_digest
            == man["params_sha256"])


# The batch path in the slow set: test_off_by_default_… runs the sampled loop batched in the quick one.
@pytest.mark.parametrize("batched", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_control_period_dt_is_the_continuous_loop_bit_for_bit(batched):
    """T_c = dt (and T_c = 0, its default meaning), exact sensors, ideal actuators, Euler: the same numbers."""
    p = _batch() if batched else fj.Params()
    sim = fj.simulate_batch if batched else fj.simulate
    cont = sim(p, CFG)
    for tc in (0.0, CFG.dt):
        samp = sim(p._replace(sensor=SensorParams(control_period=tc)), CFG.replace(control="sampled"))
        _equal(cont, samp)


def test_zero_order_hold_keeps_tau_constant_between_samples():
    cfg = CFG.replace(control="sampled", tf=0.5, log_interval=CFG.dt)
    n = 50  # T_c = 0.05 s
    gains = fj.ControllerParams(k1=np.array([1.0, 1.0]), k2=np.array([4.0, 4.0]))  # Table 2's diverge at 20 Hz
    res = fj.simulate(fj.Params(controller=gains, sensor=SensorParams(control_period=n * cfg.dt)), cfg)
    assert not res.metrics["diverged"]
    tau = np.asarray(res.log.out.tau)[:-1]  # (500, 2): the τ applied over each step
    blocks = tau.reshape(-1, n, 2)
    assert np.all(blocks == blocks[:, :1]), "τ changed between samples"
    assert np.all(np.any(blocks[1:, 0] != blocks[:-1, 0], axis=-1)), "τ did not change at the samples"
    # the controller's states move only at samples, by forward Euler over T_c
    assert np.asarray(res.log.out.signals["rho"]).shape[0] == 501
    rho = np.asarray(res.log.out.signals["rho"])[:-1].reshape(-1, n, 2)
    assert np.all(rho[:, 1:] == rho[:, 1:2]) and np.any(rho[1:, 1] != rho[:-1, 1])


@pytest.mark.slow  # one compile per period alone
def test_a_swept_control_period_equals_each_period_alone():
    cfg = CFG.replace(control="sampled", sensor="noisy", actuator="lag")
    sp = SensorParams(control_period=np.array([0.001, 0.02, 0.05]), sigma_p=0.05, sigma_psi=0.02,
                      seed=np.array([0., 1., 2.]))
    ap = ActuatorParams(tau_sat=np.array([80.0, 24.0]), rate_max=np.array([400.0, 120.0]), t_a=np.array([0.1, 0.1]))
    batch = fj.simulate_batch(fj.Params(sensor=sp, actuator=ap), cfg)
    for i in range(3):
        one = fj.simulate(fj.Params(sensor=sp._replace(control_period=sp.control_period[i], seed=sp.seed[i]),
                                    actuator=ap), cfg)
        for k in ("max_ratio", "iae_1", "max_abs_tau_cmd_u", "max_abs_tau_u", "time_saturated"):
            np.testing.assert_allclose(batch.metrics[k][i], one.metrics[k], rtol=1e-12, err_msg=k)
    assert np.all(np.asarray(batch.metrics["max_abs_tau_u"]) <= 80.0)
    assert np.all(np.asarray(batch.metrics["max_abs_tau_cmd_u"]) > 80.0)  # Table 2 gains ask for far more
    assert np.all(np.asarray(batch.metrics["time_saturated"]) > 0)


def test_control_period_must_be_a_multiple_of_dt_and_the_seed_whole():
    with pytest.raises(ParamError, match="whole multiple"):
        validate_params(fj.Params(sensor=SensorParams(control_period=0.0015)), CFG)
    with pytest.raises(ParamError, match="whole number"):
        validate_params(fj.Params(sensor=SensorParams(seed=1.5)))
    with pytest.raises(ParamError, match="gnss_period"):
        validate_params(fj.Params(sensor=SensorParams(control_period=0.02, gnss_period=0.03)))
    validate_params(fj.Params(sensor=SensorParams(control_period=0.02, gnss_period=0.1)), CFG)


def test_cli_profile_and_unread_names(tmp_path, capsys):
    from funnel_jax.cli.main import main

    out = tmp_path / "t.parquet"
    assert main(["simulate", "--controller", "lookahead", "--tf", "0.2", "--profile", "asv-small", "--dt", "0.001",
                 "--out", str(out)]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["max_abs_tau_u"] <= 80.0 < m["max_abs_tau_cmd_u"] and m["time_saturated"] > 0
    assert {"tau_cmd_1", "tau_cmd_2"} <= set(pd.read_parquet(out).columns)
    assert main(["simulate", "--tf", "0.2", "--set", "sigma_p=0.1", "--out", str(out)]) == 2  # exact sensor: unread
    assert main(["simulate", "--tf", "0.2", "--profile", "asv-smal", "--out", str(out)]) == 2
    assert "did you mean 'asv-small'" in capsys.readouterr().err


def test_new_parameter_names_take_no_existing_bare_name():
    """Every --set name of the other groups still resolves as before (no new name shadows a bare one)."""
    from funnel_jax import registry
    from funnel_jax.params import MetricParams

    names = set(MetricParams._fields)
    for reg in (registry.controllers, registry.plants, registry.scenarios):
        for n in reg.names():
            names |= set(type(reg.get(n).params)._fields)
    assert not (set(SensorParams._fields) | set(ActuatorParams._fields)) & names
