"""Reading datasets: maps, probability maps, outcome classes, plots, and the studies that only read.

The studies here (the verified fractions, the comparison table, every law at its tuned gains, the
real boat) read datasets already written by ``funnel-jax sweep`` and ``tune``; the studies that run
new simulations are in :mod:`funnel_jax.study`.

May import everything below it (the contract, ``model``, ``sim``, ``sweep``); ``study``, ``bench``
and ``cli`` import it, never the other way; ``tune`` never imports it. The names below are the map
helpers of :mod:`funnel_jax.analysis.maps`, at the package's own path.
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
