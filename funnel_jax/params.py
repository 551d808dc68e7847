"""Parameter pytrees of one closed-loop run: plant, controller, scenario and the task's metrics.

:class:`Params` has six groups (the last two, sensor and actuator, for the sampled loop only).
Three belong to the selected components and take their parameter class (the defaults here are
the paper's: the vessel of Table 1, the funnel law of Table 2, Simulation A of Section 5.1;
another plant or controller brings its own class, see
:func:`funnel_jax.sim.components.default_params`). :class:`MetricParams` is the task's: the funnel
ν(t) of eq (10) that every law is measured against, and the metric thresholds.

Every numeric field is a leaf that may carry a leading batch axis, so ``jax.vmap``
sweeps any of them. Per-axis controller gains have canonical shape ``(2,)``
(axis 1 = surge / x-error, axis 2 = heading / y-error); all other leaves are
scalars. :func:`batch_axes` finds which leaves are batched by comparing each
leaf's rank with its canonical rank.

Choices that select code paths (plant, controller variant, integrator, dtype,
step size, log interval, current layout) are *static* and live in
:class:`funnel_jax.config.RunConfig`, not here.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax.domains import NONNEG, POS
from funnel_jax.model.actuators import ActuatorParams
from funnel_jax.model.controllers.funnel import ControllerParams
from funnel_jax.model.plants.vessel import VesselParams
from funnel_jax.model.pytrees import defaults_like, leaf_axes
from funnel_jax.model.scenarios.simulation_a import ScenarioParams
from funnel_jax.model.sensors import SensorParams

Array = jax.Array


class MetricParams(NamedTuple):
    """The task: the performance funnel of eq (10) and the per-run metrics' thresholds (docs/reference/metrics.md).

    Attributes:
      rho_0: funnel initial width ϱ0, eq (10), m.
      rho_inf: funnel final width ϱ∞, eq (10), m.
      beta: funnel decay rate β, eq (10), 1/s.
      conv_eps: convergence band ε, m; a value ≤ 0 means ε = 2 ϱ∞ (the default).
      blowup: a state component beyond this magnitude counts as diverged.
      safety_margin: m of the smooth funnel penalty softplus(κ(|ξ_i|/ν - (1 - m)))/κ.
      safety_sharpness: κ of that penalty.
      band_softness: width of the smooth convergence-band indicator σ((|ξ_i| - ε)/(s ε)), as s.
      near_margin: δ of the near-event times: the first t with |ξ_i| ≥ (1 - δ) ν and the last with
        |ξ_i| ≥ (1 - δ) ε. How far these lie from the first violation and the convergence time says how
        well those times are conditioned (funnel_jax.sim.verify); 0 < δ < 1.
    """

    rho_0: Array | float = 25.0
    rho_inf: Array | float = 0.25
    beta: Array | float = 0.06
    conv_eps: Array | float = 0.0
    blowup: Array | float = 1e6
    safety_margin: Array | float = 0.1
    safety_sharpness: Array | float = 20.0
    band_softness: Array | float = 0.1
    near_margin: Array | float = 0.01

    DOMAINS = dict(rho_0=POS, rho_inf=POS, beta=NONNEG, conv_eps=NONNEG, blowup=POS,
                   safety_margin=(0.0, 1.0, True, False), safety_sharpness=POS, band_softness=POS,
                   near_margin=(0.0, 1.0, True, True))

    @staticmethod
    def check(mp) -> str | None:
        """Cross-field rule: the funnel shrinks (a message, or None)."""
        if np.any(np.asarray(mp.rho_inf) >= np.asarray(mp.rho_0)):
            return "metrics.rho_inf must be < metrics.rho_0 (the funnel shrinks: ϱ∞ < ϱ0)"
        return None


def funnel_width(t: Array, mp: MetricParams) -> Array:
    """ν(t) = (ϱ0 - ϱ∞)(1 + βt)⁻¹ + ϱ∞, eq (10), m: the task's funnel."""
    return (mp.rho_0 - mp.rho_inf) / (1.0 + mp.beta * t) + mp.rho_inf


class Params(NamedTuple):
    """All numeric parameters of one closed-loop run (or a batch of them).

    ``sensor`` and ``actuator`` (the sampling period, sensor noise and seed, thruster limits and
    lag) are read only by the sampled loop (``RunConfig(control="sampled")``); they are the last
    groups, with defaults, so ``Params(vessel, controller, scenario, metrics)`` and every name
    of the other groups are unchanged.
    """

    vessel: VesselParams = VesselParams()
    controller: ControllerParams = ControllerParams()
    scenario: ScenarioParams = ScenarioParams()
    metrics: MetricParams = MetricParams()
    sensor: SensorParams = SensorParams()
    actuator: ActuatorParams = ActuatorParams()


def canonical_ndim(params: Params | None = None) -> Params:
    """Rank of every leaf of an unbatched :class:`Params` of the classes of ``params`` (default: the paper's)."""
    return jax.tree_util.tree_map(np.ndim, Params() if params is None else defaults_like(params))


def as_dtype(params: Params, dtype) -> Params:
    """Cast every leaf to ``dtype`` as a JAX array (after checking the tree and ranks)."""
    leaf_axes(params)
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype), params)


def batch_axes(params: Params) -> Params:
    """``vmap`` in_axes for ``params``: 0 where a leaf has one more rank than canonical.

    Raises:
      ValueError: a leaf whose rank is neither canonical nor canonical + 1.
    """
    treedef = jax.tree_util.tree_structure(params)
    return jax.tree_util.tree_unflatten(treedef, leaf_axes(params))


def batch_size(params: Params) -> int | None:
    """The common leading batch size of the batched leaves, or None if unbatched.

    Raises:
      ValueError: batched leaves disagree on the batch size.
    """
    paths_leaves, _ = jax.tree_util.tree_flatten_with_path(params)
    sizes = {
        jax.tree_util.keystr(path): np.shape(leaf)[0]
        for (path, leaf), ax in zip(paths_leaves, leaf_axes(params))
        if ax == 0
    }
    if not sizes:
        return None
    if len(set(sizes.values())) > 1:
        raise ValueError(f"batched parameters disagree on the batch size: {sizes}")
    return next(iter(sizes.values()))


def broadcast_batch(params: Params, n: int) -> Params:
    """Give every leaf a leading batch axis of size ``n``."""
    b = batch_size(params)
    if b is not None and b != n:
        raise ValueError(f"params are batched with size {b}, not {n}")
    leaves, treedef = jax.tree_util.tree_flatten(params)
    out = [
        leaf if ax == 0 else jnp.broadcast_to(jnp.asarray(leaf), (n,) + np.shape(leaf))
        for leaf, ax in zip(leaves, leaf_axes(params))
    ]
    return jax.tree_util.tree_unflatten(treedef, out)
