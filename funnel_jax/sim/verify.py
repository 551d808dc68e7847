"""Verification of a batch's verdicts: every run repeated at a finer integration, and a chaos probe.

A map of where the controller is safe is only as true as the integration behind it (README,
"Verified maps"). With a :class:`Verification`, each run of a batch is simulated three ways:

  primary  the run as configured (its numbers are never changed by verification);
  fine     the same run at dt / ``refine``, with the same or another (``integrator``) scheme;
  probe    the primary integration from an initial state moved by ``chaos`` (relative): x0, y0
           by chaos · max(‖p0‖, 1 m), ψ0 by chaos · max(|ψ0|, 1 rad).

The probe has the primary's shapes and settings and so reuses its compiled program; the fine run
is a second program. A verified batch costs 2 + refine × (fine stages / primary stages) plain ones. Per run, :func:`compare` gives the fine run's verdicts and event times, an
estimate of each primary event time's error, and a status:

  verdict changed     a verdict (violated, diverged, converged) differs at the finer integration;
  chaotic             the probe changes a verdict or moves an event time beyond the tolerance:
                      the answer is not reproducible at all, only a statistical statement is;
  time not converged  verdicts agree, an event time's estimated error exceeds the tolerance;
  verified            none of these.

Error of an event time T (Richardson): with the same scheme of order p at steps h and h / r the
primary's error is ≈ |T_h − T_{h/r}| r^p / (r^p − 1); with another (finer) scheme it is taken as
|T_h − T_fine|. It passes when ≤ max(time_rtol |T_fine|, time_atol_steps · h): event times are
detected at step times, so a few steps' difference is resolution, not error.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.config import RunConfig
from funnel_jax.params import Params

VERDICTS = ("violated", "diverged", "converged")
EVENT_TIMES = ("first_violation_time", "divergence_time", "conv_time")
STATUSES = ("verified", "time not converged", "chaotic", "verdict changed")
KEYS = {"refine", "integrator", "time_rtol", "time_atol_steps", "chaos"}


@dataclasses.dataclass(frozen=True)
class Verification:
    """How each run is checked.

    Attributes:
      refine: the fine run's step is dt / refine (integer 2 … 64).
      integrator: the fine run's scheme (a registered integrator); None = the primary's.
      time_rtol: relative tolerance of an event time (0 < rtol ≤ 1); default 5 %.
      time_atol_steps: absolute tolerance of an event time in primary steps (≥ 0); default 2.
      chaos: relative perturbation of the probe's initial state (0 = no probe, ≤ 1e-3); default 1e-10.
    """

    refine: int = 2
    integrator: str | None = None
    time_rtol: float = 0.05
    time_atol_steps: float = 2.0
    chaos: float = 1e-10

    def __post_init__(self):
        if isinstance(self.refine, bool) or not isinstance(self.refine, int) or not 2 <= self.refine <= 64:
            raise ValueError(f"verify.refine={self.refine!r} must be an integer in [2, 64]")
        if self.integrator is not None:
            if not isinstance(self.integrator, str):
                raise ValueError(f"verify.integrator={self.integrator!r} must be an integrator name")
            registry.integrators.check(self.integrator)
        for name, lo, hi, lo_open in (("time_rtol", 0.0, 1.0, True), ("time_atol_steps", 0.0, 1e6, False),
                                      ("chaos", 0.0, 1e-3, False)):
            v = getattr(self, name)
            ok = (not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
                  and (v > lo if lo_open else v >= lo) and v <= hi)
            if not ok:
                raise ValueError(f"verify.{name}={v!r} must be a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]")

    def fine_config(self, cfg: RunConfig) -> RunConfig:
        """The fine run's settings: dt / refine, the fine scheme, everything else as cfg."""
        return cfg.replace(dt=cfg.dt / self.refine, integrator=self.integrator or cfg.integrator)

    def cost(self, cfg: RunConfig) -> float:
        """Cost of a verified batch in plain batches: primary + probe + refine × the fine scheme's stages."""
        stages = lambda name: registry.integrators.get(name).order  # noqa: E731  (= stages for euler … rk4)
        return 1.0 + (self.chaos > 0) + self.refine * stages(self.integrator or cfg.integrator) / stages(cfg.integrator)

    def error_factor(self, cfg: RunConfig) -> float:
        """|T_primary − T_fine| times this is the primary's estimated error (Richardson, module doc)."""
        if (self.integrator or cfg.integrator) != cfg.integrator:
            return 1.0
        p = registry.integrators.get(cfg.integrator).order
        return self.refine**p / (self.refine**p - 1.0)


def from_table(table) -> Verification:
    """A [verify] table of a spec (keys: refine, integrator, time_rtol, time_atol_steps, chaos)."""
    if not isinstance(table, dict):
        raise ValueError("verify: expected a table [verify] (keys: " + ", ".join(sorted(KEYS)) + ")")
    unknown = sorted(set(table) - KEYS)
    if unknown:
        raise ValueError(f"verify: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(KEYS))})")
    return Verification(**table)


