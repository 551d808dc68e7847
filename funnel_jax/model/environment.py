"""What the water and the weather do to a hull at one time and place: the scenario's hand to the plant.

A scenario computes an :class:`Environment` (:meth:`funnel_jax.model.scenarios.base.Scenario.environment`)
and the closed loop passes it to the plant, so a plant never imports a scenario and works
unchanged in every one.
"""
from __future__ import annotations

from typing import NamedTuple

import jax

Array = jax.Array


class Disturbances(NamedTuple):
    """External disturbances at one time."""

    kin: Array  # (3,) τ_dkx, τ_dky (m/s), τ_dkψ (rad/s), eq (1)
    dyn: Array  # (3,) τ_dur (N), τ_dvr (N), τ_dr (N m), eq (2)


class Environment(NamedTuple):
    """The environment a plant sees at (t, x, y)."""

    current: Array  # (2,) water current (u_c, v_c) in body axes, m/s, eq (1)
    dist: Disturbances
