"""The tuning loss's hardware terms: smooth time saturated, thrust beyond τ_sat,
actuator rate use; their gradient against finite differences with the noise held fixed, their
limits, and the spec errors."""
import jax
import numpy as np
import pytest
from helpers import central_difference

import funnel_jax as fj
from funnel_jax.model.actuators import ActuatorParams
from funnel_jax.model.sensors import SensorParams
from funnel_jax.sweep import SpecError
from funnel_jax.tune import initial_u, loss_terms, make_loss, parse_tune_spec

# Table 2's gains on the vessel, sampled at 100 Hz with noise: the command (|τ_c,u| 700-3000 N,
# |τ_c,r| 30-400 N m over the 0.3 s) crosses these limits, so all three terms have a slope.
SPEC = """
name = "hw"
[base]
plant = "vessel"
controller = "lookahead"
tf = 0.3
control = "sampled"
sensor = "noisy"
actuator = "lag"
[base.params]
control_period = 0.01
sigma_p = 0.05
sigma_psi = 0.02
sigma_v = 0.05
t_a = 0.05
tau_sat = [2000.0, 200.0]
rate_max = [20000.0, inf]
k1 = 1.0
k2 = 4.0
[tune]
params = ["k1", "k2"]
learning_rate = 0.2
steps = 2
block_steps = 50
[loss]
safety = 0.0
tracking = 0.0
convergence = 0.0
effort = 0.0
divergence = 0.0
saturation = 1.0
excess = 1.0
rate = 1.0
[[robust]]
name = "seed"
values = [0, 1]
"""


_fd = central_difference


@pytest.mark.slow
def test_gradient_of_the_hardware_terms_matches_finite_differences_with_the_noise_fixed():
    spec = parse_tune_spec(SPEC)
    loss = make_loss(spec)
    u = initial_u(spec)
    (value, aux), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(u)
    assert float(value) == pytest.approx(float(aux["saturation"] + aux["excess"] + aux["rate"]), rel=1e-12)
    assert all(float(aux[k]) > 0 for k in ("saturation", "excess", "rate"))
    forward = jax.jit(loss)
    for name, idx in (("k1", 0), ("k1", 1), ("k2", 0)):
        got = float(np.asarray(g[name])[idx])
        fd = _fd(forward, u, name, idx)
        assert got != 0.0 and abs(got - fd) <= 1e-4 * abs(fd) + 1e-12, (name, idx, got, fd)


# One sampled run of Table 2's gains (exact sensors, 100 Hz, lagged thrusters), batched over the limits
# and the indicator's softness s: one compile for the two tests below.
CFG = fj.RunConfig(controller="lookahead", control="sampled", actuator="lag", tf=0.3, log_interval=0.1,
                   norm_times=(0.1,))


def _runs(tau_sat, softness):
    n = len(softness)
    p = fj.Params(controller=fj.ControllerParams(k1=np.array([1.0, 1.0]), k2=np.array([4.0, 4.0])),
                  sensor=SensorParams(control_period=0.01),
                  actuator=ActuatorParams(tau_sat=np.broadcast_to(np.asarray(tau_sat, float), (n, 2)).copy(),
                                          t_a=np.array([0.05, 0.05])),
                  metrics=fj.MetricParams(band_softness=np.asarray(softness, float)))
    return {k: np.asarray(v) for k, v in fj.simulate_batch(p, CFG).metrics.items()}


def test_the_smooth_time_saturated_tends_to_the_hard_one_as_the_softness_goes_to_zero():
    s = [1e-1, 1e-2, 1e-3, 1e-5]
    m = _runs([2000.0, 200.0], s)
    hard = m["time_saturated_1"] + m["time_saturated_2"]
    assert np.all(hard == hard[0])  # s is not read by the hard metric
    assert 0.0 < m["time_saturated_1"][0] < CFG.tf and 0.0 < m["time_saturated_2"][0] < CFG.tf  # partly saturated
    err = np.abs(m["time_saturated_soft"] - hard)
    assert np.all(np.diff(err) < 0) and err[0] > 1e-3, err
    assert err[-1] <= 2 * CFG.dt, err  # the last: within the step a crossing falls in


