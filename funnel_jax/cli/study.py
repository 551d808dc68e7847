"""Run one of the studies behind the committed results.

The studies: convergence, stiffness, the Otter, the comparison tables, the verified fractions
and their precision. Each study writes its report (a table in markdown, with its figures and
data) into the folder named below.

example:
  funnel-jax study convergence                      # every example sweep → results/convergence
  funnel-jax study convergence /tmp/conv quick      # one sweep (sweeps/quick.toml) into /tmp/conv
  funnel-jax study stiffness                        # → results/convergence
  funnel-jax study otter --tf 300 --out /tmp/otter  # the Otter with its thrust limits → /tmp/otter
  funnel-jax study comparison                       # the table of sweeps/comparison/*.toml → results/comparison
  funnel-jax study laws                             # every law at its own tuned gains on asv-small → results/comparison
  funnel-jax study verified                         # the verified fraction of every dataset → results
  funnel-jax study precision                        # how often "verified" is right → results
"""
from __future__ import annotations

import argparse
import math
import pathlib
import sys

from funnel_jax.cli.common import UsageError
from funnel_jax.config import ACTUATOR_OUTPUTS, CURRENT_SWITCHES

HELP = "the studies behind the committed results (convergence, stiffness, otter, comparison, laws, verified, precision)"

# The studies' defaults, restated so that --help imports none of them (checked by the tests):
LADDER_MS = {"euler": "1,0.5,0.25,0.125", "rk4": "2,1,0.5,0.25"}  # study.convergence.LADDER, in ms
SPECS = ("paper_gains", "lookahead", "model_mismatch", "funnel_shape", "initial_conditions",
         "tuned_neighbourhood")  # study.convergence.SPECS
