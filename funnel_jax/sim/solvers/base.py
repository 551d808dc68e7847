"""The solver contract: one value per scheme, resolved once from its registered name, that every caller reads.

A :class:`Solver` gives one step of a scheme on a closed-loop field ``f(t, x, trig=None) -> (dx/dt, output)``
(funnel_jax.sim.rollout.closed_loop) in two forms, and says what its callers need to know of it::

    incr, out = solver.increment(f, t, x, dt, trig[, keep=...])   # x(t + dt) = x + dt incr (the fixed-step loop)
    state = solver.init(f, t, x, trig)                          # the solver's memory at (t, x)
    st = solver.step(f, t, x, dt, trig, state, t_end=None)      # the error-controlled loop
    st.x       # state at t + dt
    st.error   # local error estimate (a state-shaped pytree), None for a scheme without one
    st.out     # the output of f at (t, x): controller τ, ξ, ξ̇, …
    st.dense   # Dense(f0, f1, out1) for cubic Hermite interpolation in the step, or None
    st.state   # the memory for the next step, valid if this step is accepted

    solver.order, solver.error_order, solver.stages   # orders and f evaluations of one step
    solver.splittable                                 # a batch may be split over the local devices
    solver.takes_keep                                 # increment accepts the ``keep`` keyword

``t_end`` (default t + dt) is the time the stages with c = 1 are evaluated at: a step that ends on a
discontinuity of f in t (a switch of the reference) passes the time just before it, so its stages see the
left-hand piece; the caller then calls ``init`` again at the switch.

``keep(k)`` (an optional keyword of ``increment``) is applied to every stage derivative that a later stage
reads. It returns k unchanged; the rollout passes one that materialises k once (:func:`materialise`), so
that the compiler cannot recompute that stage inside every consumer of the next one (results/bench/NOTES.md,
"RK stages"). A scheme that ignores it is correct, only slower.

A plug-in integrator keeps its one-function form: :func:`fixed_step` turns ``increment(f, t, x, dt,
trig=None[, keep])`` and its order into the full value, and a registered factory may return the plain
:class:`Integrator` ``(increment, order)``, which :func:`as_solver` wraps once, when the name is resolved
(funnel_jax.registry.integrators).
"""
from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

tree_map = jax.tree_util.tree_map


class Integrator(NamedTuple):
    """The one-function form of a fixed-step scheme: ``increment(f, t, x, dt, trig[, keep]) -> (Δ, output)``, order."""

    increment: Callable[..., tuple[Any, Any]]
    order: int


class Dense(NamedTuple):
    """What a step knows at both ends: enough for a cubic Hermite interpolant (HNW I, §II.6, eq 6.7)."""

    f0: Any  # dx/dt at (t, x)
    f1: Any  # dx/dt at (t + dt, x_new) (the FSAL stage)
    out1: Any  # output of f at (t + dt, x_new): ξ, ξ̇ at the step's end


class Step(NamedTuple):
    """What one step returns."""

    x: Any  # state at t + dt
    error: Any  # local error estimate, state-shaped (None: the scheme has none)
    out: Any  # output of f at (t, x)
    dense: Dense | None
    state: Any  # solver memory at (t + dt, x_new), for the next step if this one is accepted


class FsalState(NamedTuple):
    """An FSAL pair's memory: f and its output at the current point."""

    k: Any  # dx/dt
    out: Any  # output of f


class Solver(NamedTuple):
    """A scheme as a value: its two step forms and what its callers ask of it (module docstring).

    Attributes:
      increment: ``increment(f, t, x, dt, trig[, keep]) -> (Δ, output)``, the fixed-step form.
      order: order of the propagated solution.
      init: ``init(f, t, x, trig=None) -> state`` (None for a scheme without memory).
      step: ``step(f, t, x, dt, trig=None, state=None, t_end=None) -> Step``.
      error_order: k of err ~ dt^k (lower order + 1), the step-size controller's exponent; None without an estimate.
      stages: f evaluations of one step (an FSAL pair reuses the last of an accepted step).
      splittable: whether a batch may be split over the local devices (funnel_jax.sim.devices.split_batch).
      takes_keep: whether ``increment`` takes the ``keep`` keyword.
    """

    increment: Callable[..., tuple[Any, Any]]
    order: int
    init: Callable[..., Any]
    step: Callable[..., Step]
    error_order: int | None
    stages: int
    splittable: bool = True
    takes_keep: bool = False


