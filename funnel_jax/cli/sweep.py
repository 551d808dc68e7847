"""Run a declarative parameter sweep (TOML spec) into a parquet dataset directory.

The plan is cut into fixed-size chunks, each one vmapped, jitted call; every chunk is
written atomically as it finishes, so Ctrl-C keeps finished work and --resume skips it.

example:
  funnel-jax sweep sweeps/quick.toml                 # → results/quick/
  funnel-jax sweep sweeps/paper_gains.toml --dry-run # runs, chunks, memory and time estimate, first rows
  funnel-jax sweep sweeps/paper_gains.toml --resume  # continue an interrupted sweep
  funnel-jax sweep sweeps/paper_gains.toml --shard 3/16 --out /shared/paper_gains   # one slice of a job array
  funnel-jax sweep sweeps/paper_gains.toml --executor ray --address auto             # a Ray task per chunk
  funnel-jax sweep sweeps/initial_conditions_refined.toml   # a [refine] grid: coarse first, then its boundary

Progress: a bar on a terminal, plain lines every 10 s (or tenth of the runs) otherwise, e.g. in a
Slurm or CI log. A full disk (or quota, or an I/O error) stops the sweep with the file it could not
write and the number of chunks complete; --resume continues from there.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import re
import sys
import time

from funnel_jax.cli.common import PlainProgress, UsageError, duration, read_spec

EXECUTORS = ("local", "ray")  # funnel_jax.sweep.execute.EXECUTORS (checked by the tests)

# Compiling a sweep chunk's programs (init, the segment scan, finish) once per process: the first
# chunk of sweeps/quick.toml (32 runs, Euler, continuous control) took 25.3 s on the 2-core CI machine,
# the second 0.5 s. Other schemes scale by the first-call overhead that `funnel-jax bench
# --verification` measured against Euler's (results/bench/verification.json), else by COMPILE_RATIO.
COMPILE_S_EULER = 25.0
COMPILE_RATIO = {("euler", "continuous"): 1.0, ("rk4", "continuous"): 1.5, ("euler", "sampled"): 2.1}
COMPILE_RATIO_DEFAULT = 1.5

HELP = "run a sweep spec (TOML) → chunked, resumable parquet dataset"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="sweep spec, TOML (see sweeps/)")
    p.add_argument("--out", help="dataset directory (default results/<name>/, <name> from the spec)")
    p.add_argument("--resume", action="store_true", help="continue: skip chunks already written (same spec only)")
    p.add_argument("--shard", metavar="I/N", help="run only chunks j with j mod N = I (0 ≤ I < N)")
    p.add_argument("--dry-run", action="store_true", help="print the plan and estimates; compute nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="who computes the chunks: this process (local, default) or a Ray task per chunk "
                        "(ray; needs pip install 'funnel-jax[ray]'); the dataset is the same")
    p.add_argument("--address", metavar="ADDR",
                   help="with --executor ray: the Ray cluster, as for ray.init (auto, HOST:PORT; default "
                        "RAY_ADDRESS, else a cluster started on this machine by `ray start`, else a new "
                        "local instance)")


def _shard(text: str | None):
    if text is None:
        return None
    m = re.fullmatch(r"(\d+)/(\d+)", text)
    if not m or not 0 <= int(m[1]) < int(m[2]):
        raise UsageError(f"--shard {text!r}: expected I/N with 0 ≤ I < N, e.g. 0/4")
    return int(m[1]), int(m[2])


def _throughput(chunk_size: int = 1024) -> float:
    """Run-steps/s for the estimate: the bench's float64 figure at the batch nearest the chunk size."""
    import numpy as np

    from funnel_jax.sweep.execute import DEFAULT_THROUGHPUT

    path = pathlib.Path("results/bench/throughput.json")
    try:
        data = json.loads(path.read_text())
        by = {int(b): float(v) for b, v in data.get("by_batch", {}).items()}
        if by:
            return by[min(by, key=lambda b: abs(np.log(b / chunk_size)))]
        return float(data["run_steps_per_s"])
    except (OSError, KeyError, ValueError, TypeError):
        return DEFAULT_THROUGHPUT


def _step_cost(integrator: str, control: str, path="results/bench/verification.json") -> float | None:
    """Measured cost of one step of (integrator, control) in Euler continuous-control steps, from the
    committed figures of ``funnel-jax bench --verification`` (the fastest case of each kind);
    None where that pair was not measured."""
    try:
        cases = json.loads(pathlib.Path(path).read_text())["cases"].values()

        def rate(i, c):
            return max(x["run_steps_per_s"] for x in cases if x["integrator"] == i and x["control"] == c)

        return rate("euler", "continuous") / rate(integrator, control)
    except (OSError, KeyError, ValueError, TypeError):
        return None