def test_excess_is_zero_when_nothing_saturates():
    m = _runs([1e6, 1e6], [0.1] * 4)  # limits far above the command (≤ 3100 N); 4 runs: the compile above
    assert np.all(m["time_saturated"] == 0.0) and np.all(m["tau_excess"] == 0.0)
    assert np.all(m["time_saturated_soft"] <= 2 * CFG.tf * float(jax.nn.sigmoid(-9.9)))  # σ(-1/s) at |τ_c| ≪ τ_sat
    assert np.all(m["tau_rate_use"] > 0.0)  # the rate is normalised by τ_sat/T_c here, and the command moves


CONTINUOUS = """
[base]
plant = "vessel"
controller = "lookahead"
tf = 0.3
[tune]
params = ["k1"]
block_steps = 50
[loss]
excess = 1.0
"""


def test_hardware_weights_are_checked_and_the_continuous_loop_refuses_them():
    with pytest.raises(SpecError, match=r"loss\.saturation = -1.0: must be ≥ 0"):
        parse_tune_spec(SPEC.replace("saturation = 1.0", "saturation = -1.0"))
    with pytest.raises(SpecError, match=r"did you mean 'excess'"):
        parse_tune_spec(SPEC.replace("excess = 1.0", "exess = 1.0"))
    with pytest.raises(SpecError, match=r"loss\.excess = 1.0: .*need thrusters, i\.e\. the sampled loop"):
        parse_tune_spec(CONTINUOUS)  # the continuous loop has no actuator: an error, not a silent 0
    parse_tune_spec(CONTINUOUS.replace("excess = 1.0", "excess = 0.0"))  # weight 0 is fine anywhere
    with pytest.raises(SpecError, match="ideal actuator has no limits"):
        parse_tune_spec(SPEC.replace('actuator = "lag"', 'actuator = "ideal"').replace("t_a = 0.05\n", "")
                        .replace("tau_sat = [2000.0, 200.0]\n", "").replace("rate_max = [20000.0, inf]\n", ""))
    unlimited = SPEC.replace("tau_sat = [2000.0, 200.0]", "tau_sat = [inf, inf]")
    with pytest.raises(SpecError, match=r"loss\.saturation = 1.0: actuator\.tau_sat is inf on both axes"):
        parse_tune_spec(unlimited)
    only_rate = unlimited.replace("saturation = 1.0", "saturation = 0.0").replace("excess = 1.0", "excess = 0.0")
    parse_tune_spec(only_rate)  # the rate takes its scale from rate_max
    with pytest.raises(SpecError, match=r"loss\.rate = 1.0: actuator\.tau_sat or rate_max is inf on both axes"):
        parse_tune_spec(only_rate.replace("rate_max = [20000.0, inf]", "rate_max = [inf, inf]"))
    # The continuous loop's metrics have no hardware terms.
    cont = {"safety_penalty": 0.0, "ise_1": 0.0, "ise_2": 0.0, "band_time": 0.0, "effort": 0.0, "diverged": False,
            "divergence_time": 0.0}
    assert set(loss_terms(cont, parse_tune_spec(SPEC).cfg)) == {"safety", "tracking", "convergence", "effort",
                                                                 "divergence"}


@pytest.mark.slow
def test_a_zero_hardware_weight_adds_nothing_to_the_loss():
    """The terms are reported but not added: the loss is the five-term one (here the tracking term alone)."""
    zero = SPEC.replace("saturation = 1.0", "saturation = 0.0").replace("excess = 1.0", "excess = 0.0")
    spec = parse_tune_spec(zero.replace("rate = 1.0", "rate = 0.0").replace("tracking = 0.0", "tracking = 1.0"))
    value, aux = jax.jit(make_loss(spec))(initial_u(spec))
    assert float(aux["saturation"]) > 0.0 and float(value) == float(aux["tracking"])
