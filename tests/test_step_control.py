"""The step control as a value (funnel_jax.config.PIController, RunConfig.step_control) and its flat inputs.

Spec keys and command-line options stay flat (stepsize = "pi", rtol = …); funnel_jax.sim.inputs.build_run
assembles them into the value, and the run hashes (funnel_jax.sweep.plan) read it flat again under the old
names, so the hashes of committed datasets keep their values.
"""
import json
import math
import subprocess
import sys

import pytest

from funnel_jax.config import STEP_SETTINGS, PIController, RunConfig, flat_settings, step_settings
from funnel_jax.sim.inputs import InputError, build_run
from funnel_jax.sweep.plan import _hashed_settings, plan_table, pset_hashes
from funnel_jax.sweep.spec import SpecError, parse_spec

# The settings of Hairer & Wanner II §IV.2 and the tolerances the error-controlled mode has always defaulted to.
DEFAULTS = dict(rtol=1e-6, atol=1e-8, dtmin=1e-9, dtmax=math.inf, max_steps=10_000_000, safety=0.9, factor_min=0.2,
                factor_max=10.0, pi_beta1=0.7, pi_beta2=0.4)


def test_the_default_controller_has_the_documented_settings_and_the_constant_step_is_none():
    assert {k: getattr(PIController(), k) for k in DEFAULTS} == DEFAULTS
    assert RunConfig().step_control is None and RunConfig().stepsize == "constant"
    assert RunConfig(integrator="tsit5", step_control=PIController()).stepsize == "pi"
    assert STEP_SETTINGS == ("stepsize", *DEFAULTS)


@pytest.mark.parametrize("field, value, words", [
    ("rtol", 1.0, "rtol = 1.0: must be in [0, 1)"), ("rtol", -1e-3, "rtol = -0.001: must be in [0, 1)"),
    ("atol", -1.0, "atol = -1.0: must be ≥ 0"), ("dtmin", 0.0, "dtmin = 0.0: must be > 0"),
    ("safety", 0.0, "safety = 0.0: must be in (0, 1]"), ("safety", 1.2, "safety = 1.2: must be in (0, 1]"),
    ("factor_min", 1.0, "factor_min = 1.0: must be in (0, 1)"), ("factor_max", 1.0, "factor_max = 1.0: must be > 1"),
    ("pi_beta1", 0.0, "pi_beta1 = 0.0: must be > 0"), ("pi_beta2", -0.1, "pi_beta2 = -0.1: must be ≥ 0"),
    ("max_steps", 0, "max_steps = 0: must be ≥ 1"), ("max_steps", 1.5, "max_steps = 1.5: expected an integer"),
    ("rtol", "1e-6", "rtol = '1e-6': expected a number"), ("safety", True, "safety = True: expected a number"),
    ("dtmax", 1e-10, "dtmax=1e-10 must be a number > dtmin=1e-09"),
])
def test_a_bad_setting_is_refused_naming_the_field_and_its_range(field, value, words):
    with pytest.raises(ValueError) as e:
        PIController(**{field: value})
    assert words in str(e.value)
    with pytest.raises(ValueError, match="both 0"):
        PIController(rtol=0.0, atol=0.0)
    with pytest.raises(ValueError, match="must be None .* or a PIController"):
        RunConfig(integrator="tsit5", step_control={"rtol": 1e-6})


def test_the_value_is_hashable_and_a_static_argument():
    a = RunConfig(integrator="tsit5", step_control=PIController(rtol=1e-4))
    b = RunConfig(integrator="tsit5", step_control=PIController(rtol=1e-4))
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert a != a.replace(step_control=PIController(rtol=1e-5)) and a != a.replace(step_control=None,
                                                                                  integrator="rk4")
    with pytest.raises(AttributeError):
        a.step_control.rtol = 1e-3  # frozen
    assert a.step_control.replace(rtol=1e-5) == PIController(rtol=1e-5)


def test_the_flat_keys_of_a_spec_become_the_value():
    spec = parse_spec('name = "x"\n[base]\nintegrator = "tsit5"\ntf = 2.0\nstepsize = "pi"\nrtol = 1e-4\n'
                      'atol = 0\nmax_steps = 5000\npi_beta2 = 0.0\n[[axis]]\nname = "k1"\nvalues = [1.0, 2.0]\n')
    assert spec.cfg.step_control == PIController(rtol=1e-4, atol=0, max_steps=5000, pi_beta2=0.0)
    cfg, _ = build_run({"stepsize": "constant"})
    assert cfg.step_control is None
    cfg, _ = build_run({"integrator": "bosh3", "stepsize": "pi", "dtmax": 0.01, "safety": 0.8})
    assert cfg.step_control == PIController(dtmax=0.01, safety=0.8)
    # over a base with a controller: the mode stays, the given fields change, "constant" drops it
    base = RunConfig(integrator="tsit5", step_control=PIController(rtol=1e-3, atol=1e-5))
    assert build_run({"rtol": 1e-4}, base=base)[0].step_control == PIController(rtol=1e-4, atol=1e-5)
    assert build_run({"stepsize": "constant"}, base=base)[0].step_control is None


