"""Parameter pytrees: vessel (Table 1), controller (Table 2), scenario (Section 5.1), metrics.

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

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


class VesselParams(NamedTuple):
    """True vessel parameters, eqs (1)-(2), defaults from Table 1.

    Attributes:
      m_u: surge inertia incl. added mass, kg.
      m_v: sway inertia incl. added mass, kg.
      m_r: yaw inertia incl. added mass, kg m^2.
      d_u: surge linear damping, kg/s.
      d_v: sway linear damping, kg/s.
      d_r: yaw linear damping, kg m^2/s.
    """

    m_u: Array | float = 47.52
    m_v: Array | float = 104.05
    m_r: Array | float = 13.38
    d_u: Array | float = 13.5
    d_v: Array | float = 44.96
    d_r: Array | float = 27.2


def _pair(a, b=None):
    return np.array([a, a if b is None else b], dtype=np.float64)


class ControllerParams(NamedTuple):
    """Funnel backstepping controller parameters, eqs (8)-(26), defaults from Table 2.

    Shapes: fields marked (2,) are per task-space axis i = 1, 2; others scalar.

    Attributes:
      rho_0: funnel initial width ϱ0, eq (10), m.
      rho_inf: funnel final width ϱ∞, eq (10), m.
      beta: funnel decay rate β, eq (10), 1/s.
      zeta: (2,) sliding-surface integral gain ζ_i, eq (11), 1/s.
      k1: (2,) gain k_1i (= K_1i) of eqs (18)-(21), 1/s.
      k2: (2,) gain k_2i (= K_2i) of eq (18), 1/s.
      delta_r: (2,) robust-term offset δ_ri, eq (19).
      sigma_r: (2,) robust-term offset decay σ_ri, eq (19), 1/s.
      beta_theta: (2,) fuzzy-weight learning rates β_1, β_2, eq (20).
      sigma_theta: (2,) fuzzy-weight leakage σ_θi, eq (20), 1/s.
      alpha_rho: (2,) robust-bound learning rate α_i, eq (21).
      sigma_rho: (2,) robust-bound leakage σ_ρi, eq (21), 1/s.
      l: exponent l of eqs (18)-(21); l = 1 is linear (not in Table 2).
      l_floor: floor on |x_1i| inside |x_1i|^(2l-2) when l < 1 (avoids 0^negative).
      m_hat: (2,) nominal masses (m̂_u, m̂_r) forming D̂ = diag(m̂_u, m̂_r) of eq (5);
        the `lookahead` variant uses D̂ = diag(m̂_u, m̂_r / L).
      mf_width: standard deviation of the Gaussian memberships, eqs (24)-(26) (paper: 0.5).
      lookahead: look-ahead distance L of the `lookahead` variant, m.
      tau_max: (2,) actuator limits |τ_u| ≤ τ_u,max (N), |τ_r| ≤ τ_r,max (N m); inf = none.
    """

    rho_0: Array | float = 25.0
    rho_inf: Array | float = 0.25
    beta: Array | float = 0.06
    zeta: Array = _pair(0.8)
    k1: Array = _pair(8.0)
    k2: Array = _pair(39.5)
    delta_r: Array = _pair(0.1)
    sigma_r: Array = _pair(0.2)
    beta_theta: Array = _pair(20.0, 8.0)
    sigma_theta: Array = _pair(0.0005)
    alpha_rho: Array = _pair(0.1)
    sigma_rho: Array = _pair(0.1)
    l: Array | float = 1.0
    l_floor: Array | float = 1e-6
    m_hat: Array = _pair(47.52, 13.38)
    mf_width: Array | float = 0.5
    lookahead: Array | float = 1.0
    tau_max: Array = _pair(math.inf)


class ScenarioParams(NamedTuple):
    """Simulation A scenario of Section 5.1: reference, currents, disturbances, initial state.

    Reference, eqs (64)-(65) (read "Ra - Ts/60" as Ra - t/60):
      v_line: speed of the first straight segment x_d = v_line t, m/s.
      t_c1, t_c2: segment switching times T_c1, T_c2, s.
      w_c: arc time scale W_c of cos(π (t - T_c1)/W_c), s.
      r_a: arc radius offset Ra (310/3 m makes x_d continuous at T_c1), m.
      r_shrink: radius shrink rate (1/60 in the paper), m/s.
      x_end: constant x_d after T_c2 (−80 m), m.
      vy_end: y_d slope after T_c2 (−0.4 m/s), m/s.
    Water current (zones Z1..Z4 by φ = atan2(y, x); body-frame components):
      current_u: (4,) u_c amplitude per zone, u_c = current_u[z] cos(current_freq t), m/s.
      current_v: (4,) v_c amplitude per zone, v_c = current_v[z] sin(current_freq t), m/s.
      current_freq: rad/s.  current_scale: multiplies all currents (0 = no current).
    Disturbances, all amp * sin(dist_freq t + dist_phase):
      kin_amp: (3,) τ_dkx (m/s), τ_dky (m/s), τ_dkψ (rad/s) amplitudes.
      dyn_amp: (3,) τ_dur (N), τ_dvr (N), τ_dr (N m) amplitudes.
      kin_scale, dyn_scale: multipliers of kin_amp and dyn_amp.
    Initial condition: x0, y0 (m), psi0 (rad), u0, v0 (m/s), r0 (rad/s).
    """

    v_line: Array | float = 0.5
    t_c1: Array | float = 200.0
    t_c2: Array | float = 1400.0
    w_c: Array | float = 400.0
    r_a: Array | float = 310.0 / 3.0
    r_shrink: Array | float = 1.0 / 60.0
    x_end: Array | float = -80.0
    vy_end: Array | float = -0.4
    current_u: Array = np.array([-0.1, 0.2, 0.4, 0.3])
    current_v: Array = np.array([0.2, -0.1, 0.2, -0.1])
    current_freq: Array | float = 0.1
    current_scale: Array | float = 1.0
    dist_freq: Array | float = 0.1
    dist_phase: Array | float = -10.0
    kin_amp: Array = np.array([0.05, 0.05, 0.05])
    dyn_amp: Array = np.array([10.0, 0.2, 0.2])
    kin_scale: Array | float = 1.0
    dyn_scale: Array | float = 1.0
    x0: Array | float = -1.2
    y0: Array | float = -8.0
    psi0: Array | float = math.pi / 6.0
    u0: Array | float = 0.0
    v0: Array | float = 0.0
    r0: Array | float = 0.0


class MetricParams(NamedTuple):
    """Thresholds of the per-run metrics (see README, "Metrics").

    Attributes:
      conv_eps: convergence band ε, m; a value ≤ 0 means ε = 2 ϱ∞ (the default).
      blowup: a state component beyond this magnitude counts as diverged.
      safety_margin: m of the smooth funnel penalty softplus(κ(|ξ_i|/ν - (1 - m)))/κ.
      safety_sharpness: κ of that penalty.
      band_softness: width of the smooth convergence-band indicator σ((|ξ_i| - ε)/(s ε)), as s.
    """

    conv_eps: Array | float = 0.0
    blowup: Array | float = 1e6
    safety_margin: Array | float = 0.1
    safety_sharpness: Array | float = 20.0
    band_softness: Array | float = 0.1


class Params(NamedTuple):
    """All numeric parameters of one closed-loop run (or a batch of them)."""

    vessel: VesselParams = VesselParams()
    controller: ControllerParams = ControllerParams()
    scenario: ScenarioParams = ScenarioParams()
    metrics: MetricParams = MetricParams()


def canonical_ndim() -> Params:
    """Rank of every leaf of an unbatched :class:`Params` (same tree structure)."""
    return jax.tree_util.tree_map(np.ndim, Params())


def as_dtype(params: Params, dtype) -> Params:
    """Cast every leaf to ``dtype`` as a JAX array (after checking the tree and ranks)."""
    leaf_axes(params)
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype), params)


def leaf_axes(params: Params) -> list[int | None]:
    """Batch axis (0 or None) of every leaf of ``params``, in tree-leaf order."""
    paths_leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    if treedef != jax.tree_util.tree_structure(Params()):
        for group, sub in zip(Params._fields, params):
            for field, leaf in zip(type(sub)._fields, sub):
                if isinstance(leaf, (list, tuple, dict)) or leaf is None:
                    raise ValueError(f"parameter {group}.{field} is a {type(leaf).__name__}; pass a number or an array")
        raise ValueError("params must be a funnel_jax.Params of numbers / arrays")
    ndims = jax.tree_util.tree_leaves(canonical_ndim())
    axes = []
    for (path, leaf), nd in zip(paths_leaves, ndims):
        d = np.ndim(leaf)
        if d not in (nd, nd + 1):
            raise ValueError(
                f"parameter {jax.tree_util.keystr(path)} has shape {np.shape(leaf)}; "
                f"expected rank {nd} (one run) or {nd + 1} (a leading batch axis)"
            )
        axes.append(0 if d == nd + 1 else None)
    return axes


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
