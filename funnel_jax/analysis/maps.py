"""Sweep-dataset analysis: pivoted maps of a metric over two swept parameters, and their figures."""
from __future__ import annotations

import numpy as np
import pandas as pd

from funnel_jax.sweep.execute import load_dataset

__all__ = ["dataset_or_run", "fig_gain_maps", "fig_map", "fig_refined_maps", "fig_safe_initial_conditions",
           "funnel_start_region", "grid", "hatch_unverified", "load_dataset", "refine_comparison",
           "refined_outcome_grid", "run_cells", "safe_fraction", "shrink_spec", "verdicts_verified",
           "verified_fraction", "verified_only_rows", "write_refine_comparison"]


def grid(df: pd.DataFrame, x: str, y: str, value: str, agg: str = "mean") -> pd.DataFrame:
    """``value`` pivoted over the swept columns (rows = y, columns = x), aggregated by ``agg``.

    Booleans aggregate to fractions (e.g. the fraction of runs that violated the funnel).
    """
    v = df[value].astype(float) if df[value].dtype == bool else df[value]
    return v.groupby([df[y], df[x]]).agg(agg).unstack(x)  # keeps all-NaN cells (pivot_table drops them)


def safe_fraction(df: pd.DataFrame, by: list[str], verified_only: bool = False) -> pd.DataFrame:
    """Fraction of runs that stayed inside the funnel and did not diverge, grouped by ``by``.

    verified_only: count only the runs whose verification passed (:func:`verified_only_rows`); the
    column ``n_runs`` says how many each group kept.
    """
    if verified_only:
        df = verified_only_rows(df)
    safe = ~df["violated"] & ~df["diverged"]
    g = safe.groupby([df[b] for b in by])
    return pd.concat([g.mean().rename("safe_fraction"), g.size().rename("n_runs")], axis=1).reset_index()


def verified_only_rows(df: pd.DataFrame) -> pd.DataFrame:
    """The rows whose verification passed (verify_status == "verified"; funnel_jax.sim.verify)."""
    if "verified" not in df:
        raise ValueError("the dataset has no verification columns (run its sweep with a [verify] table)")
    return df[df["verified"].astype(bool)]


def verified_fraction(df: pd.DataFrame, by: list[str] | None = None):
    """Fraction of verified runs: one number, or per group of ``by`` (a DataFrame)."""
    if "verified" not in df:
        raise ValueError("the dataset has no verification columns (run its sweep with a [verify] table)")
    v = df["verified"].astype(float)
    if not by:
        return float(v.mean())
    return v.groupby([df[b] for b in by]).mean().rename("verified_fraction").reset_index()


def verdicts_verified(df: pd.DataFrame) -> pd.Series:
    """Runs whose verdicts survived verification, whatever their event times did (bool per row).

    A run passes when its violated, diverged and converged verdicts are the same at the finer
    integration (not ``verdict_changed``) and the chaos probe neither adds nor removes a violation
    or a divergence (its time shift is finite). This is the check a probability map over noise
    seeds needs: it counts verdicts, and under noise an event time (above all the convergence
    time, the last exit from the ε band) is a random variable that no step reproduces run by run.
    The probe's converged verdict is not recorded in the columns and is not checked here.
    """
    if "verdict_changed" not in df:
        raise ValueError("the dataset has no verification columns (run its sweep with a [verify] table)")
    ok = ~df["verdict_changed"].astype(bool)
    for t in ("first_violation_time", "divergence_time"):
        if f"chaos_{t}_shift" in df:
            ok &= ~np.isinf(df[f"chaos_{t}_shift"].astype(float))
    return ok.rename("verdicts_verified")


