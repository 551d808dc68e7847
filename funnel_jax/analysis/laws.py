"""Every law at its own tuned gains on a real boat: one verified grid of starts, before and after tuning.

    funnel-jax study laws [--results results] [--out results/comparison]

Each law of :data:`LAWS` is tuned with the same tuner, objective, horizon and robust batch
(``sweeps/laws_asv_small/<law>.toml`` → ``RESULTS/laws_asv_small/tune_<law>/``), then run on one grid of
starts at the gains the tuning started from and at the tuned ones (``sweeps/laws_asv_small/eval_<law>_<gains>.toml``
→ ``RESULTS/laws_asv_small/eval_<law>_<gains>/``, every run verified). Per law and gain set, over the starts:

- P(safe) (neither left the funnel nor diverged) with its Wilson 95 % interval, and the verdicts verified;
- the fraction of the horizon with a thruster saturated, the peak commanded thrust (``real_boat.hardware_table``);
- the tracking IAE₁ + IAE₂, the effort ∫‖τ‖² dt, the fraction of starts converged into the ε band and the
  error norm at the horizon (medians).

Writes the report, its table as JSON, the bars and a figure of max |ξ|/ν over the grid of starts at the tuned
gains into OUT (:func:`outputs`; default RESULTS/comparison).
"""
from __future__ import annotations

import json
import pathlib
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from funnel_jax.analysis.real_boat import finished_dataset, hardware_table

LAWS = ("pid", "los", "paper", "lookahead")
GAINS = ("start", "tuned")
EXTRA = ("design",)  # gain sets shown where their grid exists (lookahead: the asv-small study's design)
LABELS = {"start": "tuning start", "tuned": "tuned", "design": "asv-small design"}
STUDY = "laws_asv_small"
REPORT, TABLE, BARS, STARTS = "asv_small.md", "asv_small.json", "asv_small.png", "asv_small_starts.png"  # in OUT


def out_dir(results: str | pathlib.Path = "results", out: str | pathlib.Path | None = None) -> pathlib.Path:
    """Where the study writes: ``out``, or RESULTS/comparison beside the comparison table."""
    return pathlib.Path(out) if out is not None else pathlib.Path(results) / "comparison"


def outputs(out: str | pathlib.Path) -> tuple[pathlib.Path, pathlib.Path, pathlib.Path, pathlib.Path]:
    """The files the study writes into ``out``: (the report, the table as JSON, the bars, the starts' figure)."""
    out = pathlib.Path(out)
    return out / REPORT, out / TABLE, out / BARS, out / STARTS


def eval_dir(results: pathlib.Path, law: str, gains: str) -> pathlib.Path:
    """Where the grid of starts of ``law`` at ``gains`` ("start" or "tuned") is written."""
    return pathlib.Path(results) / STUDY / f"eval_{law}_{gains}"


def tune_dir(results: pathlib.Path, law: str) -> pathlib.Path:
    return pathlib.Path(results) / STUDY / f"tune_{law}"


def missing(results: str | pathlib.Path, laws: Sequence[str] = LAWS) -> list[tuple[str, pathlib.Path]]:
    """(the command that makes it, folder) for every tuning or grid of starts that is not written yet."""
    results = pathlib.Path(results)
    out = []
    for law in laws:
        t = tune_dir(results, law)
        if not (t / "best.toml").is_file():
            out.append((f"funnel-jax tune sweeps/{STUDY}/{law}.toml --out {t}", t))
        for g in GAINS:
            d = eval_dir(results, law, g)
            if not any(d.glob("chunk-*.parquet")):
                out.append((f"funnel-jax sweep sweeps/{STUDY}/eval_{law}_{g}.toml --out {d}", d))
    return out


def law_table(df: pd.DataFrame, tf: float) -> pd.DataFrame:
    """One row per (law, gains) of ``df`` (one row per run with columns ``law`` and ``gains``): the
    :func:`~funnel_jax.analysis.real_boat.hardware_table` columns, then ``effort_median`` (N² s),
    ``converged_frac`` and ``err_final_median`` (m, the last ``err_norm_at_*`` column)."""
    t = hardware_table(df, ["law", "gains"], tf)
    final = sorted((c for c in df.columns if c.startswith("err_norm_at_")), key=lambda c: float(c.rsplit("_", 1)[1]))
    extra = []
    for (law, gains), g in df.groupby(["law", "gains"], sort=False):
        extra.append(dict(law=law, gains=gains, effort_median=float(g["effort"].median()),
                          converged_frac=float(g["converged"].astype(bool).mean()),
                          err_final_median=float(np.nanmedian(g[final[-1]])) if final and g[final[-1]].notna().any()
                          else float("nan")))
    return t.merge(pd.DataFrame(extra), on=["law", "gains"])