def axpy(a, dx, x):
    """x + a dx, leaf by leaf."""
    return tree_map(lambda xi, di: xi + a * di, x, dx)


def materialise(t, tree):
    """``tree`` itself, materialised once: the operand of a branch that XLA:CPU keeps.

    Without it XLA:CPU fuses a stage's derivative k (or its state x + a dt k), and with it the
    whole stage, into every consumer in the next stage and in the step's final sum, so that
    RK4's last fusions recompute stages 2-4 per element, as scalar code (they hold libm calls;
    results/bench/NOTES.md, "RK stages"). optimization_barrier does not help (XLA:CPU removes it
    before fusion), nor does a cond with two identity branches (simplified away); this one's other
    branch (NaN, for a non-finite time) differs, so it stays. It never runs: t (a time, or each
    run's) is finite. Materialising changes where the compiler contracts multiply-adds, so
    multi-stage results move at rounding level, Euler's not at all (it has nothing to keep).
    """
    nan = lambda a: tree_map(lambda v: jnp.full_like(v, jnp.nan), a)  # noqa: E731
    return jax.lax.cond(jnp.all(jnp.isfinite(t)), lambda a: a, nan, tree)


def _takes_keep(fn) -> bool:
    """Whether an increment takes the ``keep`` keyword (a plug-in's may not)."""
    try:
        return "keep" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


def _no_memory(f, t, x, trig=None):
    return None


def fixed_step(increment: Callable[..., tuple[Any, Any]], order: int, *, stages: int | None = None,
               splittable: bool = True) -> Solver:
    """The solver of a fixed-step scheme given by its increment alone: no error estimate, no dense output, no memory.

    Args:
      increment: ``increment(f, t, x, dt, trig=None[, keep]) -> (Δ, output at (t, x))``, x(t + dt) = x + dt Δ.
      order: the scheme's order.
      stages: f evaluations of one step (default: ``order``, as for euler … rk4).
      splittable: whether a batch may be split over the local devices.
    """
    if isinstance(order, bool) or not isinstance(order, int) or order < 1:
        raise ValueError(f"order={order!r} must be an integer ≥ 1")

    def step(f, t, x, dt, trig=None, state=None, t_end=None):
        incr, out = increment(f, t, x, dt, trig)
        return Step(axpy(dt, incr, x), None, out, None, None)

    return Solver(increment, order, _no_memory, step, None, order if stages is None else stages, splittable,
                  _takes_keep(increment))


def as_solver(value) -> Solver:
    """``value`` as a :class:`Solver`: a Solver as it is; an :class:`Integrator` ``(increment, order)`` through
    :func:`fixed_step`. The registry applies it once, when an integrator's name is resolved.

    Raises:
      ValueError: ``value`` is neither (what the factory of a registered integrator must return).
    """
    if isinstance(value, Solver):
        return value
    if isinstance(value, Integrator) or (callable(getattr(value, "increment", None)) and hasattr(value, "order")):
        return fixed_step(value.increment, value.order)
    raise ValueError(f"an integrator factory must return a Solver (funnel_jax.sim.solvers.fixed_step) or an "
                     f"Integrator(increment, order), not {type(value).__name__}")


def hermite(theta, h, y0, y1, d0, d1):
    """Cubic Hermite interpolant at θ ∈ [0, 1] of a step of length h from values y0, y1 and slopes d0, d1.

    y(t0 + θ h) ≈ (1-θ) y0 + θ y1 + θ(θ-1)((1-2θ)(y1-y0) + (θ-1) h d0 + θ h d1)
    (Hairer, Nørsett & Wanner, Solving ODEs I, §II.6, eq (6.7)); error O(h⁴).
    """
    return (1.0 - theta) * y0 + theta * y1 + theta * (theta - 1.0) * (
        (1.0 - 2.0 * theta) * (y1 - y0) + (theta - 1.0) * h * d0 + theta * h * d1)
