"""A step across a boundary of the water current's zones, located and split there (``current_switch="located"``).

Simulation A's current jumps where the vessel crosses into another zone (φ = atan2(y, x) at ±45°, ±135°).
With ``current_switch="stage"`` each stage of a step takes the zone of its own position, so a step across
the boundary integrates a jump: an O(dt) error at each crossing whatever the scheme's order, which the
closed loop can amplify (a 10⁻⁶ m difference at a crossing near 5 s grows to decimetres by 90-140 s on the
asv-small profile; docs/guide/verification.md, "Zone crossings"). With ``"located"`` the step holds the zone
of its start; where it ends in another zone, the crossing time is located by bisection and the step is
redone in two parts, the second in the zone it ends in (HNW I, §II.6: integrate up to the switch, restart).
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

LOCATE_HALVINGS = 40  # a zone crossing located to dt / 2^40 (1e-15 s at 1 ms): an error J dt / 2^n would be first order


def split_at_crossing(advance: Callable, x0, x1, dt, zone_of: Callable, position_of: Callable):
    """The state at the step's end, the zone held from its start and any crossing located (module doc).

    advance(x, s, h, at): x (the state at t + s) advanced by h with the current of the zone of the position
    ``at`` held throughout; x1: advance(x0, 0, dt, position_of(x0)), the step that ignores a crossing;
    zone_of(x), position_of(x) -> (px, py): the state's zone and position. Every leaf may carry trailing
    batch axes: the split is computed where any run of the batch crosses and kept where that run did.
    """
    z0, start = zone_of(x0), position_of(x0)
    crossed = zone_of(x1) != z0

    def split(_):
        lo, hi = jnp.zeros_like(start[0]), jnp.full_like(start[0], dt)

        def halve(_, bounds):  # the last time known in the start's zone, and the first known past it
            lo, hi = bounds
            mid = 0.5 * (lo + hi)
            inside = zone_of(advance(x0, 0.0, mid, start)) == z0
            return jnp.where(inside, mid, lo), jnp.where(inside, hi, mid)

        lo, hi = jax.lax.fori_loop(0, LOCATE_HALVINGS, halve, (lo, hi))
        xa = advance(x0, 0.0, lo, start)
        xb = advance(xa, lo, dt - lo, position_of(x1))  # the rest of the step in the zone it ends in
        return jax.tree_util.tree_map(lambda b, a: jnp.where(crossed, b, a), xb, x1)

    return jax.lax.cond(jnp.any(crossed), split, lambda _: x1, None)
