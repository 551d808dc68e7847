"""The precision of "verified": a stratified sample of each verified dataset re-run at a 10× finer RK4 step.

    funnel-jax study precision [--results DIR] [--sample N] [--confirm K] [--budget MIN] [--resume]
                                                     # → RESULTS/verified_precision.{md,json}

A row's status *verified* (funnel_jax.sim.verify) rests on a check at dt / 2 and a chaos probe. This
study measures how often that label is right. For every dataset below RESULTS with
verification columns it

1. draws a stratified sample of the rows labelled verified (:func:`stratified_sample`; strata: the
   verdict classes of :func:`strata`, safe / left the funnel / diverged, each converged or not; a
   fixed seed);
2. re-runs them with the project's own driver (funnel_jax.sim.driver.run) from the dataset's own spec
   (plant, controller, scenario, tf, norm_times, every parameter) with only the integration changed:
   RK4 at dt / :data:`REFINE` — the *truth* — and, for a smaller subset (:func:`confirm_subset`: the
   rows the truth calls wrong first), RK4 at dt / :data:`CONFIRM_REFINE`, whose difference to the truth
   is the truth's own error. A dataset whose own check is already that fine gets a truth twice as fine
   as its check (:func:`truth_refines`), so that the label is never judged against the run that made it;
3. calls a row *right* (:func:`judge`) when its committed verdicts (violated, diverged, converged)
   equal the truth's and each event time (first violation, divergence, convergence) is within
   max(:data:`TIME_RTOL` |T_truth|, :data:`TIME_ATOL_STEPS` primary steps) of the truth's;
4. gives per dataset the fraction right with its Wilson 95 % interval against the floor (:data:`FLOOR`).

Datasets of the same truth settings (e.g. the sampled-loop datasets of one controller and profile) share
one batch: the cost of a step of a small batch is mostly per step, not per run. A dataset whose primary
is Euler (the sampled loop) gets the same RK4 truth; an error-controlled primary is left out (no
primary step to refine). Each finished batch is written to the JSON at once, so ``resume`` continues an
interrupted study and ``budget`` stops starting batches that would not finish in time.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import time
import zlib
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from funnel_jax.analysis.probability import wilson
from funnel_jax.config import ACTUATOR_OUTPUTS, CURRENT_SWITCHES

HERE = pathlib.Path("results")  # the default results root, relative to the repository root
REFINE = 10  # the truth: RK4 at dt_primary / 10
CONFIRM_REFINE = 20  # the truth's own check: RK4 at dt_primary / 20
TIME_RTOL = 0.05  # the floor's tolerance: event times within 5 % of the truth's …
TIME_ATOL_STEPS = 2.0  # … or within 2 primary steps (events are detected at step times)
CONFIRM_RTOL = 0.01  # the truth counts as confirmed where dt / 20 moves its times by ≤ 1 % (or 2 of its steps)
FLOOR = 0.95  # ≥ 95 % of the rows labelled verified right, per dataset
DEFAULT_SAMPLE = 12
DEFAULT_CONFIRM = 3
DEFAULT_SEED = 0
VERDICTS = ("violated", "diverged", "converged")
EVENT_TIMES = ("first_violation_time", "divergence_time", "conv_time")
EVENT_OF = dict(zip(EVENT_TIMES, VERDICTS))  # an event time exists only where its verdict holds
OUTCOMES = ("safe", "left the funnel", "diverged")
# Wall time of one step of a batch of 12 RK4 runs (the closed loop at every stage, or the sampled loop whose
# controller runs every T_c), measured on the 2-core AMD EPYC shared with other work; only the estimate
# printed before the study (and --budget) uses them, and each finished batch rescales them to what the machine
# does. The continuous loop's: 40 paper-law runs of 1800 s at 0.1 ms took 10.7 min (2.1e-5 by the formula of
# step_cost_s) and 68 look-ahead runs 28 min (3.9e-5), both beside other jobs.
STEP_COST_S = {"continuous": 3.0e-5, "sampled": 1.0e-4}
COMPILE_S = 50.0  # compiling one truth program there


class PrecisionError(ValueError):
    """Bad input to the study (a sample size, a dataset name): named, before any compute."""


# ---- sampling --------------------------------------------------------------------------------------


def strata(violated, diverged, converged) -> np.ndarray:
    """The verdict class of each row, e.g. "left the funnel, converged" (n,) object array.

    Args:
      violated, diverged, converged: (n,) bool arrays, the committed verdicts.
    """
    violated, diverged, converged = (np.asarray(a, bool) for a in (violated, diverged, converged))
    outcome = np.where(diverged, OUTCOMES[2], np.where(violated, OUTCOMES[1], OUTCOMES[0]))
    conv = np.where(converged, "converged", "not converged")
    return np.array([f"{o}, {c}" for o, c in zip(outcome, conv)], dtype=object)


def allocate(sizes: Mapping[str, int], n: int) -> dict[str, int]:
    """Rows to draw from each stratum: n in all (all rows if fewer), every stratum once while n allows.

    After one row per stratum (largest strata first) the rest go one at a time to the stratum furthest
    below its proportional share n · size / total, never beyond a stratum's size; ties go to the larger
    stratum, then the name, so the allocation is a pure function of its input.
    """
    if n < 1:
        raise PrecisionError(f"sample size {n}: must be ≥ 1")
    sizes = {s: int(k) for s, k in sizes.items() if k > 0}
    total = sum(sizes.values())
    if n >= total:
        return dict(sizes)
    order = sorted(sizes, key=lambda s: (-sizes[s], s))
    take = {s: int(i < n) for i, s in enumerate(order)}
    for _ in range(n - sum(take.values())):
        s = max((s for s in order if take[s] < sizes[s]),
                key=lambda s: (n * sizes[s] / total - take[s], sizes[s], s))
        take[s] += 1
    return take


def stratified_sample(df: pd.DataFrame, n: int, seed: int = DEFAULT_SEED, salt: str = "") -> pd.DataFrame:
    """Up to ``n`` rows labelled verified, stratified by verdict class (:func:`strata`), sorted by run id.

    The same (df, n, seed, salt) give the same rows; ``salt`` (the dataset's name) makes datasets draw
    independently. The rows get a ``stratum`` column.
    """
    v = df[df["verified"].astype(bool)].reset_index(drop=True)
    lab = strata(v["violated"], v["diverged"], v["converged"])
    names, counts = np.unique(lab.astype(str), return_counts=True)
    take = allocate(dict(zip(names, counts)), n) if len(v) else {}
    rng = np.random.default_rng([seed, zlib.crc32(salt.encode())])
    picked = [i for s in sorted(take) for i in rng.choice(np.flatnonzero(lab == s), take[s], replace=False)]
    out = v.iloc[sorted(picked)].assign(stratum=lab[sorted(picked)])
    return out.sort_values("_run_id").reset_index(drop=True)


# ---- the criterion ---------------------------------------------------------------------------------


def tolerance(t_truth, dt: float, rtol: float = TIME_RTOL, atol_steps: float = TIME_ATOL_STEPS) -> np.ndarray:
    """max(rtol |T_truth|, atol_steps · dt), s, elementwise."""
    return np.maximum(rtol * np.abs(np.asarray(t_truth, float)), atol_steps * dt)


def judge(committed: Mapping[str, np.ndarray], truth: Mapping[str, np.ndarray], dt: float,
          rtol: float = TIME_RTOL, atol_steps: float = TIME_ATOL_STEPS) -> dict[str, np.ndarray]:
    """Whether each committed row is right against the truth: verdicts equal, event times within tolerance.

    Args:
      committed, truth: name → (n,) arrays of the verdicts (:data:`VERDICTS`) and event times
        (:data:`EVENT_TIMES`, s; NaN = never).
      dt: the primary step, s (the tolerance's absolute part is ``atol_steps`` of it).
    Returns:
      ``<verdict>_ok``, ``<time>_ok``, ``<time>_tol`` (s), ``<time>_rel_err`` (|T − T_truth| /
      max(|T_truth|, atol_steps · dt / rtol): ≤ rtol exactly where the time passes; NaN where there is no
      event to compare) and ``right``, each (n,).

    An event time is compared where its verdict holds in both (a run that never converged has no
    convergence time; older datasets wrote tf there, the current code NaN); where the verdict differs,
    the verdict is already wrong.
    """
    n = len(np.atleast_1d(committed[VERDICTS[0]]))
    right = np.ones(n, bool)
    out: dict[str, np.ndarray] = {}
    for name in VERDICTS:
        ok = np.asarray(committed[name], bool) == np.asarray(truth[name], bool)
        out[name + "_ok"] = ok
        right &= ok
    for name in EVENT_TIMES:
        a, b = np.asarray(committed[name], float), np.asarray(truth[name], float)
        both = np.asarray(committed[EVENT_OF[name]], bool) & np.asarray(truth[EVENT_OF[name]], bool)
        tol = tolerance(b, dt, rtol, atol_steps)
        with np.errstate(invalid="ignore"):
            err = np.abs(a - b)
        # A time missing on one side where both verdicts hold is a disagreement, not a pass.
        ok = ~both | (np.isfinite(err) & (err <= tol))
        out[name + "_ok"] = ok
        out[name + "_tol"] = np.where(both, tol, np.nan)
        out[name + "_rel_err"] = np.where(both, np.where(np.isfinite(err), err, np.inf)
                                          / np.maximum(np.abs(np.nan_to_num(b)), atol_steps * dt / rtol), np.nan)
        right &= ok
    out["right"] = right
    return out


def fraction(k: int, n: int) -> dict:
    """k right of n: the fraction, its Wilson 95 % interval, and the floor met (by the fraction) or not."""
    if n < 1:
        return {"fraction": None, "wilson_low": None, "wilson_high": None, "floor_met": None}
    f, lo, hi = (float(x) for x in wilson(k, n))
    return {"fraction": f, "wilson_low": lo, "wilson_high": hi, "floor_met": bool(f >= FLOOR)}


# ---- datasets and jobs -----------------------------------------------------------------------------


@dataclasses.dataclass
class Job:
    """One dataset of the study: its sample and, once run, its truths."""

    name: str  # the dataset's path below the results root, e.g. "comparison/paper"
    spec: object  # funnel_jax.sweep.spec.SweepSpec of its _spec.toml
    spec_sha256: str  # of its _manifest.json
    n_rows: int
    n_verified: int
    strata_verified: dict[str, int]
    sample: pd.DataFrame  # the sampled verified rows (plan columns, committed metrics, ``stratum``)
    n_confirm: int  # rows also run at dt / confirm_refine (:func:`confirm_subset`)
    seed: int
    truth_output: str = "held"  # the truth's RunConfig.actuator_output (sampled-loop datasets; :func:`truth_config`)
    truth_switch: str = "stage"  # the truth's RunConfig.current_switch (sampled-loop datasets; :func:`truth_config`)
    refine: int = REFINE  # the truth's step is dt / refine (:func:`truth_refines`)
    confirm_refine: int = CONFIRM_REFINE  # the confirmation's: dt / confirm_refine
    truth: dict[int, dict] = dataclasses.field(default_factory=dict)  # run id → metrics at dt / refine
    confirm: dict[int, dict] = dataclasses.field(default_factory=dict)  # run id → metrics at dt / confirm_refine
    wall_s: float = 0.0  # this dataset's share of the batches' wall time

    @property
    def dt(self) -> float:
        return float(self.spec.cfg.dt)

    @property
    def ids(self) -> list[int]:
        return [int(i) for i in self.sample["_run_id"]]

    def committed(self) -> dict[str, np.ndarray]:
        """The sample's committed verdicts and event times, name → (n,)."""
        return {k: self.sample[k].to_numpy(float if k in EVENT_TIMES else bool) for k in VERDICTS + EVENT_TIMES}

    def judged(self) -> dict[str, np.ndarray] | None:
        """:func:`judge` of the sample against its truths; None until every truth is known."""
        if not self.ids or any(i not in self.truth for i in self.ids):
            return None
        return judge(self.committed(), _values([self.truth[i] for i in self.ids], VERDICTS + EVENT_TIMES), self.dt)


def confirm_subset(job: Job) -> list[int]:
    """The run ids also run at dt / confirm_refine: first the rows the truth calls wrong, then a stratified draw.

    The truth's own error matters most where it overturns a committed answer, so those rows come first
    (up to ``n_confirm``, by run id); the rest of the subset is drawn as the sample was. Empty until every
    truth is known.
    """
    j = job.judged()
    if not job.n_confirm or j is None:
        return []
    wrong = [i for i, r in zip(job.ids, j["right"]) if not r][:job.n_confirm]
    rest = job.sample[~job.sample["_run_id"].isin(wrong)]
    k = job.n_confirm - len(wrong)
    fill = stratified_sample(rest.assign(verified=True), k, job.seed, salt=job.name + "/confirm") if k and len(rest) else rest.iloc[:0]
    return sorted(wrong + [int(i) for i in fill["_run_id"]])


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
        raise FileNotFoundError(f"no dataset below {root} has verification columns (a sweep spec with a [verify] table)")
    by_name = {dataset_name(d, root): d for d in found}
    if not names:
        return found
    unknown = [n for n in names if n.strip("/") not in by_name]
    if unknown:
        raise PrecisionError(f"--datasets {unknown[0]!r}: no verified dataset of that name below {root}; choose from "
                             + ", ".join(by_name))
    return [by_name[n.strip("/")] for n in dict.fromkeys(names)]


def truth_config(cfg, refine: int, output: str = "held", switch: str = "stage"):
    """The dataset's own settings with RK4 at dt / refine: only the integrator and the step change.

    output: the truth's ``actuator_output`` where the dataset is a sampled loop ("held": the dataset's
    own, the default; "stagewise": each RK4 stage sees the thrusters' output at its own time, the same
    model as dt → 0 integrated at RK4's order instead of first order; funnel_jax.model.actuators).
    switch: the truth's ``current_switch`` there ("stage": the dataset's, each stage in its own zone, a jump
    integrated at first order; "located": each crossing of a current zone located and the step split there).

    Raises:
      ValueError: the settings do not allow it (an error-controlled primary, a step off a grid).
    """
    if cfg.stepsize != "constant":
        raise ValueError(f"an error-controlled primary (stepsize {cfg.stepsize!r}) has no fixed step to refine")
    if output not in ACTUATOR_OUTPUTS:
        raise ValueError(f"truth actuator_output {output!r} is not one of {', '.join(ACTUATOR_OUTPUTS)}")
    if switch not in CURRENT_SWITCHES:
        raise ValueError(f"truth current_switch {switch!r} is not one of {', '.join(CURRENT_SWITCHES)}")
    sampled = {"actuator_output": output, "current_switch": switch} if cfg.control == "sampled" else {}
    return cfg.replace(integrator="rk4", dt=cfg.dt / refine, **sampled)


def truth_refines(verify) -> tuple[int, int]:
    """The truth's and its confirmation's refinement of a dataset's primary step, (r_truth, r_confirm).

    dt / :data:`REFINE` and dt / :data:`CONFIRM_REFINE`, unless the dataset's own check (``verify``, a
    funnel_jax.sim.verify.Verification or None) is at least as fine: its finest level is dt / refine (dt /
    refine² with three levels), and a truth at that step would be the check itself, so every verified row
    right by construction. The truth is then twice as fine as the finest check, and the confirmation twice
    as fine as the truth (a check at dt / 10: truth dt / 20, confirmation dt / 40).
    """
    finest = 1 if verify is None else verify.refine ** (2 if verify.levels == 3 else 1)
    refine = REFINE if finest * 2 <= REFINE else 2 * finest
    return refine, max(CONFIRM_REFINE, 2 * refine)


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
        cfg = truth_config(j.spec.cfg, j.refine if level == "truth" else j.confirm_refine, j.truth_output, j.truth_switch)
        groups.setdefault(cfg, Batch(level, cfg, [])).parts.append((j, ids))
    return sorted(groups.values(), key=lambda b: (b.estimate_s(), b.label()))


def run_batch(b: Batch, log: Callable[[str], None] = print) -> dict[str, dict[int, dict]]:
    """Simulate one batch with the driver: dataset name → run id → its verdicts and event times."""
    import jax

    from funnel_jax.analysis.convergence import _joined
    from funnel_jax.sim.driver import run
    from funnel_jax.sweep.chunk import _segments
    from funnel_jax.sweep.plan import batch_params

    params, sizes = [], []
    for j, ids in b.parts:
        rows = j.sample.set_index("_run_id").loc[ids].reset_index()
        params.append(batch_params(dataclasses.replace(j.spec, cfg=b.cfg), rows))
        sizes.append(len(ids))
    trees = {jax.tree_util.tree_structure(p) for p in params}
    if len(trees) > 1:  # same settings, other parameter classes: cannot share a batch (never seen)
        raise ValueError(f"{b.label()}: the datasets' parameters have different structures")
    joined = _joined(params, sizes) if len(params) > 1 else params[0]
    cfg, k = _segments(dataclasses.replace(b.parts[0][0].spec, cfg=b.cfg))
    t0, last = time.perf_counter(), [0.0]

    def on_segment(f: float) -> None:
        now = time.perf_counter() - t0
        if f >= 1.0 or now - last[0] >= 30.0:  # a line at most every 30 s: long work shows progress
            last[0] = now
            eta = now * (1 - f) / f if f > 0 else float("nan")
            log(f"  {b.level} {b.label()}: {f:.0%} of {b.cfg.tf:g} s simulated, {now:.0f} s elapsed, ≈ {eta:.0f} s left")

    res = run(joined, cfg, segments=k, stop_when_all_diverged=True, on_segment=on_segment)
    m = {name: np.asarray(res.metrics[name]).reshape(-1) for name in VERDICTS + EVENT_TIMES}
    out: dict[str, dict[int, dict]] = {}
    at = 0
    for j, ids in b.parts:
        out[j.name] = {i: {name: m[name][at + r].item() for name in m} for r, i in enumerate(ids)}
        at += len(ids)
    return out


# ---- the report --------------------------------------------------------------------------------------


def _num(x):
    """A JSON-safe number: NaN and ±inf → None (None stays None)."""
    if x is None:
        return None
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    return x if math.isfinite(x) else None


def _values(d: Mapping, names) -> dict[str, np.ndarray]:
    """name → (n,) array of the rows' dicts (None → NaN)."""
    return {k: np.array([np.nan if r.get(k) is None else r[k] for r in d], dtype=float if k in EVENT_TIMES else bool)
            for k in names}


def assess(job: Job) -> dict:
    """A dataset's result: one entry per sampled row with its truth, and the summary (needs every truth)."""
    rows, ids, committed = job.sample, job.ids, job.committed()
    done = [i in job.truth for i in ids]
    per_row = []
    j = job.judged()
    for r, i in enumerate(ids):
        e = {"run_id": i, "stratum": rows["stratum"].iloc[r],
             "committed": {k: _num(committed[k][r]) for k in VERDICTS + EVENT_TIMES},
             "truth": {k: _num(v) for k, v in job.truth[i].items()} if i in job.truth else None,
             "confirm": {k: _num(v) for k, v in job.confirm[i].items()} if i in job.confirm else None}
        if all(done):
            e["right"] = bool(j["right"][r])
            e["wrong"] = [k for k in VERDICTS + EVENT_TIMES if not j[k + "_ok"][r]]
            e["rel_err"] = {k: _num(j[k + "_rel_err"][r]) for k in EVENT_TIMES}
            e["tolerance_s"] = {k: _num(j[k + "_tol"][r]) for k in EVENT_TIMES}
        if i in job.truth and i in job.confirm:  # the truth's own error: dt / refine against dt / confirm_refine
            t, c = _values([job.truth[i]], VERDICTS + EVENT_TIMES), _values([job.confirm[i]], VERDICTS + EVENT_TIMES)
            own = judge(t, c, job.dt / job.refine, rtol=CONFIRM_RTOL)
            e["truth_error"] = {k: _num(abs(t[k][0] - c[k][0])) if t[EVENT_OF[k]][0] and c[EVENT_OF[k]][0] else None
                                for k in EVENT_TIMES}
            e["truth_confirmed"] = bool(own["right"][0])
            e["right_against_confirm"] = bool(judge({k: v[r:r + 1] for k, v in committed.items()}, c, job.dt)["right"][0])
        per_row.append(e)
    out = {"spec_sha256": job.spec_sha256, "integration": _integration(job.spec.cfg),
           "truth": _integration(truth_config(job.spec.cfg, job.refine, job.truth_output, job.truth_switch)),
           "confirm": _integration(truth_config(job.spec.cfg, job.confirm_refine, job.truth_output, job.truth_switch)),
           "refine": job.refine, "confirm_refine": job.confirm_refine,
           "rows": job.n_rows, "verified": job.n_verified, "strata_verified": job.strata_verified,
           "sampled": len(ids), "sample_run_ids": ids, "confirm_run_ids": confirm_subset(job),
           "complete": bool(all(done)), "wall_s": round(job.wall_s, 1), "per_row": per_row}
    if all(done) and ids:
        k = int(j["right"].sum())
        rel = [x for e in per_row for x in e["rel_err"].values() if x is not None]
        out.update(right=k, **fraction(k, len(ids)), worst_rel_time_err=max(rel) if rel else None)
    return out


def _integration(cfg) -> str:
    stagewise = ", stagewise thrusters" if cfg.actuator_output == "stagewise" else ""
    located = ", located zone crossings" if cfg.current_switch == "located" else ""
    return f"{cfg.integrator} {cfg.dt * 1e3:g} ms{stagewise}{located}"


def machine_line() -> str:
    """A short name of this machine (CPU model, cores, JAX version) for callers without the bench's.

    The command passes funnel_jax.bench.timing.machine()'s line instead (analysis never imports bench).
    """
    import platform

    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, JAX {jax.__version__}"


def _fmt_t(x) -> str:
    return "never" if x is None else f"{x:.4g} s"


def _fmt(x, spec: str = ".3g", none: str = "—") -> str:
    return none if x is None else format(x, spec)


def _calls(calls: Sequence[Mapping]) -> str:
    """`cmd` (12.3 min), then `cmd --resume` (4.5 min): the calls that made the report, in order."""
    return ", then ".join(f"`{c['command']}` ({c['wall_s'] / 60:.1f} min)" for c in calls)


def markdown(doc: dict) -> str:
    """results/verified_precision.md from the JSON document."""
    s = doc["settings"]
    lines = ["# The precision of \"verified\": sampled verified rows against a finer RK4 step", "",
             f"Made by {_calls(doc['calls'])} (funnel_jax/analysis/precision.py) on {doc['machine']}. The machine was "
             "shared with other work while it ran (the load average at the end of each call is in the JSON).", "",
             "## What is measured", "",
             f"For each dataset below `results/` with verification columns, up to {s['sample']} rows labelled "
             "*verified* are drawn at random (seed "
             f"{s['seed']}), stratified by verdict class (safe / left the funnel / diverged, each converged or not: "
             "every class once while the sample allows, the rest in proportion). Each is re-run with the dataset's "
             f"own spec (plant, controller, scenario, tf, norm_times, parameters), only the integration changed: RK4 "
             f"at dt / {s['refine']} is the **truth**; up to {s['confirm']} rows per dataset are also run at dt / "
             f"{s['confirm_refine']} (the *confirmation*: first the rows the truth calls wrong, then a stratified draw), "
             "and the difference is the truth's own error. A dataset whose own check is already that fine (dt / 5 or "
             "finer) gets a truth twice as fine as its finest check and a confirmation twice as fine again, so that no "
             "label is judged against the run that made it; the *truth* and *confirm* columns give each dataset's "
             "steps." + (
                 " On the sampled-loop datasets the truth's thrusters are **stagewise** (`actuator_output = "
                 "\"stagewise\"`): each RK4 stage sees the thrusters' output at its own time, the rate-limited lag "
                 "solved in closed form, where the datasets hold it over each step at its end value. The same model "
                 "as dt → 0, integrated at RK4's order instead of the held output's first order; "
                 "`verified_precision.md` has the truth with held thrusters."
                 if s.get("truth_actuator_output", "held") == "stagewise" else "") + (
                 " Its zone crossings are **located** (`current_switch = \"located\"`): the current of Simulation A "
                 "jumps where the vessel crosses into another zone, and the truth locates each crossing and splits its "
                 "step there, where the datasets let each stage take its own zone (a jump integrated at first order, "
                 "an error of about 1e-6 m at each crossing that the loop amplifies). "
                 "`verified_precision_stagewise.md` has the truth that integrates across the jumps."
                 if s.get("truth_current_switch", "stage") == "located" else ""), "",
             f"A row is **right** when its committed verdicts (violated, diverged, converged) equal the truth's and "
             f"each event time (first violation, divergence, convergence) is within max({s['time_rtol']:.0%} "
             f"|T_truth|, {s['time_atol_steps']:g} primary steps) of the truth's. An event time is compared where its "
             "verdict holds in both (a run that never converged has no convergence time). The relative time error "
             f"is |T − T_truth| / max(|T_truth|, {s['time_atol_steps']:g} steps / {s['time_rtol']:.0%}), so ≤ "
             f"{s['time_rtol']:.0%} exactly where a time passes. **Floor: ≥ {FLOOR:.0%} right per dataset**, "
             "judged on the fraction; the Wilson 95 % interval says how much a sample of this size "
             "can tell (with all of n right its lower bound is n / (n + 3.84): 0.76 for 12, and ≥ 0.95 needs 73).", ""]
    ds = doc["datasets"]
    done = {k: v for k, v in ds.items() if v.get("complete") and v.get("sampled")}
    lines += ["## Per dataset", "",
              "| dataset | integration | truth | rows | verified | sampled | right | fraction right | Wilson 95 % "
              "| worst rel. time error | floor ≥ 95 % | wrong rows: truth confirmed / not confirmed / not run at the confirm step |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in done.items():
        wrong_rows = [e for e in v["per_row"] if not e["right"]]
        checked = [e.get("truth_confirmed") for e in wrong_rows]
        split = (f"{checked.count(True)} / {checked.count(False)} / {checked.count(None)}" if wrong_rows else "—")
        lines.append(f"| {name}{' (**stale**)' if v.get('stale') else ''} | {v['integration']} | {v['truth']} | {v['rows']} | {v['verified']} | {v['sampled']} | "
                     f"{v['right']} | {v['fraction']:.1%} | [{v['wilson_low']:.2f}, {v['wilson_high']:.2f}] | "
                     f"{_fmt(v['worst_rel_time_err'], '.1%')} | {'met' if v['floor_met'] else '**not met**'} | {split} |")
    lines += ["", "*Floor* is judged against the truth (its step in the *truth* column), the floor's truth. The last "
                  "column says how far that truth holds where it calls a row wrong: *confirmed* where the confirmation "
                  "gives the same verdicts and times within 1 %; *not confirmed* where it does not, so that the row's "
                  "event time is not settled by either step (the judgement of that row is then open, and the label "
                  "*verified* claims a precision the run does not have at any step tried)."]
    if not done:
        lines.append("| (none finished yet) | | | | | | | | | | |")
    if done:
        k, n = sum(v["right"] for v in done.values()), sum(v["sampled"] for v in done.values())
        f = fraction(k, n)
        met = sum(bool(v["floor_met"]) for v in done.values())
        wrong_rows = [e for v in done.values() for e in v["per_row"] if not e["right"]]
        run20 = [e for e in wrong_rows if "truth_confirmed" in e]
        conf = [e for e in run20 if e["truth_confirmed"]]
        lines += ["", f"Of the {len(wrong_rows)} wrong rows, {len(run20)} were also run at the confirmation's step: "
                      f"{len(conf)} with the truth confirmed ({sum(not e['right_against_confirm'] for e in conf)} of them "
                      f"wrong against the confirmation too), {len(run20) - len(conf)} where the confirmation "
                      f"moves the truth by more than 1 % or changes a verdict "
                      f"({sum(e['right_against_confirm'] for e in run20 if not e['truth_confirmed'])} of them right "
                      f"against the confirmation)."]
        lines += ["", f"All sampled rows together: {k} of {n} right ({f['fraction']:.1%}, Wilson 95 % "
                      f"[{f['wilson_low']:.2f}, {f['wilson_high']:.2f}]); the floor is met by {met} of {len(done)} "
                      "datasets. (The pooled figure weighs datasets by their sample, not by their size.)"]
    wrong = [(name, e) for name, v in done.items() for e in v["per_row"] if not e["right"]]
    lines += ["", "## The wrong rows", ""]
    if wrong:
        lines += ["| dataset | run id | stratum | quantity | committed | truth | tolerance | rel. error "
                  "| confirmation |", "|---|---|---|---|---|---|---|---|---|"]
        for name, e in wrong:
            for q in e["wrong"]:
                c, t, f = e["committed"][q], e["truth"][q], (e["confirm"] or {}).get(q, "not run")
                if q in VERDICTS:
                    lines.append(f"| {name} | {e['run_id']} | {e['stratum']} | {q} | {c} | {t} | | | {f} |")
                else:
                    has = e["confirm"] is not None and e["confirm"][EVENT_OF[q]]
                    f = _fmt_t(f if has else None) if e["confirm"] is not None else f
                    lines.append(f"| {name} | {e['run_id']} | {e['stratum']} | {q} | {_fmt_t(c)} | {_fmt_t(t)} | "
                                 f"{_fmt_t(e['tolerance_s'][q])} | {_fmt(e['rel_err'][q], '.1%')} | {f} |")
    else:
        lines.append("None.")
    lines += ["", "## The truth's own error", "",
              "The truth (dt / 10, or its column above) against the confirmation (dt / 20, or twice as fine as the truth) "
              f"on the subset; *confirmed*: verdicts equal and event times within max({CONFIRM_RTOL:.0%}, 2 of the "
              "truth's steps). *Right against the confirmation*: the criterion above with the confirmation as the "
              "truth.", "",
              "| dataset | confirm | rows run | truth confirmed | worst \\|T(truth) − T(confirm)\\| | right against the "
              "confirmation | right against the truth |", "|---|---|---|---|---|---|---|"]
    for name, v in done.items():
        conf = [e for e in v["per_row"] if "truth_confirmed" in e]
        if not conf:
            lines.append(f"| {name} | {v['confirm']} | 0 ({'budget' if v.get('confirm_not_run') else 'none asked'}) | | | | |")
            continue
        errs = [x for e in conf for x in e["truth_error"].values() if x is not None]
        lines.append(f"| {name} | {v['confirm']} | {len(conf)} | {sum(e['truth_confirmed'] for e in conf)} | "
                     f"{_fmt(max(errs) if errs else None, '.3g')} s | {sum(e['right_against_confirm'] for e in conf)} | "
                     f"{sum(e['right'] for e in conf)} |")
    confirmed = [(name, e) for name, v in done.items() for e in v["per_row"] if "truth_confirmed" in e]
    if confirmed:
        lines += ["", "Each row run at both (the rows the truth calls wrong come first in the subset):", "",
                  "| dataset | run id | right against the truth | right against the confirmation | truth confirmed | "
                  "first violation truth → confirmation | divergence | convergence |", "|---|---|---|---|---|---|---|---|"]
        for name, e in confirmed:
            cells = []
            for q in EVENT_TIMES:
                t, c = e["truth"][q], e["confirm"][q]
                ok_t, ok_c = e["truth"][EVENT_OF[q]], e["confirm"][EVENT_OF[q]]
                cells.append("never" if not (ok_t or ok_c) else
                             f"{_fmt_t(t if ok_t else None)} → {_fmt_t(c if ok_c else None)}")
            lines.append(f"| {name} | {e['run_id']} | {'yes' if e['right'] else 'no'} | "
                         f"{'yes' if e['right_against_confirm'] else 'no'} | {'yes' if e['truth_confirmed'] else '**no**'} | "
                         + " | ".join(cells) + " |")
    lines += ["", "## Sampled strata", "", "| dataset | verified rows per stratum | sampled per stratum |", "|---|---|---|"]
    for name, v in done.items():
        got: dict[str, int] = {}
        for e in v["per_row"]:
            got[e["stratum"]] = got.get(e["stratum"], 0) + 1
        lines.append(f"| {name} | " + "; ".join(f"{k}: {c}" for k, c in v["strata_verified"].items()) + " | "
                     + "; ".join(f"{k}: {c}" for k, c in sorted(got.items())) + " |")
    old_entries = {k: v["stale"] for k, v in done.items() if v.get("stale")}
    if old_entries:
        lines += ["", "## Stale entries", "", "Measured on a dataset that has been made again since; its figures above are "
                  "of the earlier dataset:", ""] + [f"- **{k}**: {why}" for k, why in old_entries.items()]
    rest = {k: v for k, v in ds.items() if k not in done}
    if rest:
        lines += ["", "## Not in the table", ""]
        for name, v in rest.items():
            lines.append(f"- **{name}**: {v.get('left_out') or v.get('truth_not_run') or 'not finished'}")
    lines += ["", "Per-row numbers (committed, truth, confirmation, tolerances, relative errors): "
                  f"`results/{report_stem(s.get('truth_actuator_output', 'held'), s.get('truth_current_switch', 'stage'))}.json`.",
              ""]
    return "\n".join(lines)


def report_stem(truth_output: str = "held", truth_switch: str = "stage") -> str:
    """The report's file name without suffix: verified_precision[_stagewise][_located]."""
    return ("verified_precision" + ("" if truth_output == "held" else f"_{truth_output}")
            + ("" if truth_switch == "stage" else f"_{truth_switch}"))


def stale(root: pathlib.Path, name: str, entry: Mapping) -> str | None:
    """Why a report entry no longer describes its dataset (made again from another spec since), or None.

    An entry is measured on the dataset of one spec (``spec_sha256``); a dataset re-made from a changed
    spec has other labels, so the entry's figures are of a dataset that no longer exists.
    """
    manifest = root / name / "_manifest.json"
    if "spec_sha256" not in entry or not manifest.exists():
        return None
    now = json.loads(manifest.read_text(encoding="utf-8")).get("spec_sha256", "")
    if now == entry["spec_sha256"]:
        return None
    return (f"the dataset was made again from another spec after this entry (spec sha256 {now[:12]}…, the entry's "
            f"{entry['spec_sha256'][:12]}…): re-run `funnel-jax study precision --datasets {name} --resume`")


def _reuse(job: Job, old: Mapping | None, seed: int) -> None:
    """Take the truths of ``old`` (a dataset entry of an earlier JSON) where the same rows were run the same way."""
    if not old or old.get("spec_sha256") != job.spec_sha256 or old.get("seed", seed) != seed:
        return
    if old.get("truth", "") != _integration(truth_config(job.spec.cfg, job.refine, job.truth_output, job.truth_switch)):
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
    """Measure the precision of "verified" per dataset; write RESULTS/verified_precision.{md,json}; the md's path.

    Args:
      results: the results root.
      names: datasets to study (paths below results); None = every verified dataset.
      sample: rows labelled verified drawn per dataset (all if fewer).
      confirm: of those, rows also run at the confirmation's step (:func:`truth_refines`; 0: none).
      seed: the sampler's seed.
      budget_s: no batch starts whose estimated end is past this many seconds from the start (0: no limit);
        the datasets left are named in the report, and ``resume`` continues them.
      resume: reuse the truths of an existing RESULTS/verified_precision.json (same spec, seed and rows).
      dry_run: print the plan and its cost estimate, run nothing (returns None).
      command: the command line the report names.
      machine: the machine the report names (default :func:`machine_line`).
      truth_output: the truth's thrusters on sampled-loop datasets (:func:`truth_config`); "stagewise"
        writes RESULTS/verified_precision_stagewise.{md,json} (:func:`report_stem`), so that both stand.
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
    stem = report_stem(truth_output, truth_switch)
    out_json, out_md = root / f"{stem}.json", root / f"{stem}.md"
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
        mine = {j.name: {**assess(j), "seed": seed,
                         **{f"{lv}_not_run": not_run[(j.name, lv)] for lv in ("truth", "confirm") if (j.name, lv) in not_run}}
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
