"""The explicit embedded Runge–Kutta pairs: one step, its local error estimate and its dense output.

Each pair is a :class:`~funnel_jax.sim.solvers.base.Solver` built from its tableau. The pairs have the
first-same-as-last property (FSAL): their last stage is f(t + dt, x_new), so an accepted step hands its
f and output to the next step, which then costs one evaluation less, and the output at the step's end
(ξ, ξ̇ for events) comes free.

Schemes (stages = f evaluations per step; FSAL pairs one fewer after the first):

  bosh3   Bogacki & Shampine 3(2), 4 stages FSAL (Bogacki & Shampine 1989, Appl. Math. Lett. 2(4) 321-325)
  tsit5   Tsitouras 5(4), 7 stages FSAL (Tsitouras 2011, Comput. Math. Appl. 62(2) 770-775)

tsit5 is the fifth-order pair rather than Dormand & Prince (1980): the same cost, smaller
principal error coefficients (Tsitouras 2011, Table 3), and it is diffrax's recommended solver, so the
work-precision comparison against diffrax runs the same scheme on both sides.

The pairs are registered with :data:`funnel_jax.registry.integrators`; their ``increment`` is the
propagated solution's, so ``RunConfig(integrator="tsit5")`` also runs the fixed-step rollout.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.sim.solvers.base import Dense, FsalState, Solver, Step

tree_map = jax.tree_util.tree_map


class Tableau(NamedTuple):
    """An explicit Runge–Kutta tableau of an FSAL pair: stage i ≥ 2 is at t + c[i-2] dt, x + dt Σ_j a[i-2][j] k_j.

    The last row of ``a`` is the propagated solution's weights b (FSAL); ``e`` = b - b̂ weighs all stages.
    """

    a: tuple[tuple[float, ...], ...]
    c: tuple[float, ...]
    e: tuple[float, ...]
    order: int
    error_order: int


def _weighted(coeffs, ks):
    """Σ_j coeffs[j] ks[j], leaf by leaf (zero coefficients skipped)."""
    terms = [(c, k) for c, k in zip(coeffs, ks) if c != 0.0]

    def leaf(*kj):
        s = terms[0][0] * kj[0]
        for (c, _), k in zip(terms[1:], kj[1:]):
            s = s + c * k
        return s

    return tree_map(leaf, *[k for _, k in terms])


def _dot(w, K, m: int):
    """Σ_j w[j] K[j] over the leading axis of K, term by term in order (w traced)."""
    s = w[0] * K[0]
    for j in range(1, m):
        s = s + w[j] * K[j]
    return s


def _erk(tab: Tableau) -> Solver:
    """The Solver of an FSAL tableau."""
    n = len(tab.a)  # stages after the first

    def init(f, t, x, trig=None):
        return FsalState(*f(t, x, trig))

    a = np.zeros((n, n + 1))
    for i, row in enumerate(tab.a):
        a[i, :len(row)] = row
    at_end = np.array([c == 1.0 for c in tab.c])

    def stages(f, t, x, dt, k1, o1, t_end, last: int):
        """Stages 2 … last + 1 as a loop over stages (``lax.scan``), their k's stacked on a leading axis.

        One stage per iteration: unrolled, XLA:CPU compiled tsit5's dense rows into a step some
        1000x slower than its six evaluations of f, and took minutes to compile it.
        """
        ks = tree_map(lambda k: jnp.zeros((last + 1,) + jnp.shape(k), jnp.result_type(k)).at[0].set(k), k1)

        def body(carry, i):
            ks, _, _ = carry
            w = jnp.asarray(a)[i]
            xs = tree_map(lambda xi, K: xi + dt * _dot(w, K, last + 1), x, ks)
            ti = jnp.where(jnp.asarray(at_end)[i], t_end, t + jnp.asarray(tab.c)[i] * dt)
            k, o = f(ti, xs)
            return (tree_map(lambda K, kk: K.at[i + 1].set(kk), ks, k), o, xs), None

        (ks, o, xs), _ = jax.lax.scan(body, (ks, o1, x), jnp.arange(last))
        return [tree_map(lambda K: K[j], ks) for j in range(last + 1)], o, xs

    def step(f, t, x, dt, trig=None, state=None, t_end=None):
        if state is None:
            state = init(f, t, x, trig)
        t_end = t + dt if t_end is None else t_end
        ks, out1, x_new = stages(f, t, x, dt, state.k, state.out, t_end, n)  # row a[-1] = b: the FSAL stage's x
        err = tree_map(lambda e: dt * e, _weighted(tab.e, ks))
        return Step(x_new, err, state.out, Dense(state.k, ks[-1], out1), FsalState(ks[-1], out1))

    def increment(f, t, x, dt, trig=None):
        k1, out = f(t, x, trig)
        ks, _, _ = stages(f, t, x, dt, k1, out, t + dt, n - 1)  # the FSAL stage is not needed for Δ
        return _weighted(tab.a[-1], ks), out

    return Solver(increment, tab.order, init, step, tab.error_order, n + 1)


# Bogacki & Shampine (1989): third order, second-order embedded solution, FSAL.
BOSH3 = Tableau(
    a=((1 / 2,), (0.0, 3 / 4), (2 / 9, 1 / 3, 4 / 9)),
    c=(1 / 2, 3 / 4, 1.0),
    e=(2 / 9 - 7 / 24, 1 / 3 - 1 / 4, 4 / 9 - 1 / 3, -1 / 8),
    order=3,
    error_order=3,
)

# Tsitouras (2011), Table 1 (the double-precision values of the coefficients diffrax ships): fifth order,
# fourth-order embedded solution, FSAL.
TSIT5 = Tableau(
    a=(
        (0.161,),
        (-0.008480655492356989, 0.335480655492357),
        (2.8971530571054935, -6.359448489975075, 4.3622954328695815),
        (5.325864828439257, -11.748883564062828, 7.4955393428898365, -0.09249506636175525),
        (5.86145544294642, -12.92096931784711, 8.159367898576159, -0.071584973281401, -0.028269050394068383),
        (0.09646076681806523, 0.01, 0.4798896504144996, 1.379008574103742, -3.290069515436081, 2.324710524099774),
    ),
    c=(0.161, 0.327, 0.9, 0.9800255409045097, 1.0, 1.0),
    e=(0.0017800110522257773, 0.0008164344596567463, -0.007880878010261994, 0.1447110071732629,
       -0.5823571654525552, 0.45808210592918686, -0.015151515151515152),
    order=5,
    error_order=5,
)


def bosh3() -> Solver:
    """Bogacki–Shampine 3(2) (Bogacki & Shampine 1989), FSAL, with its embedded error estimate."""
    return _erk(BOSH3)


def tsit5() -> Solver:
    """Tsitouras 5(4) (Tsitouras 2011), FSAL, with its embedded error estimate."""
    return _erk(TSIT5)


PAIRS = ("bosh3", "tsit5")

registry.integrators.register("bosh3", bosh3)
registry.integrators.register("tsit5", tsit5)