def compile_estimate(integrator: str, control: str, verified: bool,
                     path="results/bench/verification.json") -> tuple[float, str]:
    """(seconds, how it was estimated) to compile one sweep chunk's programs, once per process.

    :data:`COMPILE_S_EULER` (measured on the first chunk of sweeps/quick.toml) times the ratio of this
    scheme's first-call overhead (``plain_cold_s - plain_s``) to Euler's in the committed
    ``funnel-jax bench --verification`` figures, else :data:`COMPILE_RATIO`; twice that with
    verification, whose finer run compiles programs of its own. Compilation does not grow with the
    number of runs; every process compiles (each Ray worker too).
    """
    ratio, source = None, "rule of thumb"
    try:
        cases = list(json.loads(pathlib.Path(path).read_text())["cases"].values())

        def over(i, c):
            return max(x["plain_cold_s"] - x["plain_s"] for x in cases if x["integrator"] == i and x["control"] == c)

        ratio, source = over(integrator, control) / over("euler", "continuous"), f"scaled by {path}"
    except (OSError, KeyError, ValueError, TypeError, ZeroDivisionError):
        pass
    if ratio is None or not ratio > 0:
        ratio, source = COMPILE_RATIO.get((integrator, control), COMPILE_RATIO_DEFAULT), "rule of thumb"
    secs = COMPILE_S_EULER * ratio * (2.0 if verified else 1.0)
    return secs, (f"{source}; the first chunk of sweeps/quick.toml compiled in {COMPILE_S_EULER:g} s on a 2-core "
                  "machine; once per process")


