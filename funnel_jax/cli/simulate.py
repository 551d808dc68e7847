"""Simulate one closed-loop run, write its trajectory to parquet, print its metrics as JSON.

example:
  funnel-jax simulate --tf 60 --set k1=6 --out run.parquet --plot figs/
  funnel-jax simulate --controller lookahead --params results/tune_lookahead/best.toml   # gains from `funnel-jax tune`
  funnel-jax simulate --params sweeps/example_params.toml     # a hand-written [controller] / [run] fragment
  funnel-jax simulate --controller lookahead --profile asv-small --tf 300   # sampled at 50 Hz, noisy sensors, thruster limits

Writes results/simulate/trajectory.parquet unless --out is given.
"""
from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys

from funnel_jax import __version__
from funnel_jax.cli.common import add_run_options, build
from funnel_jax.driver import run as run_rollout
from funnel_jax.io import metrics_json, trajectory_frame, write_parquet_atomic
from funnel_jax.preflight import check_memory, check_output_dir, check_output_file, simulate_bytes
from funnel_jax.validate import initially_inside

HELP = "simulate one run; trajectory → parquet, metrics → JSON on stdout"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_options(p)
    p.add_argument("--out", default="results/simulate/trajectory.parquet",
                   help="trajectory parquet path (default results/simulate/trajectory.parquet)")
    p.add_argument("--plot", metavar="DIR", help="write the paper-style figures (PNG) into DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    params, cfg = build(args)
    check_output_file(args.out, "--out")
    if args.plot:
        check_output_dir(args.plot, "--plot")
    check_memory(simulate_bytes(cfg.n_logs), f"simulate with tf = {cfg.tf:g} s and log interval {cfg.log_interval:g} s "
                 f"({cfg.n_logs + 1} logged rows)", "shorten --tf or raise --log-interval")
    if not bool(initially_inside(params, cfg.controller)):
        print("funnel-jax: warning: the initial tracking error is outside the funnel (|ξ_i(0)| ≥ ϱ0); "
              "the paper's guarantees assume it starts inside", file=sys.stderr)
    show = not args.no_progress and cfg.n_steps >= 200_000 and sys.stderr.isatty()
    res = run_rollout(params, cfg, progress=show)
    df = trajectory_frame(res.log)
    meta = {"funnel_jax_version": __version__, "run_config": dataclasses.asdict(cfg),
            "metrics": metrics_json(res.metrics)}
    write_parquet_atomic(df, args.out, metadata=meta)
    print(f"funnel-jax: wrote {args.out} ({len(df)} rows)", file=sys.stderr)
    if args.plot:
        from funnel_jax.plots import paper_figures

        paper_figures(df, pathlib.Path(args.plot), title=f"{cfg.plant} / {cfg.controller}")
    print(metrics_json(res.metrics))
    return 0
