"""Simulation: components resolved from a RunConfig, integrators, the rollout, metrics, the driver, I/O, checks.

May import the contract (``registry``, ``config``, ``params``, ``domains``) and ``model``; never
``sweep``, ``analysis``, ``bench`` or ``cli``.
"""