@pytest.mark.parametrize("run, words", [
    ({"rtol": 1e-4}, 'rtol is read only by the error-controlled mode: set stepsize = "pi" or remove rtol'),
    ({"stepsize": "constant", "pi_beta2": 0.1}, "pi_beta2 is read only by the error-controlled mode"),
    ({"stepsize": "adaptive"}, "stepsize='adaptive' is not one of constant, pi"),
    ({"stepsize": "pi", "integrator": "tsit5", "rtol": -1}, "rtol = -1: must be in [0, 1)"),
    ({"stepsize": "pi"}, "stepsize='pi' needs an integrator with an error estimate"),
    ({"stepsize": "pi", "integrator": "tsit5", "control": "sampled"}, "stepsize='pi' needs control='continuous'"),
    ({"stepsize": "pi", "integrator": "tsit5", "current_switch": "located"}, "needs fixed steps (stepsize='constant')"),
    ({"step_control": None}, "unknown keys ['step_control'] among the run settings"),
])
def test_bad_flat_step_settings_are_named(run, words):
    with pytest.raises(InputError) as e:
        build_run(run)
    assert words in str(e.value)


def test_a_spec_refuses_a_step_key_with_the_constant_step():
    with pytest.raises(SpecError, match='base: rtol is read only by the error-controlled mode: set stepsize = "pi"'):
        parse_spec('name = "x"\n[base]\ntf = 2.0\nrtol = 1e-4\n')


def _old_hashed(**fields) -> dict:
    """The settings the run hash read when the step settings were RunConfig fields: every field, the sampled loop's
    and the step ones left out at their defaults (written out here, independently of the code)."""
    d = dict(plant="vessel", controller="paper", integrator="euler", dt=1e-3, tf=1800.0, dtype="float64",
             log_interval=0.1, current_layout="sectors", norm_times=[10.0, 100.0, 1000.0, 1800.0], checkpoint=False,
             truncate_blocks=0, l_is_one=False, scenario="simulation-a")
    d.update(fields)
    return d


def test_the_run_hash_reads_the_step_settings_flat_as_before():
    const, _ = build_run({"tf": 2.0, "log_interval": 2.0})
    assert json.loads(json.dumps(_hashed_settings(const))) == _old_hashed(tf=2.0, log_interval=2.0)
    pi, _ = build_run({"tf": 2.0, "log_interval": 2.0, "integrator": "tsit5", "stepsize": "pi", "rtol": 1e-4,
                       "atol": 0, "max_steps": 5000, "pi_beta2": 0.0})
    assert json.loads(json.dumps(_hashed_settings(pi))) == _old_hashed(
        tf=2.0, log_interval=2.0, integrator="tsit5", stepsize="pi", rtol=1e-4, atol=0, max_steps=5000, pi_beta2=0.0)
    assert json.dumps(_hashed_settings(pi), sort_keys=True).count('"atol": 0,') == 1  # an int stays an int
    # the flat settings of the value: what the written run_config keeps
    assert step_settings(None) == {"stepsize": "constant", **DEFAULTS}
    assert flat_settings(pi)["stepsize"] == "pi" and "step_control" not in flat_settings(pi)
    assert list(flat_settings(const))[-len(STEP_SETTINGS):] == list(STEP_SETTINGS)  # where the fields were


# The _pset_hash values of these specs before the step settings became one value (the runs of committed
# datasets and resumed sweeps are matched by them).
PINNED = {
    'tf=2.0\nstepsize="pi"\nintegrator="tsit5"\nrtol=1e-4\natol=0\nmax_steps=5000\npi_beta2=0.0':
        ["5292bb0fe70408cf", "e005f4f1b0dbed61"],
    'tf=2.0\nstepsize="pi"\nintegrator="tsit5"': ["78cd898af5f25de9", "7e81db14c139e8a3"],
    'tf=2.0\nstepsize="constant"': ["4308cba16c7b8663", "79a556d8278c9df2"],
}


@pytest.mark.parametrize("base", PINNED)
def test_the_run_hashes_keep_their_values(base):
    spec = parse_spec(f'name="x"\n[base]\n{base}\n[[axis]]\nname="k1"\nvalues=[1.0,2.0]\n')
    assert list(pset_hashes(spec, plan_table(spec))) == PINNED[base]


def test_the_command_line_options_become_the_value(tmp_path):
    import argparse

    from funnel_jax.cli.common import add_run_options, build

    p = argparse.ArgumentParser()
    add_run_options(p)
    args = p.parse_args(["--integrator", "tsit5", "--stepsize", "pi", "--rtol", "1e-4", "--max-steps", "500",
                         "--pi-beta1", "0.6", "--dtmax", "inf"])
    _, cfg = build(args)
    assert cfg.step_control == PIController(rtol=1e-4, max_steps=500, pi_beta1=0.6, dtmax=math.inf)
    _, cfg = build(p.parse_args(["--stepsize", "constant"]))
    assert cfg.step_control is None
    r = subprocess.run([sys.executable, "-m", "funnel_jax.cli.main", "simulate", "--tf", "0.2", "--atol", "1e-9",
                        "--out", str(tmp_path / "r.parquet")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "atol is read only by the error-controlled mode" in r.stderr, r.stderr
