"""The one input path (funnel_jax.sim.inputs.build_run): layers, the profiles' rules and the digital profile."""
import numpy as np
import pytest

import funnel_jax as fj
from funnel_jax.sim.inputs import InputError, build_run


def _fragment(tmp_path, text: str) -> str:
    p = tmp_path / "p.toml"
    p.write_text(text)
    return str(p)


def test_layers_profile_under_file_under_the_callers_own(tmp_path):
    path = _fragment(tmp_path, '[run]\ncontroller = "lookahead"\ntf = 0.4\ndt = 0.002\n[controller]\nk1 = [3.0, 4.0]\n'
                               '[sensor]\nsigma_p = 0.5\n')
    notes = []
    cfg, p = build_run({"tf": 0.2}, {"sensor.sigma_p": 0.25}, "asv-small", [path], note=notes.append)
    assert (cfg.controller, cfg.dt, cfg.tf, cfg.control, cfg.sensor) == ("lookahead", 0.002, 0.2, "sampled", "noisy")
    assert list(np.asarray(p.controller.k1)) == [3.0, 4.0]  # the file's
    assert float(p.sensor.sigma_p) == 0.25  # the caller's over the file's 0.5 over the profile's 0.02
    assert float(p.sensor.control_period) == 0.02  # the profile's
    assert notes == [f"tf = 0.2 instead of [run] tf = 0.4 of {path}"]


def test_a_profiles_own_value_may_go_unread_another_value_may_not():
    # the look-ahead law never reads the surge-speed log's noise, which asv-small sets
    cfg, _ = build_run({"controller": "lookahead"}, {"sensor.sigma_u": 0.05}, "asv-small")
    assert cfg.sensor == "noisy"
    with pytest.raises(InputError, match="'sensor.sigma_u' is never read") as e:
        build_run({"controller": "lookahead"}, {"sensor.sigma_u": 0.1}, "asv-small")
    assert e.value.field == "params"


def test_the_digital_profile_samples_any_law_at_one_millisecond_with_exact_sensors():
    cfg, p = build_run({"controller": "paper", "integrator": "rk4"}, {}, "digital")
    assert (cfg.control, cfg.sensor, cfg.actuator, cfg.actuator_output) == ("sampled", "exact", "ideal", "stagewise")
    assert float(p.sensor.control_period) == 0.001
    cfg, p = build_run({"dt": 0.0005}, {"sensor.control_period": 0.01}, "digital")
    assert float(p.sensor.control_period) == 0.01 and cfg.dt == 0.0005


@pytest.mark.parametrize("run, field", [({"control": "continuous"}, "control"), ({"sensor": "noisy"}, "sensor"),
                                        ({"actuator": "lag"}, "actuator"), ({"actuator_output": "held"},
                                                                            "actuator_output")])
def test_the_digital_profile_refuses_a_setting_that_would_make_it_another_loop(run, field):
    with pytest.raises(InputError, match=f"{field} = .* but profile 'digital' runs {field}") as e:
        build_run(run, {}, "digital")
    assert e.value.field == field


def test_a_control_period_that_is_not_a_whole_number_of_plant_steps_is_refused():
    with pytest.raises(InputError,
                       match=r"sensor.control_period = 0.0015 s must be 0 or a whole multiple .* dt = 0.001"):
        build_run({}, {"sensor.control_period": 0.0015}, "digital")
    with pytest.raises(InputError, match="stepsize='pi' needs control='continuous'"):  # a continuous-only option
        build_run({"integrator": "tsit5", "stepsize": "pi"}, {}, "digital")


def test_digital_at_t_c_equal_to_dt_with_euler_is_the_continuous_loop_bit_for_bit():
    """The paper's own setup (Euler, dt = T_c = 1 ms): sampling every step and holding τ over it changes nothing."""
    cont = fj.RunConfig(tf=0.2, log_interval=0.1, norm_times=(0.1, 0.2))
    cfg, p = build_run({"tf": 0.2, "log_interval": 0.1, "norm_times": [0.1, 0.2]}, {}, "digital")
    a, b = fj.simulate(fj.default_params(cont), cont), fj.simulate(p, cfg)
    for name in ("iae_1", "ise_2", "effort", "max_ratio", "max_abs_tau_u", "err_norm_at_0.2"):
        assert np.array_equal(np.asarray(a.metrics[name]), np.asarray(b.metrics[name])), name
    np.testing.assert_array_equal(np.asarray(a.final.plant.x), np.asarray(b.final.plant.x))
