"""Paper-style figures for logged runs (Section 5.1 "Simulation A", Figs 3-9 and 13).

Every ``fig_*`` function takes one logged trajectory as a :class:`pandas.DataFrame`
(columns ``t, x, y, psi, u, v, r, x_d, y_d, xi_1, xi_2, nu, tau_u, tau_r, s_1, s_2,
rho_1, rho_2, theta_1_1..theta_1_9, theta_2_1..theta_2_9, zone, err_norm``, SI units)
and returns a :class:`matplotlib.figure.Figure`; :func:`paper_figures` writes
Figs 3-9 as PNG files.

Robustness: a diverged run may end in NaN/inf rows or frozen values. All data
are converted to float with non-finite values replaced by NaN before plotting,
so lines simply stop, and axis limits are computed from finite values only
(an all-NaN column gives an empty panel, never an exception).

Speed: colouring by zone is done with one ``Line2D`` per zone (NaN-masked copies
of the path), so an 18 000-row run renders in well under a second per figure.

Backend: the non-interactive ``Agg`` backend is selected at import unless
``matplotlib.pyplot`` was already imported by the caller (e.g. a notebook with
its inline backend), in which case the caller's backend is left alone.
Nothing here calls ``plt.show``.

This module deliberately imports no other ``funnel_jax`` module.
"""
from __future__ import annotations

import pathlib
import re
import sys
from typing import Mapping, Sequence

import matplotlib

if "matplotlib.pyplot" not in sys.modules:  # headless default; keep a caller's backend
    matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

__all__ = [
    "ZONE_COLOURS",
    "fig_trajectory",
    "fig_heading",
    "fig_errors",
    "fig_controls",
    "fig_internal",
    "fig_theta",
    "fig_rho",
    "fig_error_norms",
    "paper_figures",
]

#: Colour per water-current zone; 0 = currents off / unknown zone.
ZONE_COLOURS = {
    0: "0.35",
    1: "tab:blue",
    2: "tab:orange",
    3: "tab:green",
    4: "tab:red",
}
# zorder 2.5: the dashed reference stays visible on top of a closely tracking path.
_DESIRED_STYLE = dict(color="k", linestyle="--", linewidth=1.2, label="desired", zorder=2.5)
_FUNNEL_COLOUR = "tab:purple"


# --------------------------------------------------------------------------- helpers
def _col(df: pd.DataFrame, name: str) -> np.ndarray:
    """Column ``name`` as a float array with non-finite values replaced by NaN."""
    if name not in df.columns:
        raise KeyError(f"plots: logged DataFrame has no column {name!r}")
    a = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float, copy=True)
    a[~np.isfinite(a)] = np.nan
    return a


def _zones(df: pd.DataFrame) -> np.ndarray:
    """Integer zone per row; missing column or non-finite entries map to 0."""
    if "zone" not in df.columns:
        return np.zeros(len(df), dtype=int)
    z = pd.to_numeric(df["zone"], errors="coerce").to_numpy(dtype=float)
    z = np.where(np.isfinite(z), z, 0.0)
    return z.astype(int)


def _finite_range(*arrays: np.ndarray, pad: float = 0.05, symmetric: bool = False):
    """(lo, hi) over the finite values of ``arrays`` with relative padding, or None."""
    vals = [np.asarray(a, dtype=float).ravel() for a in arrays]
    vals = np.concatenate(vals) if vals else np.empty(0)
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return None
    if symmetric:
        m = float(np.max(np.abs(vals)))
        m = m if m > 0 else 1.0
        return -m * (1 + pad), m * (1 + pad)
    lo, hi = float(vals.min()), float(vals.max())
    span = hi - lo
    if span <= 0:
        span = abs(hi) if hi != 0 else 1.0
    return lo - pad * span, hi + pad * span


def _set_time_limits(ax, t: np.ndarray) -> None:
    rng = _finite_range(t, pad=0.0)
    if rng is not None and rng[1] > rng[0]:
        ax.set_xlim(*rng)


