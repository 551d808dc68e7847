"""The tuning loss and its gradient through the closed-loop rollout.

The loss (docs/guide/tuning.md) is a weighted sum of time averages over the horizon T:

    L = w_s · safety/T + w_t · (ISE_1 + ISE_2)/T + w_c · band_time/T + w_e · effort/T + w_d · divergence
        + w_sat · saturated/T + w_x · excess/T + w_r · rate/T     (hardware terms, sampled loop only)

- safety = ∫ Σ_i softplus(κ(|ξ_i|/ν − 1 + m))/κ dt: smooth, grows as |ξ_i| approaches the funnel
  within the margin m (``MetricParams.safety_margin``, ``safety_sharpness``);
- ISE: tracking error ∫ξ_i² dt;
- band_time = ∫ Σ_i σ((|ξ_i| − ε)/(s ε)) dt: smooth time spent outside the convergence band ε,
  a surrogate of the finite-time convergence time;
- effort = ∫‖τ‖² dt;
- divergence = (T − t_div)/T for a run that diverged at t_div (0 otherwise): its metrics freeze at
  divergence, so without this term an early blow-up would lower the loss. It is piecewise constant
  (no gradient); it only makes such steps worse, weight w_d = 100 by default.
- hardware terms, from the sampled loop's thrusters (funnel_jax.sim.sampled, metrics
  ``time_saturated_soft``, ``tau_excess``, ``tau_rate_use``), with τ_c the commanded τ:
  saturated = ∫ Σ_i σ((|τ_c,i| − τ_sat,i)/(s τ_sat,i)) dt, a logistic surrogate of the time saturated
  (the hard one has zero slope; s = ``metrics.band_softness``);
  excess = ∫ Σ_i (max(|τ_c,i| − τ_sat,i, 0)/τ_sat,i)² dt, the commanded thrust beyond τ_sat (C¹);
  rate = ∫ Σ_i (τ̇_c,i / r_i)² dt, actuator rate use (r_i = ``rate_max_i``, or τ_sat,i/T_c where unlimited).
  Weights 0 by default, and a zero weight adds nothing (not even 0 · term), so that a loss without
  hardware weights is the same program as one without the terms. A non-zero weight needs thrusters:
  [base] control = "sampled" with an actuator that has limits (a SpecError otherwise; the continuous loop has none).

Over a batch of scenarios (robust axes), the per-run losses are reduced by their mean or a soft
maximum T_s·log mean exp(L/T_s). The gradient is taken by forward or reverse mode (:func:`value_and_grad`).
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from funnel_jax.config import RunConfig, specialise
from funnel_jax.params import Params, batch_size
from funnel_jax.sim.devices import mesh, on_each_device, pad_batch, param_specs
from funnel_jax.sim.rollout import rollout, rollout_batch
from funnel_jax.sweep.plan import batch_params, plan_table
from funnel_jax.sweep.spec import SweepSpec, target
from funnel_jax.tune.spec import GRADIENT_MODES, HARDWARE_TERMS, LossWeights, TuneSpec, apply_values, values

# "auto" takes forward mode up to this many scalar parameters and reverse mode above: forward mode's cost
# grows with the number of parameters and reverse mode's does not; on the bench's problem they cross near
# 10 (the measurement: docs/results/performance.md, "gradient of the tuning loss").
FORWARD_MAX_PARAMS = 8
HARDWARE_METRICS = {"saturation": "time_saturated_soft", "excess": "tau_excess", "rate": "tau_rate_use"}


def loss_terms(metrics: dict, cfg: RunConfig) -> dict[str, jax.Array]:
    """Per-run loss terms (time averages over the horizon); the hardware ones where the loop has them (sampled)."""
    T = cfg.tf
    # A diverged run's metrics freeze, so without this term diverging early would *lower* the loss.
    lost = jnp.where(metrics["diverged"], (T - jnp.nan_to_num(metrics["divergence_time"])) / T, 0.0)
    terms = {"safety": metrics["safety_penalty"] / T, "tracking": (metrics["ise_1"] + metrics["ise_2"]) / T,
             "convergence": metrics["band_time"] / T, "effort": metrics["effort"] / T, "divergence": lost}
    terms.update({k: metrics[m] / T for k, m in HARDWARE_METRICS.items() if m in metrics})
    return terms


def total(terms: dict, w: LossWeights) -> jax.Array:
    """The weighted sum; a hardware term with weight 0 is left out (so 0 · inf cannot make it NaN)."""
    out = (w.safety * terms["safety"] + w.tracking * terms["tracking"] + w.convergence * terms["convergence"]
           + w.effort * terms["effort"] + w.divergence * terms["divergence"])
    for k in HARDWARE_TERMS:
        if getattr(w, k):  # static: parse_tune_spec made sure the loop has the term
            out = out + getattr(w, k) * terms[k]
    return out


def robust_params(spec: TuneSpec) -> Params | None:
    """Base params batched over the robust axes (None when there are none)."""
    if not spec.robust:
        return None
    sw = SweepSpec("robust", "", "", spec.cfg, spec.base, spec.robust, 1)
    return batch_params(sw, plan_table(sw))


def loss_config(spec: TuneSpec) -> RunConfig:
    """The spec's RunConfig, specialised to l = 1 when the base has it and l is not tuned."""
    if any(target(n, spec.base).field == "l" for n in spec.names):
        return spec.cfg
    return specialise(spec.cfg, spec.base)


