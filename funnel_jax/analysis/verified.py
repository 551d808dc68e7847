"""How much of each committed map survived verification: one row per verified example dataset.

    funnel-jax study verified [--results DIR]     # → results/verified.md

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


def describe(d: pathlib.Path, root: pathlib.Path = HERE) -> dict | None:
    from funnel_jax.sim.verify import STATUSES
    from funnel_jax.sweep import load_dataset

    if not any(d.glob("chunk-*.parquet")):  # a sweep still running
        return None
    df = load_dataset(d)
    if "verify_status" not in df:
        return None
    spec = tomllib.loads((d / "_spec.toml").read_text())
    base, v = spec.get("base", {}), spec.get("verify", {})
    integ, dt = base.get("integrator", "euler"), float(base.get("dt", 1e-3))
    refine = int(v.get("refine", 2))
    safe = ~df.violated.astype(bool) & ~df.diverged.astype(bool)
    fine_safe = ~df.fine_violated.astype(bool) & ~df.fine_diverged.astype(bool)
    counts = df.verify_status.value_counts()
    return {"dataset": str(d.relative_to(root)), "runs": len(df),
            "integration": f"{integ} {dt * 1e3:g} ms",
            "checked with": f"{v.get('integrator', integ)} {dt * 1e3 / refine:g} ms" + (", probe" if v.get("chaos", 1e-10) else ""),
            **{s: int(counts.get(s, 0)) for s in STATUSES},
            "verified fraction": f"{df.verified.mean():.1%}",
            "safe (all runs)": f"{safe.mean():.1%}",
            "safe (verified runs)": f"{safe[df.verified].sum()}/{int(df.verified.sum())}",
            "safe verdict same at the finer step": f"{(safe == fine_safe).mean():.1%}"}


def run(results: str | pathlib.Path = HERE, log: Callable[[str], None] = print) -> pathlib.Path:
    """Describe every verified dataset below RESULTS; write RESULTS/verified.md; its path.

    Raises:
      FileNotFoundError: no dataset below RESULTS carries verification columns.
    """
    from funnel_jax.sim.io import write_text_atomic

    root = pathlib.Path(results)
    rows = [r for d in sorted(p.parent for p in root.rglob("_manifest.json")) if (r := describe(d, root)) is not None]
    if not rows:
        raise FileNotFoundError(f"no dataset below {root} has verification columns (a sweep spec with a [verify] table)")
    t = pd.DataFrame(rows)
    cols = list(t.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(x) for x in r) + " |" for r in t.itertuples(index=False)]
    text = ("# Verified fraction of every committed example dataset\n\n"
            "Made by `funnel-jax study verified` from the datasets below `results/` that carry verification columns "
            "(docs/guide/verification.md). Statuses (funnel_jax.sim.verify): *verdict changed* — a verdict (violated, "
            "diverged, converged) differs at the finer step; *chaotic* — the probe (initial state moved by 1e-10) "
            "changes a verdict or moves an event time by more than the tolerance (5 %, 2 steps); *time not "
            "converged* — verdicts agree but an event time's estimated error exceeds the tolerance. The last "
            "column compares only the safe / unsafe verdict (neither violated nor diverged), what a safe-set map "
            "shows.\n\n" + "\n".join(lines) + "\n")
    path = write_text_atomic(text, root / "verified.md")
    log(text)
    return path