def _set_ylim(ax, *arrays, pad: float = 0.05, symmetric: bool = False) -> None:
    rng = _finite_range(*arrays, pad=pad, symmetric=symmetric)
    if rng is not None:
        ax.set_ylim(*rng)


def _new_figure(nrows: int, ncols: int, figsize, title: str, **kw):
    fig, axes = plt.subplots(nrows, ncols, figsize=figsize, squeeze=False, **kw)
    if title:
        fig.suptitle(title)
    return fig, axes


def _zone_label(z: int, only_zone: bool) -> str:
    if z == 0:
        return "actual" if only_zone else "no current"
    return f"Z{z}"


def _plot_by_zone(ax, xdata: np.ndarray, ydata: np.ndarray, zone: np.ndarray,
                  name: str, linewidth: float = 1.6) -> list:
    """Plot ``ydata`` vs ``xdata`` as one line per zone (NaN-masked, joined at changes).

    Each line gets ``gid = f"{name}_Z{z}"``; where a line is finite its data equal
    the input data, and the union of the lines covers every row.
    """
    lines = []
    present = [int(z) for z in np.unique(zone)]
    only = present == [0]
    for z in present:
        mask = zone == z
        # Also draw the first point of the following zone so that segments join.
        joined = mask.copy()
        joined[1:] |= mask[:-1]
        xs = np.where(joined, xdata, np.nan)
        ys = np.where(joined, ydata, np.nan)
        (ln,) = ax.plot(xs, ys, color=ZONE_COLOURS.get(z, f"C{z % 10}"),
                        linewidth=linewidth, label=_zone_label(z, only))
        ln.set_gid(f"{name}_Z{z}")
        lines.append(ln)
    return lines


def _hull_polygons(x, y, psi, size: float) -> list[np.ndarray]:
    """Isosceles triangles (nose along the heading) centred at (x, y)."""
    # Body-frame outline: nose at +x, stern corners at -x, +-y.
    body = np.array([[1.0, 0.0], [-0.6, 0.45], [-0.35, 0.0], [-0.6, -0.45]]) * size
    polys = []
    for xi, yi, pi in zip(x, y, psi):
        c, s = np.cos(pi), np.sin(pi)
        rot = np.array([[c, -s], [s, c]])
        polys.append(body @ rot.T + np.array([xi, yi]))
    return polys


def _time_panels(df: pd.DataFrame, specs: Sequence[tuple[str, str]], title: str,
                 figsize=(8.0, 5.5)) -> Figure:
    """Stacked panels, one column each, vs t; ``specs`` = [(column, ylabel), ...]."""
    t = _col(df, "t")
    fig, axes = _new_figure(len(specs), 1, figsize, title, sharex=True)
    for ax, (name, ylabel) in zip(axes[:, 0], specs):
        y = _col(df, name)
        (ln,) = ax.plot(t, y, color="tab:blue", linewidth=1.2)
        ln.set_gid(name)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        _set_ylim(ax, y)
        _set_time_limits(ax, t)
    axes[-1, 0].set_xlabel("t [s]")
    fig.align_ylabels(axes[:, 0])
    fig.tight_layout()
    return fig


def _theta_columns(df: pd.DataFrame, axis: int) -> list[str]:
    pat = re.compile(rf"^theta_{axis}_(\d+)$")
    cols = [(int(m.group(1)), c) for c in df.columns
            if isinstance(c, str) and (m := pat.match(c))]
    return [c for _, c in sorted(cols)]


