"""How much of each committed map survived verification: one row per verified example dataset.

    funnel-jax study verified [--results DIR]     # → a report below DIR (:func:`outputs`)

Reads every dataset below results/ that has verification columns (funnel_jax.sim.verify; made by a spec
with a [verify] table) and gives per dataset: the primary integration and the check, the count of each
status, the verified fraction, the safe fraction of all runs and of the verified ones, and how often
the safe / unsafe verdict is the same at the finer step (which is what a safe-set map shows).
"""
from __future__ import annotations

import pathlib
import tomllib
from collections.abc import Callable

import pandas as pd

HERE = pathlib.Path("results")  # the default results root, relative to the repository root
REPORT = "verified.md"  # written into the results root


def outputs(results: str | pathlib.Path = HERE) -> tuple[pathlib.Path]:
    """The file :func:`run` writes below the results root ``results``: (the report,)."""
    return (pathlib.Path(results) / REPORT,)


def describe(d: pathlib.Path, root: pathlib.Path = HERE) -> dict | None:
    from funnel_jax.sim.verify import STATUSES
    from funnel_jax.sweep import load_dataset

    if not any(d.glob("chunk-*.parquet")):  # a sweep still running
        return None
    df = load_dataset(d)
    if "verify_status" not in df:
        return None
    labels = integration_labels((d / "_spec.toml").read_text())
    safe = ~df.violated.astype(bool) & ~df.diverged.astype(bool)
    fine_safe = ~df.fine_violated.astype(bool) & ~df.fine_diverged.astype(bool)
    counts = df.verify_status.value_counts()
    return {"dataset": str(d.relative_to(root)), "runs": len(df), **labels,
            **{s: int(counts.get(s, 0)) for s in STATUSES},
            "verified fraction": f"{df.verified.mean():.1%}",
            "safe (all runs)": f"{safe.mean():.1%}",
            "safe (verified runs)": f"{safe[df.verified].sum()}/{int(df.verified.sum())}",
            "safe verdict same at the finer step": f"{(safe == fine_safe).mean():.1%}"}


def integration_labels(spec_text: str) -> dict[str, str | None]:
    """A dataset's integration and its check, in words, from its _spec.toml text.

    {"integration": e.g. "rk4 0.5 ms", "checked with": e.g. "rk4 0.05 ms, probe", or None without a [verify] table}.
    """
    spec = tomllib.loads(spec_text)
    base, v = spec.get("base", {}), spec.get("verify")
    integ, dt = base.get("integrator", "euler"), float(base.get("dt", 1e-3))
    out = {"integration": f"{integ} {dt * 1e3:g} ms"
                          + (", stagewise thrusters" if base.get("actuator_output") == "stagewise" else ""),
           "checked with": None}
    if v is not None:
        refine = int(v.get("refine", 2))
        if v.get("ladder", False):  # the escalating check: dt/r for every run, finer rungs where needed
            rungs = int(v.get("rungs", 4))
            steps = f"ladder {dt * 1e3 / refine:g} … {dt * 1e3 / refine ** (rungs - 1):g}" if rungs > 2 else \
                f"ladder {dt * 1e3 / refine:g}"
        else:
            steps = f"{dt * 1e3 / refine:g}" + (f" and {dt * 1e3 / refine ** 2:g}" if int(v.get("levels", 2)) == 3
                                                else "")
        out["checked with"] = (f"{v.get('integrator', integ)} {steps} ms"
                               + (", stagewise thrusters"
                                  if v.get("actuator_output", base.get("actuator_output")) == "stagewise" else "")
                               + (", located zone crossings"
                                  if v.get("current_switch", base.get("current_switch")) == "located" else "")
                               + (_probes(v) if v.get("chaos", 1e-10) else ""))
    return out


def _probes(v: dict) -> str:
    """The chaos probes of a [verify] table, as the table's column names them."""
    times = v.get("chaos_times", [0])
    return ", probe" if list(times) in ([0], [0.0]) else f", probes at {', '.join(f'{t:g}' for t in times)} s"


def outcomes(d: pathlib.Path, root: pathlib.Path = HERE) -> dict | None:
    """One row of the outcome classes of a verified dataset (funnel_jax.analysis.outcomes), with the margins.

    The undecidable runs' margins 1 − max |ξ|/ν and their error bars (the difference to the finer
    integration's peak ratio) are summarised by the largest |margin| and the largest error bar;
    "–" where the dataset has no ``fine_max_ratio`` column (it was swept before the column existed),
    so no run of it can be called undecidable.
    """
    from funnel_jax.analysis.outcomes import CLASSES, classify, margin
    from funnel_jax.sweep import load_dataset

    if not any(d.glob("chunk-*.parquet")):
        return None
    df = load_dataset(d)
    if "verify_status" not in df:
        return None
    cls, mg = classify(df), margin(df)
    und = cls == "undecidable"
    has_err = "fine_max_ratio" in df
    row = {"dataset": str(d.relative_to(root)), "runs": len(df), **{k: int((cls == k).sum()) for k in CLASSES}}
    row["undecidable: max |margin| ± max error"] = (
        f"{mg.margin[und].abs().max():.2e} ± {mg.margin_err[und].max():.2e}" if has_err and und.any()
        else ("none" if has_err else "–"))
    return row


