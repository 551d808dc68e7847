"""Reproduce Simulation A (Section 5.1) on every plant and controller variant, and compare baselines.

Euler, dt = 1 ms, tf = 1800 s, Table 1-2 parameters, for each of
plant ∈ {vessel, design-model} × controller ∈ {paper, no-funnel, lookahead} by default; any
registered (or package.module:factory) plants and controllers with --plants / --controllers,
e.g. the baselines pid and los (``--controllers paper lookahead pid los``).
Writes the analogues of Figures 3-9 per run, Figure 13 (error norms of all runs)
and a summary table of the metrics into OUT: results/paper/ for the paper's settings; any other
settings default to results/paper-tf<TF>[-log<INTERVAL>][-subset]/ so that they never replace the
full results. An OUT that holds a summary made with other settings is refused unless --force.

example:
  funnel-jax reproduce                      # the paper's settings → results/paper/, ~1-2 min on 2 cores
  funnel-jax reproduce --tf 300             # → results/paper-tf300/
  funnel-jax reproduce --tf 300 --out /tmp/paper-short
  funnel-jax reproduce --plants vessel --controllers paper no-funnel lookahead pid los --out results/comparison
"""
from __future__ import annotations

import argparse
import json
import pathlib
import platform
import re
import sys
import time

from funnel_jax import registry
from funnel_jax.cli.common import known_names
from funnel_jax.config import CONTROLLERS, PLANTS, RunConfig, flat_settings

# The converged answer reported beside the paper's Euler 1 ms: RK4 at 0.25 ms (results/convergence).
VERIFY_INTEGRATOR, VERIFY_REFINE = "rk4", 4
VERIFIED_COLUMNS = ["plant", "controller", "verify_status", "diverged", "fine_diverged", "divergence_time",
                    "fine_divergence_time", "chaos_divergence_time_shift", "violated", "fine_violated",
                    "first_violation_time", "fine_first_violation_time", "converged", "fine_converged",
                    "conv_time", "fine_conv_time"]

HELP = "reproduce Simulation A on every plant × controller variant; figures + summary table"

SUMMARY_COLUMNS = [
    "plant", "controller", "diverged", "divergence_time", "violated", "max_ratio", "first_violation_time",
    "time_outside", "converged", "conv_time_1", "conv_time_2", "iae_1", "iae_2", "ise_1", "ise_2",
    "effort", "max_abs_tau_u", "max_abs_tau_r", "max_abs_r", "max_abs_v",
    "err_norm_at_10", "err_norm_at_100", "err_norm_at_1000", "err_norm_at_1800", "wall_s",
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", help="output directory (default results/paper for the paper's settings, "
                                 "else results/paper-tf<TF>…)")
    p.add_argument("--force", action="store_true", help="replace an OUT that holds a summary of other settings")
    p.add_argument("--tf", type=float, default=1800.0, help="final time, s (default 1800, the paper's)")
    p.add_argument("--log-interval", type=float, default=0.1, help="trajectory log interval, s")
    p.add_argument("--plants", nargs="+", default=list(PLANTS), metavar="NAME",
                   help=f"plants (default {' '.join(PLANTS)}; registered: {', '.join(known_names(registry.plants))})")
    p.add_argument("--controllers", nargs="+", default=list(CONTROLLERS), metavar="NAME",
                   help=f"controllers (default the paper's {' '.join(CONTROLLERS)}; registered: "
                        f"{', '.join(known_names(registry.controllers))})")
    p.add_argument("--no-trajectories", action="store_true", help="do not write the trajectory parquet files")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the check of each variant at a finer integration (funnel_jax.sim.verify; written to "
                        "verified.csv and beside the summary table)")
    p.add_argument("--verify-integrator", default=VERIFY_INTEGRATOR, metavar="NAME",
                   help=f"the finer run's integrator (default {VERIFY_INTEGRATOR})")
    p.add_argument("--verify-refine", type=int, default=VERIFY_REFINE, metavar="N",
                   help=f"the finer run's step is 1 ms / N (default {VERIFY_REFINE})")


TABLE_COLUMNS = ["plant", "controller", "diverged", "divergence_time", "violated", "max_ratio", "first_violation_time",
                 "converged", "conv_time_1", "conv_time_2", "err_norm_at_1800", "max_abs_tau_u", "max_abs_tau_r",
                 "max_abs_r"]
VERIFIED_TABLE_COLUMNS = [c for c in VERIFIED_COLUMNS if c != "chaos_divergence_time_shift"]


def _markdown(rows: list[dict], cols: list[str] = TABLE_COLUMNS) -> str:
    """A markdown table of ``rows`` (dicts) with the columns ``cols``."""

    def fmt(v):
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return "—" if v != v else f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r[c]) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _verified(metrics: dict, cfg: RunConfig, args) -> dict:
    """The verification entries of one variant: its fine run and chaos probe (funnel_jax.sim.verify)."""
    import numpy as np

    from funnel_jax.sim.components import default_params
    from funnel_jax.sim.driver import run as run_rollout
    from funnel_jax.sim.io import metrics_dict
    from funnel_jax.sim.verify import Verification, compare, perturbed

    v = Verification(refine=args.verify_refine, integrator=args.verify_integrator)
    quick = cfg.replace(log_interval=cfg.tf)  # metrics only
    params = default_params(cfg)

    def rows(m):
        return {k: np.atleast_1d(np.asarray(a)) for k, a in m.items()}

    probe = run_rollout(perturbed(params, v.chaos), quick).metrics
    fine = run_rollout(params, v.fine_config(quick)).metrics
    c = compare(rows(metrics), rows(fine), rows(probe), cfg, v)
    prim = metrics_dict(metrics)
    return {**{k: prim[k] for k in ("diverged", "divergence_time", "violated", "first_violation_time", "converged",
                                    "conv_time")}, **{k: (a[0].item() if hasattr(a[0], "item") else a[0])
                                                      for k, a in c.items() if k in VERIFIED_COLUMNS}}


