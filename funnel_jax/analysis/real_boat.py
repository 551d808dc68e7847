"""Gains a real boat can use: P(safe) against thruster saturation for candidate gain sets.

    funnel-jax study real-boat [DATASET …] [--out results/asv_small]

Each dataset is a sweep of candidate gain sets (a zipped axis of gain columns) × noise seeds on a
sampled loop with an actuator (e.g. ``sweeps/asv_small_tuned.toml``). Per gain set, over its seeds:

- P(safe): neither violated nor diverged over the horizon, with its Wilson 95 % interval
  (:func:`funnel_jax.analysis.probability.wilson`); with verification columns also the count whose
  verdicts survived the finer step and the probe (:func:`funnel_jax.analysis.verdicts_verified`);
- the fraction of the horizon with either thruster axis saturated, ``time_saturated / tf``
  (median, 95th percentile, worst);
- the peak commanded thrust, ``max_abs_tau_cmd_u`` (N) and ``max_abs_tau_cmd_r`` (N m) (median, worst);
- the tracking IAE₁ + IAE₂ (median, m s).

The design goal: the Wilson lower bound of P(safe) ≥ ``level`` (0.95: at least 73 seeds, all safe)
*and* the 95th percentile of the saturated fraction ≤ ``max_saturated`` (0.10). A gain set is on the
Pareto front when no other is at least as good on P(safe), the median saturated fraction and the median
IAE, and better on one of them.
"""
from __future__ import annotations

import json
import pathlib
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from funnel_jax.analysis.probability import Z95, min_seeds, wilson

LEVEL = 0.95
MAX_SATURATED = 0.10
REPORT, TABLE, FIGURE = "summary.md", "summary.json", "pareto.png"  # the files written into OUT


def outputs(out: str | pathlib.Path) -> tuple[pathlib.Path, pathlib.Path, pathlib.Path]:
    """The files :func:`run` writes into ``out``: (the report, the table as JSON, the Pareto figure)."""
    out = pathlib.Path(out)
    return out / REPORT, out / TABLE, out / FIGURE


def hardware_table(df: pd.DataFrame, by: Sequence[str], tf: float, level: float = LEVEL,
                   max_saturated: float = MAX_SATURATED, z: float = Z95) -> pd.DataFrame:
    """One row per gain set (the values of ``by``): P(safe), saturation, peak thrust, IAE, the goal.

    Args:
      df: one row per run, with the sampled loop's hardware metrics (``time_saturated``,
        ``max_abs_tau_cmd_u``, ``max_abs_tau_cmd_r``) and the verdicts ``violated``, ``diverged``.
      by: the gain columns that identify a set; every other swept column (the seed) is pooled.
      tf: the horizon, s (the saturated fraction is time_saturated / tf).
      level, max_saturated: the design goal (module docstring).
    """
    missing = [c for c in ("time_saturated", "max_abs_tau_cmd_u", "max_abs_tau_cmd_r", "violated", "diverged")
               if c not in df.columns]
    if missing:
        raise ValueError(f"hardware_table: the dataset has no {', '.join(missing)} column(s); it needs the sampled "
                         "loop with an actuator (e.g. [base] profile = \"asv-small\")")
    if not tf > 0:
        raise ValueError(f"hardware_table: tf = {tf!r}, expected > 0 s")
    d = df.copy()
    d["_safe"] = ~d["violated"].astype(bool) & ~d["diverged"].astype(bool)
    d["_sat"] = d["time_saturated"].astype(float) / tf
    d["_iae"] = d["iae_1"].astype(float) + d["iae_2"].astype(float) if "iae_1" in d else np.nan
    if "verify_status" in d:
        from funnel_jax.analysis import verdicts_verified
        d["_vv"] = verdicts_verified(d)
    rows = []
    for key, g in d.groupby(list(by), sort=False):
        key = key if isinstance(key, tuple) else (key,)
        n, k = len(g), int(g["_safe"].sum())
        p, lo, hi = (float(v) for v in wilson(k, n, z))
        sat = g["_sat"].to_numpy()
        row = dict(zip(by, key))
        row.update(n=n, k_safe=k, p_safe=p, lo_safe=lo, hi_safe=hi,
                   sat_median=float(np.median(sat)), sat_p95=float(np.quantile(sat, 0.95)), sat_max=float(sat.max()),
                   tau_u_median=float(g["max_abs_tau_cmd_u"].median()), tau_u_max=float(g["max_abs_tau_cmd_u"].max()),
                   tau_r_median=float(g["max_abs_tau_cmd_r"].median()), tau_r_max=float(g["max_abs_tau_cmd_r"].max()),
                   iae_median=float(np.median(g["_iae"])))
        if "_vv" in g:
            row["n_verdicts_verified"] = int(g["_vv"].sum())
            row["k_safe_verified"] = int((g["_safe"] & g["_vv"]).sum())
        row["goal"] = bool(lo >= level and row["sat_p95"] <= max_saturated)
        rows.append(row)
    out = pd.DataFrame(rows)
    out["pareto"] = pareto_front(out["p_safe"].to_numpy(), out["sat_median"].to_numpy(), out["iae_median"].to_numpy())
    return out