# study.precision's DEFAULT_SAMPLE, DEFAULT_CONFIRM, DEFAULT_SEED, REFINE, CONFIRM_REFINE
PRECISION = {"sample": 12, "confirm": 3, "seed": 0, "refine": 10, "confirm_refine": 20}
PRECISION_BUDGET_MIN = 40.0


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
             "ladder of steps, the finest RK4 the reference; funnel_jax.study.convergence): the rows, the table\n"
             "and its figure into OUT.\n\n"
             "example:\n  funnel-jax study convergence\n  funnel-jax study convergence /tmp/conv quick lookahead\n"
             "  funnel-jax study convergence results/convergence --from A.parquet B.parquet   "
             "# rows of two earlier calls")
    sp.add_argument("out", nargs="?", default="results/convergence",
                    help="output directory (default results/convergence)")
    sp.add_argument("specs", nargs="*", metavar="SPEC",
                    help=f"sweep names (sweeps/NAME.toml) or spec paths (default: {', '.join(SPECS)})")
    sp.add_argument("--euler", default=LADDER_MS["euler"], metavar="MS,…",
                    help=f"Euler steps, ms (default {LADDER_MS['euler']})")
    sp.add_argument("--rk4", default=LADDER_MS["rk4"], metavar="MS,…",
                    help=f"RK4 steps, ms (default {LADDER_MS['rk4']})")
    sp.add_argument("--reference", type=float, default=0.25, metavar="MS",
                    help="the reference RK4 step, ms (default 0.25)")
    sp.add_argument("--from", dest="sources", nargs="+", metavar="PARQUET",
                    help="skip the simulations: report the rows that earlier calls wrote (e.g. the sweeps' "
                         "groups run as separate processes, each into its own OUT) into OUT")

    sp = add("stiffness", _stiffness, "eigenvalues of the closed loop's Jacobian along representative runs",
             "Eigenvalues of the closed loop's Jacobian along representative runs and the largest stable Euler\n"
             "and RK4 steps (funnel_jax.study.stiffness): the result and its table into OUT.\n\n"
             "example:\n  funnel-jax study stiffness\n"
             "  funnel-jax study stiffness /tmp/stiff")
    sp.add_argument("out", nargs="?", default="results/convergence",
                    help="output directory (default results/convergence)")

    sp = add("otter", _otter, "Simulation A on the Otter with its real thrust limits, every case verified",
             "Simulation A on the Otter plant with its real thrust limits, for each controller and nominal inertia,\n"
             "every case verified (funnel_jax.study.otter): the table, as CSV and markdown, into --out.\n\n"
             "example:\n  funnel-jax study otter\n"
             "  funnel-jax study otter --tf 300 --out /tmp/otter")
    sp.add_argument("--tf", type=float, default=1800.0, help="final time, s (default 1800, the paper's)")
    sp.add_argument("--out", default="results/otter", help="output directory (default results/otter)")

    sp = add("comparison", _comparison, "the table of the comparison sweeps: funnel laws against baselines",
             "The table of the comparison sweeps (sweeps/comparison/*.toml, one dataset per law in\n"
             "RESULTS/comparison/<law>/) → its table beside them (funnel_jax.analysis.comparison).\n\n"
             "example:\n  for c in paper no-funnel lookahead pid los; do\n"
             "    funnel-jax sweep sweeps/comparison/$c.toml --out results/comparison/$c; done\n"
             "  funnel-jax study comparison")
    sp.add_argument("--results", default="results", metavar="DIR", help="the results directory (default results)")

    sp = add("laws", _laws, "every law at its own tuned gains on the small ASV, on one verified grid of starts",
             "Every law (pid, los, paper, lookahead) tuned with the same tuner and objective on the "
             "asv-small profile\n"
             "(sweeps/laws_asv_small/<law>.toml → RESULTS/laws_asv_small/tune_<law>/), then run on one "
             "verified grid of\n"
             "starts at the tuning's start and at the tuned gains (sweeps/laws_asv_small/eval_<law>_<gains>.toml →\n"
             "RESULTS/laws_asv_small/eval_<law>_<gains>/): P(safe), saturation, peak thrust, IAE, effort\n"
             "→ the report, its table as JSON and two figures in OUT (funnel_jax.analysis.laws).\n\n"
             "example:\n  for law in pid los paper lookahead; do\n"
             "    funnel-jax tune sweeps/laws_asv_small/$law.toml --out results/laws_asv_small/tune_$law\n"
             "    for g in start tuned; do funnel-jax sweep sweeps/laws_asv_small/eval_${law}_$g.toml \\\n"
             "      --out results/laws_asv_small/eval_${law}_$g; done; done\n"
             "  funnel-jax study laws")
    sp.add_argument("--results", default="results", metavar="DIR", help="the results directory (default results)")
    sp.add_argument("--out", default=None, metavar="DIR", help="output directory (default RESULTS/comparison)")

    sp = add("verified", _verified, "the verified fraction of every dataset with verification columns",
             "The verified fraction of every dataset below RESULTS that carries verification columns\n"
             "→ a report in RESULTS (funnel_jax.analysis.verified).\n\nexample:\n  funnel-jax study verified")
    sp.add_argument("--results", default="results", metavar="DIR", help="the results directory (default results)")

    sp = add("real-boat", _real_boat, "P(safe) against thruster saturation for candidate gain sets on a sampled loop",
             "Per gain set of each dataset (a sweep of gain sets x noise seeds on a sampled loop with an actuator):\n"
             "P(safe) with its Wilson 95 % interval, the time with a thruster saturated, the peak "
             "commanded thrust, the\n"
             "IAE and whether the design goal is met (lower bound >= 0.95, saturated <= 10 %), with the "
             "Pareto front of\n"
             "P(safe) against saturation → the report, its table as JSON and the figure in OUT\n"
             "(funnel_jax.analysis.real_boat).\n\n"
             "example:\n  funnel-jax sweep sweeps/asv_small_tuned.toml\n"
             "  funnel-jax study real-boat results/asv_small_tuned")
    sp.add_argument("datasets", nargs="+", metavar="DATASET", help="sweep output directories")
    sp.add_argument("--out", default="results/asv_small", help="output directory (default results/asv_small)")

    d = PRECISION
    sp = add("precision", _precision, 'how often a row labelled "verified" is right, against a 10x finer RK4 step',
             f"The precision of \"verified\" (funnel_jax.study.precision): for every dataset below RESULTS with\n"
             f"verification columns, a stratified sample of the rows labelled verified (strata: safe / left funnel /\n"
             f"diverged, each converged or not; a fixed seed) is re-run from the dataset's own spec with RK4 at\n"
             f"dt/{d['refine']} (the truth; a smaller subset also at dt/{d['confirm_refine']}: "
             f"the truth's own error). A row is right\n"
             f"when its verdicts equal the truth's and each event time is within max(5 % |T_truth|, 2 primary steps).\n"
             f"Per dataset: the fraction right, its Wilson 95 % interval, the floor (>= 95 %) met or not\n"
             f"→ a report and its JSON in RESULTS. Datasets of the same truth settings share one batch. Each\n"
             f"finished batch is saved: --resume continues, and --budget stops starting batches that would not fit.\n\n"
             f"example:\n  funnel-jax study precision --dry-run                 # the plan and its cost, nothing run\n"
             f"  funnel-jax study precision\n"
             f"  funnel-jax study precision --datasets paper_gains comparison/paper --sample 20 --budget 0\n"
             f"  funnel-jax study precision --resume                  # continue: reuse the truths already in the JSON")
    sp.add_argument("--results", default="results", metavar="DIR", help="the results directory (default results)")
    sp.add_argument("--datasets", nargs="+", metavar="NAME",
                    help="datasets to study, as paths below RESULTS (e.g. paper_gains comparison/paper; default: every "
                         "dataset with verification columns)")
    sp.add_argument("--sample", type=int, default=d["sample"], metavar="N",
                    help=f"verified rows drawn per dataset, all if fewer (1 … 10000; default {d['sample']})")
    sp.add_argument("--confirm", type=int, default=d["confirm"], metavar="K",
                    help=f"of those, rows also run at dt/{d['confirm_refine']} (0 … N; default {d['confirm']})")
    sp.add_argument("--seed", type=int, default=d["seed"], help=f"the sampler's seed (default {d['seed']})")
    sp.add_argument("--budget", type=float, default=PRECISION_BUDGET_MIN, metavar="MIN",
                    help=f"minutes: no batch starts that is estimated to end later (0: no limit; default "
                         f"{PRECISION_BUDGET_MIN:g}); the datasets left are named in the report")
    sp.add_argument("--resume", action="store_true",
                    help="reuse the truths in the report's JSON in RESULTS (same spec, seed and rows)")
    sp.add_argument("--dry-run", action="store_true", help="print the plan and its cost estimate; run nothing")
    sp.add_argument("--truth-actuator-output", choices=ACTUATOR_OUTPUTS, default="held",
                    help="the truth's thrusters on sampled-loop datasets: held (as the datasets were made, the "
                         "default) or stagewise (each RK4 stage sees the output at its own time: the same model at "
                         "RK4's order; a report of its own)")
    sp.add_argument("--truth-current-switch", choices=CURRENT_SWITCHES, default="stage",
                    help="the truth's crossings of a current zone on sampled-loop datasets: stage (each RK4 stage in "
                         "its own zone, as the datasets were made, the default) or located (each crossing located and "
                         "the step split there; a report of its own)")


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
    from funnel_jax.cli.common import read_spec
    from funnel_jax.study import convergence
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
            [args.out, *args.specs]
            + [f"--{k} {getattr(args, k)}" for k in ("euler", "rk4") if getattr(args, k) != LADDER_MS[k]]
            + ([f"--reference {args.reference:g}"] if args.reference != 0.25 else []))
    _log("compiling: every scheme and step compiles once (minutes for the example sweeps)")
    return convergence.run(args.out, args.specs, ladder=ladder, reference=("rk4", args.reference / 1e3),
                           sources=args.sources, command=command.strip(), log=_log)


