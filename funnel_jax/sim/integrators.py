"""Fixed-step integrators with one signature, registered with :data:`funnel_jax.registry.integrators`.

An :class:`Integrator` gives the increment Δ of one step, x(t + dt) = x(t) + dt Δ, of a
closed-loop field ``f(t, x, trig=None) -> (dx/dt, output)``, together with the output
(controller τ, ξ, …) at the step's start. Stages after the first call ``f`` without
``trig`` (the heading's trig is only precomputed for x itself; funnel_jax.sim.rollout.increment
computes a later stage's trig with fastmath.heading_trig).

``keep(k)`` (optional keyword; the identity when absent) is applied to every stage derivative
that a later stage reads. It returns k unchanged; the rollout passes one that materialises k
once, so that the compiler cannot recompute that stage inside every consumer of the next one
(results/bench/NOTES.md, "RK stages"). A scheme that ignores it is correct, only slower.

  euler     Δ = k1                                  order 1 (the paper's MATLAB setup)
  heun      Δ = (k1 + k2) / 2, k2 = f(t + dt, x + dt k1)            order 2 (explicit trapezoid)
  midpoint  Δ = f(t + dt/2, x + dt/2 k1)                            order 2
  rk4       Δ = (k1 + 2 k2 + 2 k3 + k4) / 6                         order 4

The controller is re-evaluated at every stage and its states are integrated with the plant's.
"""
from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from funnel_jax import registry


class Integrator(NamedTuple):
    """A fixed-step scheme: ``increment(f, t, x, dt, trig[, keep]) -> (Δ, output at (t, x))`` and its order."""

    increment: Callable[..., tuple[Any, Any]]
    order: int


def axpy(a, dx, x):
    """x + a dx, leaf by leaf."""
    return jax.tree_util.tree_map(lambda xi, di: xi + a * di, x, dx)


def materialise(t, tree):
    """``tree`` itself, materialised once: the operand of a branch that XLA:CPU keeps.

    Without it XLA:CPU fuses a stage's derivative k (or its state x + a dt k), and with it the
    whole stage, into every consumer in the next stage and in the step's final sum, so that
    RK4's last fusions recompute stages 2-4 per element, as scalar code (they hold libm calls):
    one RK4 step cost 18-57x an Euler step instead of about 4x (results/bench/NOTES.md, "RK
    stages"). optimization_barrier does not help (XLA:CPU removes it before fusion), nor does a
    cond with two identity branches (simplified away); this one's other branch (NaN, for a
    non-finite time) differs, so it stays. It never runs: t (a time, or each run's) is finite.
    Materialising changes where the compiler contracts multiply-adds, so multi-stage results move
    at rounding level, Euler's not at all (it has nothing to keep).
    """
    nan = lambda a: jax.tree_util.tree_map(lambda v: jnp.full_like(v, jnp.nan), a)  # noqa: E731
    return jax.lax.cond(jnp.all(jnp.isfinite(t)), lambda a: a, nan, tree)


def accepts_keep(fn) -> bool:
    """Whether an integrator's increment takes the ``keep`` keyword (a plug-in's may not)."""
    try:
        return "keep" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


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


def euler() -> Integrator:
    return Integrator(_euler, 1)


def heun() -> Integrator:
    return Integrator(_heun, 2)


def midpoint() -> Integrator:
    return Integrator(_midpoint, 2)


def rk4() -> Integrator:
    return Integrator(_rk4, 4)


registry.integrators.register("euler", euler)
registry.integrators.register("heun", heun)
registry.integrators.register("midpoint", midpoint)
registry.integrators.register("rk4", rk4)
