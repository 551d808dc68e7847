"""A linearly implicit solver for the stiff corners of the gain space: Rosenbrock 2(3), ``ros23``.

The closed loop's fastest eigenvalues reach 10⁴ 1/s at Table 2's gains and 3.5 × 10⁵ 1/s at
k1 = 64, k2 = 400 (``funnel-jax study stiffness``), where an explicit scheme's step is held by its
stability region, not by its accuracy. A Rosenbrock method solves one linear system per stage with
W = I − h d J (J = ∂f/∂x at the step's start) instead of iterating a nonlinear one, and is
L-stable. This is the scheme of MATLAB's ``ode23s`` (Shampine & Reichelt 1997, "The MATLAB ODE
suite", SIAM J. Sci. Comput. 18(1) 1-22, §3.1), with d = 1 / (2 + √2), e32 = 6 + √2:

    F0 = f(t, x),  T = ∂f/∂t (t, x),  W = I − h d J
    k1 = W⁻¹ (F0 + h d T)
    F1 = f(t + h/2, x + h/2 k1)
    k2 = W⁻¹ (F1 − k1) + k1
    x_new = x + h k2                                   (second order)
    F2 = f(t + h, x_new)
    k3 = W⁻¹ (F2 − e32 (k2 − F1) − 2 (k1 − F0) + h d T)
    error = h/6 (k1 − 2 k2 + k3)                       (against the third-order solution)

J and T are exact: forward-mode derivatives of the closed loop (``jax.jvp``, one tangent per state
component and one for t), so J is the same field a fixed-step run integrates, its non-smooth terms
(|z|, the memberships' pieces, the current's zones) differentiated where they are smooth. F2 is the
next step's F0 (FSAL), and F0, F2 with the states at both ends give the cubic Hermite dense output
the error-controlled rollout locates its events on, as for the explicit pairs
(funnel_jax.sim.solvers.erk).

The cost of a step is three evaluations of f plus the Jacobian: n + 1 tangents of the field (n = 28
states for the paper's law) and an LU of an n × n matrix per run. It pays only where the explicit
step is held far below what accuracy needs. On the paper law's runs it does not: their explicit steps
are set by accuracy, and ros23 takes more steps than bosh3 at 4.5× the cost of each
(results/bench/amd-epyc/stiff/work_precision.md; docs/reference/numerics.md).

A batch integrated with ros23 stays on one device (``Solver.splittable`` False): split over two host
devices with 16 runs on each, its program, which factorises W with LAPACK inside the loop, never returned
(both devices idle, every time; 8 per device, or 32 on one device, ran; JAX 0.10.2 on the CPU). Until the
cause is known it runs on one device.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.sim.solvers.base import Dense, FsalState, Solver, Step

tree_map = jax.tree_util.tree_map

D = 1.0 / (2.0 + math.sqrt(2.0))
E32 = 6.0 + math.sqrt(2.0)


def _batch_ndim(x) -> int:
    """Trailing batch axes of a closed-loop state (its plant's fields are scalars per run); 0 for any other pytree."""
    plant = getattr(x, "plant", None)
    return 0 if plant is None else int(np.ndim(jax.tree_util.tree_leaves(plant)[0]))


def _ravel(x, bnd: int):
    """(the state's components stacked on a leading axis: (n,) + batch, the inverse)."""
    leaves, treedef = jax.tree_util.tree_flatten(x)
    shapes = [np.shape(a) for a in leaves]
    flat = jnp.concatenate([jnp.reshape(a, (-1,) + s[len(s) - bnd:]) for a, s in zip(leaves, shapes)], axis=0)
    sizes = [int(np.prod(s[:len(s) - bnd], dtype=int)) for s in shapes]

    def unravel(v):
        parts, i = [], 0
        for s, m in zip(shapes, sizes):
            parts.append(jnp.reshape(v[i:i + m], s))
            i += m
        return jax.tree_util.tree_unflatten(treedef, parts)

    return flat, unravel


def ros23() -> Solver:
    """Rosenbrock 2(3) of ode23s (Shampine & Reichelt 1997): L-stable, FSAL, with an embedded error estimate."""

    def init(f, t, x, trig=None):
        return FsalState(*f(t, x, trig))

    def linear_parts(f, t, x):
        """(x raveled as (n,) + batch, its unravel, J as (batch…, n, n), T as (n,) + batch, batch ndim) at (t, x)."""
        bnd = _batch_ndim(x)
        flat, unravel = _ravel(x, bnd)
        n = flat.shape[0]
        g = lambda tt, v: _ravel(f(tt, unravel(v))[0], bnd)[0]  # noqa: E731

        def column(e):
            return jax.jvp(lambda v: g(t, v), (flat,), (e,))[1]

        eye = jnp.broadcast_to(jnp.eye(n, dtype=flat.dtype).reshape((n, n) + (1,) * bnd), (n, n) + flat.shape[1:])
        cols = jax.vmap(column)(eye)  # (j, i, batch…) = ∂g_i/∂x_j
        jac = jnp.moveaxis(jnp.swapaxes(cols, 0, 1), (0, 1), (bnd, bnd + 1)) if bnd else cols.T
        tdot = jax.jvp(lambda tt: g(tt, flat), (t,), (jnp.ones_like(t),))[1]
        return flat, unravel, jac, tdot, bnd

    def step(f, t, x, dt, trig=None, state=None, t_end=None):
        if state is None:
            state = init(f, t, x, trig)
        t_end = t + dt if t_end is None else t_end
        flat0, unravel, jac, tdot, bnd = linear_parts(f, t, x)
        n = flat0.shape[0]
        h = jnp.asarray(dt)
        hd = h * D
        w = jnp.eye(n, dtype=jac.dtype) - jnp.reshape(hd, jnp.shape(hd) + (1, 1)) * jac  # (batch…, n, n)
        lu = jax.scipy.linalg.lu_factor(w)

        def solve(rhs):  # rhs (n,) + batch → W⁻¹ rhs, same layout
            r = jnp.moveaxis(rhs, 0, -1)[..., None]
            return jnp.moveaxis(jax.scipy.linalg.lu_solve(lu, r)[..., 0], -1, 0)

        rav = lambda tree: _ravel(tree, bnd)[0]  # noqa: E731
        f0 = rav(state.k)
        k1 = solve(f0 + hd * tdot)
        f1 = rav(f(t + 0.5 * h, unravel(flat0 + 0.5 * h * k1))[0])
        k2 = solve(f1 - k1) + k1
        x_new = unravel(flat0 + h * k2)
        k_end, out_end = f(t_end, x_new)
        f2 = rav(k_end)
        k3 = solve(f2 - E32 * (k2 - f1) - 2.0 * (k1 - f0) + hd * tdot)
        err = unravel(h / 6.0 * (k1 - 2.0 * k2 + k3))
        return Step(x_new, err, state.out, Dense(state.k, k_end, out_end), FsalState(k_end, out_end))

    def increment(f, t, x, dt, trig=None):
        k0, out = f(t, x, trig)
        st = step(f, t, x, dt, trig, FsalState(k0, out))
        return tree_map(lambda a, b: (a - b) / dt, st.x, x), out

    return Solver(increment, 2, init, step, 3, 3, splittable=False)


registry.integrators.register("ros23", ros23)
