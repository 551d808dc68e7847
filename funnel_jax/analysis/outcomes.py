"""One outcome per run, and the map that leads with it: safe, left funnel, diverged, undecidable, unverified.

A map of verdicts painted from one column at a time can show a failing run as safe: the "funnel
violated" panel is green over runs that diverge without ever leaving the funnel first. An outcome
map has one categorical class per run instead:

  safe          never left the funnel, never diverged (and verified, when the dataset is);
  left funnel   max_t |ξ_i|/ν ≥ 1 at some time (it may diverge later);
  diverged      diverged without leaving the funnel first;
  undecidable   the verdict hinges on a margin smaller than the integration's error: the run's
                peak ratio max_t |ξ_i|/ν is within its error bar of 1 (the error bar is the
                difference to the finer integration's peak ratio, ``fine_max_ratio``, when the
                dataset has it), so no affordable tolerance decides "left" or "stayed";
  unverified    the verification found the verdicts not reproducible (a verdict changed at the
                finer step, or the chaos probe changed one).

A run's class is its verdict only when it is decided and verified; a cell of a map takes the
worst class of its runs (the order above, from safe to unverified, is the order of concern
for safe / left / diverged; undecidable and unverified override them: the cell is not known).
The classes are computed in :mod:`funnel_jax.sweep.classes`, where a sweep that refines its grid
at the boundary reads them too; this module draws them.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from funnel_jax.sweep.classes import CLASSES, cell_outcome, classify, margin  # noqa: F401 (names of this module)

COLORS = ("#1a9850", "#fdae61", "#d73027", "#9e9ac8", "#bdbdbd")


def outcome_counts(df: pd.DataFrame) -> dict[str, int]:
    """How many runs of ``df`` fall in each class."""
    c = classify(df).value_counts()
    return {k: int(c.get(k, 0)) for k in CLASSES}


def outcome_grid(df: pd.DataFrame, x: str, y: str) -> pd.DataFrame:
    """The class index (0 … 4, :data:`CLASSES`) of each (y, x) cell: rows y values, columns x values."""
    d = df.assign(outcome=classify(df))
    g = d.groupby([y, x], observed=True)["outcome"].agg(cell_outcome).unstack(x)
    return g.apply(lambda col: col.map(CLASSES.index, na_action="ignore")).astype(float)  # NaN: no run (a refined grid)


def _cell_edges(v: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around sorted centres v (midpoints; a lone value gets a cell of width 1, a decade if log)."""
    w = np.log10(v) if log else np.asarray(v, float)
    if len(w) == 1:
        e = np.array([w[0] - 0.5, w[0] + 0.5])
    else:
        mid = (w[1:] + w[:-1]) / 2
        e = np.concatenate([[2 * w[0] - mid[0]], mid, [2 * w[-1] - mid[-1]]])
    return 10**e if log else e


def fig_outcome_map(df: pd.DataFrame, x: str, y: str, title: str = "", mark: tuple | None = None,
                    log: bool | tuple[bool, bool] = True, ax=None, grid: pd.DataFrame | None = None):
    """One categorical map of the outcome classes over (x, y); returns the figure.

    Args:
      df: sweep dataset; x, y: swept columns for the axes; mark: a point to mark (e.g. Table 2's gains);
      log: logarithmic axes (one flag, or one per axis); ax: draw into this axes;
      grid: the class index of each cell to draw (rows y, columns x; default :func:`outcome_grid`): a refined
        dataset's, every point of its finest grid (funnel_jax.analysis.maps.refined_outcome_grid).
    """
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    from funnel_jax.analysis.plots import plt

    lx, ly = (log, log) if isinstance(log, bool) else log
    g = outcome_grid(df, x, y) if grid is None else grid
    xs, ys = g.columns.to_numpy(float), g.index.to_numpy(float)
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 5.2), constrained_layout=True)
    else:
        fig = ax.figure
    cmap, norm = ListedColormap(COLORS), BoundaryNorm(np.arange(len(CLASSES) + 1) - 0.5, len(CLASSES))
    ax.pcolormesh(_cell_edges(xs, lx), _cell_edges(ys, ly), np.ma.masked_invalid(g.to_numpy(float)),
                  cmap=cmap, norm=norm, shading="flat")
    ax.set_xscale("log" if lx else "linear")
    ax.set_yscale("log" if ly else "linear")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    counts = outcome_counts(df)
    handles = [Patch(color=c, label=f"{k} ({counts[k]})") for k, c in zip(CLASSES, COLORS)]
    if mark is not None:
        ax.plot(*mark, marker="*", color="cyan", markersize=14, markeredgecolor="k")
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, title="runs")
    ax.set_title(title or f"outcome of {len(df)} runs")
    return fig


def safe_edge(df: pd.DataFrame, along: str, across: str) -> pd.DataFrame:
    """Where the safe region begins along one axis, for each value of the other, with its uncertainty.

    For each value of ``across`` the decided cells (safe, or unsafe: left funnel or diverged) are
    read in increasing ``along``. When every safe cell lies above every unsafe one the region is safe
    *above* an edge bracketed by the last unsafe and the first safe cell; when every safe cell lies
    below, it is safe *below* an edge bracketed by the last safe and the first unsafe cell. Undecidable
    or unverified cells between the two widen the bracket: the edge is somewhere in [lo, hi], and
    ``edge`` is its midpoint (for a logarithmic axis the caller may take the geometric one from lo, hi).

    Returns a DataFrame indexed by ``across`` with columns lo, hi, edge (NaN without an edge),
    safe_side ("above", "below" or ""), n_unknown (undecidable or unverified cells in the bracket,
    or in the whole row without an edge) and state: "edge", "safe throughout", "unsafe throughout"
    or "no edge" (safe and unsafe cells interleave: the region is not one interval along this axis).
    """
    g = outcome_grid(df, along, across)
    safe, unknown = CLASSES.index("safe"), (CLASSES.index("undecidable"), CLASSES.index("unverified"))
    rows = []
    xs = g.columns.to_numpy(float)
    for a, cells in g.iterrows():
        c = cells.to_numpy()
        is_safe, is_unknown = c == safe, np.isin(c, unknown)
        is_unsafe = ~is_safe & ~is_unknown & np.isfinite(c)
        i_safe, i_unsafe = np.flatnonzero(is_safe), np.flatnonzero(is_unsafe)
        if not i_unsafe.size or not i_safe.size:
            state = "unsafe throughout" if i_unsafe.size else ("safe throughout" if i_safe.size else "no edge")
            rows.append((a, np.nan, np.nan, np.nan, "", int(is_unknown.sum()), state))
        elif i_safe[0] > i_unsafe[-1]:  # unsafe … unsafe | safe … safe
            lo, hi = i_unsafe[-1], i_safe[0]
            rows.append((a, xs[lo], xs[hi], (xs[lo] + xs[hi]) / 2, "above", int(is_unknown[lo:hi].sum()), "edge"))
        elif i_safe[-1] < i_unsafe[0]:  # safe … safe | unsafe … unsafe
            lo, hi = i_safe[-1], i_unsafe[0]
            rows.append((a, xs[lo], xs[hi], (xs[lo] + xs[hi]) / 2, "below", int(is_unknown[lo:hi].sum()), "edge"))
        else:
            rows.append((a, np.nan, np.nan, np.nan, "", int(is_unknown.sum()), "no edge"))
    return pd.DataFrame(rows, columns=[across, "lo", "hi", "edge", "safe_side", "n_unknown", "state"]).set_index(across)
