"""What a scenario is: the task's reference path and the environment (current, disturbances).

A :class:`Scenario` is a NamedTuple of pure functions registered with
:data:`funnel_jax.registry.scenarios`; it owns its parameter class (``Params.scenario``, a
NamedTuple with ``DOMAINS`` and the initial condition fields x0, y0, psi0, u0, v0, r0).

Plants read the environment through :func:`current_body` and :func:`disturbances` below,
which dispatch on the class of the scenario parameters they are given (a static choice:
the class is known at trace time), so a plant works unchanged in every scenario.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

Array = jax.Array


class Target(NamedTuple):
    """Where the scenario wants the tracked point at one time (earth frame); the loop adds the task's ν."""

    p: Array  # (2,) p_d = (x_d, y_d), m
    p_dot: Array  # (2,) ṗ_d, m/s


class Disturbances(NamedTuple):
    """External disturbances at one time."""

    kin: Array  # (3,) τ_dkx, τ_dky (m/s), τ_dkψ (rad/s), eq (1)
    dyn: Array  # (3,) τ_dur (N), τ_dvr (N), τ_dr (N m), eq (2)


class Scenario(NamedTuple):
    """A scenario as a value.

    Attributes:
      params: default parameters (a NamedTuple whose class has ``DOMAINS``; fields x0, y0,
        psi0, u0, v0, r0 give the initial condition).
      reference: ``reference(t, sc) -> Target`` (p_d, ṗ_d; the loop adds the task's ν to make the law's Reference).
      current: ``current(t, x, y, sc, layout) -> (2,)`` water current in body axes (u_c, v_c), m/s.
      disturbances: ``disturbances(t, sc) -> Disturbances``.
      zone: ``zone(x, y, layout) -> int`` logged zone label (0 = none).
    """

    params: Any
    reference: Callable[..., Any]
    current: Callable[..., Array]
    disturbances: Callable[..., Disturbances]
    zone: Callable[..., Array]


_BY_PARAMS: dict[type, Scenario] = {}


def bind(scenario: Scenario) -> Scenario:
    """Make the plants' :func:`current_body` / :func:`disturbances` dispatch to ``scenario`` for its params class.

    A scenario module need not call it: ``registry.scenarios.get`` binds every scenario it makes,
    and :func:`funnel_jax.components.components` binds the scenario a ``RunConfig`` names each time
    it is asked (so before every trace of a rollout), so that two scenarios sharing one params
    class (a factory called with other options) each trace with their own functions.
    """
    _BY_PARAMS[type(scenario.params)] = scenario
    return scenario


def of(sc) -> Scenario:
    """The scenario whose parameter class ``sc`` has."""
    try:
        return _BY_PARAMS[type(sc)]
    except KeyError:
        raise TypeError(f"{type(sc).__name__} is not the parameter class of a bound scenario "
                        "(funnel_jax.scenarios.base.bind)") from None


def current_body(t: Array, x: Array, y: Array, sc, layout: str) -> Array:
    """Water current (u_c, v_c) in body axes of the scenario of ``sc``, m/s."""
    return of(sc).current(t, x, y, sc, layout)


def disturbances(t: Array, sc) -> Disturbances:
    """Disturbances of the scenario of ``sc`` at t."""
    return of(sc).disturbances(t, sc)
