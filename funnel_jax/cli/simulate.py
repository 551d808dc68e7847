"""Simulate one closed-loop run, write its trajectory to parquet, print its metrics as JSON.

example:
  funnel-jax simulate --tf 60 --set k1=6 --out run.parquet --plot figs/
  funnel-jax simulate --controller lookahead --params results/tune_lookahead/best.toml   # gains from `funnel-jax tune`
  funnel-jax simulate --params sweeps/example_params.toml     # a hand-written [controller] / [run] fragment
  funnel-jax simulate --controller lookahead --tf 20 --verify --verify-integrator rk4   # verdicts checked at dt/2
  funnel-jax simulate --controller lookahead --profile asv-small --tf 300   # 50 Hz, noisy sensors, thruster limits

Writes results/simulate/trajectory.parquet unless --out is given. A --params file's [run] table (the
best.toml of `funnel-jax tune` has one) sets the run: the tuning's controller, plant, horizon, …; an option
that contradicts it is refused. Progress: a bar on a terminal, plain lines every 10 s otherwise.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

from funnel_jax.cli.common import PlainProgress, UsageError, add_run_options, build

HELP = "simulate one run; trajectory → parquet, metrics → JSON on stdout"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_options(p)
    p.add_argument("--out", default="results/simulate/trajectory.parquet",
                   help="trajectory parquet path (default results/simulate/trajectory.parquet)")
    p.add_argument("--plot", metavar="DIR", help="write the paper-style figures (PNG) into DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("verification (funnel_jax.sim.verify)")
    g.add_argument("--verify", action="store_true",
                   help="repeat the run at dt / --verify-refine and from an initial state moved by 1e-10; "
                        "the metrics JSON gains a 'verification' entry (fine verdicts and times, errors, status)")
    g.add_argument("--verify-refine", type=int, default=2, metavar="N", help="fine step = dt / N (default 2)")
    g.add_argument("--verify-integrator", metavar="NAME", help="fine run's integrator (default: the run's)")


def run(args: argparse.Namespace) -> int:
    from funnel_jax import __version__
    from funnel_jax.sim.driver import run as run_rollout
    from funnel_jax.sim.io import metrics_json, trajectory_frame, write_parquet_atomic
    from funnel_jax.sim.preflight import check_memory, check_output_dir, check_output_file, simulate_bytes
    from funnel_jax.sim.validate import initially_inside

    params, cfg = build(args)
    check = None
    if args.verify or args.verify_integrator or args.verify_refine != 2:
        from funnel_jax.sim.verify import Verification

        try:
            check = Verification(refine=args.verify_refine, integrator=args.verify_integrator)
            check.fine_config(cfg)
        except ValueError as e:
            raise UsageError(str(e).replace("verify.refine", "--verify-refine")) from None
    check_output_file(args.out, "--out")
    if args.plot:
        check_output_dir(args.plot, "--plot")
    check_memory(simulate_bytes(cfg.n_logs), f"simulate with tf = {cfg.tf:g} s and log interval {cfg.log_interval:g} s "
                 f"({cfg.n_logs + 1} logged rows)", "shorten --tf or raise --log-interval")
    if not bool(initially_inside(params, cfg.controller, cfg.scenario)):
        print("funnel-jax: warning: the initial tracking error is outside the funnel (|ξ_i(0)| ≥ ϱ0); "
              "the paper's guarantees assume it starts inside", file=sys.stderr)
    tty = sys.stderr.isatty()
    show = not args.no_progress and cfg.n_steps >= 200_000 and tty
    kw = {"progress": show}
    if not args.no_progress:
        print(f"funnel-jax: compiling the rollout ({cfg.plant} / {cfg.controller}, {cfg.integrator}); the first "
              "call compiles, tens of seconds", file=sys.stderr, flush=True)
        if not tty:  # a log file: plain lines instead of a bar
            lines = PlainProgress(cfg.tf, "simulate", "sim-s")
            kw["on_segment"] = lambda f: lines.update(f * cfg.tf)
    if check is None:
        res, checks = run_rollout(params, cfg, **kw), None
    else:
        from funnel_jax.sim.verify import run_verified

        res, checks = run_verified(params, cfg, check, **kw)
    df = trajectory_frame(res.log)
    from funnel_jax.config import flat_settings

    meta = {"funnel_jax_version": __version__, "run_config": flat_settings(cfg),
            "metrics": metrics_json(res.metrics)}
    write_parquet_atomic(df, args.out, metadata=meta)
    print(f"funnel-jax: wrote {args.out} ({len(df)} rows)", file=sys.stderr)
    if args.plot:
        from funnel_jax.analysis.plots import paper_figures

        paper_figures(df, pathlib.Path(args.plot), title=f"{cfg.plant} / {cfg.controller}")
    if checks is None:
        print(metrics_json(res.metrics))
    else:
        out = json.loads(metrics_json(res.metrics))
        out["verification"] = {k: _scalar(v[0]) for k, v in checks.items()}
        print(json.dumps(out, indent=2, sort_keys=True))
    return 0


def _scalar(v):
    """A JSON value of one verification entry (NaN → null, inf → "inf")."""
    import numpy as np

    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, str):
        return v
    v = float(v)
    return None if math.isnan(v) else ("inf" if math.isinf(v) else v)