def run(args: argparse.Namespace) -> int:
    from funnel_jax.sim.preflight import PreflightError, check_memory, check_output_dir, sweep_chunk_bytes
    from funnel_jax.sweep.execute import (
        ChunksFailed,
        ExecutorError,
        get_executor,
        n_chunks,
        planned_chunks,
        run_sweep,
        shard_chunks,
    )
    from funnel_jax.sweep.integrity import ChunksClaimed, chunk_file, read_manifest
    from funnel_jax.sweep.plan import check_plan, plan_table
    from funnel_jax.sweep.spec import SpecError, parse_spec

    path = pathlib.Path(args.spec)
    text = read_spec(args.spec)
    shard = _shard(args.shard)
    if args.address is not None and args.executor != "ray":
        raise UsageError("--address is for --executor ray")
    try:
        spec = parse_spec(text, default_name=path.stem)
        out = pathlib.Path(args.out or f"results/{spec.name}")
        check_output_dir(out, "--out")
        padded = min(spec.chunk_size, spec.n_runs)  # runs per compiled call (a chunk is never padded beyond the sweep)
        mem_mb = sweep_chunk_bytes(padded) / 1e6
        if not args.dry_run:
            check_memory(sweep_chunk_bytes(padded), f"one chunk of {padded} runs (chunk_size = {spec.chunk_size})",
                         "lower chunk_size in the spec")
        if args.dry_run:
            plan = plan_table(spec)
            inside = check_plan(spec, plan)
            mine = shard_chunks(spec, shard)
            runs = min(len(mine) * padded, spec.n_runs)
            steps = runs * spec.cfg.n_steps
            left = [j for j in mine if not chunk_file(out, j).exists()]
            print(f"sweep {spec.name!r}: {spec.n_runs} runs × {spec.cfg.n_steps} steps "
                  f"({spec.cfg.plant} / {spec.cfg.controller}, {spec.cfg.integrator}, dt = {spec.cfg.dt:g} s, "
                  f"tf = {spec.cfg.tf:g} s, {spec.cfg.dtype})")
            print(f"chunks: {n_chunks(spec)} of {spec.chunk_size} runs; this shard: {len(mine)}, "
                  f"not yet written in {out}: {len(left)}")
            if spec.refine is not None:
                print(_refine_line(spec))
            rate = _throughput(padded)
            from funnel_jax.sim.components import components

            # the bench's rate is Euler's with continuous control: another scheme or the sampled loop costs
            # what bench.verification measured per step; unmeasured, a scheme of s stages costs s× (rk4: 4)
            cfg = spec.cfg
            step = _step_cost(cfg.integrator, cfg.control) or float(components(cfg).integrator.stages)
            secs = steps / rate * step * (spec.verify.cost(cfg) if spec.verify else 1.0)
            if spec.verify:
                v = spec.verify
                ladder = ""
                if v.ladder:
                    r = v.refine
                    finer = f"dt / {r**2}" + (f" … dt / {r**(v.rungs - 1)}" if v.rungs > 3 else "")
                    ladder = (f", then {finer} only for the runs not settled (the escalating check, {v.rungs} "
                              f"rungs: at most ≈ {v.most_cost(spec.cfg):g}×)")
                print(f"verification: every run again at dt / {v.refine} ({v.integrator or spec.cfg.integrator})"
                      f"{_probes(v)}: ≈ {v.cost(spec.cfg):g}× a plain sweep{ladder}")
            comp, source = compile_estimate(cfg.integrator, cfg.control, spec.verify is not None)
            print(f"estimated memory ≈ {mem_mb:.0f} MB; estimated time ≈ {duration(comp + secs)} = compiling "
                  f"≈ {duration(comp)} + computing ≈ {duration(secs)}")
            print(f"  compiling: {source}")
            print(f"  computing: at {rate:.3g} Euler run-steps/s, {step:.2g}× per {cfg.integrator}"
                  f"{' sampled' if cfg.control == 'sampled' else ''} step (chunks whose runs all diverge stop early)")
            try:
                check_memory(sweep_chunk_bytes(padded), f"one chunk of {padded} runs (chunk_size = {spec.chunk_size})",
                             "lower chunk_size in the spec")
            except PreflightError as e:
                print(f"the real run would be refused: {e}")
            print(f"runs starting outside the funnel: {int((~inside).sum())}")
            print(plan.head(10).to_string(index=False))
            return 0

        def log(s):
            print(f"funnel-jax: {s}", file=sys.stderr, flush=True)

        tty = sys.stderr.isatty()
        lines = None
        if not args.no_progress and not tty:  # a log file: plain lines instead of a bar
            lines, t0 = {}, time.monotonic()

            def on_runs(done, total):  # a refined sweep reports each level's runs: a new total, a new line of counts
                if lines.get("total") != total:
                    lines.update(total=total, p=PlainProgress(total, spec.name, "runs", t0=t0))
                return lines["p"].update(done)

        try:
            executor = get_executor(args.executor, **({"address": args.address} if args.executor == "ray" else {}))
            res = run_sweep(spec, out, resume=args.resume, shard=shard, progress=not args.no_progress and tty,
                            log=log if not args.no_progress else _errors_only(log), executor=executor,
                            on_runs=on_runs if lines is not None else None)
        except (ExecutorError, ChunksClaimed) as e:
            raise UsageError(str(e)) from None
        except ChunksFailed as e:
            print(f"funnel-jax: error: {e}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            total = planned_chunks(spec, read_manifest(out) if out.is_dir() else None)
            done = sum(chunk_file(out, j).exists() for j in range(total))
            print(f"funnel-jax: interrupted; {done} of {total} chunks{' planned so far' if spec.refine else ''} are "
                  f"written in {out}; rerun with --resume to continue", file=sys.stderr)
            return 130
    except SpecError as e:
        raise UsageError(f"{args.spec}: {e}") from None
    summary = {"out": str(res.out), "n_runs": res.n_runs, "n_chunks": res.n_chunks,
               "chunks_run": len(res.chunks_run), "chunks_skipped": len(res.chunks_skipped),
               "wall_s": round(res.wall_s, 2)}
    if res.levels is not None:  # a refined sweep: the runs of each level, and whether its last level is written
        summary.update(runs_per_level=[lv["runs"] for lv in res.levels], complete=res.complete)
    print(json.dumps(summary, indent=1))
    return 0


def _refine_line(spec) -> str:
    """What the dry run says of a [refine] table: the effective grid, and the bound on the runs."""
    import numpy as np

    r = spec.refine
    fine = " × ".join(str(len(f)) for f in r.fine)
    coarse = " × ".join(str((len(f) - 1) // r.stride + 1) for f in r.fine)
    slices = spec.n_runs // max(1, int(np.prod([(len(f) - 1) // r.stride + 1 for f in r.fine])))
    bound = slices * int(np.prod([len(f) for f in r.fine]))
    split = f"outcome class{' or ' + ', '.join(r.times) + f' (rtol {r.time_rtol:g})' if r.times else ''}"
    return (f"refinement: {coarse} over {', '.join(r.axes)} refined {r.levels} level(s) to an effective {fine} "
            f"({slices} slice(s) of the other axes), splitting cells whose corners differ in {split}; the runs "
            f"above are the coarse grid's (level 0): the levels add those of the split cells, at most {bound} runs in "
            f"all (the uniform {fine} grid's); the estimate below is the coarse grid's")


def _errors_only(log):
    """The sweep's log without its progress notes (--no-progress): warnings and damage reports stay."""
    return lambda s: None if s.startswith("compiling") else log(s)


def _probes(v) -> str:
    """How a Verification's chaos probes read in the estimate ('' when it has none)."""
    if not v.chaos:
        return ""
    if v.chaos_times == (0.0,):
        return f" and a chaos probe ({v.chaos:g})"
    return f" and {len(v.chaos_times)} chaos probes ({v.chaos:g} at t = {', '.join(f'{t:g}' for t in v.chaos_times)} s)"