def _stiffness(args) -> int:
    from funnel_jax.sim.preflight import check_output_dir

    check_output_dir(args.out, "OUT")
    from funnel_jax.study import stiffness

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
    from funnel_jax.study import otter

    _log(f"otter: {len(otter.CASES)} cases of {args.tf:g} s, each verified (a run at dt / 2 and a chaos probe)")
    path = otter.run(args.tf, args.out, log=_log)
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
    _need_datasets(root / comparison.FOLDER, comparison.LAWS, "study comparison")
    for f in comparison.outputs(root):
        check_output_file(f, "--results")
    comparison.run(root)
    return 0


def _laws(args) -> int:
    from funnel_jax.analysis import laws
    from funnel_jax.sim.preflight import check_input_dir, check_output_file

    root = pathlib.Path(args.results)
    check_input_dir(root, "--results")
    out = laws.out_dir(root, args.out)
    for f in laws.outputs(out):
        check_output_file(f, "--out")
    try:
        laws.run(root, out, log=_log)  # checks every tuning and grid before it writes
    except (FileNotFoundError, ValueError) as e:
        raise UsageError(f"study laws: {e}") from None
    return 0


def _real_boat(args) -> int:
    from funnel_jax.analysis import real_boat
    from funnel_jax.sim.preflight import check_input_dir, check_output_file

    for d in args.datasets:
        check_input_dir(pathlib.Path(d), "DATASET")
    out = pathlib.Path(args.out)
    for f in real_boat.outputs(out):
        check_output_file(f, "--out")
    try:
        real_boat.run(args.datasets, out, log=_log)
    except FileNotFoundError as e:  # a folder that is not a sweep's output (no _spec.toml, no chunks)
        raise UsageError(f"study real-boat: {e}; run the dataset's sweep first "
                         "(funnel-jax sweep SPEC --out DIR)") from None
    except ValueError as e:
        raise UsageError(str(e)) from None
    return 0