def hatch_unverified(ax, df: pd.DataFrame, x: str, y: str, log: bool | tuple[bool, bool] = True,
                     check: str = "verified"):
    """Hatch the cells of a map over (x, y) that hold a run whose verification did not pass.

    A cell whose failing runs are all *time not settled* (the escalating check: the verdicts held at
    every rung tried, an event time moved with the step to the last; funnel_jax.sim.verify) is
    cross-hatched, so the map shows that class apart: its colour (the verdict) holds, its time does
    not. Every other failing cell is hatched grey. log: logarithmic cell edges, for both axes or
    (x, y). check: "verified" (every check of funnel_jax.sim.verify) or "verdicts"
    (:func:`verdicts_verified` only). Returns the PatchCollection of the grey cells (None when the
    dataset has no verification columns); the cross-hatched ones are a second collection of ``ax``
    labelled "time not settled".
    """
    if "verified" not in df:
        return None
    if check not in ("verified", "verdicts"):
        raise ValueError(f"check={check!r} must be 'verified' or 'verdicts'")
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    logx, logy = (log, log) if isinstance(log, bool) else log
    if check == "verdicts":
        df = df.assign(verified=verdicts_verified(df))
        unsettled = pd.Series(False, index=df.index)
    else:
        unsettled = (df["verify_status"] == "time not settled") if "verify_status" in df \
            else pd.Series(False, index=df.index)
    other = ~df["verified"].astype(bool) & ~unsettled
    d = df.assign(_other=other.astype(float), _unsettled=unsettled.astype(float))
    g_other, g_unsettled = grid(d, x, y, "_other", agg="max"), grid(d, x, y, "_unsettled", agg="max")
    xe, ye = _edges(g_other.columns.to_numpy(float), logx), _edges(g_other.index.to_numpy(float), logy)

    def cells(mask):
        return [Rectangle((xe[j], ye[i]), xe[j + 1] - xe[j], ye[i + 1] - ye[i]) for i, j in np.argwhere(mask)]

    bad = g_other.to_numpy(float) > 0
    coll = PatchCollection(cells(bad), facecolor=(0.5, 0.5, 0.5, 0.35), edgecolor="0.2", hatch="///", linewidth=0.0)
    ax.add_collection(coll)
    only_unsettled = (g_unsettled.to_numpy(float) > 0) & ~bad
    if only_unsettled.any():
        cross = PatchCollection(cells(only_unsettled), facecolor="none", edgecolor="0.1", hatch="xx", linewidth=0.0,
                                label="time not settled")
        ax.add_collection(cross)
    return coll


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    v = np.log10(v) if log else v
    mid = (v[1:] + v[:-1]) / 2
    e = np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
    return 10**e if log else e


def fig_gain_maps(df: pd.DataFrame, x: str = "k1", y: str = "k2", title: str = "", mark: tuple | None = None,
                  log: bool = True):
    """Maps over (x, y): the outcome of each cell, first violation time, divergence time, and chattering.

    The first panel is the categorical outcome map of :mod:`funnel_jax.analysis.outcomes` (safe,
    left the funnel, diverged, undecidable, unverified): one panel says whether a cell is safe, so
    a run that diverges without leaving the funnel is never painted safe. The time maps stand
    beside it, and, where the dataset has the column (``tau_u_tv_rate``, funnel_jax.sim.metrics), a
    fourth panel of τ_u's total variation per second, on a log scale: how hard the law chatters (the
    paper's robust term ρ̂ sign(z), eq 19, switches τ at the step's rate). Cells holding a run whose
    verification did not pass are hatched on every panel; cells whose runs are *time not settled* are
    cross-hatched (:func:`hatch_unverified`).
    A dataset without verification columns (no ``[verify]`` table) is labelled *not checked*, in
    the legend and the title, instead of showing zero undecidable and unverified runs.

    Args:
      df: sweep dataset (one row per run).
      x, y: swept columns for the axes.
      title: figure title (e.g. the spec name).
      mark: (x, y) point to mark, e.g. Table 2's gains.
      log: logarithmic axes.
    """
    from funnel_jax.analysis.outcomes import fig_outcome_map
    from funnel_jax.analysis.plots import plt  # headless by default, keeps a notebook's backend

    panels = [
        ("first_violation_time", "first violation time [s]\n(white: never)", "viridis", None,
         "no run violated the funnel"),
        ("divergence_time", "divergence time [s]\n(white: never)", "magma", None, "no run diverged"),
    ]
    if "tau_u_tv_rate" in df:
        panels.append(("tau_u_tv_rate", "chattering: total variation of τ_u\nper second [N/s] (log)", "cividis",
                       "log", None))
    fig, axes = plt.subplots(1, 1 + len(panels), figsize=(5.7 * (1 + len(panels)), 4.8), constrained_layout=True)
    verified = "verified" in df
    fig_outcome_map(df, x, y, title="outcome (worst run of each cell)", log=log, ax=axes[0])
    for ax, (col, label, cmap, lim, never) in zip(axes[1:], panels):
        g = grid(df, x, y, col)
        xs, ys = g.columns.to_numpy(float), g.index.to_numpy(float)
        data = np.ma.masked_invalid(g.to_numpy(float))
        if never is not None and data.mask.all():  # no event anywhere: say so, no colour bar of an empty range
            ax.pcolormesh(_edges(xs, log), _edges(ys, log), np.zeros(data.shape), cmap="Greys", vmin=0, vmax=1,
                          shading="flat")
            ax.text(0.5, 0.5, never, transform=ax.transAxes, ha="center", va="center", fontsize=12,
                    bbox={"facecolor": "white", "edgecolor": "0.6"})
            ax.set_title(label.split("\n")[0], fontsize=10)
        else:
            if lim == "log":
                from matplotlib.colors import LogNorm

                pos = data[data > 0]
                kw = {"norm": LogNorm(vmin=float(pos.min()), vmax=float(pos.max()))} if pos.size else {}
            else:
                kw = {"vmin": lim[0], "vmax": lim[1]} if lim else {}
            mesh = ax.pcolormesh(_edges(xs, log), _edges(ys, log), data, cmap=cmap, shading="flat", **kw)
            fig.colorbar(mesh, ax=ax, label=label)
        if mark is not None:
            ax.plot(*mark, marker="*", color="cyan", markersize=14, markeredgecolor="k", label="Table 2")
            ax.legend(loc="upper right", fontsize=8)
    if mark is not None:  # the outcome panel's legend is its classes: the point gets no entry there
        axes[0].plot(*mark, marker="*", color="cyan", markersize=14, markeredgecolor="k")
    for ax in axes:
        if verified:  # cells with an unverified run: hatched grey (funnel_jax.sim.verify)
            hatch_unverified(ax, df, x, y, log)
        if log:
            from matplotlib.ticker import NullFormatter, ScalarFormatter

            ax.set_xscale("log")
            ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis):
                axis.set_major_formatter(ScalarFormatter())
                axis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(x)
        ax.set_ylabel(y)
    if verified:
        n_unsettled = int((df["verify_status"] == "time not settled").sum()) if "verify_status" in df else 0
        crossed = f"; crossed: time not settled, {n_unsettled} runs" if n_unsettled else ""
        title = (title + "; " if title else "") + (f"verified {100 * verified_fraction(df):.1f} % of runs "
                                                   f"(hatched: a cell with a run not verified{crossed})")
    else:
        _say_not_checked(axes[0], len(df))
        title = (title + "; " if title else "") + "not checked (no [verify] table: one integration, no finer one)"
    if title:
        fig.suptitle(title)
    return fig


