"""Leaf ranks of a :class:`~funnel_jax.params.Params`: which leaves carry a batch axis.

Generic over the component classes (each group's class gives the canonical ranks through its
defaults), so it needs none of them: the layout and the parameter module both build on it.
"""
from __future__ import annotations

import jax
import numpy as np


def defaults_like(params):
    """The default Params of the same component classes as ``params`` (each group's class defaults)."""
    if not (isinstance(params, tuple) and hasattr(params, "_fields")):
        raise TypeError("not a Params")
    return type(params)(*(type(g)() for g in params))


def leaf_axes(params) -> list[int | None]:
    """Batch axis (0 or None) of every leaf of ``params``, in tree-leaf order."""
    paths_leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    try:
        defaults = defaults_like(params)
    except TypeError:
        raise ValueError("params must be a funnel_jax.Params of parameter groups (NamedTuples)") from None
    if treedef != jax.tree_util.tree_structure(defaults):
        for group, sub in zip(params._fields, params):
            for field, leaf in zip(type(sub)._fields, sub):
                if isinstance(leaf, (list, tuple, dict)) or leaf is None:
                    raise ValueError(f"parameter {group}.{field} is a {type(leaf).__name__}; pass a number or an array")
        raise ValueError("params must be a funnel_jax.Params of numbers / arrays")
    ndims = jax.tree_util.tree_leaves(jax.tree_util.tree_map(np.ndim, defaults))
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
