"""The fixed-step schemes, registered with :data:`funnel_jax.registry.integrators`: one increment each.

Each gives the increment Δ of one step, x(t + dt) = x(t) + dt Δ, of a closed-loop field
``f(t, x, trig=None) -> (dx/dt, output)``, together with the output (controller τ, ξ, …) at the
step's start, and is made a :class:`~funnel_jax.sim.solvers.base.Solver` by
:func:`~funnel_jax.sim.solvers.base.fixed_step`. Stages after the first call ``f`` without ``trig``
(the heading's trig is only precomputed for x itself; funnel_jax.sim.rollout.increment computes a
later stage's trig with fastmath.heading_trig). Every stage derivative a later stage reads goes
through ``keep`` (funnel_jax.sim.solvers.base).

  euler     Δ = k1                                  order 1 (the paper's MATLAB setup)
  heun      Δ = (k1 + k2) / 2, k2 = f(t + dt, x + dt k1)            order 2 (explicit trapezoid)
  midpoint  Δ = f(t + dt/2, x + dt/2 k1)                            order 2
  rk4       Δ = (k1 + 2 k2 + 2 k3 + k4) / 6                         order 4

The controller is re-evaluated at every stage and its states are integrated with the plant's.
"""
from __future__ import annotations

import jax

from funnel_jax import registry
from funnel_jax.sim.solvers.base import Solver, axpy, fixed_step


def _same(k):
    return k


def _euler(f, t, x, dt, trig=None, keep=_same):
    return f(t, x, trig)  # one stage, read once: nothing to keep


def _heun(f, t, x, dt, trig=None, keep=_same):
    k1, out = f(t, x, trig)
    k1 = keep(k1)
    k2, _ = f(t + dt, axpy(dt, k1, x))
    return jax.tree_util.tree_map(lambda a, b: (a + b) / 2.0, k1, k2), out


def _midpoint(f, t, x, dt, trig=None, keep=_same):
    k1, out = f(t, x, trig)
    k1 = keep(k1)
    k2, _ = f(t + 0.5 * dt, axpy(0.5 * dt, k1, x))
    return k2, out


def _rk4(f, t, x, dt, trig=None, keep=_same):
    k1, out = f(t, x, trig)
    k1 = keep(k1)
    k2, _ = f(t + 0.5 * dt, axpy(0.5 * dt, k1, x))
    k2 = keep(k2)
    k3, _ = f(t + 0.5 * dt, axpy(0.5 * dt, k2, x))
    k3 = keep(k3)
    k4, _ = f(t + dt, axpy(dt, k3, x))
    return jax.tree_util.tree_map(lambda a, b, c, d: (a + 2.0 * b + 2.0 * c + d) / 6.0, k1, k2, k3, k4), out


def euler() -> Solver:
    """Forward Euler, order 1."""
    return fixed_step(_euler, 1)


def heun() -> Solver:
    """Heun's method (the explicit trapezoid), order 2."""
    return fixed_step(_heun, 2)


def midpoint() -> Solver:
    """The explicit midpoint rule, order 2."""
    return fixed_step(_midpoint, 2)


def rk4() -> Solver:
    """The classical Runge–Kutta method, order 4."""
    return fixed_step(_rk4, 4)


registry.integrators.register("euler", euler)
registry.integrators.register("heun", heun)
registry.integrators.register("midpoint", midpoint)
registry.integrators.register("rk4", rk4)