def refined_outcome_grid(df: pd.DataFrame, x: str, y: str, geom, by: list[str]) -> pd.DataFrame:
    """The class index (0 … 4) of every point of a refined dataset's finest grid over (x, y): rows y, columns x.

    Each slice (a combination of the values of ``by``, the swept columns not refined) is filled first
    (funnel_jax.sweep.refine.fine_classes: a point not run takes the class of the unsplit cell around it);
    a point then shows the worst class over the slices and over a third refined axis, as a grid cell shows
    the worst of its runs (funnel_jax.analysis.outcomes.cell_outcome). ``geom``: the dataset's
    :class:`funnel_jax.sweep.refine.Geometry`.
    """
    from funnel_jax.sweep.refine import fine_classes, worst

    if x not in geom.axes or y not in geom.axes or x == y:
        raise ValueError(f"x = {x!r}, y = {y!r}: a refined map is drawn over two of its refined axes "
                         f"({', '.join(geom.axes)})")
    lattices = np.stack(list(fine_classes(df, geom, by).values()))  # (slices, N_1, …, N_D)
    ix, iy = geom.axes.index(x), geom.axes.index(y)
    other = tuple(k + 1 for k in range(len(geom.axes)) if k not in (ix, iy))
    w = worst(lattices, axis=(0, *other))  # the two axes left, in the geometry's order
    w = w.T if ix < iy else w  # rows y, columns x
    return pd.DataFrame(w, index=pd.Index(geom.fine[iy], name=y), columns=pd.Index(geom.fine[ix], name=x))


