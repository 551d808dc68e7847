"""``funnel-jax bench``: funnel_jax against the NumPy and Numba peers a user would otherwise pick.

The peers live here, with the benchmark, not in the simulator: they implement the
same closed loop (vessel eqs 1-2, controller eqs 8-26, Simulation A, Euler) and the
same per-run metrics, from the paper, in plain NumPy and in Numba, so that the bench
can check that every implementation agrees on the same runs before it times them.

May import everything but ``cli``; nothing below imports it.
"""