# --------------------------------------------------------------------------- figures
def fig_trajectory(df: pd.DataFrame, title: str = "", n_hulls: int = 15) -> Figure:
    """Desired and actual paths in the x-y plane, coloured by current zone.

    Shows the reference (x_d, y_d) dashed, the actual path (x, y) with one colour
    per water-current zone Z1..Z4 (grey when currents are off), the start point,
    and small hull triangles pointing along the heading psi about every
    1/``n_hulls`` of the run; equal aspect. Mirrors Fig. 3 ("Trajectories of the
    mobile robot").
    """
    x, y, psi = _col(df, "x"), _col(df, "y"), _col(df, "psi")
    xd, yd = _col(df, "x_d"), _col(df, "y_d")
    zone = _zones(df)
    fig, axes = _new_figure(1, 1, (7.5, 6.5), title)
    ax = axes[0, 0]

    (ld,) = ax.plot(xd, yd, **_DESIRED_STYLE)
    ld.set_gid("desired")
    _plot_by_zone(ax, x, y, zone, "actual")

    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    if ok.size:
        i0 = ok[0]
        (ls,) = ax.plot([x[i0]], [y[i0]], linestyle="none", marker="o", markersize=7,
                        markerfacecolor="w", markeredgecolor="k", label="start",
                        zorder=4)
        ls.set_gid("start")

    good = np.flatnonzero(np.isfinite(x) & np.isfinite(y) & np.isfinite(psi))
    if good.size and n_hulls > 0:
        pick = good[np.unique(np.linspace(0, good.size - 1, n_hulls + 1).round().astype(int))]
        rng_x = _finite_range(x, xd, pad=0.0)
        rng_y = _finite_range(y, yd, pad=0.0)
        span = max(rng_x[1] - rng_x[0], rng_y[1] - rng_y[0])
        size = 0.025 * span if span > 0 else 1.0
        polys = _hull_polygons(x[pick], y[pick], psi[pick], size)
        faces = [ZONE_COLOURS.get(int(zone[i]), "0.5") for i in pick]
        hulls = PolyCollection(polys, facecolors=faces, edgecolors="k",
                               linewidths=0.8, zorder=3)
        hulls.set_gid("hulls")
        ax.add_collection(hulls)

    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    # Autoscaling ignores NaN (inf was turned into NaN), so limits come from finite data.
    ax.autoscale_view()
    fig.tight_layout()
    return fig


def fig_heading(df: pd.DataFrame, title: str = "", unwrap: bool = False) -> Figure:
    """Heading angle psi in DEGREES vs time, coloured by current zone.

    ``psi`` is plotted as logged (not wrapped); ``unwrap=True`` removes 2π jumps
    first (NaN rows are skipped). Mirrors Fig. 4 ("Heading angle of the mobile
    robot"), which is colour-coded by zone like Fig. 3.
    """
    t, psi = _col(df, "t"), _col(df, "psi")
    if unwrap:
        ok = np.isfinite(psi)
        psi = psi.copy()
        psi[ok] = np.unwrap(psi[ok])
    deg = np.degrees(psi)
    fig, axes = _new_figure(1, 1, (8.0, 4.0), title)
    ax = axes[0, 0]
    _plot_by_zone(ax, t, deg, _zones(df), "psi", linewidth=1.3)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"heading $\psi$ [deg]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    _set_ylim(ax, deg)
    _set_time_limits(ax, t)
    fig.tight_layout()
    return fig


