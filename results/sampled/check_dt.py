"""Rerun a subset of the issue-16 sweeps at dt/2 and compare the verdicts and metrics (writes check_dt.md).

The sampled loop holds τ over T_c = 20 ms (a multiple of both steps) and draws its noise per control
sample, so dt and dt/2 see the same command sequence up to the plant's integration error.
  python results/sampled/check_dt.py
"""
import pathlib
import sys

import numpy as np
import pandas as pd

import funnel_jax as fj
from funnel_jax.devices import use_cpu_devices
from funnel_jax.sweep.plan import batch_params, plan_table
from funnel_jax.sweep.spec import parse_spec

HERE = pathlib.Path(__file__).parent
ROOT = HERE.parent.parent
KEYS = ["violated", "diverged", "converged", "max_ratio", "err_norm_at_100", "time_saturated", "max_abs_tau_cmd_u"]


def subset(plan: pd.DataFrame, seeds=(0.0, 7.0)) -> pd.DataFrame:
    """Corners and centre of the k1 × k2 grid (or every value of a 1-D axis), two seeds."""
    keep = plan.seed.isin(seeds)
    for c in ("k1", "k2"):
        if c in plan:
            v = np.sort(plan[c].unique())
            keep &= plan[c].isin([v[0], v[len(v) // 2], v[-1]])
    return plan[keep]


def main() -> None:
    use_cpu_devices()
    lines = ["# dt/2 check of the issue-16 sweeps (Euler, dt = 1 ms vs 0.5 ms)", "",
             "Made by `python results/sampled/check_dt.py`. Each row: a run of the sweep at its spec's dt and at dt/2.", ""]
    for name in sys.argv[1:] or ["realistic_gains", "realistic_gains_paper", "control_rate"]:
        spec = parse_spec((ROOT / "sweeps" / f"{name}.toml").read_text(), name)
        rows = subset(plan_table(spec))
        p = batch_params(spec, rows)
        a = fj.simulate_batch(p, spec.cfg).metrics
        b = fj.simulate_batch(p, spec.cfg.replace(dt=spec.cfg.dt / 2)).metrics
        cols = [c for c in rows.columns if not c.startswith("_")]
        lines += [f"## {name} ({len(rows)} runs)", "",
                  "| " + " | ".join(cols) + " | verdicts (violated, diverged, converged) same | max_ratio dt / dt/2 | "
                  "‖ξ(100 s)‖ dt / dt/2 (m) | time saturated dt / dt/2 (s) |", "|" + "---|" * (len(cols) + 4)]
        same = 0
        for i, (_, r) in enumerate(rows.iterrows()):
            v = all(bool(a[k][i]) == bool(b[k][i]) for k in ("violated", "diverged", "converged"))
            same += v
            lines.append("| " + " | ".join(f"{r[c]:.4g}" for c in cols) + f" | {'yes' if v else 'NO'} | "
                         f"{float(a['max_ratio'][i]):.4g} / {float(b['max_ratio'][i]):.4g} | "
                         f"{float(a['err_norm_at_100'][i]):.4g} / {float(b['err_norm_at_100'][i]):.4g} | "
                         f"{float(a['time_saturated'][i]):.4g} / {float(b['time_saturated'][i]):.4g} |")
        lines += ["", f"Verdicts the same in {same} of {len(rows)} runs.", ""]
        print(name, same, len(rows), flush=True)
    (HERE / "check_dt.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