def run_cells(df: pd.DataFrame, x: str, y: str, geom, value: str | None = None):
    """Each run's cell at its level over (x, y): (x0, x1, y0, y1, mean ``value``, level) per distinct cell.

    A run of level ℓ stands for a cell 2^(levels − ℓ) finest-grid steps wide, centred on it (half-steps
    in log on a logspace axis); runs of the same level at the same (x, y) — other slices — share a cell,
    whose value is their mean. Sorted coarse first, so that drawn in order the finer cells lie on top.
    """
    from funnel_jax.sweep.plan import LEVEL, index_column

    cols = [LEVEL, index_column(x), index_column(y)]
    v = (df[value].astype(float) if value is not None else pd.Series(np.nan, index=df.index)).rename("_value")
    g = v.groupby([df[c] for c in cols]).mean().reset_index().sort_values(cols, kind="stable")
    out = {"level": g[LEVEL].to_numpy(), "value": g["_value"].to_numpy(float)}
    for axis, name in ((x, "x"), (y, "y")):
        k = geom.axes.index(axis)
        f, lg = geom.fine[k], geom.log[k]
        w = np.log10(f) if lg else f
        dw = (w[-1] - w[0]) / (len(w) - 1)
        h = (1 << (geom.levels - out["level"])) / 2.0
        p = g[index_column(axis)].to_numpy(float)
        lo, hi = w[0] + (p - h) * dw, w[0] + (p + h) * dw
        out[name + "0"], out[name + "1"] = (10**lo, 10**hi) if lg else (lo, hi)
    return pd.DataFrame(out)


def _draw_cells(ax, cells: pd.DataFrame, cmap, norm=None, **kw):
    """The cells of :func:`run_cells` as one PatchCollection coloured by their value (NaN white)."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    rects = [Rectangle((a, c), b - a, d - c) for a, b, c, d in cells[["x0", "x1", "y0", "y1"]].to_numpy()]
    coll = PatchCollection(rects, cmap=cmap, norm=norm, linewidth=0.0, **kw)
    coll.set_array(np.ma.masked_invalid(cells["value"].to_numpy(float)))
    ax.add_collection(coll)
    return coll


def _leaf_outlines(ax, df: pd.DataFrame, x: str, y: str, geom, by: list[str]) -> None:
    """Thin outlines of the cells that were not split, at their own size (each slice's; 2-D refinements)."""
    from matplotlib.collections import LineCollection

    from funnel_jax.sweep.plan import index_column
    from funnel_jax.sweep.refine import leaf_cells

    if len(geom.axes) != 2:
        return
    ix, iy = geom.axes.index(x), geom.axes.index(y)
    fx, fy = geom.fine[ix], geom.fine[iy]
    segs = set()
    groups = df.groupby(list(by)).indices if by else {(): np.arange(len(df))}
    for sel in groups.values():
        ran = np.zeros(geom.shape, dtype=bool)
        ran[tuple(df[[index_column(a) for a in geom.axes]].to_numpy(np.int64)[sel].T)] = True
        for level, corners in leaf_cells(ran, geom.levels):
            s = 1 << (geom.levels - level)
            for c in corners:
                a, b = int(c[ix]), int(c[iy])
                segs.update({((a, b), (a + s, b)), ((a, b), (a, b + s)), ((a + s, b), (a + s, b + s)),
                             ((a, b + s), (a + s, b + s))})
    lines = [[(fx[p], fy[q]), (fx[r], fy[t])] for (p, q), (r, t) in sorted(segs)]
    ax.add_collection(LineCollection(lines, colors="0.15", linewidths=0.3, alpha=0.5))


def fig_refined_maps(df: pd.DataFrame, x: str, y: str, geom, by: list[str], title: str = "",
                     mark: tuple | None = None, log: bool = True):
    """:func:`fig_gain_maps` for a refined dataset: the outcome on its finest grid, the times at each run's level.

    The outcome panel fills every point of the finest grid (:func:`refined_outcome_grid`) and outlines
    the cells that were not split at their own size; the time panels draw each run as the cell of its
    level (:func:`run_cells`), finer levels on top. Cells with a run whose verification did not pass are
    hatched at that run's level. ``geom``: the dataset's Geometry (:func:`funnel_jax.sweep.refine.Geometry`,
    kept in its manifest); ``by``: its swept columns that are not refined.
    """
    from funnel_jax.analysis.outcomes import fig_outcome_map
    from funnel_jax.analysis.plots import plt

    fig, axes = plt.subplots(1, 3, figsize=(17, 4.8), constrained_layout=True)
    g = refined_outcome_grid(df, x, y, geom, by)
    fig_outcome_map(df, x, y, title=f"outcome on the finest grid ({g.shape[1]} × {g.shape[0]}; worst over "
                    f"{', '.join(by) or 'runs'})", log=log, ax=axes[0], grid=g)
    _leaf_outlines(axes[0], df, x, y, geom, by)
    for ax, (col, label, cmap) in zip(axes[1:], (("first_violation_time", "first violation time [s]", "viridis"),
                                                  ("divergence_time", "divergence time [s]", "magma"))):
        cells = run_cells(df, x, y, geom, col)
        vals = cells["value"].to_numpy(float)
        cm = plt.get_cmap(cmap).with_extremes(bad="white")
        if np.isfinite(vals).any():
            from matplotlib.colors import Normalize

            coll = _draw_cells(ax, cells, cm, Normalize(np.nanmin(vals), np.nanmax(vals)))
            fig.colorbar(coll, ax=ax, label=label + "\n(white: never)")
        else:
            _draw_cells(ax, cells, cm)
            ax.text(0.5, 0.5, f"no run: {label.split(' [')[0]}", transform=ax.transAxes, ha="center", va="center",
                    bbox={"facecolor": "white", "edgecolor": "0.6"})
        ax.set_title(f"{label.split(' [')[0]}, each run at its level")
    lims = (g.columns.to_numpy(float), g.index.to_numpy(float))
    for ax in axes:
        if "verified" in df:
            bad = df[~df["verified"].astype(bool)]
            if len(bad):
                _draw_cells(ax, run_cells(bad, x, y, geom), None, facecolor=(0.5, 0.5, 0.5, 0.35), edgecolor="0.2",
                            hatch="///")
        if log:
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_xlim(_edges(lims[0], log)[[0, -1]])
        ax.set_ylim(_edges(lims[1], log)[[0, -1]])
        if mark is not None:
            ax.plot(*mark, marker="*", color="cyan", markersize=14, markeredgecolor="k")
        ax.set_xlabel(x)
        ax.set_ylabel(y)
    levels = df["level"].value_counts().sort_index()
    runs = ", ".join(f"{int(n)} at level {lv}" for lv, n in levels.items())
    full = int(np.prod(geom.shape)) * max(1, len(df.groupby(list(by)).indices) if by else 1)
    note = f"refined: {len(df)} runs ({runs}) for an effective {g.shape[1]} × {g.shape[0]} ({full} runs uniform)"
    if "verified" not in df:
        _say_not_checked(axes[0], len(df))
    fig.suptitle((title + "; " if title else "") + note)
    return fig


NOT_CHECKED = "not checked"


def _say_not_checked(ax, n_runs: int) -> None:
    """Relabel an outcome legend for a dataset without verification columns: its runs are *not checked*.

    Without a finer integration no run can be found undecidable or unverified, so those two entries
    (each "(0)") would read as a result; they become one entry saying that none of the runs was checked.
    """
    from matplotlib.patches import Patch

    from funnel_jax.analysis.outcomes import CLASSES

    legend = ax.get_legend()
    if legend is None:
        return
    keep = [(h, t.get_text()) for h, t in zip(legend.legend_handles, legend.get_texts())
            if not t.get_text().startswith((CLASSES[3], CLASSES[4]))]
    handles = [h for h, _ in keep] + [Patch(facecolor="white", edgecolor="0.4", hatch="..")]
    labels = [t for _, t in keep] + [f"{NOT_CHECKED} ({n_runs}):\nno [verify] table"]
    ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, title="runs")


