"""Probabilities over the seed axis of a sweep: P(violation), P(divergence), P(converged) per grid point.

A sweep with a ``seed`` axis (sensor noise realisations, ``RunConfig(sensor="noisy")``) runs every
grid point once per seed. Each event is then a binomial count k of n runs, reported as the
estimate k/n with its Wilson score interval (Wilson 1927), which, unlike the normal
approximation, stays inside [0, 1] and is informative at k = 0 or k = n:

    centre = (k + z²/2) / (n + z²),   half-width = z √(k(n - k)/n + z²/4) / (n + z²)

with z = 1.959964 for 95 %. "Safe with probability ≥ 0.95" is read here as the interval's lower
bound ≥ 0.95 (with 16 seeds that needs all 16 safe runs: 16/16 gives a lower bound of 0.806, so
16 seeds can only say P ≥ 0.81; ≥ 73 safe of 73 are needed for a lower bound ≥ 0.95).
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

Z95 = 1.959963984540054  # Φ⁻¹(0.975)

EVENTS = {"violation": "violated", "divergence": "diverged", "converged": "converged"}

__all__ = ["EVENTS", "Z95", "fig_probability_maps", "probability_table", "safe_probability", "wilson"]


def wilson(k, n, z: float = Z95):
    """Wilson score interval of k successes in n trials: (estimate k/n, low, high), elementwise.

    Args:
      k, n: counts (arrays broadcast); n ≥ 1.
      z: the normal quantile (1.96 for 95 %).
    """
    k, n = np.asarray(k, np.float64), np.asarray(n, np.float64)
    z2 = z * z
    centre = (k + z2 / 2) / (n + z2)
    half = z * np.sqrt(np.maximum(k * (n - k) / n, 0.0) + z2 / 4) / (n + z2)
    return k / n, np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def probability_table(df: pd.DataFrame, by: list[str], z: float = Z95) -> pd.DataFrame:
    """Per group of ``by`` (the grid; every other swept column, e.g. seed, is averaged over):
    n, and for each event of :data:`EVENTS` plus ``safe`` (neither violated nor diverged) its count
    ``k_<event>``, estimate ``p_<event>`` and Wilson interval ``lo_<event>``, ``hi_<event>``; for a
    verified sweep also ``n_verified``, ``verified_fraction`` (runs that passed every check) and
    ``n_verdicts_verified`` (runs whose verdicts passed, :func:`funnel_jax.analysis.verdicts_verified`)."""
    flags = pd.DataFrame({e: df[c].astype(bool) for e, c in EVENTS.items()})
    flags["safe"] = ~flags["violation"] & ~flags["divergence"]
    g = flags.groupby([df[b] for b in by])
    n = g.size().rename("n")
    out = [n]
    for e in flags.columns:
        k = g[e].sum().astype(int)
        p, lo, hi = wilson(k.to_numpy(), n.to_numpy(), z)
        out += [k.rename(f"k_{e}"), pd.Series(p, k.index, name=f"p_{e}"), pd.Series(lo, k.index, name=f"lo_{e}"),
                pd.Series(hi, k.index, name=f"hi_{e}")]
    if "verified" in df:  # a verified sweep (funnel_jax.sim.verify): how many of each cell's runs passed
        from funnel_jax.analysis import verdicts_verified

        keys = [df[b] for b in by]
        v, vv = df["verified"].astype(bool).groupby(keys), verdicts_verified(df).groupby(keys)
        out += [v.sum().astype(int).rename("n_verified"), v.mean().rename("verified_fraction"),
                vv.sum().astype(int).rename("n_verdicts_verified")]
    return pd.concat(out, axis=1).reset_index()


def safe_probability(df: pd.DataFrame, by: list[str], level: float = 0.95, z: float = Z95) -> pd.DataFrame:
    """:func:`probability_table` plus ``safe_at_level``: the Wilson lower bound of P(safe) ≥ ``level``."""
    t = probability_table(df, by, z)
    t["safe_at_level"] = t["lo_safe"] >= level
    return t


def min_seeds(level: float = 0.95, z: float = Z95) -> int:
    """Fewest runs, all safe, whose Wilson lower bound reaches ``level``: n/(n + z²) ≥ level."""
    return int(math.ceil(level * z * z / (1.0 - level)))


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around sorted centres v (midpoints; in log10 for a log axis)."""
    v = np.log10(v) if log else v
    mid = (v[1:] + v[:-1]) / 2
    e = np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
    return 10**e if log else e


def fig_probability_maps(df: pd.DataFrame, x: str, y: str, title: str = "", mark: tuple | None = None,
                         log: bool = True, level: float = 0.95):
    """Maps over (x, y) of P(violation), P(divergence), P(converged) over the other axes (the seeds), each cell
    annotated with its Wilson 95 % interval; cells whose lower bound of P(safe) reaches ``level`` are outlined.
    For a verified sweep, cells holding a run whose *verdicts* did not survive verification (a verdict changed at
    the finer step, or the chaos probe added or removed a violation or a divergence:
    :func:`funnel_jax.analysis.verdicts_verified`) are hatched grey: those cells' probabilities depend on the
    integration. The title gives that fraction and the fraction that passed every check (event times too)."""
    from funnel_jax.analysis import hatch_unverified, verdicts_verified, verified_fraction
    from funnel_jax.analysis.plots import plt

    t = probability_table(df, [y, x])
    n_per = int(t["n"].min())
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.2), constrained_layout=True)
    for ax, (e, label, cmap) in zip(axes, [("violation", "P(violation)", "RdYlGn_r"),
                                            ("divergence", "P(divergence)", "RdYlGn_r"),
                                            ("converged", "P(converged)", "RdYlGn")]):
        g = t.pivot(index=y, columns=x, values=f"p_{e}")
        lo = t.pivot(index=y, columns=x, values=f"lo_{e}")
        hi = t.pivot(index=y, columns=x, values=f"hi_{e}")
        xs, ys = g.columns.to_numpy(float), g.index.to_numpy(float)
        mesh = ax.pcolormesh(_edges(xs, log), _edges(ys, log), np.ma.masked_invalid(g.to_numpy(float)), cmap=cmap,
                             vmin=0, vmax=1, shading="flat")
        fig.colorbar(mesh, ax=ax, label=f"{label} (n = {n_per} per cell)")
        if len(xs) * len(ys) <= 100:
            for i, yy in enumerate(ys):
                for j, xx in enumerate(xs):
                    ax.text(xx, yy, f"{lo.iat[i, j]:.2f}–{hi.iat[i, j]:.2f}", ha="center", va="center", fontsize=6)
        safe = t.pivot(index=y, columns=x, values="lo_safe").to_numpy(float) >= level
        for i, yy in enumerate(ys):
            for j, xx in enumerate(xs):
                if safe[i, j]:
                    ax.plot(xx, yy, "s", mfc="none", mec="k", ms=9)
        hatch_unverified(ax, df, x, y, log, check="verdicts")  # nothing without verification columns
        if mark is not None:
            ax.plot(*mark, "w*", ms=14, mec="k")
        if log:
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.set_title(f"{label}, Wilson 95 % interval in each cell")
    checked = (f"\nverdicts verified in {100 * verdicts_verified(df).mean():.1f} % of runs (hatched: a cell with a "
               f"run whose verdict changed at the finer step or under the probe); every check, event times too, "
               f"{100 * verified_fraction(df):.1f} %" if "verified" in df else "")
    fig.suptitle(f"{title}  (□: lower bound of P(safe) ≥ {level:g}){checked}")
    return fig
