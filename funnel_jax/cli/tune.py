"""Tune controller gains by gradient descent through the closed-loop rollout (optax).

Writes into OUT (default results/<name>/, <name> from the spec): history.parquet (step, loss and
its terms, parameters, gradient norm, finite flag), best.toml (accepted by `funnel-jax simulate
--params`, which replays the tuning's run from its [run] table, and by a sweep spec's `[base]
params_file`), loss.png and before_after.png (error vs
funnel, base and tuned), summary.json. The optimiser state is saved to OUT/_tune_state.npz after
every step: an interrupted run continues with --resume. An OUT that already holds a tuning is
refused unless --resume (continue it) or --force (start afresh and replace it).

example:
  funnel-jax tune sweeps/tune_lookahead.toml --out results/my_tune
  funnel-jax tune sweeps/tune_paper.toml --steps 5 --out /tmp/t
  funnel-jax tune sweeps/tune_paper.toml --steps 10 --out /tmp/t --resume   # 5 more steps
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import pathlib
import sys
import time

from funnel_jax.cli.common import UsageError, read_spec

# Bytes per carry stored for the backward pass, per run: the plant, controller and metric state with
# the scan's residuals (an upper estimate; ~100 float64 values and their cotangent bookkeeping).
TUNE_BYTES_PER_STORED_CARRY = 4e3

HELP = "gradient-based tuning of gains through the rollout (optax); history, best.toml, figures"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="tuning spec, TOML (see sweeps/tune_*.toml)")
    p.add_argument("--out", help="output directory (default results/<name>/)")
    p.add_argument("--steps", type=int, help="override tune.steps")
    p.add_argument("--no-figures", action="store_true", help="skip loss.png and before_after.png")
    p.add_argument("--resume", action="store_true", help="continue the tuning saved in OUT/_tune_state.npz")
    p.add_argument("--force", action="store_true", help="replace a tuning already in OUT")
    p.add_argument("--log-every", type=int, metavar="N",
                   help="when stderr is not a terminal, a progress line every N steps (default steps/20, ≥ 1)")


def _figures(spec, res, out: pathlib.Path) -> None:
    from funnel_jax.analysis.plots import plt  # headless by default, keeps a notebook's backend
    from funnel_jax.sim.driver import run as run_rollout
    from funnel_jax.sim.io import trajectory_frame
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
    import numpy as np

    from funnel_jax.sim.io import metrics_dict, write_parquet_atomic, write_text_atomic
    from funnel_jax.sim.preflight import check_memory, check_output_dir, sweep_chunk_bytes
    from funnel_jax.sweep.spec import SpecError
    from funnel_jax.tune import STATE_FILE, apply_values, best_toml, parse_tune_spec, run_tune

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
    if args.log_every is not None and args.log_every < 1:
        raise UsageError(f"--log-every {args.log_every} must be ≥ 1")
    if args.resume and args.force:
        raise UsageError("--resume continues the tuning in OUT, --force replaces it: give one of them")
    out = pathlib.Path(args.out or f"results/{spec.name}")
    check_output_dir(out, "--out")
    state_path = out / STATE_FILE
    if args.resume and not state_path.exists():
        raise UsageError(f"--resume: {out} holds no saved tuning state ({STATE_FILE}); run without --resume")
    held = [n for n in ("best.toml", "history.parquet", STATE_FILE) if (out / n).exists()]
    if held and not (args.resume or args.force):
        raise UsageError(f"--out {out} already holds a tuning ({', '.join(held)}); pass --resume to continue it, "
                         "--force to replace it, or choose another --out")
    cfg = spec.cfg
    stored = (cfg.n_logs + cfg.steps_per_log) if cfg.checkpoint else cfg.n_steps  # carries kept for the backward pass
    n_batch = max(1, int(np.prod([len(a.values) for a in spec.robust]))) if spec.robust else 1
    check_memory(sweep_chunk_bytes(n_batch) + stored * n_batch * TUNE_BYTES_PER_STORED_CARRY,
                 f"tuning ({n_batch} run(s), {stored} stored carries each for the gradient)",
                 "enable tune.checkpoint, shorten tf or use fewer robust values")
    if args.force and state_path.exists():
        state_path.unlink()

    def log(s):
        print(f"funnel-jax: {s}", file=sys.stderr)

    every = args.log_every or max(1, spec.steps // 20)
    t0 = time.perf_counter()
    try:
        res = run_tune(spec, log=log, progress=sys.stderr.isatty(), state_path=state_path, resume=args.resume,
                       log_every=every)
    except SpecError as e:
        raise UsageError(str(e)) from None
    except RuntimeError as e:  # no finite loss at all
        print(f"funnel-jax: error: {e}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    write_parquet_atomic(res.history, out / "history.parquet", metadata={"tune_spec": spec.text})
    write_text_atomic(best_toml(spec, res), out / "best.toml")
    if not args.no_figures:
        _figures(spec, res, out)
    from funnel_jax.sim.driver import run as run_rollout

    cfg = spec.cfg.replace(checkpoint=False, truncate_blocks=0)
    before = metrics_dict(run_rollout(spec.base, cfg).metrics)
    after = metrics_dict(run_rollout(apply_values(spec.base, res.best), cfg).metrics)
    keys = ["max_ratio", "violated", "diverged", "conv_time", "iae_1", "iae_2", "effort"]
    summary = {"out": str(out), "spec_sha256": hashlib.sha256(spec.text.encode()).hexdigest(), "steps": spec.steps,
               "wall_s": round(wall, 2), "initial_loss": res.initial_loss, "best_loss": res.best_loss,
               "best": {k: v.tolist() for k, v in res.best.items()},
               "before": {k: before[k] for k in keys}, "after": {k: after[k] for k in keys}}
    write_text_atomic(json.dumps(summary, indent=1, default=str) + "\n", out / "summary.json")
    print(json.dumps(summary, indent=1, default=str))
    return 0