def shrink_spec(spec, max_per_axis: int = 3, tf: float | None = 2.0):
    """A small version of a sweep spec (a few values per axis, short horizon) for quick looks and CI."""
    import dataclasses

    from funnel_jax.sweep.spec import Axis

    axes = []
    for a in spec.axes:
        idx = np.unique(np.linspace(0, len(a.values) - 1, min(max_per_axis, len(a.values))).round().astype(int))
        axes.append(Axis(a.names, a.values[idx]))
    cfg = spec.cfg if tf is None else spec.cfg.replace(tf=min(tf, spec.cfg.tf), log_interval=min(tf, spec.cfg.tf))
    verify = spec.verify
    if verify is not None:  # the probes that fall inside the shorter horizon (the one at t = 0 at least)
        inside = tuple(t for t in verify.chaos_times if t < cfg.tf) or (0.0,)
        verify = dataclasses.replace(verify, chaos_times=inside)
    # a refined spec shrinks to a plain grid of a few of its coarse values
    return dataclasses.replace(spec, axes=tuple(axes), cfg=cfg, name=spec.name + "-small", refine=None,
                               verify=verify, text=spec.text + f"\n# shrunk: {max_per_axis} per axis, tf = {cfg.tf}\n")


def dataset_or_run(spec_path, results="results", small: bool = False, log=print) -> tuple[pd.DataFrame, str]:
    """The dataset of a sweep spec from ``results/<name>/``, running the spec when it is missing.

    With ``small`` (or when the full dataset is missing and running it would be long) a shrunk
    version is run into a temporary directory instead. Returns (dataset, description of its origin).
    """
    import pathlib
    import tempfile

    from funnel_jax.sweep import parse_spec, run_sweep
    from funnel_jax.sweep.execute import n_chunks

    spec_path = pathlib.Path(spec_path)
    spec = parse_spec(spec_path.read_text(), default_name=spec_path.stem)
    full = pathlib.Path(results) / spec.name
    complete = full.exists() and len(list(full.glob("chunk-*.parquet"))) == n_chunks(spec)
    if complete and not small:
        return load_dataset(full), f"{spec_path.name}: {full} ({spec.n_runs} runs, tf = {spec.cfg.tf:g} s)"
    tiny = shrink_spec(spec)
    out = pathlib.Path(tempfile.mkdtemp(prefix="funnel-jax-")) / tiny.name
    log(f"{spec.name}: running a small version ({tiny.n_runs} runs, tf = {tiny.cfg.tf:g} s) into {out}")
    run_sweep(tiny, out)
    return load_dataset(out), f"{spec_path.name} SHRUNK to {tiny.n_runs} runs, tf = {tiny.cfg.tf:g} s (small data)"


