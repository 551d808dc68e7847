"""Which rows are sampled: a stratified draw of a dataset's rows labelled verified, and the confirmation's subset.

The strata are the verdict classes of :func:`strata` (safe / left funnel / diverged, named as the outcome
classes of funnel_jax.analysis.outcomes, each converged or not): every class is drawn once while the sample
allows, the rest in proportion (:func:`allocate`), with a fixed seed and the dataset's name as salt, so that a sample is
a pure function of the dataset (:func:`stratified_sample`). A :class:`Job` holds one dataset's sample and,
once run, its truths; :func:`confirm_subset` picks the rows also run at the confirmation's step.
"""
from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Mapping

import numpy as np
import pandas as pd

from funnel_jax.analysis.outcomes import CLASSES
from funnel_jax.study.precision.judge import CONFIRM_REFINE, EVENT_TIMES, REFINE, VERDICTS, as_arrays, judge

DEFAULT_SAMPLE = 12
DEFAULT_CONFIRM = 3
DEFAULT_SEED = 0
OUTCOMES = CLASSES[:3]  # safe, left funnel, diverged: the decided outcome classes


class PrecisionError(ValueError):
    """Bad input to the study (a sample size, a dataset name): named, before any compute."""


def strata(violated, diverged, converged) -> np.ndarray:
    """The verdict class of each row, e.g. "left funnel, converged" (n,) object array.

    A row that diverged is "diverged" whether or not it left the funnel first (funnel_jax.analysis.outcomes
    calls such a run "left funnel"): the strata keep the runs that blew up together.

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
        return judge(self.committed(), as_arrays([self.truth[i] for i in self.ids], VERDICTS + EVENT_TIMES), self.dt)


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
    fill = (stratified_sample(rest.assign(verified=True), k, job.seed, salt=job.name + "/confirm")
            if k and len(rest) else rest.iloc[:0])
    return sorted(wrong + [int(i) for i in fill["_run_id"]])

