# myboat.py: the vessel of eqs (1)-(2) with an extra quadratic surge drag c_u u|u|, as a plug-in plant.
from typing import NamedTuple

import jax.numpy as jnp

from funnel_jax import registry
from funnel_jax.domains import NONNEG, POS
from funnel_jax.model.plants.base import Plant, initial_plant_state
from funnel_jax.model.plants.vessel import VesselParams, vessel_derivative


class DragParams(NamedTuple):                    # Params.vessel when plant = "myboat:factory"
    m_u: float = 47.52                           # kg (Table 1)
    m_v: float = 104.05                          # kg
    m_r: float = 13.38                           # kg m²
    d_u: float = 13.5                            # kg/s
    d_v: float = 44.96                           # kg/s
    d_r: float = 27.2                            # kg m²/s
    c_u: float = 5.0                             # quadratic surge drag, kg/m

    DOMAINS = dict(m_u=POS, m_v=POS, m_r=POS, d_u=POS, d_v=POS, d_r=POS, c_u=NONNEG)


def derivative(t, s, tau, p, env, p_dot=None):   # env: the scenario's Environment(current, dist) at (t, x, y)
    ds = vessel_derivative(t, s, tau, VesselParams(*p[:6]), env, p_dot)
    return ds._replace(u=ds.u - p.c_u * s.u * jnp.abs(s.u) / p.m_u)


def factory():
    return Plant(DragParams(), initial_plant_state, derivative)   # earth_velocity: eq (1), the default


registry.plants.register("myboat", factory)      # optional: `myboat:factory` works without it