def funnel_start_region(psi0: float, rho0: float, lookahead: float = 0.0, p_d0=(0.0, 0.0)) -> np.ndarray:
    """Corners (5, 2) of the initial positions with |ξ_i(0)| < ϱ0: a square of side 2ϱ0 rotated by ψ0."""
    c, s = np.cos(psi0), np.sin(psi0)
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]], dtype=float) * rho0  # in ξ coordinates
    rot = np.array([[c, -s], [s, c]])
    return (rot @ corners.T).T + np.asarray(p_d0) - lookahead * np.array([c, s])


def fig_safe_initial_conditions(df: pd.DataFrame, rho0: float = 25.0, lookahead: float = 0.0, title: str = ""):
    """Safe fraction over (x0, y0) for each ψ0 in the dataset, with the funnel's initial width drawn."""
    from funnel_jax.analysis.plots import plt  # headless by default, keeps a notebook's backend

    psis = sorted(df["psi0"].unique())
    fig, axes = plt.subplots(1, len(psis), figsize=(4.2 * len(psis), 4.2), constrained_layout=True, squeeze=False)
    safe = (~df["violated"] & ~df["diverged"]).astype(float)
    for ax, psi in zip(axes[0], psis):
        sub = df[df.psi0 == psi].assign(safe=safe[df.psi0 == psi])
        g = sub.groupby(["y0", "x0"])["safe"].mean().unstack("x0")
        xs, ys = g.columns.to_numpy(float), g.index.to_numpy(float)
        mesh = ax.pcolormesh(_edges(xs, False), _edges(ys, False), g.to_numpy(float), cmap="RdYlGn", vmin=0, vmax=1)
        hatch_unverified(ax, sub, "x0", "y0", False)
        box = funnel_start_region(psi, rho0, lookahead)
        ax.plot(box[:, 0], box[:, 1], "k--", lw=1.2, label="|ξ_i(0)| < ϱ0")
        ax.plot(0, 0, "b*", ms=10, label="p_d(0)")
        ax.set_xlim(_edges(xs, False)[[0, -1]])
        ax.set_ylim(_edges(ys, False)[[0, -1]])
        ax.set_aspect("equal")
        ax.set_title(f"ψ0 = {np.degrees(psi):.0f}°" + (f", verified {100 * verified_fraction(sub):.0f} %"
                                                        if "verified" in sub else ""))
        ax.set_xlabel("x0 [m]")
        ax.set_ylabel("y0 [m]")
        ax.legend(fontsize=7, loc="lower right")
    fig.colorbar(mesh, ax=axes[0].tolist(), label="safe (inside the funnel, no divergence)")
    if title:
        fig.suptitle(title)
    return fig