def _tuning(path: pathlib.Path) -> dict:
    import tomllib

    s = json.loads((path / "summary.json").read_text())
    tf = float(tomllib.loads((path / "best.toml").read_text())["run"]["tf"])
    return dict(initial_loss=s["initial_loss"], best_loss=s["best_loss"], steps=s["steps"], wall_s=s["wall_s"], tf=tf,
                best={k: (np.round(v, 4).tolist() if isinstance(v, list) else round(float(v), 4))
                      for k, v in s["best"].items()})


def fig_bars(t: pd.DataFrame, laws: Sequence[str], title: str):
    """P(safe) (Wilson interval), median % saturated, median IAE and median effort per law, start vs tuned."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(13, 3.6))
    x = np.arange(len(laws))
    panels = [("p_safe", "P(safe), Wilson 95 %", False), ("sat_median", "time saturated, % (median)", True),
              ("iae_median", "IAE₁ + IAE₂, m s (median)", True), ("effort_median", "∫‖τ‖² dt (median)", True)]
    for ax, (col, label, log) in zip(axes, panels):
        shown = [g for g in GAINS + EXTRA if (t.gains == g).any()]
        w = 0.8 / len(shown)
        for j, (g, colour) in enumerate(zip(shown, ("0.6", "C0", "C1"))):
            rows = [t[(t.law == law) & (t.gains == g)] for law in laws]
            y = np.array([float(r[col].iloc[0]) if len(r) else np.nan for r in rows])
            if col == "sat_median":  # 0 drawn at the axis floor, and labelled
                zero = y == 0
                y = np.maximum(100 * y, 0.01)
                for xi in (x + (j - (len(shown) - 1) / 2) * w)[zero]:
                    ax.annotate("0", (xi, 0.01), ha="center", va="bottom", fontsize=7)
            yerr = None
            if col == "p_safe":
                lo = np.array([float(r["lo_safe"].iloc[0]) if len(r) else np.nan for r in rows])
                hi = np.array([float(r["hi_safe"].iloc[0]) if len(r) else np.nan for r in rows])
                yerr = np.stack([y - lo, hi - y])
            ax.bar(x + (j - (len(shown) - 1) / 2) * w, y, w, yerr=yerr, color=colour, capsize=2, label=LABELS[g])
        ax.set_xticks(x, laws)
        ax.set_title(label, fontsize=9)
        if log:
            ax.set_yscale("log")
    axes[0].set_ylim(0, 1.05)
    axes[1].axhline(10, color="C2", ls="--", lw=1)
    axes[0].legend(fontsize=7, loc="lower left")
    import textwrap

    fig.suptitle(textwrap.fill(title, 160), fontsize=9)
    fig.tight_layout()
    return fig


def fig_starts(frames: dict[str, pd.DataFrame], title: str):
    """max_t |ξ_i|/ν over the x0 × y0 grid of starts at the tuned gains, one panel per law (> 1: left the funnel)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    fig, axes = plt.subplots(1, len(frames), figsize=(3.2 * len(frames) + 0.8, 3.2), squeeze=False)
    norm = LogNorm(0.1, 10.0)
    im = None
    for ax, (law, df) in zip(axes[0], frames.items()):
        xs, ys = np.unique(df["x0"]), np.unique(df["y0"])
        z = np.full((len(ys), len(xs)), np.nan)
        z[np.searchsorted(ys, df["y0"]), np.searchsorted(xs, df["x0"])] = np.clip(df["max_ratio"], 0.1, 10.0)
        im = ax.pcolormesh(xs, ys, z, cmap="RdYlGn_r", norm=norm, shading="nearest")
        bad = df[~df["verified"].astype(bool)]
        ax.scatter(bad["x0"], bad["y0"], marker="x", c="k", s=12, label="not verified")
        ax.set_title(law, fontsize=9)
        ax.set_xlabel("x0, m")
        ax.set_aspect("equal")
    axes[0][0].set_ylabel("y0, m")
    fig.colorbar(im, ax=axes[0].tolist(), label="max |ξ_i|/ν (> 1: left the funnel)", shrink=0.9)
    fig.suptitle(title, fontsize=9)
    return fig


