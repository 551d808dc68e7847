# myint.py: Kutta's third-order method.
import jax

from funnel_jax import registry
from funnel_jax.sim.solvers import axpy, fixed_step


def _kutta3(f, t, x, dt, trig=None):
    k1, out = f(t, x, trig)                      # only the first stage gets the precomputed trig
    k2, _ = f(t + 0.5 * dt, axpy(0.5 * dt, k1, x))
    k3, _ = f(t + dt, axpy(2.0 * dt, k2, axpy(-dt, k1, x)))
    return jax.tree_util.tree_map(lambda a, b, c: (a + 4.0 * b + c) / 6.0, k1, k2, k3), out


def kutta3():
    return fixed_step(_kutta3, 3)                # the full solver value: order 3, 3 stages, no error estimate


registry.integrators.register("kutta3", kutta3)  # optional: `myint:kutta3` works without it