def perturbed(params: Params, chaos: float) -> Params:
    """params with the initial position and heading moved by ``chaos`` (relative; module doc)."""
    sc = params.scenario
    for f in ("x0", "y0", "psi0"):
        if not hasattr(sc, f):
            raise ValueError(f"the chaos probe moves scenario.{f}, which {type(sc).__name__} does not have; "
                             "set verify.chaos = 0")
    scale_p = jnp.maximum(jnp.hypot(sc.x0, sc.y0), 1.0)
    scale_psi = jnp.maximum(jnp.abs(sc.psi0), 1.0)
    sc = sc._replace(x0=sc.x0 + chaos * scale_p, y0=sc.y0 + chaos * scale_p, psi0=sc.psi0 + chaos * scale_psi)
    return params._replace(scenario=sc)


def run_verified(params: Params, cfg: RunConfig, v: Verification, run=None, **run_kw):
    """Simulate ``params`` with verification: (primary RolloutResult, columns of :func:`compare`).

    ``run`` is the rollout driver (funnel_jax.sim.driver.run by default); the primary run gets
    ``run_kw``, the probe and the fine run the same without ``on_segment``. A single run (no
    batch axis) gives columns of length 1.
    """
    if run is None:
        from funnel_jax.sim.driver import run
    primary = run(params, cfg, **run_kw)
    quiet = {k: a for k, a in run_kw.items() if k != "on_segment"}
    # The probe has the primary's shapes and settings, so it reuses the compiled program; run apart
    # (not stacked in one batch with the primary) its numbers cannot touch the primary's.
    probe = run(perturbed(params, v.chaos), cfg, **quiet).metrics if v.chaos > 0 else None
    fine = run(params, v.fine_config(cfg), **quiet).metrics
    rows = lambda m: None if m is None else {k: np.atleast_1d(np.asarray(a)) for k, a in m.items()}  # noqa: E731
    return primary, compare(rows(primary.metrics), rows(fine), rows(probe), cfg, v)


def _times_differ(a: np.ndarray, b: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Event times a, b (NaN = never) differ: one happened and the other not, or |a − b| > tol."""
    one = np.isnan(a) != np.isnan(b)
    return one | (np.nan_to_num(np.abs(a - b), nan=0.0) > tol)


def compare(primary: dict, fine: dict, probe: dict | None, cfg: RunConfig, v: Verification) -> dict[str, np.ndarray]:
    """Verification columns of a batch from the three runs' metrics (name → (n,) arrays).

    Returns (one (n,) array each): ``fine_<verdict>``, ``fine_<time>`` and ``<time>_err`` (the
    primary's estimated error, s; NaN if the event happened in neither, inf if in one only) for
    the verdicts and event times; ``chaos_<time>_shift`` (|T_probe − T|, s) and ``chaotic`` when
    there is a probe; ``verdict_changed``, ``time_converged``, ``verify_status`` (STATUSES) and
    ``verified``.
    """
    factor = v.error_factor(cfg)
    atol = v.time_atol_steps * cfg.dt
    out: dict[str, np.ndarray] = {}
    changed = np.zeros(len(primary["violated"]), bool)
    for name in VERDICTS:
        out["fine_" + name] = np.asarray(fine[name], bool)
        changed |= np.asarray(primary[name], bool) != out["fine_" + name]
    converged = np.ones_like(changed)
    chaotic = np.zeros_like(changed)
    for name in EVENT_TIMES:
        a, b = np.asarray(primary[name], float), np.asarray(fine[name], float)
        out["fine_" + name] = b
        tol = np.maximum(v.time_rtol * np.abs(np.where(np.isnan(b), a, b)), atol)
        err = np.where(np.isnan(a) & np.isnan(b), np.nan,
                       np.where(np.isnan(a) != np.isnan(b), np.inf, np.abs(a - b) * factor))
        out[name + "_err"] = err
        converged &= ~(np.nan_to_num(err, nan=0.0) > tol)
        if probe is not None:
            c = np.asarray(probe[name], float)
            out[f"chaos_{name}_shift"] = np.where(np.isnan(a) & np.isnan(c), np.nan,
                                                  np.where(np.isnan(a) != np.isnan(c), np.inf, np.abs(a - c)))
            chaotic |= _times_differ(a, c, np.maximum(v.time_rtol * np.abs(a), atol))
    if probe is not None:
        for name in VERDICTS:
            chaotic |= np.asarray(primary[name], bool) != np.asarray(probe[name], bool)
        out["chaotic"] = chaotic
    status = np.where(changed, STATUSES[3], np.where(chaotic, STATUSES[2],
                                                     np.where(~converged, STATUSES[1], STATUSES[0])))
    out.update(verdict_changed=changed, time_converged=converged, verify_status=status.astype(object),
               verified=status == STATUSES[0])
    return out


def summary(df) -> dict:
    """Counts of each status and the verified fraction of a dataset with verification columns."""
    if "verify_status" not in df:
        raise ValueError("the dataset has no verification columns (run its sweep with a [verify] table)")
    counts = df["verify_status"].value_counts()
    return {"n_runs": int(len(df)), "verified_fraction": float(df["verified"].mean()),
            **{s: int(counts.get(s, 0)) for s in STATUSES}}
