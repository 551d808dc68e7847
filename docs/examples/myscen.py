# myscen.py: a circle of radius R about the origin at angular rate w, with an optional uniform surge current.
import math
from typing import NamedTuple

import jax.numpy as jnp

from funnel_jax import registry
from funnel_jax.domains import ANY, POS
from funnel_jax.model.layout import stack
from funnel_jax.model.scenarios.base import Disturbances, Scenario, Target


class CircleParams(NamedTuple):
    radius: float = 10.0  # m
    omega: float = 0.05  # angular rate of the reference, rad/s
    drift: float = 0.0  # body-frame surge current u_c (none with current_layout = "none"), m/s
    x0: float = 9.0  # initial condition: m, m, rad, m/s, m/s, rad/s
    y0: float = -1.0
    psi0: float = math.pi / 2
    u0: float = 0.0
    v0: float = 0.0
    r0: float = 0.0

    DOMAINS = dict(radius=POS, omega=ANY, drift=ANY, x0=ANY, y0=ANY, psi0=ANY, u0=ANY, v0=ANY, r0=ANY)


def reference(t, p):                             # -> Target(p_d, ṗ_d); the loop adds the task's ν
    c, s = jnp.cos(p.omega * t), jnp.sin(p.omega * t)
    return Target(stack([p.radius * c, p.radius * s]), stack([-p.radius * p.omega * s, p.radius * p.omega * c]))


def current(t, x, y, p, layout):                 # (u_c, v_c) in body axes, m/s
    zero = jnp.zeros_like(t)
    return stack([zero, zero]) if layout == "none" else stack([p.drift + zero, zero])


def disturbances(t, p):                          # eq (1)'s τ_dk and eq (2)'s τ_d: none here
    zero = jnp.zeros(3, jnp.result_type(t))
    return Disturbances(zero, zero)


def circle():
    return Scenario(CircleParams(), reference, current, disturbances, lambda x, y, layout: 0)


registry.scenarios.register("circle", circle)  # optional: `myscen:circle` works without it