def run(results: str | pathlib.Path = "results", out: str | pathlib.Path | None = None,
        laws: Sequence[str] = LAWS, log: Callable[[str], None] = print) -> pathlib.Path:
    """Read the tunings and grids of :func:`missing`'s folders; write OUT's files (:func:`outputs`); the report's path.

    Raises:
      FileNotFoundError: a tuning or grid not written (the message names the command that makes it).
      ValueError: a grid not finished.
    """
    from funnel_jax.sim.io import write_text_atomic

    results = pathlib.Path(results)
    out = out_dir(results, out)
    md_path, json_path, bars_path, starts_path = outputs(out)
    gone = missing(results, laws)
    if gone:
        raise FileNotFoundError(f"{gone[0][1]} is not written; make it first ({gone[0][0]})")
    frames, tf, spec = [], None, None
    tuned_frames = {}
    for law in laws:
        for g in GAINS + tuple(e for e in EXTRA if any(eval_dir(results, law, e).glob("chunk-*.parquet"))):
            spec, df = finished_dataset(eval_dir(results, law, g))
            tf = float(spec.cfg.tf)
            frames.append(df.assign(law=law, gains=g))
            if g == "tuned":
                tuned_frames[law] = df
    t = law_table(pd.concat(frames, ignore_index=True), tf)
    tunings = {law: _tuning(tune_dir(results, law)) for law in laws}
    horizons = " / ".join(sorted({f"{tu['tf']:g}" for tu in tunings.values()}))
    out.mkdir(parents=True, exist_ok=True)
    setting = (f"the asv-small profile (50 Hz sampled control, noisy sensors, 80 N / 24 N m thrusters), the vessel, "
               f"{len(frames[0])} starts (x0 × y0), tf = {tf:g} s of Simulation A, {spec.cfg.integrator} at "
               f"{spec.cfg.dt * 1e3:g} ms, every run verified")
    fig_bars(t, laws, "Every law at its tuning's start and at its tuned gains: " + setting).savefig(
        bars_path, dpi=130)
    fig_starts(tuned_frames, "At the tuned gains: max |ξ|/ν per start (× = not verified)").savefig(
        starts_path, dpi=130)
    md = ["# Every law at its own tuned gains on the small ASV", "",
          f"Made by `funnel-jax study laws` (funnel_jax/analysis/laws.py) from the tunings `sweeps/{STUDY}/<law>.toml` "
          f"and the grids `sweeps/{STUDY}/eval_<law>_<gains>.toml`: {setting}. Each law was tuned with the same tuner, "
          f"objective, horizon ({horizons} s of Simulation A) and robust batch "
          "(two noise seeds × the grid's four corners); the grids use a noise seed the tuning did not see.", "",
          "## At the grid of starts", "",
          "| law | gains | starts | safe | P(safe) [Wilson 95 %] | verdicts verified | saturated median / p95 | "
          "peak τ_u cmd median / max (N) | IAE median (m s) | effort median (N² s) | converged | "
          "‖ξ‖ at tf median (m) |",
          "|" + "---|" * 12]
    for r in t.itertuples():
        md.append(f"| {r.law} | {LABELS[r.gains]} | {r.n} | {r.k_safe} | "
                  f"{r.p_safe:.3f} [{r.lo_safe:.3f}, {r.hi_safe:.3f}] | {r.n_verdicts_verified}/{r.n} | "
                  f"{100 * r.sat_median:.1f} / {100 * r.sat_p95:.1f} % | {r.tau_u_median:.3g} / {r.tau_u_max:.3g} | "
                  f"{r.iae_median:.3g} | {r.effort_median:.3g} | {r.converged_frac:.0%} | {r.err_final_median:.3g} |")
    md += ["", "*P(safe)* is over the starts (one noise realisation): neither left the funnel nor diverged in the "
           "whole horizon; *verdicts verified* counts the starts whose verdicts survived the finer step and the probe. "
           "*Saturated* is the time a commanded τ exceeds the thrusters' τ_sat. pid and los are told the limits "
           "(`tau_max`) and clip their own command there, with anti-windup, so their saturated time is 0 by "
           "construction and their peak command is the limit; the funnel laws have no such clip. *Effort* is "
           "∫‖τ‖² dt of the commanded τ.", "", "## The tunings", "",
           "| law | steps | loss start → best | tuned gains | wall (s) |", "|---|---|---|---|---|"]
    for law, tu in tunings.items():
        gains = ", ".join(f"{k} = {v}" for k, v in tu["best"].items())
        md.append(f"| {law} | {tu['steps']} | {tu['initial_loss']:.4g} → {tu['best_loss']:.4g} | {gains} | "
                  f"{tu['wall_s']:.0f} |")
    md += ["", f"![P(safe), saturation, IAE and effort per law]({BARS})", "",
           f"![max |ξ|/ν over the starts at the tuned gains]({STARTS})", ""]
    write_text_atomic(json.dumps({"table": json.loads(t.to_json(orient="records")), "tunings": tunings}, indent=1)
                      + "\n", json_path)
    path = write_text_atomic("\n".join(md) + "\n", md_path)
    log("\n".join(md[7:7 + len(t) + 2]))
    return path
