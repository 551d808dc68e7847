"""The step-size rule of the error-controlled rollout (funnel_jax.sim.adaptive): Gustafsson's PI controller.

Its settings are the value ``RunConfig.step_control`` (funnel_jax.config.PIController); :func:`pi_controller`
adds the error order of the pair and gives the rule the loop reads.

With the scaled error of a step (Hairer, Nørsett & Wanner, Solving ODEs I, §II.4, eqs (4.10)-(4.11))

    ε = sqrt( (1/n) Σ_i ( e_i / (atol + rtol max(|x_i|, |x̃_i|)) )² ),

the step is accepted when ε ≤ 1, and the next step is h · fac with Gustafsson's PI rule
(Hairer & Wanner, Solving ODEs II, §IV.2, "PI step size control"; Söderlind 2002, Numer.
Algorithms 31, 281-310)

    fac = safety · ε^(-β1/k) · ε_prev^(β2/k),   clipped to [factor_min, factor_max],

k the error order of the pair (err ~ h^k), ε_prev the scaled error of the last accepted step
(at least 1e-4, as in Hairer's DOPRI5). After a rejection the step only shrinks, by the
I part alone: fac = max(factor_min, min(1, safety ε^(-1/k))); and the first step accepted
after a rejection may not grow (HNW I, §II.4). A non-finite ε is a rejection by factor_min.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


class PIRule(NamedTuple):
    """Gustafsson's PI step-size controller for one pair (the fields are config.PIController's; β: its pi_beta)."""

    rtol: float
    atol: float
    dtmin: float  # s: a step that would have to be shorter stops the run (status 1)
    dtmax: float  # s
    safety: float
    factor_min: float
    factor_max: float
    beta1: float  # the I gain β1 (0.7: HNW II §IV.2)
    beta2: float  # the P gain β2 (0.4)
    error_order: int  # k


def pi_controller(ctl, error_order: int) -> PIRule:
    """The rule that ``ctl`` (a funnel_jax.config.PIController: RunConfig.step_control) sets, for a pair of error
    order k."""
    return PIRule(ctl.rtol, ctl.atol, ctl.dtmin, ctl.dtmax, ctl.safety, ctl.factor_min, ctl.factor_max,
                  ctl.pi_beta1, ctl.pi_beta2, error_order)


def error_norm(err, x0, x1, rtol: float, atol: float, batch_ndim: int = 0) -> Array:
    """The scaled RMS error ε of a step, per run (``batch_ndim`` trailing batch axes).

    Summed component by component in one fixed order (no reduce), so that a run's ε has the
    same bits alone and inside a batch: the step-size decisions then are the same too.
    """
    total, count = 0.0, 0
    for e, a, b in zip(jax.tree_util.tree_leaves(err), jax.tree_util.tree_leaves(x0), jax.tree_util.tree_leaves(x1)):
        for idx in np.ndindex(np.shape(e)[:np.ndim(e) - batch_ndim]):
            scale = atol + rtol * jnp.maximum(jnp.abs(a[idx]), jnp.abs(b[idx]))
            total = total + (e[idx] / scale) ** 2
            count += 1
    return jnp.sqrt(total / count)


def factors(c: PIRule, eps: Array, eps_prev: Array, rejected_last: Array) -> tuple[Array, Array]:
    """(factor if accepted, factor if rejected) for scaled errors ε (ε_prev of the last accepted step)."""
    k = float(c.error_order)
    finite = jnp.isfinite(eps)
    e = jnp.where(finite, jnp.maximum(eps, 1e-300), 1.0)
    acc = c.safety * e ** (-c.beta1 / k) * eps_prev ** (c.beta2 / k)
    acc = jnp.clip(acc, c.factor_min, jnp.where(rejected_last, 1.0, c.factor_max))
    rej = jnp.clip(c.safety * e ** (-1.0 / k), c.factor_min, 1.0)
    return acc, jnp.where(finite, rej, c.factor_min)
