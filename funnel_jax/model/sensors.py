"""Sensors: what the sampled controller measures at each control sample, registered with
:data:`funnel_jax.registry.sensors`.

A :class:`Sensor` is a value like a controller: default parameters (:class:`SensorParams`,
with ``DOMAINS``), ``init(params, dtype) -> state`` and
``measure(j, meas, state, params) -> (Measurement, state)``, which turns the true
:class:`~funnel_jax.model.controllers.base.Measurement` at control sample ``j`` (0, 1, 2, … at
t = j T_c) into what the controller reads. It is used only by the sampled loop
(``RunConfig(control="sampled")``, :mod:`funnel_jax.sim.sampled`).

  exact   the true measurement (bit for bit)
  noisy   additive Gaussian noise and constant biases on GNSS position (σ_p, m) and
          velocity (σ_v, m/s), heading (σ_ψ, rad), yaw rate (σ_r, rad/s) and surge speed
          (σ_u, m/s); GNSS optionally at a lower rate (``gnss_period``), held in between

Noise is drawn from ``jax.random`` with the key ``fold_in(PRNGKey(seed), j)``: it depends on
the run's integer ``seed`` and the sample index only (not on the batch it runs in), so the
same seed gives the same bytes and different seeds give independent streams; ``seed`` is an
ordinary parameter and so a sweep axis.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.domains import ANY, NONNEG
from funnel_jax.model.controllers.base import Measurement
from funnel_jax.model.fastmath import heading_trig

Array = jax.Array

SEED_MAX = 2**31 - 1
N_NOISE = 7  # x, y, ẋ, ẏ (GNSS), ψ (compass), r (gyro), u (speed log)


def _pair(a):
    return np.array([a, a], dtype=np.float64)


class SensorParams(NamedTuple):
    """Sampling and sensor parameters of the sampled controller (docs/guide/real-boat.md).

    Attributes:
      control_period: T_c, the controller's sample period, s; a whole multiple of dt, 0 = every step (T_c = dt).
      gnss_period: the GNSS fix period, s; a whole multiple of T_c, 0 = every control sample.
      sigma_p: GNSS position noise σ_p (per earth axis), m.
      sigma_v: GNSS velocity noise σ_v (per earth axis), m/s.
      sigma_psi: heading noise σ_ψ, rad.
      sigma_yaw_rate: yaw-rate noise σ_r, rad/s.
      sigma_u: surge-speed noise σ_u, m/s.
      bias_p: (2,) constant GNSS position bias (x, y), m.
      bias_v: (2,) constant GNSS velocity bias (ẋ, ẏ), m/s.
      bias_psi: constant heading bias, rad.
      bias_yaw_rate: constant yaw-rate bias, rad/s.
      bias_u: constant surge-speed bias, m/s.
      seed: integer seed of the run's noise, in [0, 2³¹ - 1].
    """

    control_period: Array | float = 0.0
    gnss_period: Array | float = 0.0
    sigma_p: Array | float = 0.0
    sigma_v: Array | float = 0.0
    sigma_psi: Array | float = 0.0
    sigma_yaw_rate: Array | float = 0.0
    sigma_u: Array | float = 0.0
    bias_p: Array = _pair(0.0)
    bias_v: Array = _pair(0.0)
    bias_psi: Array | float = 0.0
    bias_yaw_rate: Array | float = 0.0
    bias_u: Array | float = 0.0
    seed: Array | float = 0.0

    DOMAINS = dict(control_period=NONNEG, gnss_period=NONNEG, sigma_p=NONNEG, sigma_v=NONNEG, sigma_psi=NONNEG,
                   sigma_yaw_rate=NONNEG, sigma_u=NONNEG, bias_p=ANY, bias_v=ANY, bias_psi=ANY, bias_yaw_rate=ANY,
                   bias_u=ANY,
                   seed=(0.0, float(SEED_MAX), True, True))

    @staticmethod
    def check(sp) -> str | None:
        """Cross-field rules: an integer seed; the GNSS period a whole multiple of T_c."""
        seed = np.asarray(sp.seed, np.float64)
        if np.any(seed != np.round(seed)):
            first = seed[seed != np.round(seed)].flat[0] if seed.ndim else float(seed)
            return f"sensor.seed = {first:g} must be a whole number"
        tc, tg = np.broadcast_arrays(np.asarray(sp.control_period, np.float64), np.asarray(sp.gnss_period, np.float64))
        on = (tg > 0) & (tc > 0)
        ratio = np.where(on, tg / np.where(tc > 0, tc, 1.0), 1.0)
        if (np.any(np.abs(ratio - np.round(ratio)) > 1e-9 * np.maximum(ratio, 1.0))
                or np.any(on & (np.round(ratio) < 1))):
            return "sensor.gnss_period must be 0 or a whole multiple (≥ 1) of sensor.control_period"
        return None

    @staticmethod
    def check_run(sp, cfg) -> str | None:
        """Rule with the run settings: T_c a whole multiple of dt."""
        tc = np.asarray(sp.control_period, np.float64)
        ratio = tc / cfg.dt
        bad = (tc > 0) & ((np.abs(ratio - np.round(ratio)) > 1e-9 * np.maximum(ratio, 1.0)) | (np.round(ratio) < 1))
        if np.any(bad):
            first = tc[bad].flat[0] if tc.ndim else float(tc)
            return f"sensor.control_period = {first:g} s must be 0 or a whole multiple (≥ 1) of dt = {cfg.dt:g} s"
        return None


def steps_per_sample(control_period: Array, dt: float) -> Array:
    """N = T_c / dt as int32 (≥ 1; T_c = 0 means every step)."""
    return jnp.maximum(jnp.round(control_period / dt), 1.0).astype(jnp.int32)


def normals(seed: Array, j: Array, n: int, dtype) -> Array:
    """(n, *S) standard normals for sample ``j`` of the runs with ``seed`` (S: their broadcast shape).

    One key per run and sample, fold_in(PRNGKey(seed), j): independent of the batch it runs in.
    """
    seed, j = jnp.asarray(seed), jnp.asarray(j)
    shape = jnp.broadcast_shapes(seed.shape, j.shape)
    sd = jnp.broadcast_to(seed, shape).reshape(-1).astype(jnp.uint32)
    jj = jnp.broadcast_to(j, shape).reshape(-1).astype(jnp.uint32)

    def draw(a, b):
        return jax.random.normal(jax.random.fold_in(jax.random.PRNGKey(a), b), (n,), dtype)

    z = jax.vmap(draw)(sd, jj)  # (prod S, n)
    return jnp.moveaxis(z, 0, -1).reshape((n,) + shape)


class GnssHold(NamedTuple):
    """The last GNSS fix (held between fixes)."""

    x: Array  # m
    y: Array  # m
    x_dot: Array  # m/s
    y_dot: Array  # m/s


class Sensor(NamedTuple):
    """A sensor model as a value.

    Attributes:
      params: default parameters (:class:`SensorParams`).
      init: ``init(params, dtype) -> state`` (a pytree of arrays; () for none).
      measure: ``measure(j, meas, state, params) -> (Measurement, state)`` at control sample j.
    """

    params: Any
    init: Callable[[Any, Any], Any]
    measure: Callable[..., tuple[Measurement, Any]]


def exact() -> Sensor:
    """The true measurement, unchanged."""
    return Sensor(SensorParams(), lambda p, dtype: (), lambda j, meas, state, p: (meas, state))


def _gnss_every(p: SensorParams) -> Array:
    """Control samples per GNSS fix (≥ 1)."""
    tc = jnp.where(p.control_period > 0, p.control_period, 1.0)
    return jnp.where(p.gnss_period > 0, jnp.maximum(jnp.round(p.gnss_period / tc), 1.0), 1.0).astype(jnp.int32)


def _noisy_measure(j, meas: Measurement, state: GnssHold, p: SensorParams):
    dtype = jnp.result_type(meas.x)
    z = normals(p.seed, j, N_NOISE, dtype)
    fix = j % _gnss_every(p) == 0
    new = GnssHold(meas.x + p.bias_p[0] + p.sigma_p * z[0], meas.y + p.bias_p[1] + p.sigma_p * z[1],
                   meas.x_dot + p.bias_v[0] + p.sigma_v * z[2], meas.y_dot + p.bias_v[1] + p.sigma_v * z[3])
    g = GnssHold(*(jnp.where(fix, a, b) for a, b in zip(new, state)))
    psi = meas.psi + p.bias_psi + p.sigma_psi * z[4]
    c, s = heading_trig(psi)
    r = meas.r + p.bias_yaw_rate + p.sigma_yaw_rate * z[5]
    u = meas.u + p.bias_u + p.sigma_u * z[6]
    return Measurement(g.x, g.y, psi, u, r, g.x_dot, g.y_dot, c, s), g


def noisy() -> Sensor:
    """GNSS, compass, gyro and speed log with Gaussian noise and biases; GNSS at its own (lower) rate."""
    def init(p, dtype):
        z = jnp.zeros((), dtype)
        return GnssHold(z, z, z, z)  # replaced at sample 0 (always a fix)

    return Sensor(SensorParams(), init, _noisy_measure)


registry.sensors.register("exact", exact)
registry.sensors.register("noisy", noisy)
