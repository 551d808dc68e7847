"""Reading datasets: maps, probability maps, plots, and the convergence and stiffness studies.

May import everything below it (the contract, ``model``, ``sim``, ``sweep``); ``bench`` and
``cli`` import it, never the other way. The names below are the map helpers of
:mod:`funnel_jax.analysis.maps`, at the package's own path.
"""
from funnel_jax.analysis.maps import (
    dataset_or_run,
    fig_gain_maps,
    fig_map,
    fig_safe_initial_conditions,
    funnel_start_region,
    grid,
    hatch_unverified,
    load_dataset,
    safe_fraction,
    shrink_spec,
    verdicts_verified,
    verified_fraction,
    verified_only_rows,
)

__all__ = [
    "dataset_or_run", "fig_gain_maps", "fig_map", "fig_safe_initial_conditions", "funnel_start_region", "grid",
    "hatch_unverified", "load_dataset", "safe_fraction", "shrink_spec", "verdicts_verified", "verified_fraction",
    "verified_only_rows",
]
