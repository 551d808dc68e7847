"""Per-run metrics, accumulated in the scan carry at every integration step.

Memory is O(1) per run whatever the horizon. Definitions (README, "Metrics"):
integrals use the rectangle rule at the step times t_k = k dt, k = 0 … N-1; maxima,
first/last crossing times and the convergence test also include the final state
at t_N = tf. "Never happened" times are NaN.

Chattering (``tau_u_tv_rate`` N/s, ``tau_r_tv_rate`` N m/s): the total variation of τ per second,
Σ_k |τ_k - τ_{k-1}| over the run's samples divided by its duration, for each axis, whatever the law.
The paper law's robust term of eq (19) becomes ρ̂ sign(z) as δ_r e^{-σ_r t} decays, and an explicit
fixed step then flips τ back and forth across z = 0: each flip adds twice its height, so the rate grows
with the flips, while a smooth τ gives about ∫|τ̇| dt / T. The samples are those :func:`update_metrics`
folds, in order: the fixed-step grid t_0 … t_N (the final state included; τ as applied, so a held
sampled-control τ moves at its samples only and a lagging actuator's output at every step), or the
error-controlled loop's accepted grid (its sum is at most the variation of the continuous τ between
the samples; the tolerance sets the grid). The first sample has no predecessor and adds nothing; a
non-finite τ adds nothing and is skipped (the next finite one is compared with the last finite one).
The duration is the run's end (tf, or where the error-controlled loop stopped); a diverged run's frozen
steps add nothing and it is divided by its divergence time, the rate up to its divergence.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from funnel_jax.model.controllers.base import ControlOutput
from funnel_jax.model.fastmath import log1p_unit
from funnel_jax.model.plants.base import PlantState
from funnel_jax.params import MetricParams, funnel_width

Array = jax.Array


class MetricsAcc(NamedTuple):
    """Running accumulators (one run)."""

    max_ratio: Array  # (2,) max_t |ξ_i| / ν
    first_violation: Array  # (2,) first t with |ξ_i| ≥ ν, NaN if never, s
    time_outside: Array  # (2,) time with |ξ_i| ≥ ν, s
    time_outside_any: Array  # () time with any axis outside, s
    last_exceed: Array  # (2,) last t with |ξ_i| ≥ ε, -inf if never, s
    iae: Array  # (2,) ∫|ξ_i| dt, m s
    ise: Array  # (2,) ∫ξ_i² dt, m² s
    effort: Array  # () ∫‖τ‖² dt
    max_tau: Array  # (2,) max |τ_u| (N), max |τ_r| (N m)
    max_r: Array  # () max |r|, rad/s
    max_v: Array  # () max |v_r|, m/s
    norm_at: Array  # (n_times,) ‖ξ‖ at the configured times, NaN if not reached, m
    diverged: Array  # () bool
    divergence_time: Array  # () s, NaN if never
    safety: Array  # () ∫ Σ_i softplus(κ(|ξ_i|/ν - 1 + m))/κ dt, smooth funnel penalty, s
    band_time: Array  # () ∫ Σ_i σ((|ξ_i| - ε)/(s ε)) dt, smooth time outside the ε band, s
    first_near: Array  # (2,) first t with |ξ_i| ≥ (1 - δ) ν, NaN if never, s (δ = MetricParams.near_margin)
    last_near: Array  # (2,) last t with |ξ_i| ≥ (1 - δ) ε, -inf if never, s
    first_far: Array  # (2,) first t with |ξ_i| ≥ (1 + δ) ν, NaN if never, s
    last_far: Array  # (2,) last t with |ξ_i| ≥ (1 + δ) ε, -inf if never, s
    tau_last: Array  # (2,) τ of the last folded sample with a finite τ (per axis), NaN before the first, N, N m
    tau_tv: Array  # (2,) Σ |τ_k - τ_{k-1}| over the folded samples (the total variation of τ), N, N m


def init_metrics(dtype, n_times: int) -> MetricsAcc:
    """Empty accumulators."""
    z2 = jnp.zeros(2, dtype)
    nan = jnp.array(jnp.nan, dtype)
    return MetricsAcc(
        max_ratio=z2,
        first_violation=jnp.full(2, jnp.nan, dtype),
        time_outside=z2,
        time_outside_any=jnp.zeros((), dtype),
        last_exceed=jnp.full(2, -jnp.inf, dtype),
        iae=z2,
        ise=z2,
        effort=jnp.zeros((), dtype),
        max_tau=z2,
        max_r=jnp.zeros((), dtype),
        max_v=jnp.zeros((), dtype),
        norm_at=jnp.full(n_times, jnp.nan, dtype),
        diverged=jnp.array(False),
        divergence_time=nan,
        safety=jnp.zeros((), dtype),
        band_time=jnp.zeros((), dtype),
        first_near=jnp.full(2, jnp.nan, dtype),
        last_near=jnp.full(2, -jnp.inf, dtype),
        first_far=jnp.full(2, jnp.nan, dtype),
        last_far=jnp.full(2, -jnp.inf, dtype),
        tau_last=jnp.full(2, jnp.nan, dtype),
        tau_tv=z2,
    )


def _softplus(a: Array) -> Array:
    """log(1 + e^a) = max(a, 0) + log1p(e^-|a|): jax.nn.softplus's formula without its extra checks.

    e^-|a| is in [0, 1], where fastmath.log1p_unit is a vectorised log1p (XLA:CPU's float64
    log1p runs one element at a time).
    """
    return jnp.maximum(a, 0.0) + log1p_unit(jnp.exp(-jnp.abs(a)))


def _at_step(k: Array, steps: Array, like: Array) -> Array:
    """k == steps, shaped to broadcast against ``like`` (n_times, ...) (trailing batch axes)."""
    hit = k == steps
    return hit.reshape(hit.shape + (1,) * (jnp.ndim(like) - 1))


def _sum2(a: Array) -> Array:
    """a[0] + a[1] for the two axes: XLA:CPU fuses the add, a reduce becomes a separate loop."""
    return a[0] + a[1]


def _tau_step(tau: Array, tau_last: Array) -> Array:
    """|τ - τ_last| per axis, 0 where either is non-finite (the first sample: τ_last is NaN), N, N m.

    The difference is masked before the absolute value, so that no NaN reaches a gradient (a masked
    |NaN| would still send 0 · NaN back to τ).
    """
    ok = jnp.isfinite(tau) & jnp.isfinite(tau_last)
    return jnp.abs(jnp.where(ok, tau - tau_last, 0.0))


def convergence_band(mp: MetricParams) -> Array:
    """ε of the finite-time convergence metric: conv_eps if > 0, else 2 ϱ∞ (the task's funnel), m."""
    return jnp.where(mp.conv_eps > 0, mp.conv_eps, 2.0 * mp.rho_inf)


def update_metrics(
    acc: MetricsAcc,
    t: Array,
    k: Array,
    out: ControlOutput,
    nu: Array,
    s: PlantState,
    mp: MetricParams,
    weight: Array,
    norm_steps: Array,
    all_live: bool = False,
) -> MetricsAcc:
    """Fold the sample at (t, step k) into the accumulators; frozen once diverged.

    nu is the task's funnel width ν(t) of eq (10) that ξ is measured against.
    weight is dt for the steps 0 … N-1 and 0 for the final state (no integral part); the total
    variation of τ counts every sample alike (the final one's step from the last), so it reads no weight.
    norm_steps (n_times,) are the step indices where ‖ξ‖ is recorded.
    all_live: static promise that the run has not diverged (no freeze masks).
    """
    live = ~acc.diverged
    abs_xi = jnp.abs(out.xi)
    ratio = abs_xi / nu
    outside = ratio >= 1.0
    eps = convergence_band(mp)
    kappa = mp.safety_sharpness
    new = MetricsAcc(
        max_ratio=jnp.maximum(acc.max_ratio, ratio),
        first_violation=jnp.where(outside & jnp.isnan(acc.first_violation), t, acc.first_violation),
        time_outside=acc.time_outside + weight * outside,
        time_outside_any=acc.time_outside_any + weight * (outside[0] | outside[1]),
        last_exceed=jnp.where(abs_xi >= eps, t, acc.last_exceed),
        iae=acc.iae + weight * abs_xi,
        ise=acc.ise + weight * out.xi**2,
        effort=acc.effort + weight * _sum2(out.tau**2),
        max_tau=jnp.maximum(acc.max_tau, jnp.abs(out.tau)),
        max_r=jnp.maximum(acc.max_r, jnp.abs(s.r)),
        max_v=jnp.maximum(acc.max_v, jnp.abs(s.v)),
        norm_at=jnp.where(_at_step(k, norm_steps, acc.norm_at), jnp.sqrt(_sum2(out.xi**2)), acc.norm_at),
        diverged=acc.diverged,
        divergence_time=acc.divergence_time,
        safety=acc.safety + weight * _sum2(_softplus(kappa * (ratio - 1.0 + mp.safety_margin)) / kappa),
        band_time=acc.band_time + weight * _sum2(jax.nn.sigmoid((abs_xi - eps) / (mp.band_softness * eps))),
        first_near=jnp.where((ratio >= 1.0 - mp.near_margin) & jnp.isnan(acc.first_near), t, acc.first_near),
        last_near=jnp.where(abs_xi >= (1.0 - mp.near_margin) * eps, t, acc.last_near),
        first_far=jnp.where((ratio >= 1.0 + mp.near_margin) & jnp.isnan(acc.first_far), t, acc.first_far),
        last_far=jnp.where(abs_xi >= (1.0 + mp.near_margin) * eps, t, acc.last_far),
        tau_last=jnp.where(jnp.isfinite(out.tau), out.tau, acc.tau_last),
        tau_tv=acc.tau_tv + _tau_step(out.tau, acc.tau_last),
    )
    if all_live:
        return new
    return jax.tree_util.tree_map(lambda a, b: jnp.where(live, a, b), new, acc)


def mark_divergence(acc: MetricsAcc, bad: Array, t: Array) -> MetricsAcc:
    """Flag the run as diverged at time t if ``bad`` and not already flagged."""
    first = bad & ~acc.diverged
    return acc._replace(
        diverged=acc.diverged | bad, divergence_time=jnp.where(first, t, acc.divergence_time)
    )


def finalize(acc: MetricsAcc, t_final: Array, norm_times: tuple[float, ...]) -> dict[str, Array]:
    """Named scalar metrics of one run (docs/reference/metrics.md)."""
    conv_time = jnp.maximum(acc.last_exceed, 0.0)
    converged = (acc.last_exceed < t_final) & ~acc.diverged
    conv_time = jnp.where(acc.diverged | ~converged, jnp.nan, conv_time)  # never converged (or diverged): no time
    first_any = jnp.where(
        jnp.all(jnp.isnan(acc.first_violation)), jnp.nan, jnp.nanmin(acc.first_violation)
    )
    m = {}
    for i in (0, 1):
        a = str(i + 1)
        m["max_ratio_" + a] = acc.max_ratio[i]
        m["violated_" + a] = acc.max_ratio[i] >= 1.0
        m["first_violation_time_" + a] = acc.first_violation[i]
        m["time_outside_" + a] = acc.time_outside[i]
        m["conv_time_" + a] = conv_time[i]
        m["converged_" + a] = converged[i]
        m["iae_" + a] = acc.iae[i]
        m["ise_" + a] = acc.ise[i]
        m["near_violation_time_" + a] = acc.first_near[i]
        m["near_conv_time_" + a] = jnp.where(acc.diverged | ~converged[i], jnp.nan, jnp.maximum(acc.last_near[i], 0.0))
        m["far_violation_time_" + a] = _far_violation(acc.first_far[i], acc.first_violation[i], acc)
        m["far_conv_time_" + a] = jnp.where(acc.diverged | ~converged[i], jnp.nan, jnp.maximum(acc.last_far[i], 0.0))
    m["max_ratio"] = jnp.max(acc.max_ratio)
    m["violated"] = jnp.any(acc.max_ratio >= 1.0)
    m["first_violation_time"] = first_any
    m["time_outside"] = acc.time_outside_any
    m["converged"] = jnp.all(converged)
    m["conv_time"] = jnp.max(conv_time)
    m["effort"] = acc.effort
    m["max_abs_tau_u"] = acc.max_tau[0]
    m["max_abs_tau_r"] = acc.max_tau[1]
    m["max_abs_r"] = acc.max_r
    m["max_abs_v"] = acc.max_v
    for j, tn in enumerate(norm_times):
        m[f"err_norm_at_{tn:g}"] = acc.norm_at[j]
    m["diverged"] = acc.diverged
    m["divergence_time"] = acc.divergence_time
    m["safety_penalty"] = acc.safety
    m["band_time"] = acc.band_time
    # The near-event times (δ = near_margin): where the first violation and the convergence time would be
    # if |ξ| were δ larger. A wide gap to the event means a small error in ξ moves the event far.
    m["near_violation_time"] = jnp.where(jnp.all(jnp.isnan(acc.first_near)), jnp.nan, jnp.nanmin(acc.first_near))
    m["near_conv_time"] = jnp.where(acc.diverged | ~jnp.all(converged), jnp.nan,
                                    jnp.max(jnp.maximum(acc.last_near, 0.0)))
    # The far-event times: where they would be if |ξ| were δ smaller. A wide gap means the event is decided
    # by an excursion only just past ν or ε (a graze), which a small error in ξ removes.
    far_any = jnp.where(jnp.all(jnp.isnan(acc.first_far)), jnp.nan, jnp.nanmin(acc.first_far))
    m["far_violation_time"] = _far_violation(far_any, first_any, acc)
    m["far_conv_time"] = jnp.where(acc.diverged | ~jnp.all(converged), jnp.nan,
                                   jnp.max(jnp.maximum(acc.last_far, 0.0)))
    # Chattering: the total variation of τ per second of the run, up to its divergence (module docstring).
    duration = jnp.where(acc.diverged, acc.divergence_time, t_final)
    tv_rate = jnp.where(duration > 0, acc.tau_tv / jnp.where(duration > 0, duration, 1.0), jnp.nan)
    m["tau_u_tv_rate"] = tv_rate[0]
    m["tau_r_tv_rate"] = tv_rate[1]
    return m


def _far_violation(first_far: Array, first_violation: Array, acc: MetricsAcc) -> Array:
    """The first t with |ξ_i| ≥ (1 + δ) ν; a run that diverged before reaching it counts as reaching it there.

    A run's state leaves every bound at its divergence (the metrics freeze the step before), so where
    it left the funnel and diverged without a sample past (1 + δ) ν the far time is the divergence
    time. NaN where the run never left the funnel.
    """
    far = jnp.where(jnp.isnan(first_far) & acc.diverged, acc.divergence_time, first_far)
    return jnp.where(jnp.isnan(first_violation), jnp.nan, far)


# ---- The error-controlled rollout's additions (funnel_jax.sim.adaptive); the fixed-step loop uses none. ----

STATUS_OK, STATUS_DTMIN, STATUS_MAX_STEPS = 0, 1, 2  # solver_status: reached tf (or diverged), hit dtmin, hit max_steps


def bisect(g, rising: Array, n_iter: int = 54) -> Array:
    """θ ∈ [0, 1] where ``g(θ)`` changes sign, by bisection (elementwise).

    rising: g(0) < 0 ≤ g(1) there (returns the θ with g ≥ 0, the crossing from above within
    2^-n_iter); elsewhere g(0) ≥ 0 > g(1) (returns the θ with g ≥ 0, from below).
    """
    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        up = g(mid) >= 0
        return jnp.where(up == rising, lo, mid), jnp.where(up == rising, mid, hi)

    zero = jnp.zeros(jnp.shape(rising))
    lo, hi = jax.lax.fori_loop(0, n_iter, body, (zero, zero + 1.0))
    return jnp.where(rising, hi, lo)


def locate_crossings(acc: MetricsAcc, t0: Array, h: Array, xi_at, xi1: Array, mp: MetricParams,
                     mask: Array) -> MetricsAcc:
    """First-violation and last-exceed times of the accumulators refined inside the step [t0, t0 + h].

    ``acc`` has the sample at t0 folded in (update_metrics); ``xi_at(θ)`` is ξ at t0 + θ h (dense
    output, θ ∈ [0, 1]), xi1 = ξ(t0 + h). Where ``mask``: an axis not yet outside the funnel that
    is outside at the step's end gets first_violation = the located t of |ξ_i| = ν(t) (eq 10); an
    axis outside the ε band at t0 and inside it at the step's end gets last_exceed = the located t
    of |ξ_i| = ε; the near- and far-event times (first_near, last_near, first_far, last_far: margin
    δ = near_margin, thresholds (1 ∓ δ) ν and (1 ∓ δ) ε) are located
    alike. Crossings that leave and re-enter within one step are not seen (neither are they on the
    fixed-step grid).
    """
    t1 = t0 + h
    eps = convergence_band(mp)

    def nu(th):  # ν of eq (10)
        return funnel_width(t0 + th * h, mp)

    end = jnp.abs(xi1)
    # (first-crossing field, last-exceed field, threshold factor): the events, then their near and far twins
    pairs = (("first_violation", "last_exceed", 1.0), ("first_near", "last_near", 1.0 - mp.near_margin),
             ("first_far", "last_far", 1.0 + mp.near_margin))
    enters = [mask & jnp.isnan(getattr(acc, first)) & (end >= c * nu(1.0)) for first, _, c in pairs]
    leaves = [mask & (getattr(acc, last) == t0) & (end < c * eps) for _, last, c in pairs]

    def refine(acc):
        up, down = jnp.ones(jnp.shape(end), bool), jnp.zeros(jnp.shape(end), bool)

        def at(th):
            return jnp.minimum(t0 + th * h, t1)

        new = {}
        for (first, last, c), enter, leave in zip(pairs, enters, leaves):
            th_v = bisect(lambda th, c=c: jnp.abs(xi_at(th)) - c * nu(th), up)
            th_c = bisect(lambda th, c=c: jnp.abs(xi_at(th)) - c * eps, down)
            new[first] = jnp.where(enter, at(th_v), getattr(acc, first))
            new[last] = jnp.where(leave, at(th_c), getattr(acc, last))
        return acc._replace(**new)

    crossing = functools.reduce(jnp.logical_or, enters + leaves)
    return jax.lax.cond(jnp.any(crossing), refine, lambda a: a, acc)


def solver_metrics(status: Array, n_accepted: Array, n_rejected: Array) -> dict[str, Array]:
    """The error-controlled rollout's own metric columns (one run)."""
    return {"solver_status": status, "n_accepted": n_accepted, "n_rejected": n_rejected}
