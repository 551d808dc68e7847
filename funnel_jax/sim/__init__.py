"""Simulation: components resolved from a RunConfig, solvers, the closed loop and its loops, metrics, I/O, checks.

May import the contract (``registry``, ``config``, ``params``, ``domains``) and ``model``; never
``sweep``, ``analysis``, ``bench`` or ``cli``.
"""
