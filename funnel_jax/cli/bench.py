"""Time funnel_jax against the NumPy and Numba peers on Simulation A; write results/bench/.

Every implementation first runs the same 16 runs and must agree with funnel_jax
(final state and metrics, relative 1e-8) before anything is timed. The table
(results/bench/bench.md) gives run-steps per second, compile time, peak memory,
the ratio to the best peer and the fraction of the CPU's float64 peak.

example:
  funnel-jax bench                        # full CPU bench → results/bench/ (a few minutes)
  funnel-jax bench --quick                # seconds: a smoke test of the whole pipeline → results/bench-quick/
  funnel-jax bench --device gpu           # accelerator: batches 2^10 … 2^20, float32 and float64
  funnel-jax bench --device gpu --dry-run # the same script on the CPU with tiny batches
  funnel-jax bench --verification         # what verification costs → results/bench/verification.{md,json}
  funnel-jax bench --ablation --batch 1024 --steps 2000   # what each rollout change bought (a table)
  funnel-jax bench --work-precision       # error against cost per integrator → results/bench/
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import shlex
import sys

from funnel_jax.cli.common import UsageError

HELP = "time funnel_jax against NumPy and Numba peers → results/bench/"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", help="output directory (default results/bench; with --quick results/bench-quick, "
                                 "so that a smoke test never replaces the full bench)")
    p.add_argument("--force", action="store_true", help="with --quick: allow an OUT that holds a full bench")
    p.add_argument("--quick", action="store_true", help="tiny horizons and batches (seconds)")
    p.add_argument("--device", choices=("cpu", "gpu"), default="cpu", help="cpu: the peer bench; gpu: batch sweep")
    p.add_argument("--dry-run", action="store_true", help="with --device gpu: run the GPU script on the CPU, tiny")
    p.add_argument("--budget", type=float, default=None,
                   help="--device gpu: stop after this many seconds (default 240); "
                   "--work-precision: start no method that would end after this many seconds, judged by its "
                   "previous setting's time (default 2400)")
    g = p.add_argument_group("other benches (one at a time, instead of the peer bench)")
    g.add_argument("--verification", nargs="?", const="results/bench", metavar="OUT",
                   help="the cost of verified runs against plain ones, RK4 against Euler per step "
                        "(funnel_jax.bench.verification) → OUT/verification.{md,json} (default OUT results/bench; "
                        "`sweep --dry-run` reads its step costs and compile times)")
    g.add_argument("--sweep-path", nargs="?", const="results/bench", metavar="OUT",
                   help="`funnel-jax sweep`'s marginal run-steps/s and fixed cost beside driver.run on the 256 "
                        "paper_gains pairs at RK4 1 ms (funnel_jax.bench.sweep_path) → OUT/sweep_path.{md,json} "
                        "(default OUT results/bench; a few minutes)")
    g.add_argument("--ablation", action="store_true",
                   help="what each change to the batched rollout bought (funnel_jax.bench.ablation): a table on stdout")
    g.add_argument("--batch", type=int, default=1024, metavar="B", help="--ablation: runs per batch (default 1024)")
    g.add_argument("--steps", type=int, default=2000, metavar="N", help="--ablation: steps per run (default 2000)")
    g.add_argument("--work-precision", nargs="?", const="results/bench", metavar="OUT",
                   help="error against cost of each integrator (funnel_jax.bench.work_precision) → OUT "
                        "(default results/bench)")
    g.add_argument("--families", nargs="+", metavar="F", default=None,
                   help="--work-precision: the controller families to run (paper, lookahead; default both)")
    g.add_argument("--methods", nargs="+", metavar="M", default=None,
                   help="--work-precision: only these methods (euler, rk4, bosh3, tsit5, ros23, Tsit5, Dopri5, "
                        "Kvaerno5; default all)")


def _budget(value: float | None, default: float) -> float:
    """--budget, checked (a finite number of seconds > 0), or the mode's default."""
    if value is None:
        return default
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"--budget {value}: must be a finite number > 0 seconds")
    return value