def fig_errors(df: pd.DataFrame, title: str = "", zoom_fraction: float = 0.8) -> Figure:
    """Body-frame tracking errors xi_1, xi_2 inside the funnel ±nu.

    2x2 grid: rows xi_1 (surge axis) and xi_2 (sway axis); left column the full
    run with the funnel ±nu shaded, right column the last ``zoom_fraction`` of the
    run with a tight y-range (set by the larger of |xi| and nu there) so the small
    steady-state error stays visible next to the 25 m initial funnel. Mirrors
    Fig. 5 ("Error evolution in the proposed funnel control").
    """
    t, nu = _col(df, "t"), _col(df, "nu")
    fig, axes = _new_figure(2, 2, (11.0, 6.5), title, sharex="col")
    trng = _finite_range(t, pad=0.0)
    if trng is not None:
        t_zoom = trng[0] + (1.0 - zoom_fraction) * (trng[1] - trng[0])
    else:
        t_zoom = np.nan
    in_zoom = np.isfinite(t) & (t >= t_zoom)
    pct = int(round(100 * zoom_fraction))

    for row, (name, sym) in enumerate([("xi_1", r"\xi_1"), ("xi_2", r"\xi_2")]):
        xi = _col(df, name)
        for c, ax in enumerate(axes[row]):
            ax.fill_between(t, -nu, nu, color=_FUNNEL_COLOUR, alpha=0.12, linewidth=0)
            (lu,) = ax.plot(t, nu, color=_FUNNEL_COLOUR, linewidth=1.0,
                            label=r"funnel $\pm\nu$")
            (ll,) = ax.plot(t, -nu, color=_FUNNEL_COLOUR, linewidth=1.0)
            lu.set_gid("funnel_upper")
            ll.set_gid("funnel_lower")
            (lx,) = ax.plot(t, xi, color="tab:blue", linewidth=1.1, label=f"${sym}$")
            lx.set_gid(name)
            ax.axhline(0.0, color="k", linewidth=0.5, alpha=0.5)
            ax.grid(True, alpha=0.3)
            if c == 0:
                ax.set_ylabel(f"${sym}$ [m]")
                _set_ylim(ax, xi, nu, -nu, pad=0.05)
                _set_time_limits(ax, t)
            else:
                _set_ylim(ax, xi[in_zoom], nu[in_zoom], pad=0.15, symmetric=True)
                if trng is not None and trng[1] > t_zoom:
                    ax.set_xlim(t_zoom, trng[1])
            if row == 0:
                ax.set_title("full run" if c == 0 else f"last {pct} % of run (zoom)",
                             fontsize="medium")
                ax.legend(loc="upper right", fontsize="small")
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    fig.align_ylabels(axes[:, 0])
    fig.tight_layout()
    return fig


def fig_controls(df: pd.DataFrame, title: str = "") -> Figure:
    """Control inputs vs time: surge force tau_u (top) and yaw moment tau_r (bottom).

    Mirrors Fig. 6 ("Control signals exerting to robot's actuators").
    """
    return _time_panels(df, [("tau_u", r"$\tau_u$ [N]"), ("tau_r", r"$\tau_r$ [N m]")],
                        title)


def fig_internal(df: pd.DataFrame, title: str = "") -> Figure:
    """Internal dynamics vs time: surge speed u (top) and yaw rate r (bottom).

    Plots the logged surge speed ``u``; the paper plots the current-relative
    surge speed u_r, which equals u when currents are off. Mirrors Fig. 7
    ("Internal behavior of the system").
    """
    return _time_panels(df, [("u", r"surge speed $u$ [m/s]"),
                             ("r", r"yaw rate $r$ [rad/s]")], title)


