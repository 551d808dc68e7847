"""The outcome class of each run of a dataset: safe, left funnel, diverged, undecidable, unverified.

The classes are read from a run's metrics alone, so a sweep can compute them while it runs: a
refined grid (:mod:`funnel_jax.sweep.refine`) splits the cells whose corner runs differ in class.
The maps that draw them are in :mod:`funnel_jax.analysis.outcomes`, which describes the classes.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

CLASSES = ("safe", "left funnel", "diverged", "undecidable", "unverified")


def margin(df: pd.DataFrame) -> pd.DataFrame:
    """The funnel margin 1 − max_t |ξ_i|/ν of each run and its error bar (columns ``margin``, ``margin_err``).

    The error bar is |max_ratio − fine_max_ratio| where the dataset has the finer integration's
    peak ratio, else NaN (not known).
    """
    m = 1.0 - df["max_ratio"].astype(float)
    err = (df["max_ratio"].astype(float) - df["fine_max_ratio"].astype(float)).abs() if "fine_max_ratio" in df \
        else pd.Series(np.nan, index=df.index)
    return pd.DataFrame({"margin": m, "margin_err": err})


def classify(df: pd.DataFrame, min_err: float = 1e-9) -> pd.Series:
    """The outcome class of each run (a categorical Series over :data:`CLASSES`).

    Args:
      df: a sweep dataset (columns violated, diverged, max_ratio; with verification columns
        verdict_changed / chaotic and fine_max_ratio where the sweep had a [verify] table).
      min_err: the smallest error bar a peak ratio is given (rounding), dimensionless.
    """
    violated = df["violated"].astype(bool).to_numpy()
    diverged = df["diverged"].astype(bool).to_numpy()
    out = np.where(violated, CLASSES[1], np.where(diverged, CLASSES[2], CLASSES[0])).astype(object)
    if "max_ratio" not in df:  # no peak ratio recorded: no margin, so no run can be called undecidable
        df = df.assign(max_ratio=np.nan)
    mg = margin(df)
    known = mg["margin_err"].notna().to_numpy()
    close = known & (mg["margin"].abs().to_numpy() <= np.maximum(mg["margin_err"].to_numpy(), min_err))
    # A run that diverged long after a near-touch is decided by the divergence, not by the margin.
    out = np.where(close & ~(diverged & ~violated), CLASSES[3], out)
    if "verdict_changed" in df:
        unstable = df["verdict_changed"].astype(bool).to_numpy()
        if "chaotic" in df:
            unstable = unstable | df["chaotic"].astype(bool).to_numpy()
        out = np.where(unstable & (out != CLASSES[3]), CLASSES[4], out)
    return pd.Series(pd.Categorical(out, categories=CLASSES, ordered=True), index=df.index, name="outcome")


def cell_outcome(classes: pd.Series) -> str:
    """The class a map cell shows for its runs: unverified, then undecidable, then the worst verdict."""
    present = set(classes.astype(str))
    for k in CELL_ORDER:
        if k in present:
            return k
    return CLASSES[0]


# The classes from the one a cell shows first to the one it shows last (cell_outcome).
CELL_ORDER = (CLASSES[4], CLASSES[3], CLASSES[2], CLASSES[1], CLASSES[0])
