"""Right or wrong against the truth: what the truth of a dataset's row is, and when a committed row is right.

The truth of a row is its own run (the dataset's spec: plant, controller, scenario, tf, norm_times, every
parameter) with only the integration changed, RK4 at dt / :data:`REFINE` (:func:`truth_config`); its own error
is measured against RK4 at dt / :data:`CONFIRM_REFINE`, the *confirmation*. A dataset whose own check is already
that fine gets a truth twice as fine as its check (:func:`truth_refines`), so that no label is judged against
the run that made it. A row is *right* (:func:`judge`) when its committed verdicts equal the truth's and each
event time is within max(:data:`TIME_RTOL` |T_truth|, :data:`TIME_ATOL_STEPS` primary steps) of the truth's;
a dataset meets the floor (:data:`FLOOR`) when that fraction of its sample is right (:func:`fraction`).
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from funnel_jax.analysis.probability import wilson
from funnel_jax.config import ACTUATOR_OUTPUTS, CURRENT_SWITCHES
from funnel_jax.sim.verify import EVENT_TIMES, VERDICTS

REFINE = 10  # the truth: RK4 at dt_primary / 10
CONFIRM_REFINE = 20  # the truth's own check: RK4 at dt_primary / 20
TIME_RTOL = 0.05  # the floor's tolerance: event times within 5 % of the truth's …
TIME_ATOL_STEPS = 2.0  # … or within 2 primary steps (events are detected at step times)
CONFIRM_RTOL = 0.01  # the truth counts as confirmed where dt / 20 moves its times by ≤ 1 % (or 2 of its steps)
FLOOR = 0.95  # ≥ 95 % of the rows labelled verified right, per dataset
EVENT_OF = dict(zip(EVENT_TIMES, VERDICTS))  # an event time exists only where its verdict holds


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
    if cfg.step_control is not None:
        raise ValueError("an error-controlled primary (stepsize 'pi') has no fixed step to refine")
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


def as_arrays(d: Mapping, names) -> dict[str, np.ndarray]:
    """name → (n,) array of the rows' dicts (None → NaN)."""
    return {k: np.array([np.nan if r.get(k) is None else r[k] for r in d], dtype=float if k in EVENT_TIMES else bool)
            for k in names}