def fig_theta(df: pd.DataFrame, title: str = "") -> Figure:
    """Fuzzy-estimator weights θ̂ vs time, one panel per task-space axis.

    Top: the 9 rule weights theta_1_1..theta_1_9 of axis 1 (x / surge); bottom:
    theta_2_1..theta_2_9 of axis 2 (y / sway), eq (20). Mirrors Fig. 8
    ("Adaption parameters of the fuzzy estimators").
    """
    t = _col(df, "t")
    fig, axes = _new_figure(2, 1, (9.0, 6.5), title, sharex=True)
    for i, ax in enumerate(axes[:, 0], start=1):
        cols = _theta_columns(df, i)
        if not cols:
            raise KeyError(f"plots: logged DataFrame has no theta_{i}_* columns")
        data = []
        cmap = plt.get_cmap("tab10")
        for k, name in enumerate(cols):
            j = name.rsplit("_", 1)[1]
            y = _col(df, name)
            data.append(y)
            (ln,) = ax.plot(t, y, color=cmap(k % 10), linewidth=1.0,
                            label=rf"$\hat\theta_{{{i},{j}}}$")
            ln.set_gid(name)
        ax.set_ylabel(rf"$\hat\theta_{{{i},j}}$ [-]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small",
                  ncol=1, frameon=False)
        _set_ylim(ax, *data)
        _set_time_limits(ax, t)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def fig_rho(df: pd.DataFrame, title: str = "") -> Figure:
    """Robust-bound estimates rho_1, rho_2 (ρ̂, eq 21) vs time on one axis.

    Mirrors Fig. 9 ("Adaption parameter of the robust control").
    """
    t = _col(df, "t")
    fig, axes = _new_figure(1, 1, (8.0, 4.0), title)
    ax = axes[0, 0]
    data = []
    for i, colour in ((1, "tab:blue"), (2, "tab:orange")):
        y = _col(df, f"rho_{i}")
        data.append(y)
        (ln,) = ax.plot(t, y, color=colour, linewidth=1.2, label=rf"$\hat\rho_{i}$")
        ln.set_gid(f"rho_{i}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\hat\rho_i$ [-]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    _set_ylim(ax, *data)
    _set_time_limits(ax, t)
    fig.tight_layout()
    return fig


def fig_error_norms(runs: Mapping[str, pd.DataFrame], title: str = "",
                    floor: float = 1e-4) -> Figure:
    """Tracking-error norm ‖ξ‖ vs time for several named runs on a log y-axis.

    Uses column ``err_norm`` (or sqrt(xi_1² + xi_2²) if it is absent), clipped
    below at ``floor`` metres so exact zeros stay on the log scale; the legend
    uses the dict keys. Mirrors Fig. 13 ("Comparison of the two norm errors of
    the proposed and gradient-descent based control").
    """
    fig, axes = _new_figure(1, 1, (8.0, 4.5), title)
    ax = axes[0, 0]
    all_t, all_e = [], []
    for k, (name, df) in enumerate(runs.items()):
        t = _col(df, "t")
        if "err_norm" in df.columns:
            e = _col(df, "err_norm")
        else:
            e = np.hypot(_col(df, "xi_1"), _col(df, "xi_2"))
        e = np.where(np.isfinite(e), np.maximum(e, floor), np.nan)
        (ln,) = ax.plot(t, e, color=f"C{k % 10}", linewidth=1.2, label=str(name))
        ln.set_gid(f"err_norm:{name}")
        all_t.append(t)
        all_e.append(e)
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\|\xi\|$ [m]")
    ax.grid(True, which="both", alpha=0.3)
    if runs:
        ax.legend(loc="best", fontsize="small")
        _set_time_limits(ax, np.concatenate(all_t))
        e = np.concatenate(all_e)
        e = e[np.isfinite(e)]
        if e.size:
            lo, hi = float(e.min()), float(e.max())
            ax.set_ylim(lo / 1.5, hi * 1.5 if hi > lo else lo * 10)
    fig.tight_layout()
    return fig


_PAPER_FIGS = (
    ("fig3_trajectory", fig_trajectory),
    ("fig4_heading", fig_heading),
    ("fig5_errors", fig_errors),
    ("fig6_controls", fig_controls),
    ("fig7_internal", fig_internal),
    ("fig8_theta", fig_theta),
    ("fig9_adaptive_bound", fig_rho),
)


def paper_figures(df: pd.DataFrame, outdir, prefix: str = "", title: str = "",
                  dpi: int = 120) -> list[pathlib.Path]:
    """Write the Simulation-A figure set (Figs 3-9) for one run as PNG files.

    Files are ``{prefix}fig3_trajectory.png``, ``fig4_heading``, ``fig5_errors``,
    ``fig6_controls``, ``fig7_internal``, ``fig8_theta``, ``fig9_adaptive_bound``
    in ``outdir`` (created if needed); each figure is closed after saving.
    Figures 7-9 show the funnel law's signals (S, Ṡ, z, θ̂, ρ̂); for a controller that
    logs none of them they are left out. Returns the paths written, in that order.
    """
    out = pathlib.Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    law_specific = {"fig7_internal": "s_1", "fig8_theta": "theta_1_1", "fig9_adaptive_bound": "rho_1"}
    for stem, fn in _PAPER_FIGS:
        if stem in law_specific and law_specific[stem] not in df.columns:
            continue  # another controller's log: no funnel-law signals to draw
        fig = fn(df, title=title)
        path = out / f"{prefix}{stem}.png"
        try:
            fig.savefig(path, dpi=dpi)
        finally:
            plt.close(fig)
        paths.append(path)
    return paths