def _other(args) -> int | None:
    """--verification, --sweep-path, --ablation or --work-precision: run that bench; None when none is asked for."""
    chosen = [f for f, on in (("--verification", args.verification is not None),
                              ("--sweep-path", args.sweep_path is not None), ("--ablation", args.ablation),
                              ("--work-precision", args.work_precision is not None)) if on]
    if "--work-precision" not in chosen:
        for flag, v in (("--families", args.families), ("--methods", args.methods)):
            if v is not None:
                raise UsageError(f"{flag} goes with --work-precision")
    if not chosen:
        for flag, v, default in (("--batch", args.batch, 1024), ("--steps", args.steps, 2000)):
            if v != default:
                raise UsageError(f"{flag} goes with --ablation")
        return None
    if len(chosen) > 1:
        raise UsageError(f"{' and '.join(chosen)}: give one bench at a time")
    others = [f for f, on in (("--quick", args.quick), ("--device gpu", args.device == "gpu"),
                              ("--dry-run", args.dry_run), ("--out", args.out is not None), ("--force", args.force))
              if on]
    if others:
        raise UsageError(f"{chosen[0]} runs on its own; drop {', '.join(others)}"
                         + (f" (give the output directory as {chosen[0]} OUT)" if "--out" in others else ""))
    from funnel_jax.sim.preflight import check_output_dir

    def log(s):
        print(f"funnel-jax: {s}", file=sys.stderr, flush=True)

    if args.ablation:
        for flag, v in (("--batch", args.batch), ("--steps", args.steps)):
            if v < 1:
                raise UsageError(f"{flag} {v}: must be ≥ 1")
        from funnel_jax.bench import ablation

        log(f"ablation: batch {args.batch}, {args.steps} steps; each row compiles first")
        ablation.run(args.batch, args.steps, log=print)
        return 0
    if args.sweep_path is not None:
        check_output_dir(args.sweep_path, "--sweep-path")
        from funnel_jax.bench import sweep_path

        if not sweep_path.SPEC.is_file():
            raise UsageError(f"--sweep-path times {sweep_path.SPEC}, which this installation lacks (run it from a "
                             "checkout of funnel-jax: pip install -e .)")
        path = sweep_path.run(args.sweep_path, log=log)
        print(path.read_text())
        return 0
    if args.verification is not None:
        check_output_dir(args.verification, "--verification")
        from funnel_jax.bench import verification

        path = verification.run(args.verification, log=log)
        print(path.read_text())
        return 0
    check_output_dir(args.work_precision, "--work-precision")
    budget = _budget(args.budget, 2400.0)
    try:
        from funnel_jax.bench import work_precision
    except ModuleNotFoundError as e:
        if e.name != "funnel_jax.bench.work_precision":
            raise UsageError(f"--work-precision needs {e.name}, which is not installed "
                             "(pip install 'funnel-jax[peers]')") from None
        raise UsageError("--work-precision: this installation has no funnel_jax.bench.work_precision "
                         "(the work-precision bench); update funnel-jax") from None
    kw = {k: tuple(v) for k, v in (("families", args.families), ("only", args.methods)) if v}
    try:
        if kw:
            work_precision.check_selection(kw.get("families", ()), kw.get("only"))
    except ValueError as e:
        raise UsageError(f"--work-precision: {e}") from None
    result = work_precision.run(args.work_precision, log=log, budget_s=budget, **kw)
    if isinstance(result, (str, pathlib.Path)) and pathlib.Path(result).is_file():
        print(pathlib.Path(result).read_text())
    return 0


def _gpu(args) -> int:
    import jax

    from funnel_jax.bench.run import device_sweep, machine

    if args.dry_run:
        batches, n_steps = [2**k for k in range(4, 7)], 200
    else:
        try:
            jax.devices("gpu")
        except RuntimeError:
            raise UsageError("--device gpu: JAX sees no GPU (install jax[cuda12]); "
                             "--dry-run runs the same script on the CPU") from None
        batches, n_steps = [2**k for k in range(10, 21)], 1000
    cases = device_sweep(batches, n_steps=n_steps, budget_s=args.budget, log=lambda s: print(s, file=sys.stderr))
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "gpu-dry-run.json" if args.dry_run else "gpu.json"
    from funnel_jax.sim.io import write_text_atomic

    write_text_atomic(json.dumps({"machine": machine(),
                                  "command": "funnel-jax " + " ".join(map(shlex.quote, sys.argv[2:])),
                                  "cases": cases}, indent=1) + "\n", out / name)
    best = max(cases, key=lambda c: c["run_steps_per_s"]) if cases else None
    print(json.dumps({"out": str(out / name), "cases": len(cases),
                      "best_run_steps_per_s": best and best["run_steps_per_s"], "best": best and
                      f"{best['dtype']} {best['controller']} B={best['batch']}"}, indent=1))
    return 0


def _holds_full_bench(out: pathlib.Path) -> bool:
    try:
        return "--quick" not in json.loads((out / "bench.json").read_text()).get("command", "")
    except (OSError, ValueError, AttributeError):
        return (out / "bench.json").exists()


def run(args: argparse.Namespace) -> int:
    from funnel_jax.sim.preflight import check_output_dir

    other = _other(args)
    if other is not None:
        return other
    if args.dry_run and args.device != "gpu":
        raise UsageError("--dry-run goes with --device gpu")
    if args.quick and args.device == "gpu":
        raise UsageError("--quick is for the CPU bench; the GPU one has --dry-run")
    args.budget = _budget(args.budget, 240.0)
    if args.out is None:
        args.out = "results/bench-quick" if args.quick else "results/bench"
    check_output_dir(args.out, "--out")
    if args.quick and not args.force and _holds_full_bench(pathlib.Path(args.out)):
        raise UsageError(f"--out {args.out} holds a full bench; --quick would replace it with seconds-long figures "
                         "(choose another --out, or pass --force)")
    if args.device == "gpu":
        return _gpu(args)
    from funnel_jax.bench import report
    from funnel_jax.bench.run import Plan, run_bench

    plan = Plan.quick() if args.quick else Plan()
    result = run_bench(plan, log=lambda s: print(s, file=sys.stderr))
    command = ("funnel-jax bench" + "".join(" " + shlex.quote(a) for a in sys.argv[2:]) if sys.argv[1:2] == ["bench"]
               else "funnel-jax bench")
    path = report.write(result, args.out, command)
    print(path.read_text())
    return 0
