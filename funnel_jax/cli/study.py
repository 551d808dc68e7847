"""Run one of the studies behind the committed results: convergence, stiffness, the Otter, the comparison table, the verified fractions.

example:
  funnel-jax study convergence                       # every example sweep → results/convergence/convergence.{parquet,md,png}
  funnel-jax study convergence /tmp/conv quick       # one sweep (sweeps/quick.toml) into /tmp/conv
  funnel-jax study stiffness                         # → results/convergence/stiffness.{json,md}
  funnel-jax study otter --tf 300 --out /tmp/otter   # the Otter with its thrust limits → summary.{md,csv}
  funnel-jax study comparison                        # the tables of sweeps/comparison/*.toml → results/comparison/summary.md
  funnel-jax study verified                          # the verified fraction of every dataset → results/verified.md
"""
from __future__ import annotations

import argparse
import math
import pathlib
import sys

from funnel_jax.cli.common import UsageError

HELP = "the studies behind the committed results (convergence, stiffness, otter, comparison, verified)"

LADDER_MS = {"euler": "1,0.5,0.25,0.125", "rk4": "2,1,0.5,0.25"}  # analysis.convergence.LADDER, in ms
SPECS = ("paper_gains", "lookahead", "model_mismatch", "funnel_shape", "initial_conditions",
         "tuned_neighbourhood")  # analysis.convergence.SPECS (checked by the tests)


def _log(s: str) -> None:
    print(f"funnel-jax: {s}", file=sys.stderr, flush=True)


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="study", required=True, metavar="STUDY")

    def add(name, fn, help, doc):
        sp = sub.add_parser(name, help=help, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
        sp.set_defaults(_study=fn)
        return sp

    sp = add("convergence", _convergence, "verdicts and event times of each example sweep against dt",
             "Verdicts and event times of representative runs of each example sweep against dt (Euler and RK4 at a\n"
             "ladder of steps, the finest RK4 the reference; funnel_jax.analysis.convergence).\n\n"
             "example:\n  funnel-jax study convergence\n  funnel-jax study convergence /tmp/conv quick lookahead\n"
             "  funnel-jax study convergence results/convergence --from a/convergence.parquet b/convergence.parquet")
    sp.add_argument("out", nargs="?", default="results/convergence", help="output directory (default results/convergence)")
    sp.add_argument("specs", nargs="*", metavar="SPEC",
                    help=f"sweep names (sweeps/NAME.toml) or spec paths (default: {', '.join(SPECS)})")
    sp.add_argument("--euler", default=LADDER_MS["euler"], metavar="MS,…", help=f"Euler steps, ms (default {LADDER_MS['euler']})")
    sp.add_argument("--rk4", default=LADDER_MS["rk4"], metavar="MS,…", help=f"RK4 steps, ms (default {LADDER_MS['rk4']})")
    sp.add_argument("--reference", type=float, default=0.25, metavar="MS", help="the reference RK4 step, ms (default 0.25)")
    sp.add_argument("--from", dest="sources", nargs="+", metavar="PARQUET",
                    help="skip the simulations: report the rows of these convergence.parquet files (e.g. the "
                         "sweeps' groups run as separate processes) into OUT")

    sp = add("stiffness", _stiffness, "eigenvalues of the closed loop's Jacobian along representative runs",
             "Eigenvalues of the closed loop's Jacobian along representative runs and the largest stable Euler\n"
             "and RK4 steps (funnel_jax.analysis.stiffness).\n\nexample:\n  funnel-jax study stiffness\n"
             "  funnel-jax study stiffness /tmp/stiff")
    sp.add_argument("out", nargs="?", default="results/convergence", help="output directory (default results/convergence)")

    sp = add("otter", _otter, "Simulation A on the Otter with its real thrust limits, every case verified",
             "Simulation A on the Otter plant with its real thrust limits, for each controller and nominal inertia,\n"
             "every case verified (funnel_jax.analysis.otter_study).\n\nexample:\n  funnel-jax study otter\n"
             "  funnel-jax study otter --tf 300 --out /tmp/otter")
    sp.add_argument("--tf", type=float, default=1800.0, help="final time, s (default 1800, the paper's)")
    sp.add_argument("--out", default="results/otter", help="output directory (default results/otter)")

    sp = add("comparison", _comparison, "the table of the comparison sweeps: funnel laws against baselines",
             "The table of the comparison sweeps (sweeps/comparison/*.toml, one dataset per law in\n"
             "RESULTS/comparison/<law>/) → RESULTS/comparison/summary.md (funnel_jax.analysis.comparison).\n\n"
             "example:\n  for c in paper no-funnel lookahead pid los; do\n"
             "    funnel-jax sweep sweeps/comparison/$c.toml --out results/comparison/$c; done\n"
             "  funnel-jax study comparison")
    sp.add_argument("--results", default="results", metavar="DIR", help="the results directory (default results)")

    sp = add("verified", _verified, "the verified fraction of every dataset with verification columns",
             "The verified fraction of every dataset below RESULTS that carries verification columns\n"
             "→ RESULTS/verified.md (funnel_jax.analysis.verified).\n\nexample:\n  funnel-jax study verified")
    sp.add_argument("--results", default="results", metavar="DIR", help="the results directory (default results)")


def run(args: argparse.Namespace) -> int:
    return args._study(args) or 0


def _steps(text: str, flag: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) / 1e3 for x in text.split(","))
    except ValueError:
        raise UsageError(f"{flag} {text!r}: expected steps in ms separated by commas, e.g. 1,0.5") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise UsageError(f"{flag} {text!r}: every step must be a finite number of ms > 0")
    return vals


