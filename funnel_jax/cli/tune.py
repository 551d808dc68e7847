"""Tune controller gains by gradient descent through the closed-loop rollout (optax).

Writes into OUT (default results/<name>/): history.parquet (step, loss and its terms, parameters,
gradient norm, finite flag), best.toml (accepted by `funnel-jax simulate --params` and by a sweep
spec's `[base] params_file`), loss.png and before_after.png (error vs funnel, base and tuned).

example:
  funnel-jax tune sweeps/tune_lookahead.toml
  funnel-jax tune sweeps/tune_paper.toml --steps 5 --out /tmp/t
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

from funnel_jax.cli.common import UsageError, read_spec
from funnel_jax.io import metrics_dict, write_parquet_atomic, write_text_atomic
from funnel_jax.sweep.spec import SpecError

HELP = "gradient-based tuning of gains through the rollout (optax); history, best.toml, figures"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="tuning spec, TOML (see sweeps/tune_*.toml)")
    p.add_argument("--out", help="output directory (default results/<name>/)")
    p.add_argument("--steps", type=int, help="override tune.steps")
    p.add_argument("--no-figures", action="store_true", help="skip loss.png and before_after.png")


def _figures(spec, res, out: pathlib.Path) -> None:
    from funnel_jax.plots import plt  # headless by default, keeps a notebook's backend

    from funnel_jax.driver import run as run_rollout
    from funnel_jax.io import trajectory_frame
    from funnel_jax.tune import apply_values

    h = res.history
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    ax.plot(h.step, h.loss, marker="o", ms=3)
    ax.set_yscale("log")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("loss")
    ax.set_title(f"{spec.name}: loss {res.initial_loss:.4g} → {res.best_loss:.4g}")
    fig.savefig(out / "loss.png", dpi=110)
    plt.close(fig)
    cfg = spec.cfg.replace(checkpoint=False, truncate_blocks=0)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    for label, params in (("base", spec.base), ("tuned", apply_values(spec.base, res.best))):
        df = trajectory_frame(run_rollout(params, cfg).log)
        for i, ax in enumerate(axes):
            ax.plot(df.t, df[f"xi_{i + 1}"], label=f"ξ_{i + 1} {label}")
    for i, ax in enumerate(axes):
        ax.fill_between(df.t, -df.nu, df.nu, color="C4", alpha=0.12, label="funnel ±ν")
        ax.set_ylabel(f"ξ_{i + 1} [m]")
        ax.set_yscale("symlog", linthresh=0.01)  # the 25 m funnel and mm-level errors on one axis
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{spec.name}: tracking error against the funnel, before and after tuning")
    fig.savefig(out / "before_after.png", dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from funnel_jax.tune import apply_values, best_toml, parse_tune_spec, run_tune

    path = pathlib.Path(args.spec)
    text = read_spec(args.spec)
    try:
        spec = parse_tune_spec(text, default_name=path.stem)
        if args.steps is not None:
            if args.steps < 1:
                raise SpecError(f"--steps {args.steps} must be ≥ 1")
            spec = dataclasses.replace(spec, steps=args.steps)
    except SpecError as e:
        raise UsageError(f"{args.spec}: {e}") from None
    out = pathlib.Path(args.out or f"results/{spec.name}")
    t0 = time.perf_counter()
    res = run_tune(spec, log=lambda s: print(f"funnel-jax: {s}", file=sys.stderr), progress=sys.stderr.isatty())
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    write_parquet_atomic(res.history, out / "history.parquet", metadata={"tune_spec": spec.text})
    write_text_atomic(best_toml(spec, res), out / "best.toml")
    if not args.no_figures:
        _figures(spec, res, out)
    from funnel_jax.driver import run as run_rollout

    cfg = spec.cfg.replace(checkpoint=False, truncate_blocks=0)
    before = metrics_dict(run_rollout(spec.base, cfg).metrics)
    after = metrics_dict(run_rollout(apply_values(spec.base, res.best), cfg).metrics)
    keys = ["max_ratio", "violated", "diverged", "conv_time", "iae_1", "iae_2", "effort"]
    summary = {"out": str(out), "wall_s": round(wall, 2), "initial_loss": res.initial_loss, "best_loss": res.best_loss,
               "best": {k: v.tolist() for k, v in res.best.items()},
               "before": {k: before[k] for k in keys}, "after": {k: after[k] for k in keys}}
    write_text_atomic(json.dumps(summary, indent=1, default=str) + "\n", out / "summary.json")
    print(json.dumps(summary, indent=1, default=str))
    return 0
