"""What a controller is: a value with default parameters, ``init`` and ``apply``.

A :class:`Controller` is a NamedTuple of pure functions, made by a factory whose keyword
arguments are the static choices (optax's ``GradientTransformation(init, update)`` is the
model). It owns its parameter pytree (a NamedTuple whose class carries ``DOMAINS``) and its
state pytree (any pytree of arrays, integrated with the plant). Register the factory
with :data:`funnel_jax.registry.controllers` and ``RunConfig(controller=name)`` runs it.

The controller sees only :class:`Measurement` (no sway velocity v_r) and the task's
:class:`Reference` (the desired point, its velocity and the funnel width ν the task is
measured against).

Shapes: every function is written for one run and must also accept trailing batch axes
(funnel_jax.model.layout): a per-run scalar may be a (B,) array, a (2,) vector a (2, B) array.
Index and stack leading axes only (``funnel_jax.model.layout.stack``), never reduce over an
axis you did not create.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from funnel_jax.model.fastmath import libm_sincos

Array = jax.Array


class Measurement(NamedTuple):
    """What a controller may measure (one run: scalars). No v_r by design."""

    x: Array  # m
    y: Array  # m
    psi: Array  # rad
    u: Array  # surge velocity u_r, m/s
    r: Array  # yaw rate, rad/s (also the controller's estimate of ψ̇)
    x_dot: Array  # earth-frame velocity ẋ (GNSS), m/s
    y_dot: Array  # earth-frame velocity ẏ (GNSS), m/s
    cos_psi: Array | None = None  # cos ψ, computed once per step for the whole loop (None: compute it)
    sin_psi: Array | None = None  # sin ψ, likewise


class Reference(NamedTuple):
    """The task at one time: desired point and velocity (earth frame) and the funnel width."""

    p: Array  # (2,) p_d = (x_d, y_d), m
    p_dot: Array  # (2,) ṗ_d, m/s
    nu: Array | None = None  # () funnel width ν(t), eq (10), m (the task's; None outside the closed loop)


class ControlOutput(NamedTuple):
    """What one controller evaluation gives the loop, the metrics and the log."""

    tau: Array  # (2,) applied (τ_u N, τ_r N m), after the law's own limits
    xi: Array  # (2,) tracking error ξ = Rᵀ(p_t - p_d) of the tracked point p_t, eq (8), m
    xi_dot: Array  # (2,) ξ̇, m/s
    signals: dict[str, Array] = {}  # law-specific logged signals, name -> (), (2,) or (2, n); io flattens them


class Controller(NamedTuple):
    """A control law as a value.

    Attributes:
      params: default parameters, a NamedTuple whose class has ``DOMAINS`` (field -> domain).
      init: ``init(params, dtype) -> state``, the controller state at t = 0.
      apply: ``apply(t, meas, ref, state, params) -> (ControlOutput, d/dt state)``.
      tracked_point: ``tracked_point(x, y, cos_psi, sin_psi, params) -> (p_x, p_y)``: the
        point whose error is ξ (the vessel's position, or a look-ahead point); written
        with operators only, it is used with NumPy for the pre-run check ξ(0) inside ϱ0.
    """

    params: Any
    init: Callable[[Any, Any], Any]
    apply: Callable[[Array, Measurement, Reference, Any, Any], tuple[ControlOutput, Any]]
    tracked_point: Callable[..., tuple[Array, Array]]


def vessel_position(x, y, c, s, params):
    """Tracked point p itself (the paper's eq 8)."""
    return x, y


def trig_of(meas: Measurement) -> tuple[Array, Array]:
    """(cos ψ, sin ψ) of the measurement: the loop's values, or libm's if it gave none."""
    if meas.cos_psi is None:
        return libm_sincos(meas.psi)
    return meas.cos_psi, meas.sin_psi
