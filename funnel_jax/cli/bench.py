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
"""
from __future__ import annotations

import argparse
import json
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
    p.add_argument("--budget", type=float, default=240.0, help="--device gpu: stop after this many seconds (default 240)")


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

    write_text_atomic(json.dumps({"machine": machine(), "command": "funnel-jax " + " ".join(map(shlex.quote, sys.argv[2:])),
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
    import math

    from funnel_jax.sim.preflight import check_output_dir

    if args.dry_run and args.device != "gpu":
        raise UsageError("--dry-run goes with --device gpu")
    if args.quick and args.device == "gpu":
        raise UsageError("--quick is for the CPU bench; the GPU one has --dry-run")
    if not (math.isfinite(args.budget) and args.budget > 0):
        raise UsageError(f"--budget {args.budget}: must be a finite number > 0 seconds")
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
    command = "funnel-jax bench" + "".join(" " + shlex.quote(a) for a in sys.argv[2:]) if sys.argv[1:2] == ["bench"] else "funnel-jax bench"
    path = report.write(result, args.out, command)
    print(path.read_text())
    return 0
