"""The precision of "verified": a stratified sample of each verified dataset re-run at a 10× finer RK4 step.

    funnel-jax study precision [--results DIR] [--sample N] [--confirm K] [--budget MIN] [--resume]
                                                     # → a report and its JSON in RESULTS

A row's status *verified* (funnel_jax.sim.verify) rests on a check at dt / 2 and a chaos probe. This
study measures how often that label is right. For every dataset below RESULTS with verification
columns it

1. draws a stratified sample of the rows labelled verified (:mod:`funnel_jax.study.precision.sample`: strata
   safe / left funnel / diverged, each converged or not; a fixed seed);
2. re-runs them with the project's own driver (funnel_jax.sim.driver.run) from the dataset's own spec
   with only the integration changed, RK4 at dt / 10 — the *truth* — and, for a smaller subset (the rows
   the truth calls wrong first), RK4 at dt / 20, whose difference to the truth is the truth's own error
   (:mod:`funnel_jax.study.precision.judge` says which steps; :mod:`funnel_jax.study.precision.run`
   schedules the driver calls);
3. calls a row *right* when its committed verdicts equal the truth's and each event time is within
   max(5 % |T_truth|, 2 primary steps) of the truth's (:func:`funnel_jax.study.precision.judge.judge`);
4. gives per dataset the fraction right with its Wilson 95 % interval against the floor of 95 %
   (:mod:`funnel_jax.study.precision.report`, which writes the JSON and the markdown and names them:
   :func:`~funnel_jax.study.precision.report.outputs`).

The names below are what callers use, at the package's own path (``run`` and ``judge`` are the functions;
the modules of those names are ``funnel_jax.study.precision.run`` and ``.judge`` in ``sys.modules``). Each
module imports only those before it in this list: ``judge``, ``sample``, ``report``, ``run``.
"""
from funnel_jax.study.precision.judge import (
    CONFIRM_REFINE,
    CONFIRM_RTOL,
    EVENT_TIMES,
    FLOOR,
    REFINE,
    TIME_ATOL_STEPS,
    TIME_RTOL,
    VERDICTS,
    fraction,
    judge,
    tolerance,
    truth_config,
    truth_refines,
)
from funnel_jax.study.precision.report import assess, markdown, outputs, report_stem, stale
from funnel_jax.study.precision.run import check_options, run, select, verified_datasets
from funnel_jax.study.precision.sample import (
    DEFAULT_CONFIRM,
    DEFAULT_SAMPLE,
    DEFAULT_SEED,
    OUTCOMES,
    Job,
    PrecisionError,
    allocate,
    confirm_subset,
    strata,
    stratified_sample,
)

__all__ = [
    "CONFIRM_REFINE", "CONFIRM_RTOL", "DEFAULT_CONFIRM", "DEFAULT_SAMPLE", "DEFAULT_SEED", "EVENT_TIMES", "FLOOR",
    "OUTCOMES", "REFINE", "TIME_ATOL_STEPS", "TIME_RTOL", "VERDICTS", "Job", "PrecisionError", "allocate", "assess",
    "check_options", "confirm_subset", "fraction", "judge", "markdown", "outputs", "report_stem", "run", "select",
    "stale", "strata", "stratified_sample", "tolerance", "truth_config", "truth_refines", "verified_datasets",
]