def make_loss(spec: TuneSpec) -> Callable[[dict], tuple[jax.Array, dict]]:
    """loss(u) → (scalar loss, aux dict of per-term means and the diverged fraction).

    A robust batch runs through the lock-step batch path (:func:`funnel_jax.sim.rollout.rollout_batch`,
    the trailing layout), split over all local devices as :func:`funnel_jax.sim.driver.run` splits a
    sweep (padded by repeating its last member; the padding is left out of the reduction).
    The gradient flows through the same program (results/bench: the gradient section).
    """
    base_b = robust_params(spec)
    cfg, w = loss_config(spec), spec.weights

    def per_run(m):
        terms = loss_terms(m, cfg)
        return total(terms, w), terms, m["diverged"]

    if base_b is None:
        def loss(u):
            L, terms, div = per_run(rollout(apply_values(spec.base, values(spec, u)), cfg).metrics)
            return L, {**terms, "diverged": div.astype(L.dtype)}

        return loss

    n_devices = len(jax.local_devices())
    base_b, n_real = pad_batch(base_b, n_devices) if n_devices > 1 else (base_b, batch_size(base_b))

    def run(p):
        return rollout_batch(p, cfg).metrics

    if n_devices > 1:
        m = mesh()
        run = on_each_device(run, m, (param_specs(base_b),))

    def loss(u):
        p = jax.tree_util.tree_map(jnp.asarray, apply_values(base_b, values(spec, u)))
        L, terms, div = jax.tree_util.tree_map(lambda a: a[:n_real], per_run(run(p)))
        red = jnp.mean(L) if w.reduce == "mean" else \
            w.temperature * (jax.nn.logsumexp(L / w.temperature) - jnp.log(L.shape[0]))
        return red, {**{k: jnp.mean(v) for k, v in terms.items()}, "diverged": jnp.mean(div.astype(L.dtype))}

    return loss


def value_and_grad(loss: Callable[[dict], tuple[jax.Array, dict]], mode: str = "auto"):
    """u ↦ ((loss, aux), gradient) of ``loss`` by reverse- or forward-mode automatic differentiation.

    reverse: one backward pass through the (checkpointed) rollout, whatever the number n of
    parameters. forward: n tangents pushed through one forward pass together (jax.jvp batched
    over the unit vectors), with no backward pass and no checkpoint recomputation; its cost grows
    with n but for a few parameters it is the cheaper one (results/bench: the gradient section).
    auto (the default): forward for n ≤ FORWARD_MAX_PARAMS scalar parameters, reverse above; n is
    read from u's shapes when the function is traced. All give the same gradient up to rounding.
    """
    if mode not in GRADIENT_MODES:
        raise ValueError(f"mode={mode!r} must be one of {GRADIENT_MODES}")
    reverse = jax.value_and_grad(loss, has_aux=True)

    def forward(u):
        flat, unravel = jax.flatten_util.ravel_pytree(u)
        basis = jnp.eye(flat.size, dtype=flat.dtype)

        def push(e):
            return jax.jvp(lambda x: loss(unravel(x)), (flat,), (e,))

        (value, aux), (dvalue, _) = jax.vmap(push, out_axes=((None, None), (0, 0)))(basis)
        return (value, aux), unravel(dvalue)

    if mode == "reverse":
        return reverse
    if mode == "forward":
        return forward
    return lambda u: (forward if auto_mode(u) == "forward" else reverse)(u)


def auto_mode(u) -> str:
    """The mode "auto" takes for parameters ``u`` (a pytree): forward for ≤ FORWARD_MAX_PARAMS scalars."""
    n = sum(int(np.size(a)) for a in jax.tree_util.tree_leaves(u))
    return "forward" if n <= FORWARD_MAX_PARAMS else "reverse"
