"""Trailing batch axes: how a batch runs through the model code without ``vmap``.

Every model function (controller, plant, scenario, metrics) is written for one run,
and also accepts *trailing* batch axes: a per-run scalar may be a (B,) array, a (2,)
vector a (2, B) array, θ̂ a (2, 9, B) array. The code only indexes and stacks along
leading axes, sums over named axes, and otherwise broadcasts elementwise, so one
run and a batch are the same code.

Inside the rollout's scan a batch uses this layout (rollout.advance): each per-run
quantity is then a contiguous row of B values, and XLA:CPU's loops read and write
whole rows instead of strided (B, 2, 9) slices or the transposes that ``vmap``'s
batch-first layout brings in (results/bench/NOTES.md).

For the broadcasting to line up, parameters in this layout carry a trailing axis
too: B for a batched leaf, 1 for a shared one (:func:`trailing_params`).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from funnel_jax.model.pytrees import leaf_axes

Array = jax.Array


def stack(xs) -> Array:
    """jnp.stack(xs) after broadcasting the parts to one shape (a batched and a shared part)."""
    return jnp.stack(jnp.broadcast_arrays(*xs))


def trailing_params(params):
    """``params`` with every batched leaf's batch axis moved last and a size-1 axis on every shared leaf."""
    leaves, treedef = jax.tree_util.tree_flatten(params)
    moved = [jnp.moveaxis(jnp.asarray(a), 0, -1) if ax == 0 else jnp.asarray(a)[..., None]
             for a, ax in zip(leaves, leaf_axes(params))]
    return jax.tree_util.tree_unflatten(treedef, moved)
