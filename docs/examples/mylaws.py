# mylaws.py  (anywhere on PYTHONPATH)
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.domains import POS
from funnel_jax.model.controllers.base import Controller, ControlOutput, trig_of
from funnel_jax.model.layout import stack


class PDParams(NamedTuple):
    kp: np.ndarray = np.array([1.0, 1.0])        # (2,) 1/s²
    kd: np.ndarray = np.array([2.0, 2.0])        # (2,) 1/s
    L: float = 1.0                               # look-ahead distance, m
    m_hat: np.ndarray = np.array([47.5, 13.4])   # (2,) nominal kg, kg m²
    DOMAINS = dict(kp=POS, kd=POS, L=POS, m_hat=POS)

def point(x, y, c, s, p):                        # operators only: also used with NumPy
    return x + p.L * c, y + p.L * s

def pd(gain_scale: float = 1.0):                 # keyword arguments = static options
    def apply(t, meas, ref, state, p):
        c, s = trig_of(meas)                     # (cos ψ, sin ψ), computed once per step by the loop
        px, py = point(meas.x, meas.y, c, s, p)
        ex, ey = px - ref.p[0], py - ref.p[1]
        vx, vy = meas.x_dot - p.L * meas.r * s - ref.p_dot[0], meas.y_dot + p.L * meas.r * c - ref.p_dot[1]
        xi = stack([c * ex + s * ey, -s * ex + c * ey])            # ξ = Rᵀ(p_h - p_d), eq (8)
        rde = stack([c * vx + s * vy, -s * vx + c * vy])           # Rᵀ ė
        xi_dot = stack([meas.r * xi[1] + rde[0], -meas.r * xi[0] + rde[1]])
        tau = gain_scale * stack([p.m_hat[0], p.m_hat[1] / p.L]) * (-p.kp * xi - p.kd * rde)
        return ControlOutput(tau, xi, xi_dot, {"ratio": jnp.abs(xi) / ref.nu}), state
    return Controller(PDParams(), lambda p, dtype: jnp.zeros((), dtype), apply, point)

registry.controllers.register("my-pd", pd)       # optional: `mylaws:pd` works without it
