"""Scheduling and running the truths: the datasets chosen, their jobs, the driver calls they share, the study.

Datasets of the same truth settings (e.g. the sampled-loop datasets of one controller and profile) share
one batch (:class:`Batch`, :func:`batches`): the cost of a step of a small batch is mostly per step, not
per run. A dataset whose primary is Euler (the sampled loop) gets the same RK4 truth; an error-controlled
primary is left out (no primary step to refine). Each finished batch is written to the JSON at once, so
``resume`` continues an interrupted study and ``budget`` stops starting batches that would not finish in
time (the estimate: :data:`STEP_COST_S` and :data:`COMPILE_S`, rescaled by each finished batch).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from funnel_jax.study.precision.judge import (
    CONFIRM_REFINE,
    CONFIRM_RTOL,
    EVENT_TIMES,
    FLOOR,
    REFINE,
    TIME_ATOL_STEPS,
    TIME_RTOL,
    VERDICTS,
    truth_config,
    truth_refines,
)
from funnel_jax.study.precision.report import assess, integration_label, machine_line, markdown, outputs, stale
from funnel_jax.study.precision.sample import (
    DEFAULT_CONFIRM,
    DEFAULT_SAMPLE,
    DEFAULT_SEED,
    Job,
    PrecisionError,
    confirm_subset,
    strata,
    stratified_sample,
)

HERE = pathlib.Path("results")  # the default results root, relative to the repository root
# Wall time of one step of a batch of 12 RK4 runs (the closed loop at every stage, or the sampled loop whose
# controller runs every T_c), s, on the machine the committed reports were made on (docs/reference/studies.md);
# only the estimate printed before the study (and --budget) uses them, and each finished batch rescales them
# to what the machine does.
STEP_COST_S = {"continuous": 3.0e-5, "sampled": 1.0e-4}
COMPILE_S = 50.0  # compiling one truth program there, s


def verified_datasets(root: pathlib.Path) -> list[pathlib.Path]:
    """The dataset directories below ``root`` (a _manifest.json, chunks) whose rows carry verification columns."""
    import pyarrow.parquet as pq

    out = []
    for d in sorted(p.parent for p in pathlib.Path(root).rglob("_manifest.json")):
        chunks = sorted(d.glob("chunk-*.parquet"))
        if chunks and "verify_status" in pq.read_schema(chunks[0]).names:
            out.append(d)
    return out


def dataset_name(d: pathlib.Path, root: pathlib.Path) -> str:
    return d.relative_to(root).as_posix()


def check_options(sample: int, confirm: int, seed: int, budget_s: float) -> None:
    """Raise PrecisionError naming the option and its range (before anything is read or run)."""
    def whole(v) -> bool:
        return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

    if not whole(sample) or not 1 <= sample <= 10_000:
        raise PrecisionError(f"--sample {sample!r}: rows per dataset must be an integer in [1, 10000]")
    if not whole(confirm) or not 0 <= confirm <= sample:
        raise PrecisionError(f"--confirm {confirm!r}: rows per dataset re-run at dt/{CONFIRM_REFINE} must be an "
                             f"integer in [0, --sample = {sample}]")
    if not whole(seed) or not 0 <= seed < 2**32:
        raise PrecisionError(f"--seed {seed!r}: must be an integer in [0, 2^32 - 1]")
    if not (isinstance(budget_s, (int, float)) and math.isfinite(budget_s) and budget_s >= 0):
        raise PrecisionError(f"--budget {budget_s!r}: seconds must be a finite number ≥ 0 (0: no limit)")


def select(root: pathlib.Path, names: Sequence[str] | None) -> list[pathlib.Path]:
    """The verified datasets to study: all of them, or those named (paths below ``root``).

    Raises:
      PrecisionError: a name that is no verified dataset below root (the names that are, listed).
      FileNotFoundError: no dataset below root has verification columns.
    """
    found = verified_datasets(root)
    if not found:
        raise FileNotFoundError(f"no dataset below {root} has verification columns (a sweep spec with a [verify] "
                                "table)")
    by_name = {dataset_name(d, root): d for d in found}
    if not names:
        return found
    unknown = [n for n in names if n.strip("/") not in by_name]
    if unknown:
        raise PrecisionError(f"--datasets {unknown[0]!r}: no verified dataset of that name below {root}; choose from "
                             + ", ".join(by_name))
    return [by_name[n.strip("/")] for n in dict.fromkeys(names)]


def prepare(d: pathlib.Path, root: pathlib.Path, sample: int, confirm: int, seed: int,
            truth_output: str = "held", truth_switch: str = "stage") -> Job | str:
    """The job of one dataset, or why it is left out (a string)."""
    from funnel_jax.sweep import load_dataset
    from funnel_jax.sweep.spec import SpecError, parse_spec

    name = dataset_name(d, root)
    try:
        spec = parse_spec((d / "_spec.toml").read_text(encoding="utf-8"), default_name=name)
    except (OSError, SpecError) as e:
        return f"its _spec.toml does not parse with this code: {e}"
    refines = truth_refines(spec.verify)
    for refine in refines:
        try:
            truth_config(spec.cfg, refine)
        except ValueError as e:
            return f"no RK4 truth at dt/{refine}: {e}"
    df = load_dataset(d)
    verified = df[df["verified"].astype(bool)]
    rows = stratified_sample(df, sample, seed, salt=name)
    lab = strata(verified["violated"], verified["diverged"], verified["converged"]).astype(str)
    names_, counts = np.unique(lab, return_counts=True)
    sha = json.loads((d / "_manifest.json").read_text(encoding="utf-8")).get("spec_sha256", "")
    return Job(name, spec, sha, len(df), len(verified), {k: int(c) for k, c in zip(names_, counts)}, rows,
               confirm, seed, truth_output, truth_switch, *refines)


def _kind(cfg) -> str:
    return "sampled" if cfg.control == "sampled" else "continuous"


def step_cost_s(cfg, n: int) -> float:
    """Estimated wall time of one step of a batch of n RK4 runs, s (:data:`STEP_COST_S`; mostly per step)."""
    return STEP_COST_S[_kind(cfg)] * (0.7 + n / 40)


@dataclasses.dataclass
class Batch:
    """Runs of one or more datasets with the same truth settings: one driver call."""

    level: str  # "truth" (dt / Job.refine) or "confirm" (dt / Job.confirm_refine)
    cfg: object  # the RunConfig they share
    parts: list[tuple[Job, list[int]]]  # (dataset, its run ids in this batch)

    @property
    def n(self) -> int:
        return sum(len(ids) for _, ids in self.parts)

    @property
    def steps(self) -> int:
        return int(round(self.cfg.tf / self.cfg.dt))

    def estimate_s(self) -> float:
        return COMPILE_S + self.steps * step_cost_s(self.cfg, self.n)

    def label(self) -> str:
        return " + ".join(j.name for j, _ in self.parts)


def batches(jobs: Sequence[Job], level: str, estimate: bool = False) -> list[Batch]:
    """The driver calls of one level, cheapest first; runs whose truth is already known are left out.

    The confirm subset depends on the truths (:func:`confirm_subset`); with ``estimate`` it is stood in for
    by the first ``n_confirm`` rows, for the cost printed before anything runs.
    """
    groups: dict[object, Batch] = {}
    for j in jobs:
        if level == "truth":
            ids = j.ids
        else:
            ids = j.ids[:j.n_confirm] if estimate and j.judged() is None else confirm_subset(j)
        have = j.truth if level == "truth" else j.confirm
        ids = [i for i in ids if i not in have]
        if not ids:
            continue
        refine = j.refine if level == "truth" else j.confirm_refine
        cfg = truth_config(j.spec.cfg, refine, j.truth_output, j.truth_switch)
        groups.setdefault(cfg, Batch(level, cfg, [])).parts.append((j, ids))
    return sorted(groups.values(), key=lambda b: (b.estimate_s(), b.label()))


def run_batch(b: Batch, log: Callable[[str], None] = print) -> dict[str, dict[int, dict]]:
    """Simulate one batch with the driver: dataset name → run id → its verdicts and event times."""
    import jax

    from funnel_jax.sim.driver import run
    from funnel_jax.study.convergence import join_params
    from funnel_jax.sweep.plan import batch_params
    from funnel_jax.sweep.spec import segmented

    params, sizes = [], []
    for j, ids in b.parts:
        rows = j.sample.set_index("_run_id").loc[ids].reset_index()
        params.append(batch_params(dataclasses.replace(j.spec, cfg=b.cfg), rows))
        sizes.append(len(ids))
    trees = {jax.tree_util.tree_structure(p) for p in params}
    if len(trees) > 1:  # same settings, other parameter classes: cannot share a batch (never seen)
        raise ValueError(f"{b.label()}: the datasets' parameters have different structures")
    joined = join_params(params, sizes) if len(params) > 1 else params[0]
    cfg, k = segmented(b.cfg)
    t0, last = time.perf_counter(), [0.0]

    def on_segment(f: float) -> None:
        now = time.perf_counter() - t0
        if f >= 1.0 or now - last[0] >= 30.0:  # a line at most every 30 s: long work shows progress
            last[0] = now
            eta = now * (1 - f) / f if f > 0 else float("nan")
            log(f"  {b.level} {b.label()}: {f:.0%} of {b.cfg.tf:g} s simulated, {now:.0f} s elapsed, "
                f"≈ {eta:.0f} s left")

    res = run(joined, cfg, segments=k, stop_when_all_diverged=True, on_segment=on_segment)
    m = {name: np.asarray(res.metrics[name]).reshape(-1) for name in VERDICTS + EVENT_TIMES}
    out: dict[str, dict[int, dict]] = {}
    at = 0
    for j, ids in b.parts:
        out[j.name] = {i: {name: m[name][at + r].item() for name in m} for r, i in enumerate(ids)}
        at += len(ids)
    return out


def _reuse(job: Job, old: Mapping | None, seed: int) -> None:
    """Take the truths of ``old`` (a dataset entry of an earlier JSON) where the same rows were run the same way."""
    if not old or old.get("spec_sha256") != job.spec_sha256 or old.get("seed", seed) != seed:
        return
    truth = truth_config(job.spec.cfg, job.refine, job.truth_output, job.truth_switch)
    if old.get("truth", "") != integration_label(truth):
        return  # another truth (e.g. held against stagewise thrusters)
    for e in old.get("per_row", []):
        i = int(e["run_id"])
        ok = i in set(job.sample["_run_id"].astype(int))
        if ok and e.get("truth"):
            job.truth[i] = e["truth"]
        if ok and e.get("confirm"):  # valid for any sampled row, whichever subset asks for it now
            job.confirm[i] = e["confirm"]
    job.wall_s = float(old.get("wall_s", 0.0))


def run(results: str | pathlib.Path = HERE, names: Sequence[str] | None = None, *, sample: int = DEFAULT_SAMPLE,
        confirm: int = DEFAULT_CONFIRM, seed: int = DEFAULT_SEED, budget_s: float = 0.0, resume: bool = False,
        dry_run: bool = False, command: str = "funnel-jax study precision", machine: str | None = None,
        truth_output: str = "held", truth_switch: str = "stage",
        log: Callable[[str], None] = print) -> pathlib.Path | None:
    """Measure the precision of "verified" per dataset; write the report and its JSON in RESULTS; the report's path.

    Args:
      results: the results root.
      names: datasets to study (paths below results); None = every verified dataset.
      sample: rows labelled verified drawn per dataset (all if fewer).
      confirm: of those, rows also run at the confirmation's step (:func:`truth_refines`; 0: none).
      seed: the sampler's seed.
      budget_s: no batch starts whose estimated end is past this many seconds from the start (0: no limit);
        the datasets left are named in the report, and ``resume`` continues them.
      resume: reuse the truths of the report's existing JSON (same spec, seed and rows).
      dry_run: print the plan and its cost estimate, run nothing (returns None).
      command: the command line the report names.
      machine: the machine the report names (default :func:`machine_line`).
      truth_output: the truth's thrusters on sampled-loop datasets (:func:`truth_config`); "stagewise"
        writes a report of its own (:func:`~funnel_jax.study.precision.report.outputs`), so that both stand.
      truth_switch: the truth's zone crossings there (:func:`truth_config`); "located" adds ``_located`` to the name.
    Raises:
      PrecisionError: a bad option or dataset name (before anything is run).
      FileNotFoundError: no dataset below RESULTS carries verification columns.
    """
    from funnel_jax.sim.io import write_text_atomic

    check_options(sample, confirm, seed, budget_s)
    root = pathlib.Path(results)
    dirs = select(root, names)
    t0 = time.perf_counter()
    out_md, out_json = outputs(root, truth_output, truth_switch)
    old = json.loads(out_json.read_text(encoding="utf-8")) if resume and out_json.exists() else {}
    jobs: list[Job] = []
    left_out: dict[str, str] = {}
    for d in dirs:
        j = prepare(d, root, sample, confirm, seed, truth_output, truth_switch)
        if isinstance(j, str):
            left_out[dataset_name(d, root)] = "left out: " + j
            log(f"{dataset_name(d, root)}: {left_out[dataset_name(d, root)]}")
            continue
        _reuse(j, old.get("datasets", {}).get(j.name), seed)
        jobs.append(j)
    plan = batches(jobs, "truth") + batches(jobs, "confirm", estimate=True)
    total = sum(b.estimate_s() for b in plan)
    log(f"{len(jobs)} datasets, {sum(len(j.sample) for j in jobs)} sampled verified rows; {len(plan)} driver calls "
        f"(datasets of the same truth settings share one):")
    for b in plan:
        log(f"  {b.level:7s} {b.label()}: {b.n} runs × {b.steps:.3g} steps of RK4 {b.cfg.dt * 1e3:g} ms "
            f"({b.n * b.steps:.3g} run-steps), ≈ {b.estimate_s() / 60:.1f} min")
    log(f"estimate ≈ {total / 60:.0f} min on the shared 2-core machine the constants were measured on "
        f"(STEP_COST_S; each finished call rescales the rest){f', budget {budget_s / 60:.0f} min' if budget_s else ''}")
    if dry_run:
        return None
    here = {j.name for j in jobs} | set(left_out)
    kept = {k: v for k, v in old.get("datasets", {}).items() if k not in here}  # --resume of some datasets only
    for k, v in kept.items():  # an entry of a dataset re-made since says so (and drops the mark once re-run)
        why = stale(root, k, v)
        kept[k] = {**{x: y for x, y in v.items() if x != "stale"}, **({"stale": why} if why else {})}
    calls = list(old.get("calls", []))
    doc = {"calls": calls, "machine": machine or machine_line(),
           "settings": {"sample": sample, "confirm": confirm, "seed": seed, "refine": REFINE,
                        "confirm_refine": CONFIRM_REFINE, "time_rtol": TIME_RTOL, "time_atol_steps": TIME_ATOL_STEPS,
                        "confirm_rtol": CONFIRM_RTOL, "floor": FLOOR, "truth_actuator_output": truth_output,
                        "truth_current_switch": truth_switch},
           "datasets": {}}
    not_run: dict[tuple[str, str], str] = {}  # (dataset, level) → why

    def write() -> None:
        load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
        doc["calls"] = calls + [{"command": command, "wall_s": round(time.perf_counter() - t0, 1),
                                 "machine": doc["machine"], "load_average_at_end": load}]
        mine = {j.name: {**assess(j), "seed": seed, **{f"{lv}_not_run": not_run[(j.name, lv)]
                                                       for lv in ("truth", "confirm") if (j.name, lv) in not_run}}
                for j in jobs}
        doc["datasets"] = dict(sorted({**kept, **mine, **{k: {"left_out": v} for k, v in left_out.items()}}.items()))
        write_text_atomic(json.dumps(doc, indent=1, sort_keys=False) + "\n", out_json)
        write_text_atomic(markdown(doc), out_md)

    scale, spent_est, spent = 1.0, 0.0, 0.0
    for level in ("truth", "confirm"):  # the confirm subset needs the truths (confirm_subset)
        for b in batches(jobs, level):
            est = b.estimate_s() * scale
            elapsed = time.perf_counter() - t0
            if budget_s and elapsed + est > budget_s:
                why = (f"not run: its {level} batch ({b.label()}) was estimated at {est / 60:.0f} min with "
                       f"{max(budget_s - elapsed, 0) / 60:.0f} min of the {budget_s / 60:.0f} min budget left; "
                       f"`{command.split(' --')[0]} --resume` continues")
                for j, _ in b.parts:
                    not_run[(j.name, level)] = why
                log(f"{b.label()}: {why}")
                continue
            log(f"{level} {b.label()}: {b.n} runs at RK4 {b.cfg.dt * 1e3:g} ms, ≈ {est / 60:.1f} min")
            t1 = time.perf_counter()
            got = run_batch(b, log)
            wall = time.perf_counter() - t1
            for j, ids in b.parts:
                (j.truth if level == "truth" else j.confirm).update(got[j.name])
                j.wall_s += wall * len(ids) / b.n
            spent_est, spent = spent_est + b.estimate_s(), spent + wall
            scale = spent / spent_est
            log(f"{level} {b.label()}: done in {wall / 60:.1f} min")
            write()
    write()
    for j in jobs:
        a = assess(j)
        if a.get("right") is not None:
            log(f"{j.name}: {a['right']} of {a['sampled']} right ({a['fraction']:.0%}, Wilson 95 % "
                f"[{a['wilson_low']:.2f}, {a['wilson_high']:.2f}]), floor {'met' if a['floor_met'] else 'not met'}")
    return out_md