def default_out(args: argparse.Namespace) -> pathlib.Path:
    """results/paper for the paper's settings; a name of its own for any other."""
    name = "paper"
    if args.tf != 1800.0:
        name += f"-tf{args.tf:g}"
    if args.log_interval != 0.1:
        name += f"-log{args.log_interval:g}"
    if sorted(args.plants) != sorted(PLANTS) or sorted(args.controllers) != sorted(CONTROLLERS):
        name += "-subset"
    return pathlib.Path("results") / name


def _held_settings(out: pathlib.Path) -> tuple[float | None, list] | None:
    """(tf, [(plant, controller)]) of the summary already in ``out``; None when there is none."""
    csv = out / "summary.csv"
    if not csv.exists():
        return None
    import re

    import pandas as pd

    try:
        rows = pd.read_csv(csv)[["plant", "controller"]].values.tolist()
    except Exception:  # an unreadable summary is not ours to replace either
        rows = None
    md = out / "summary.md"
    m = re.search(r"reproduce --tf ([0-9.eE+-]+)", md.read_text()) if md.exists() else None
    return (float(m[1]) if m else None), rows


def preflight(args: argparse.Namespace) -> tuple[pathlib.Path, RunConfig]:
    """Every check before the first rollout: settings, output directory, memory, what OUT holds."""
    from funnel_jax.cli.common import UsageError
    from funnel_jax.sim.preflight import check_memory, check_output_dir, simulate_bytes

    try:
        base = RunConfig(tf=args.tf, log_interval=args.log_interval)  # Euler, dt = 1 ms, float64
    except (ValueError, TypeError) as e:
        raise UsageError(re.sub(r"^(tf|log_interval) = ", lambda m: f"--{m[1].replace('_', '-')} ", str(e))) from None
    try:  # every named plant and controller is a registered component
        for plant in args.plants:
            for ctrl in args.controllers:
                base.replace(plant=plant, controller=ctrl)
    except ValueError as e:
        raise UsageError(str(e)) from None
    out = pathlib.Path(args.out) if args.out else default_out(args)
    check_output_dir(out, "--out")
    n = len(args.plants) * len(args.controllers)
    check_memory(n * simulate_bytes(base.n_logs), f"reproduce with tf = {args.tf:g} s and log interval "
                 f"{args.log_interval:g} s ({n} runs of {base.n_logs + 1} logged rows, all kept for Figure 13)",
                 "shorten --tf or raise --log-interval")
    if not args.no_verify:
        from funnel_jax.sim.verify import Verification

        try:
            Verification(refine=args.verify_refine, integrator=args.verify_integrator).fine_config(base)
        except ValueError as e:
            raise UsageError(str(e).replace("verify.refine", "--verify-refine")) from None
    held = _held_settings(out)
    want = [[p, c] for p in args.plants for c in args.controllers]
    if held is not None and not args.force and (held[0] != args.tf or held[1] != want):
        tf = "unknown tf" if held[0] is None else f"tf = {held[0]:g} s"
        raise UsageError(f"--out {out} holds a summary made with other settings ({tf}, "
                         f"{len(held[1] or [])} variants); choose another --out or pass --force to replace it")
    return out, base


