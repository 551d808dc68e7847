"""Tuning under sensor noise: the seed as a robust axis, the gradient against finite differences
with the noise realisations held fixed (the same seeds)."""
import jax
import numpy as np
import pytest
from helpers import central_difference

from funnel_jax.tune import initial_u, make_loss, parse_tune_spec

SPEC = """
name = "t"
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
k1 = 1.0
k2 = 4.0
[tune]
params = ["k1", "k2"]
learning_rate = 0.2
steps = 2
block_steps = 50
[[robust]]
name = "seed"
values = [0, 1, 2]
"""


_fd = central_difference


@pytest.mark.slow
def test_seed_is_a_robust_axis_and_the_gradient_matches_finite_differences():
    spec = parse_tune_spec(SPEC)
    assert [a.names for a in spec.robust] == [("seed",)]
    loss = make_loss(spec)
    u = initial_u(spec)
    (value, _), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(u)
    forward = jax.jit(loss)
    assert np.isfinite(float(value))
    for name, idx in (("k1", 0), ("k1", 1), ("k2", 0), ("k2", 1)):
        got = float(np.asarray(g[name])[idx])
        fd = _fd(forward, u, name, idx)
        assert abs(got - fd) <= 1e-4 * abs(fd) + 1e-12, (name, idx, got, fd)
    # the noise matters: other seeds, another loss
    other = make_loss(parse_tune_spec(SPEC.replace("values = [0, 1, 2]", "values = [3, 4, 5]")))
    assert float(jax.jit(other)(u)[0]) != float(value)