def _verified(args) -> int:
    from funnel_jax.analysis import verified
    from funnel_jax.sim.preflight import check_input_dir, check_output_file

    root = pathlib.Path(args.results)
    check_input_dir(root, "--results")
    for f in verified.outputs(root):
        check_output_file(f, "--results")
    try:
        verified.run(root)
    except FileNotFoundError as e:
        raise UsageError(str(e)) from None
    return 0


def _precision(args) -> int:
    from funnel_jax.sim.preflight import check_input_dir, check_output_file

    if not (math.isfinite(args.budget) and args.budget >= 0):
        raise UsageError(f"--budget {args.budget:g}: minutes must be a finite number ≥ 0 (0: no limit)")
    from funnel_jax.study import precision

    try:  # every option, then the names, before any dataset is read or run
        precision.check_options(args.sample, args.confirm, args.seed, args.budget * 60)
        root = check_input_dir(args.results, "--results")
        precision.select(root, args.datasets)
    except precision.PrecisionError as e:
        raise UsageError(str(e)) from None
    except FileNotFoundError as e:
        raise UsageError(str(e)) from None
    report = precision.outputs(root, args.truth_actuator_output, args.truth_current_switch)
    for f in report:
        check_output_file(f, "--results")
    if args.resume and not report[1].is_file():
        _log(f"--resume: no {report[1]} yet; starting afresh")
    from funnel_jax.bench.timing import machine

    m = machine()
    opts = [f"--datasets {' '.join(args.datasets)}" if args.datasets else ""] + [
        f"--{k} {getattr(args, k)}" for k in ("sample", "confirm", "seed") if getattr(args, k) != PRECISION[k]]
    opts += [f"--budget {args.budget:g}"] if args.budget != PRECISION_BUDGET_MIN else []
    opts += [f"--results {args.results}"] if args.results != "results" else []
    opts += ["--resume"] if args.resume else []
    opts += [f"--truth-actuator-output {args.truth_actuator_output}"] if args.truth_actuator_output != "held" else []
    opts += [f"--truth-current-switch {args.truth_current_switch}"] if args.truth_current_switch != "stage" else []
    command = " ".join(["funnel-jax study precision", *[o for o in opts if o]])
    path = precision.run(root, args.datasets, sample=args.sample, confirm=args.confirm, seed=args.seed,
                         budget_s=args.budget * 60, resume=args.resume, dry_run=args.dry_run, command=command,
                         truth_output=args.truth_actuator_output, truth_switch=args.truth_current_switch,
                         machine=f"{m['cpu']}, {m['cores']} cores, {m['simd_f64_lanes']} float64 SIMD lanes, "
                                 f"JAX {m['jax']}", log=_log)
    if path is not None:
        print(path)
    return 0