def run(args: argparse.Namespace) -> int:
    import jax

    from funnel_jax import __version__
    from funnel_jax.analysis.plots import fig_error_norms, paper_figures
    from funnel_jax.sim.components import default_params
    from funnel_jax.sim.driver import run as run_rollout
    from funnel_jax.sim.io import metrics_dict, trajectory_frame, write_parquet_atomic, write_text_atomic

    out, base = preflight(args)
    rows, frames, checked = [], {}, []
    for plant in args.plants:
        for ctrl in args.controllers:
            cfg = base.replace(plant=plant, controller=ctrl)
            name = f"{plant}_{ctrl}"
            t0 = time.perf_counter()
            res = run_rollout(default_params(cfg), cfg, progress=sys.stderr.isatty(), desc=name)
            wall = time.perf_counter() - t0
            df = trajectory_frame(res.log)
            m = metrics_dict(res.metrics)
            rows.append({"plant": plant, "controller": ctrl, **{k: m.get(k) for k in SUMMARY_COLUMNS[2:-1]},
                         "wall_s": round(wall, 2)})
            frames[name] = df
            if not args.no_trajectories:
                write_parquet_atomic(df, out / "trajectories" / f"{name}.parquet",
                                     metadata={"run_config": flat_settings(cfg)})
            paper_figures(df, out / name, title=f"Simulation A — plant {plant}, controller {ctrl}")
            if not args.no_verify:
                checked.append({"plant": plant, "controller": ctrl, **_verified(res.metrics, cfg, args)})
            print(f"{name}: diverged={m['diverged']} violated={m['violated']} max_ratio={m['max_ratio']:.3g} "
                  f"err@end={m.get('err_norm_at_1800', float('nan')):.3g} ({wall:.1f} s)", file=sys.stderr)
    fig = fig_error_norms(frames, title="Figure 13 analogue: ‖ξ‖ of every plant / controller variant")
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "fig13_error_norms.png", dpi=120)
    import pandas as pd

    table = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    write_text_atomic(table.to_csv(index=False), out / "summary.csv")
    machine = f"{platform.processor() or platform.machine()}, {jax.devices()[0].platform}, jax {jax.__version__}"
    header = (f"# Simulation A summary\n\nGenerated by `funnel-jax reproduce --tf {args.tf:g}` "
              f"(funnel_jax {__version__}; Euler, dt = 1 ms, float64; {machine}).\n\n")
    body = _markdown(rows)
    if checked:
        v = pd.DataFrame(checked, columns=VERIFIED_COLUMNS)
        write_text_atomic(v.to_csv(index=False), out / "verified.csv")
        body += (f"\n## Beside it, the converged answer\n\nEach variant again with {args.verify_integrator} at dt = "
                 f"{1e3 * base.dt / args.verify_refine:g} ms (*fine*) and, at Euler 1 ms, from an initial state moved "
                 "by 1e-10 (chaos probe); status as in funnel_jax.sim.verify (docs/guide/verification.md). "
                 "verified.csv has every column.\n\n" + _markdown(checked, VERIFIED_TABLE_COLUMNS))
    write_text_atomic(header + body, out / "summary.md")
    print(json.dumps(rows, indent=1, default=str))
    return 0