def edges(d: pathlib.Path, root: pathlib.Path = HERE) -> str | None:
    """The safe region's edge along the first swept column, for each value of the second (two-axis datasets).

    From :func:`funnel_jax.analysis.outcomes.safe_edge`: the edge lies in [lo, hi], the bracket between
    the last decided unsafe cell and the first safe one; unknown cells inside it widen it.
    """
    import json

    from funnel_jax.analysis.outcomes import safe_edge
    from funnel_jax.sweep import load_dataset

    cols = json.loads((d / "_manifest.json").read_text()).get("columns", [])
    if len(cols) != 2 or not any(d.glob("chunk-*.parquet")):
        return None
    df = load_dataset(d)
    if "verify_status" not in df:
        return None
    along, across = cols
    e = safe_edge(df, along, across)
    lines = [f"**{d.relative_to(root)}**: the safe region's edge along `{along}` for each `{across}`", "",
             f"| {across} | edge in [lo, hi] | safe side | unknown cells (in the bracket, or the row) | state |",
             "|---|---|---|---|---|"]
    for a, r in e.iterrows():
        br = f"[{r.lo:.4g}, {r.hi:.4g}]" if r.state == "edge" else "–"
        lines.append(f"| {a:.4g} | {br} | {r.safe_side or '–'} | {int(r.n_unknown)} | {r.state} |")
    return "\n".join(lines) + "\n"


def run(results: str | pathlib.Path = HERE, log: Callable[[str], None] = print) -> pathlib.Path:
    """Describe every verified dataset below RESULTS; write the report (:func:`outputs`); its path.

    Raises:
      FileNotFoundError: no dataset below RESULTS carries verification columns.
    """
    from funnel_jax.sim.io import write_text_atomic

    root = pathlib.Path(results)
    rows = [r for d in sorted(p.parent for p in root.rglob("_manifest.json")) if (r := describe(d, root)) is not None]
    if not rows:
        raise FileNotFoundError(f"no dataset below {root} has verification columns "
                                "(a sweep spec with a [verify] table)")
    t = pd.DataFrame(rows)
    cols = list(t.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(x) for x in r) + " |" for r in t.itertuples(index=False)]
    text = ("# Verified fraction of every committed example dataset\n\n"
            "Made by `funnel-jax study verified` from the datasets below `results/` that carry verification columns "
            "(docs/guide/verification.md). Statuses (funnel_jax.sim.verify): *verdict changed* — a verdict (violated, "
            "diverged, converged) differs at the finer step; *chaotic* — the probe (initial state moved by 1e-10) "
            "changes a verdict or moves an event time by more than the tolerance (5 %, 2 steps); *time not "
            "converged* — verdicts agree but an event time's estimated error exceeds the tolerance; *time not "
            "settled* — (the escalating check, docs/guide/verification-ladder.md) verdicts held at every rung "
            "tried and an event time was still not settled at the last. The last "
            "column compares only the safe / unsafe verdict (neither violated nor diverged), what a safe-set map "
            "shows.\n\n" + "\n".join(lines) + "\n")
    dirs = sorted(p.parent for p in root.rglob("_manifest.json"))
    oc = pd.DataFrame([r for d in dirs if (r := outcomes(d, root)) is not None])
    ocols = list(oc.columns)
    text += ("\n## Outcome of every run\n\nOne class per run (funnel_jax.analysis.outcomes): *safe*; *left funnel* "
             "(max |ξ_i|/ν ≥ 1 at some time); *diverged* without leaving the funnel first; *undecidable* (the peak "
             "ratio is within its error bar, the difference to the finer integration's, of 1: no affordable "
             "integration decides it); *unverified* (a verdict changed at the finer step or under the probe). These "
             "are the classes the maps' first panel shows.\n\n"
             + "\n".join(["| " + " | ".join(ocols) + " |", "|" + "---|" * len(ocols)]
                         + ["| " + " | ".join(str(x) for x in r) + " |" for r in oc.itertuples(index=False)]) + "\n")
    blocks = [b for d in dirs if (b := edges(d, root)) is not None]
    if blocks:
        text += ("\n## Where the safe region's edge is\n\nFor the two-axis datasets: walking the first swept column "
                 "upwards, the edge lies between the last decided unsafe cell and the first safe one; its error bar "
                 "is that bracket, one grid spacing, widened by the undecidable or unverified cells inside it. "
                 "*safe throughout* / *unsafe throughout*: no edge on the grid; *no edge*: safe cells below unsafe "
                 "ones, the region is not one interval along this axis.\n\n" + "\n".join(blocks))
    path = write_text_atomic(text, outputs(root)[0])
    log(text)
    return path
