"""Sweep-dataset analysis: pivoted maps of a metric over two swept parameters, and their figures."""
from __future__ import annotations

import numpy as np
import pandas as pd

from funnel_jax.sweep.execute import load_dataset

__all__ = ["load_dataset", "grid", "fig_gain_maps", "safe_fraction"]


def grid(df: pd.DataFrame, x: str, y: str, value: str, agg: str = "mean") -> pd.DataFrame:
    """``value`` pivoted over the swept columns (rows = y, columns = x), aggregated by ``agg``.

    Booleans aggregate to fractions (e.g. the fraction of runs that violated the funnel).
    """
    v = df[value].astype(float) if df[value].dtype == bool else df[value]
    return v.groupby([df[y], df[x]]).agg(agg).unstack(x)  # keeps all-NaN cells (pivot_table drops them)


def safe_fraction(df: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Fraction of runs that stayed inside the funnel and did not diverge, grouped by ``by``."""
    safe = ~df["violated"] & ~df["diverged"]
    return safe.groupby([df[b] for b in by]).mean().rename("safe_fraction").reset_index()


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    v = np.log10(v) if log else v
    mid = (v[1:] + v[:-1]) / 2
    e = np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
    return 10**e if log else e


def fig_gain_maps(df: pd.DataFrame, x: str = "k1", y: str = "k2", title: str = "", mark: tuple | None = None,
                  log: bool = True):
    """Three maps over (x, y): funnel violated, first violation time, divergence time.

    Args:
      df: sweep dataset (one row per run).
      x, y: swept columns for the axes.
      title: figure title (e.g. the spec name).
      mark: (x, y) point to mark, e.g. Table 2's gains.
      log: logarithmic axes.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    panels = [
        ("violated", "funnel violated (fraction)", "RdYlGn_r", (0, 1)),
        ("first_violation_time", "first violation time [s]\n(white: never)", "viridis", None),
        ("divergence_time", "divergence time [s]\n(white: never)", "magma", None),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), constrained_layout=True)
    for ax, (col, label, cmap, lim) in zip(axes, panels):
        g = grid(df, x, y, col)
        xs, ys = g.columns.to_numpy(float), g.index.to_numpy(float)
        data = np.ma.masked_invalid(g.to_numpy(float))
        kw = {"vmin": lim[0], "vmax": lim[1]} if lim else {}
        mesh = ax.pcolormesh(_edges(xs, log), _edges(ys, log), data, cmap=cmap, shading="flat", **kw)
        fig.colorbar(mesh, ax=ax, label=label)
        if log:
            from matplotlib.ticker import NullFormatter, ScalarFormatter

            ax.set_xscale("log")
            ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis):
                axis.set_major_formatter(ScalarFormatter())
                axis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        if mark is not None:
            ax.plot(*mark, marker="*", color="cyan", markersize=14, markeredgecolor="k", label="Table 2")
            ax.legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig
