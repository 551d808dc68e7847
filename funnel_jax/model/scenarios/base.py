"""What a scenario is: the task's reference path and the environment (current, disturbances).

A :class:`Scenario` is a NamedTuple of pure functions registered with
:data:`funnel_jax.registry.scenarios`; it owns its parameter class (``Params.scenario``, a
NamedTuple with ``DOMAINS`` and the initial condition fields x0, y0, psi0, u0, v0, r0).

The closed loop asks the scenario for the :class:`~funnel_jax.model.environment.Environment`
at (t, x, y) (:meth:`Scenario.environment`) and hands it to the plant, so a plant never
reads a scenario and works unchanged in every one.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from funnel_jax.model.environment import Disturbances, Environment

Array = jax.Array


class Target(NamedTuple):
    """Where the scenario wants the tracked point at one time (earth frame); the loop adds the task's ν."""

    p: Array  # (2,) p_d = (x_d, y_d), m
    p_dot: Array  # (2,) ṗ_d, m/s


class Scenario(NamedTuple):
    """A scenario as a value.

    Attributes:
      params: default parameters (a NamedTuple whose class has ``DOMAINS``; fields x0, y0,
        psi0, u0, v0, r0 give the initial condition).
      reference: ``reference(t, sc) -> Target`` (p_d, ṗ_d; the loop adds the task's ν to make the law's Reference).
      current: ``current(t, x, y, sc, layout) -> (2,)`` water current in body axes (u_c, v_c), m/s.
      disturbances: ``disturbances(t, sc) -> Disturbances``.
      zone: ``zone(x, y, layout) -> int`` logged zone label (0 = none).
      switch_times: ``switch_times(sc) -> (m,)`` the times at which the scenario's functions of t
        jump (a switch of the reference's pieces), s, or None (the default: none known). The
        error-controlled rollout (funnel_jax.sim.adaptive) ends a step exactly on each.
      current_by_zone: True if ``current`` depends on the position only through ``zone`` (a current
        constant in space within each zone): then the current at any point of a zone is that zone's,
        which lets the sampled loop locate a zone crossing inside a step (RunConfig.current_switch).
    """

    params: Any
    reference: Callable[..., Any]
    current: Callable[..., Array]
    disturbances: Callable[..., Disturbances]
    zone: Callable[..., Array]
    switch_times: Callable[..., Array] | None = None
    current_by_zone: bool = False

    def environment(self, t: Array, x: Array, y: Array, sc, layout: str) -> Environment:
        """Current (body axes) and disturbances at time t and earth position (x, y), for the plant."""
        return Environment(self.current(t, x, y, sc, layout), self.disturbances(t, sc))