def pareto_front(p_safe: np.ndarray, saturated: np.ndarray, iae: np.ndarray | None = None) -> np.ndarray:
    """True where no other point has P(safe) ≥, saturation ≤ (and IAE ≤, when given), one of them strictly better."""
    p, s = np.asarray(p_safe, float), np.asarray(saturated, float)
    better_eq = (p[None, :] >= p[:, None]) & (s[None, :] <= s[:, None])
    strictly = (p[None, :] > p[:, None]) | (s[None, :] < s[:, None])
    if iae is not None:
        e = np.asarray(iae, float)
        better_eq &= e[None, :] <= e[:, None]
        strictly |= e[None, :] < e[:, None]
    return ~np.any(better_eq & strictly, axis=1)


def fig_pareto(table: pd.DataFrame, labels: Sequence[str], title: str = ""):
    """P(safe) (Wilson interval as error bars) against the median saturated fraction, one numbered point per set.

    x: % of the horizon with a thruster saturated, log scale from 0.1 % (the bar reaches the 95th
    percentile); the numbers are keyed to ``labels`` beside the axes.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, key) = plt.subplots(1, 2, figsize=(10, 4.8), gridspec_kw={"width_ratios": [3, 2]})
    floor = 0.1  # % : the log axis starts here; smaller fractions are drawn on it
    x = np.maximum(100 * table["sat_median"].to_numpy(), floor)
    x95 = np.maximum(100 * table["sat_p95"].to_numpy(), x)
    y = table["p_safe"].to_numpy()
    err = np.stack([y - table["lo_safe"].to_numpy(), table["hi_safe"].to_numpy() - y])
    ax.errorbar(x, y, yerr=err, xerr=np.stack([np.zeros_like(x), x95 - x]), fmt="none", ecolor="0.6", lw=1)
    on = table["pareto"].to_numpy()
    ax.scatter(x[~on], y[~on], c="0.4", zorder=3, label="dominated")
    ax.scatter(x[on], y[on], c="C3", zorder=4, label="Pareto front")
    order = np.argsort(x[on])
    ax.plot(x[on][order], y[on][order], c="C3", lw=1)
    for i, (xi, yi) in enumerate(zip(x, y), 1):
        ax.annotate(str(i), (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.axvspan(floor, 100 * MAX_SATURATED, color="C2", alpha=0.08, lw=0)
    ax.axhline(LEVEL, color="C2", ls="--", lw=1, label=f"goal: lower bound ≥ {LEVEL}, saturated ≤ {MAX_SATURATED:.0%}")
    ax.set_xscale("log")
    ax.set_xlim(floor * 0.8, 130)
    ax.set_ylim(max(0.0, float(table["lo_safe"].min()) - 0.05), 1.01)
    ax.set_xlabel("time with a thruster saturated, % of the horizon\n(median; the bar reaches the 95th percentile)")
    ax.set_ylabel("P(safe), Wilson 95 % interval")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    key.axis("off")
    key.text(0, 1, "\n".join(f"{i}  {lab}" for i, lab in enumerate(labels, 1)), va="top", fontsize=7,
             family="monospace", transform=key.transAxes)
    fig.tight_layout()
    return fig


def _label(row: pd.Series, by: Sequence[str]) -> str:
    """"k1=0.25/0.25 k2=1/1": the two entries of a per-axis field (``name[0]``, ``name[1]``) together."""
    parts: dict[str, list[str]] = {}
    for c in by:
        parts.setdefault(c.split("[")[0], []).append(f"{row[c]:.3g}")
    return " ".join(f"{k}={'/'.join(v)}" for k, v in parts.items())


def finished_dataset(path: str | pathlib.Path):
    """(SweepSpec, rows) of a sweep's output directory.

    Raises:
      FileNotFoundError: no _spec.toml or no chunks.
      ValueError: fewer rows than the spec's runs (a sweep still running, or stopped): a statistic over it
        would count the wrong runs.
    """
    from funnel_jax.sweep.execute import load_dataset
    from funnel_jax.sweep.spec import parse_spec

    path = pathlib.Path(path)
    spec = parse_spec((path / "_spec.toml").read_text())
    df = load_dataset(path)
    if len(df) != spec.n_runs:
        raise ValueError(f"{path}: {len(df)} of the spec's {spec.n_runs} runs are written; finish the sweep first "
                         f"(funnel-jax sweep {path / '_spec.toml'} --out {path} --resume)")
    return spec, df


def run(datasets: Sequence[str | pathlib.Path], out: str | pathlib.Path,
        log: Callable[[str], None] = print) -> pathlib.Path:
    """Tables, a JSON and the Pareto figure of ``datasets`` → ``out`` (:func:`outputs`).

    Raises:
      FileNotFoundError: a dataset without its spec or chunks.
      ValueError: a dataset not finished, or without the hardware metrics.
    """
    from funnel_jax.sim.io import write_text_atomic

    out = pathlib.Path(out)
    md_path, json_path, png_path = outputs(out)
    out.mkdir(parents=True, exist_ok=True)
    tables, md = [], ["# Gains for a real boat: P(safe) against thruster saturation", "",
                      "Made by `funnel-jax study real-boat` (funnel_jax/analysis/real_boat.py). Per gain set, over its "
                      "noise seeds: P(safe) = neither left the funnel nor diverged over the horizon, with its Wilson "
                      f"95 % interval ({min_seeds(LEVEL)} seeds, all safe, are the fewest that can show a lower "
                      f"bound ≥ {LEVEL}); the time with either thruster axis saturated as a fraction of the horizon; "
                      f"the peak commanded thrust; IAE₁ + IAE₂. Goal: lower bound ≥ {LEVEL} and 95th percentile of "
                      f"saturation ≤ {MAX_SATURATED:.0%}.", ""]
    for path in datasets:
        path = pathlib.Path(path)
        spec, df = finished_dataset(path)
        by = [n for ax in spec.axes for n in ax.names if n != "seed"]
        tf = float(spec.cfg.tf)
        t = hardware_table(df, by, tf)
        t.insert(0, "dataset", path.name)
        t.insert(1, "label", [_label(r, by) for _, r in t.iterrows()])
        tables.append((path, spec, tf, by, t))
        log(f"real-boat: {path.name}: {len(t)} gain sets, {int(t['goal'].sum())} meet the goal")
    allt = pd.concat([t for *_, t in tables], ignore_index=True)
    allt["pareto"] = pareto_front(allt["p_safe"].to_numpy(), allt["sat_median"].to_numpy(),
                                  allt["iae_median"].to_numpy())
    start = 0
    for path, spec, tf, by, t in tables:  # the Pareto column of each table is the front over all datasets
        t["pareto"] = allt["pareto"].to_numpy()[start:start + len(t)]
        start += len(t)
        md += [f"## {path.name}", "", f"{spec.description or spec.name}; tf = {tf:g} s.", "", _markdown(t, by), ""]
    fig = fig_pareto(allt, allt["label"].tolist(), "P(safe) against thruster saturation: "
                     + ", ".join(pathlib.Path(p).name for p in datasets))
    fig.savefig(png_path, dpi=130)
    best = allt[allt["pareto"]].sort_values("sat_median")
    md += ["## Pareto front (all datasets)", "",
           "The gain sets that no other beats on P(safe), median saturation and median IAE at once (ties allowed).", "",
           "| gain set | P(safe) [Wilson] | saturated median / p95 | IAE median (m s) | goal |",
           "|---|---|---|---|---|"]
    md += [f"| {r.label} | {r.p_safe:.3f} [{r.lo_safe:.3f}, {r.hi_safe:.3f}] | {100 * r.sat_median:.1f} / "
           f"{100 * r.sat_p95:.1f} % | {r.iae_median:.3g} | {'met' if r.goal else 'not met'} |"
           for r in best.itertuples()]
    write_text_atomic("\n".join(md) + "\n", md_path)
    write_text_atomic(json.dumps(json.loads(allt.to_json(orient="records")), indent=1) + "\n", json_path)
    return out


def _markdown(t: pd.DataFrame, by: Sequence[str]) -> str:
    head = ("| gain set | seeds | safe | P(safe) [Wilson 95 %] | verdicts verified | saturated median / p95 / max | "
            "peak τ_u cmd median / max (N) | peak τ_r cmd median / max (N m) | IAE median (m s) | goal | Pareto |")
    lines = [head, "|" + "---|" * 11]
    for r in t.itertuples():
        vv = f"{r.n_verdicts_verified}/{r.n}" if hasattr(r, "n_verdicts_verified") else "–"
        lines.append(f"| {r.label} | {r.n} | {r.k_safe} | {r.p_safe:.3f} [{r.lo_safe:.3f}, {r.hi_safe:.3f}] | {vv} | "
                     f"{100 * r.sat_median:.1f} / {100 * r.sat_p95:.1f} / {100 * r.sat_max:.1f} % | "
                     f"{r.tau_u_median:.3g} / {r.tau_u_max:.3g} | {r.tau_r_median:.3g} / {r.tau_r_max:.3g} | "
                     f"{r.iae_median:.3g} | {'met' if r.goal else 'not met'} | {'yes' if r.pareto else ''} |")
    return "\n".join(lines)