def _convergence(args) -> int:
    from funnel_jax.sim.preflight import check_output_dir

    ladder = {"euler": _steps(args.euler, "--euler"), "rk4": _steps(args.rk4, "--rk4")}
    if not (math.isfinite(args.reference) and args.reference > 0):
        raise UsageError(f"--reference {args.reference}: must be a finite number of ms > 0")
    check_output_dir(args.out, "OUT")
    if args.sources:
        if args.specs:
            raise UsageError("--from reports rows already computed; give no SPEC with it")
        for f in args.sources:
            if not pathlib.Path(f).is_file():
                raise UsageError(f"--from {f}: no such file")
    else:
        for name in args.specs or SPECS:
            path = pathlib.Path(name if name.endswith(".toml") else f"sweeps/{name}.toml")
            if not path.is_file():
                raise UsageError(f"SPEC {name!r}: no such spec file {path} (give a sweep name of sweeps/ or a "
                                 "path ending in .toml)")
    from funnel_jax.analysis import convergence
    from funnel_jax.cli.common import read_spec
    from funnel_jax.sweep.spec import SpecError, parse_spec

    for name in [] if args.sources else (args.specs or SPECS):  # every spec parses before anything runs
        path = pathlib.Path(name if name.endswith(".toml") else f"sweeps/{name}.toml")
        try:
            parse_spec(read_spec(str(path)), default_name=path.stem)
        except SpecError as e:
            raise UsageError(f"{path}: {e}") from None
    if args.sources:
        command = "funnel-jax study convergence (rows of " + ", ".join(args.sources) + ")"
    else:
        command = "funnel-jax study convergence " + " ".join(
            [args.out, *args.specs] + [f"--{k} {getattr(args, k)}" for k in ("euler", "rk4") if getattr(args, k) != LADDER_MS[k]]
            + ([f"--reference {args.reference:g}"] if args.reference != 0.25 else []))
    _log("compiling: every scheme and step compiles once (minutes for the example sweeps)")
    return convergence.run(args.out, args.specs, ladder=ladder, reference=("rk4", args.reference / 1e3),
                           sources=args.sources, command=command.strip(), log=_log)


def _stiffness(args) -> int:
    from funnel_jax.sim.preflight import check_output_dir

    check_output_dir(args.out, "OUT")
    from funnel_jax.analysis import stiffness

    _log(f"stiffness: {len(stiffness.CASES)} representative runs, then the Jacobian at every logged state")
    stiffness.run(args.out)
    return 0


def _otter(args) -> int:
    from funnel_jax.sim.preflight import check_output_dir

    if not (math.isfinite(args.tf) and args.tf > 0):
        raise UsageError(f"--tf {args.tf}: must be a finite number of seconds > 0")
    check_output_dir(args.out, "--out")
    import funnel_jax as fj

    try:
        fj.RunConfig(plant="otter", tf=args.tf, log_interval=args.tf / 20)
    except (ValueError, TypeError) as e:
        raise UsageError(f"--tf {args.tf:g}: {e}") from None
    from funnel_jax.analysis import otter_study

    _log(f"otter: {len(otter_study.CASES)} cases of {args.tf:g} s, each verified (a run at dt / 2 and a chaos probe)")
    path = otter_study.run(args.tf, args.out, log=_log)
    print(path)
    return 0


def _need_datasets(root: pathlib.Path, names, what: str) -> None:
    missing = [n for n in names if not any((root / n).glob("chunk-*.parquet"))]
    if missing:
        raise UsageError(f"{what}: no dataset in {', '.join(str(root / n) for n in missing)}; run its sweep first "
                         f"(funnel-jax sweep sweeps/comparison/{missing[0]}.toml --out {root / missing[0]})")


def _comparison(args) -> int:
    from funnel_jax.analysis import comparison
    from funnel_jax.sim.preflight import check_input_dir, check_output_file

    root = pathlib.Path(args.results)
    check_input_dir(root, "--results")
    _need_datasets(root / "comparison", comparison.LAWS, "study comparison")
    check_output_file(root / "comparison" / "summary.md", "--results")
    comparison.run(root)
    return 0


def _verified(args) -> int:
    from funnel_jax.analysis import verified
    from funnel_jax.sim.preflight import check_input_dir, check_output_file

    root = pathlib.Path(args.results)
    check_input_dir(root, "--results")
    check_output_file(root / "verified.md", "--results")
    try:
        verified.run(root)
    except FileNotFoundError as e:
        raise UsageError(str(e)) from None
    return 0