def fig_map(df: pd.DataFrame, x: str, y: str, value: str, label: str, title: str = "", log: tuple = (True, True),
            cmap: str = "viridis", mark: tuple | None = None, ax=None):
    """One pcolormesh map of ``value`` over (x, y) (NaN cells white)."""
    from funnel_jax.analysis.plots import plt  # headless by default, keeps a notebook's backend

    g = grid(df, x, y, value)
    xs, ys = g.columns.to_numpy(float), g.index.to_numpy(float)
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 4.8), constrained_layout=True)
    else:
        fig = ax.figure
    mesh = ax.pcolormesh(_edges(xs, log[0]), _edges(ys, log[1]), np.ma.masked_invalid(g.to_numpy(float)), cmap=cmap)
    fig.colorbar(mesh, ax=ax, label=label)
    hatch_unverified(ax, df, x, y, log)  # nothing without verification columns
    ax.set_xscale("log" if log[0] else "linear")
    ax.set_yscale("log" if log[1] else "linear")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    if mark is not None:
        ax.plot(*mark, marker="*", color="cyan", markersize=14, markeredgecolor="k")
    if title:
        ax.set_title(title)
    return fig


def refine_comparison(refined: str, uniform: str) -> dict:
    """How a refined dataset's finest-grid classes compare with a uniform grid's at the same points.

    ``refined``: a dataset of a sweep with a [refine] table; ``uniform``: one of the same settings on its
    finest grid. For every slice (value of the axes not refined) found in both, each point of the finest
    grid gets the refined dataset's class (:func:`funnel_jax.sweep.refine.fine_classes`) and the uniform
    run's class there. Returns the agreement (fraction of points in the same class), the run counts, the
    runs of each level, the points that differ, and whether the runs both made agree with each other.
    """
    import pathlib

    from funnel_jax.sweep.classes import CLASSES, classify
    from funnel_jax.sweep.integrity import read_manifest
    from funnel_jax.sweep.refine import Geometry, fine_classes

    man_r, man_u = read_manifest(pathlib.Path(refined)), read_manifest(pathlib.Path(uniform))
    if not (man_r or {}).get("refine"):
        raise ValueError(f"{refined}: not a refined dataset (its manifest has no 'refine' record)")
    geom = Geometry.from_json(man_r["refine"])
    r, u = load_dataset(refined), load_dataset(uniform)
    by = [c for c in man_r["columns"] if c not in geom.axes]
    lattices = fine_classes(r, geom, by)
    u = u.assign(_class=classify(u).cat.codes.to_numpy())
    pos = []
    for a, f in zip(geom.axes, geom.fine):
        k = np.searchsorted(f, u[a].to_numpy(float))
        k = np.clip(k, 0, len(f) - 1)
        if not np.array_equal(f[k], u[a].to_numpy(float)):
            raise ValueError(f"{uniform}: its {a} values are not the refined dataset's finest grid")
        pos.append(k)
    u_idx = np.stack(pos, axis=1)
    points = agree = 0
    differ, per_slice = [], []
    for key, lat in lattices.items():
        sel = np.ones(len(u), dtype=bool)
        for c, v in zip(by, key):
            sel &= u[c].to_numpy(float) == v
        if sel.sum() != lat.size:
            raise ValueError(f"{uniform}: slice {dict(zip(by, key))} has {int(sel.sum())} runs, the finest grid "
                             f"{lat.size} points")
        want = np.full(lat.shape, np.nan)
        want[tuple(u_idx[sel].T)] = u["_class"].to_numpy()[sel]
        same = lat == want
        points += lat.size
        agree += int(same.sum())
        in_r = np.logical_and.reduce([r[c].to_numpy(float) == v for c, v in zip(by, key)]) if by \
            else np.ones(len(r), dtype=bool)
        per_slice.append({**dict(zip(by, key)), "points": int(lat.size), "agree": int(same.sum()),
                          "runs": int(in_r.sum())})
        for p in np.argwhere(~same):
            differ.append({**dict(zip(by, key)), **{a: float(geom.fine[k][p[k]]) for k, a in enumerate(geom.axes)},
                           "refined": CLASSES[int(lat[tuple(p)])] if np.isfinite(lat[tuple(p)]) else "unknown",
                           "uniform": CLASSES[int(want[tuple(p)])]})
    # the runs both datasets made: the same simulation, so the same class
    cols = by + list(geom.axes)
    both = r.merge(u[cols + ["_class", "max_ratio", "divergence_time"]], on=cols, suffixes=("", "_u"))
    both_same = classify(both).cat.codes.to_numpy() == both["_class"].to_numpy()
    identical = (both["max_ratio"] == both["max_ratio_u"]) & (
        (both["divergence_time"] == both["divergence_time_u"])
        | (both["divergence_time"].isna() & both["divergence_time_u"].isna()))
    levels = r["level"].value_counts().sort_index()
    made = {name: float(((m or {}).get("made") or {}).get("wall_s", float("nan")))
            for name, m in (("refined", man_r), ("uniform", man_u))}
    return {"refined": str(refined), "uniform": str(uniform), "effective_grid": list(geom.shape),
            "levels": geom.levels, "slices": per_slice, "points": points, "agree": agree,
            "agreement": agree / points, "runs_refined": int(len(r)), "runs_uniform": int(len(u)),
            "run_fraction": len(r) / len(u), "runs_per_level": {int(k): int(v) for k, v in levels.items()},
            "shared_runs": int(len(both)), "shared_runs_same_class": int(both_same.sum()),
            "shared_runs_identical": int(identical.sum()),
            "shared_differ_left": int(both["violated"][~identical].sum()),
            "shared_differ_diverged": int(both["diverged"][~identical].sum()),
            "shared_runs_max_ratio_max_abs_diff": float(np.max(np.abs(both["max_ratio"] - both["max_ratio_u"])))
            if len(both) else float("nan"), "wall_s": made, "differ": differ}


