"""Integration schemes as values: one contract (:mod:`~funnel_jax.sim.solvers.base`), the schemes, the PI controller.

  base        the :class:`Solver` contract, :func:`fixed_step` (a plug-in's one increment → a Solver),
              :func:`as_solver`, ``axpy``, ``materialise``, ``hermite``
  fixed       euler, heun, midpoint, rk4
  erk         the FSAL embedded pairs bosh3, tsit5 (their tableaux)
  rosenbrock  ros23, linearly implicit
  stepsize    the PI step-size controller of the error-controlled loop

Every scheme registers itself with :data:`funnel_jax.registry.integrators`, which resolves a name to its
Solver once (``components(cfg).integrator``). Imports only :mod:`funnel_jax.registry` and its own modules.
"""
from funnel_jax.sim.solvers.base import (
    Dense,
    FsalState,
    Integrator,
    Solver,
    Step,
    as_solver,
    axpy,
    fixed_step,
    hermite,
    materialise,
)

__all__ = ["Dense", "FsalState", "Integrator", "Solver", "Step", "as_solver", "axpy", "fixed_step", "hermite",
           "materialise"]