def write_refine_comparison(refined: str = "results/initial_conditions_refined",
                            uniform: str = "results/initial_conditions_uniform65",
                            out: str = "results/refine_comparison") -> tuple[str, str]:
    """Write :func:`refine_comparison` as ``out``.json and a short report ``out``.md; returns their paths."""
    import json
    import pathlib

    from funnel_jax.sim.io import write_text_atomic

    c = refine_comparison(refined, uniform)
    grid = " × ".join(map(str, c["effective_grid"]))
    lines = [
        "# A grid refined at the boundary against the uniform grid",
        "",
        f"Made by `funnel_jax.analysis.maps.write_refine_comparison()` from `{c['refined']}` "
        f"(sweeps/{pathlib.Path(c['refined']).name}.toml) and `{c['uniform']}` "
        f"(sweeps/{pathlib.Path(c['uniform']).name}.toml): the same runs, the first on a coarse grid refined "
        f"{c['levels']} levels at the outcome boundary, the second on the uniform {grid} grid.",
        "",
        "| | refined | uniform |",
        "|---|---:|---:|",
        f"| runs | {c['runs_refined']} | {c['runs_uniform']} |",
        f"| share of the uniform grid's runs | {100 * c['run_fraction']:.1f} % | 100 % |",
        f"| sweep wall time (this machine, shared) | {c['wall_s']['refined']:.0f} s | {c['wall_s']['uniform']:.0f} s |",
        "",
        f"**Agreement: {c['agree']} of {c['points']} finest-grid points ({100 * c['agreement']:.2f} %) get the "
        f"uniform grid's class**, with {100 * c['run_fraction']:.1f} % of its runs.",
        "",
        "Runs per level: " + ", ".join(f"level {k}: {v}" for k, v in c["runs_per_level"].items()) + ".",
        "",
        f"The {c['shared_runs']} points both sweeps ran agree in class at {c['shared_runs_same_class']}. They are "
        "the same simulation in chunks of other sizes (all that differs between the two specs at these points): "
        f"{c['shared_runs_identical']} give the same peak ratio and divergence time to the bit; the other "
        f"{c['shared_runs'] - c['shared_runs_identical']} differ in peak ratio by at most "
        f"{c['shared_runs_max_ratio_max_abs_diff']:.3g} ({c['shared_differ_left']} of them leave the funnel, "
        f"{c['shared_differ_diverged']} diverge).",
        "",
    ]
    if c["differ"]:
        lines += ["Points that differ (the refined class is that of an unsplit cell whose corners agree):", "",
                  "| " + " | ".join(k for k in c["differ"][0]) + " |",
                  "|" + "---|" * len(c["differ"][0])]
        lines += ["| " + " | ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in d.values()) + " |"
                  for d in c["differ"][:40]]
        if len(c["differ"]) > 40:
            lines.append(f"| … {len(c['differ']) - 40} more (in the .json) |")
        lines.append("")
    md, js = pathlib.Path(out + ".md"), pathlib.Path(out + ".json")
    write_text_atomic("\n".join(lines), md)
    write_text_atomic(json.dumps(c, indent=1) + "\n", js)
    return str(md), str(js)
