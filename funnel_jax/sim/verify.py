"""Verification of a batch's verdicts: every run repeated at a finer integration, and a chaos probe.

A map of where the controller is safe is only as true as the integration behind it
(docs/guide/verification.md, which gives the measurements behind each rule below). With a
:class:`Verification`, each run of a batch is simulated three ways:

  primary  the run as configured (its numbers are never changed by verification);
  fine     the same run at dt / ``refine``, with the same or another (``integrator``) scheme;
  probe    the primary integration from an initial state moved by ``chaos`` (relative): x0, y0
           by chaos · max(‖p0‖, 1 m), ψ0 by chaos · max(|ψ0|, 1 rad); with ``chaos_times``,
           one probe per time, each moving the state the run has at that time (t > 0: the
           position and heading at the first logged time ≥ t, by the same rule).

The probe's size: ``chaos`` is relative to the state's scale. With ``chaos_size = "error"`` a probe after
t = 0 is as large as the primary's own integration error at its time, per run (the relative distance
between the primary's and the fine run's position and heading at that log time, at least ``chaos``, at
most 1e-3): a probe of rounding size asks whether the loop amplifies rounding, one of the error's size
whether an error the primary already carries could move its events. A probe at t = 0 can be damped in
the first seconds while one made later is amplified, hence the probes mid-run. Before a probe's time its
run is the primary's, bit for bit.

The probe at t = 0 has the primary's shapes and settings and so reuses its compiled program; the fine
run is a second program. A verified batch costs 1 + (number of probes) + refine × (fine stages / primary
stages) plain ones. Per run, :func:`compare` gives the fine run's verdicts and event times, an estimate
of each primary event time's error, and a status:

  verdict changed     a verdict (violated, diverged, converged) differs at the finer integration;
  chaotic             the probe changes a verdict or moves an event time beyond the tolerance:
                      the answer is not reproducible at all, only a statistical statement is;
  time not settled    (the ladder only) verdicts agree at every rung tried, and an event time (or the
                      peak ratio's side of 1, or a blow-up short of its rungs) is still unsettled at the
                      last rung: the ladder ran out of rungs (its verdict is kept);
  time not converged  verdicts agree, an event time's estimated error exceeds the tolerance (the
                      class of a time that no step tried settles; its verdict is kept);
  verified            none of these.

Error of an event time T (Richardson): with the same scheme of order p at steps h and h / r the
primary's error is ≈ |T_h − T_{h/r}| r^p / (r^p − 1); with another (finer) scheme it is taken as
|T_h − T_fine|. It passes when ≤ max(time_rtol |T_fine|, time_atol_steps · h): event times are
detected at step times, so a few steps' difference is resolution, not error.

Two levels trust the scheme's order, which near a blow-up or a touch of ε does not hold. With
``levels = 3`` a third run at h / r² gives the *observed* order of each event time,

    p_obs = log(|T_h − T_{h/r}| / |T_{h/r} − T_{h/r²}|) / log r,

and a time passes only where both differences are within the resolution (time_atol_steps · h), or where
|p_obs − p| ≤ ``order_tol`` (the asymptotic regime, where Richardson's estimate holds) and that estimate
is within the tolerance. Elsewhere the time is "time not converged": the error is not known. A verdict
that differs at either finer level is "verdict changed".

A check by another scheme (an Euler primary checked by RK4, held thrusters by stagewise ones, zone
crossings integrated across by located ones) has no order of the primary to observe. Its third level
is the fine scheme again at h / r², and it asks whether the check itself is settled: a time passes
only where |T_{h/r} − T_{h/r²}| ≤ max(``settle_rtol`` |T_{h/r²}|, resolution) and the primary is within
the time's tolerance of T_{h/r²}.

The ladder (``ladder = true``). The checks above pay every level for every run at full horizon. A ladder
pays the finer steps only where they are needed: the primary (rung 0), the probes and rung 1 at
dt / r (r = ``refine``) for every run, then rung k at dt / r^k (up to ``rungs`` − 1) only for the runs
that the last two rungs leave unsettled and the probes do not flag as chaotic (no rung changes a chaotic
run's status); those are gathered into a batch of their own (:func:`rung_lanes`: a power of two ≥ 2,
padded with the last run) whose lanes carry each run's own bits. A run is settled at its finest rung
when its verdicts there equal those of the rung before, and for every event time T neither of the two
rungs has it, or both do, |T_k − T_{k−1}| ≤ tol and band ≤ tol, tol = max(time_rtol |T_k|,
time_atol_steps · dt). The band is Roache's grid convergence index (P. J. Roache, *Verification and
Validation in Computational Science and Engineering*, Hermosa, 1998; ASME V&V 20-2009, *Standard for
Verification and Validation in Computational Fluid Dynamics and Heat Transfer*):

    GCI = Fs |T_k − T_{k−1}| / (r^p − 1),

with p = p_obs of the last three rungs (the formula above) and Fs = 1.25 where P_OBS_MIN < p_obs ≤ p +
``order_tol``; elsewhere, or with two rungs only, the scheme's formal order with Fs = 3. Noise floor
(``noise_floor``): the closed loop amplifies rounding, so near the loop's own sensitivity the differences
between rungs are noise and so is p_obs (it can come out anywhere, a small band included). With
``noise_floor = "probe"`` the band is at least the probe's shift of the time, |T_primary − T_probe|,
the loop's sensitivity measured for that run; with "none" it is not floored by the probe. Always
band = max(GCI, floor, time_atol_steps · h_k): an event is detected at step times. A time whose band
is within the tolerance is settled, whatever p_obs. The primary's error is max(|T_primary − T_finest|
+ GCI, the probe floor), and the primary's time passes within max(time_rtol |T_finest|,
time_atol_steps · dt). Two more reasons to climb: the peak ratio max |ξ|/ν moved between the last two
rungs by at least its distance to 1 (``ratio_margin``: the violated verdict is not decided, though both
rungs agree), and a diverged run with fewer than ``blowup_rungs`` rungs (near a blow-up the order does
not hold, and two rungs can agree by chance). Statuses: "verdict changed" where a verdict differs at any rung tried;
"chaotic"; "time not settled" where the last rung leaves a time unsettled; "time not converged"
where every time is settled but the primary's is off by more than its tolerance (the finest rung's
columns then hold the settled time) or ill-conditioned (below); else "verified".

Conditioning. Agreement between levels does not make a time well defined: where |ξ| grazes ν or ε
every integration, however fine, puts the time somewhere else. The metrics keep the near-event times
with a margin δ = ``MetricParams.near_margin`` (default 1 %): the first t with |ξ_i| ≥ (1 − δ) ν and the
last with |ξ_i| ≥ (1 − δ) ε. Where one lies farther from its event than the time's tolerance, an error
of δ in |ξ| would move the event by more than the tolerance: the time is "time not converged"
(``time_conditioned`` False), whatever the levels say. The far-event times check the other side (the
first t with |ξ_i| ≥ (1 + δ) ν, the last with |ξ_i| ≥ (1 + δ) ε): an event only just past its threshold
has its far time far away, or none, and is not verified either.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax import registry
from funnel_jax.config import ACTUATOR_OUTPUTS, CURRENT_SWITCHES, RunConfig
from funnel_jax.params import Params
from funnel_jax.sim.components import components

VERDICTS = ("violated", "diverged", "converged")
EVENT_TIMES = ("first_violation_time", "divergence_time", "conv_time")
NEAR_TIMES = {"first_violation_time": "near_violation_time", "conv_time": "near_conv_time"}  # metrics.finalize
FAR_TIMES = {"first_violation_time": "far_violation_time", "conv_time": "far_conv_time"}  # metrics.finalize
STATUSES = ("verified", "time not converged", "time not settled", "chaotic", "verdict changed")
KEYS = {"refine", "integrator", "actuator_output", "current_switch", "time_rtol", "time_atol_steps", "chaos",
        "chaos_times", "chaos_size", "levels", "order_tol", "settle_rtol", "ladder", "rungs", "noise_floor",
        "ratio_margin", "blowup_rungs"}
CHAOS_SIZES = ("fixed", "error")
NOISE_FLOORS = ("probe", "none")  # the ladder's floor of a time's band (module doc, "The ladder")
RUNGS_MAX = 8  # the ladder's most rungs: dt / refine^7 at most
GCI_FS = {3: 1.25, 2: 3.0}  # Roache's safety factor by the rungs behind the order (observed from 3, formal from 2)
P_OBS_MIN = 0.5  # an observed order at or below it is noise, not convergence
CHAOS_MAX = 1e-3  # the largest probe, relative: beyond it a probe is a different run, not a perturbation


@dataclasses.dataclass(frozen=True)
class Verification:
    """How each run is checked.

    Attributes:
      refine: the fine run's step is dt / refine (integer 2 … 64).
      integrator: the fine run's scheme (a registered integrator); None = the primary's.
      actuator_output: the fine run's ``RunConfig.actuator_output`` (a sampled loop's thrusters:
        "held" or "stagewise"); None = the primary's. A held primary checked stagewise is checked
        against the same model integrated at the fine scheme's order, not against the held
        output's first-order staircase (guide/verification.md).
      current_switch: the fine runs' ``RunConfig.current_switch`` (fixed steps on a scenario whose
        current jumps between zones: "stage" or "located"); None = the primary's. A "stage" primary
        checked "located" is checked against the same model with each zone crossing located, not
        integrated across the jump at first order (guide/verification.md, "Zone crossings").
      time_rtol: relative tolerance of an event time (0 < rtol ≤ 1); default 5 %.
      time_atol_steps: absolute tolerance of an event time in primary steps (≥ 0); default 2.
      chaos: relative perturbation of the probe's initial state (0 = no probe, ≤ 1e-3); default 1e-10.
      chaos_times: when the probes perturb the state, s (distinct, ≥ 0, each < the run's tf; one
        probe run each); default (0,), the initial state. A time > 0 needs fixed steps.
      chaos_size: "fixed" (every probe moves the state by ``chaos``) or "error" (a probe after t = 0
        moves each run's state by the primary's relative difference to the fine run at that time, at
        least ``chaos``; module doc); default "fixed".
      levels: 2 (the run and one finer run) or 3 (a third run at dt / refine²; module doc). With the
        primary's scheme the three give each event time's observed order; with another fine scheme
        (integrator, actuator_output or current_switch set) the third is the fine scheme at dt / refine²,
        and a time passes only where the two fine runs agree within ``settle_rtol`` (the check is itself
        settled) and the primary is within the tolerance of the finer one.
      order_tol: with 3 levels of one scheme, how far the observed order may be from the scheme's (> 0); default 1.
      settle_rtol: with 3 levels of another fine scheme, how far apart the fine and the finer run's
        event times may be, relative (0 < rtol ≤ 1; at least time_atol_steps primary steps); default 1 %.
      ladder: check by a ladder of rungs dt / refine^k that escalates only the runs not yet settled
        (module doc, "The ladder"); default False. The primary's scheme only, fixed steps, levels 2.
      rungs: the ladder's most rungs, the primary included (integer 2 … 8): rung k runs at dt / refine^k;
        default 4 (down to dt / 8 at refine = 2). Only with ``ladder``.
      noise_floor: the floor of a ladder time's error band: "probe" (the chaos probe's shift of the
        time, which needs chaos > 0) or "none" (the resolution alone); default "probe". Only with ``ladder``.
      ratio_margin: a ladder run whose peak ratio max |ξ|/ν moved between its last two rungs by at least its
        distance to 1 is not settled (its violated verdict is not decided, though the two rungs agree on
        it); default True. Only with ``ladder``.
      blowup_rungs: the rungs a diverged run needs before its time may settle (integer 2 … rungs; capped at
        ``rungs``): near a blow-up the scheme's order does not hold, and two rungs can agree by chance;
        default 3. Only with ``ladder``.
    """

    refine: int = 2
    integrator: str | None = None
    actuator_output: str | None = None
    time_rtol: float = 0.05
    time_atol_steps: float = 2.0
    chaos: float = 1e-10
    chaos_times: tuple = (0.0,)
    chaos_size: str = "fixed"
    levels: int = 2
    order_tol: float = 1.0
    current_switch: str | None = None
    settle_rtol: float = 0.01
    ladder: bool = False
    rungs: int = 4
    noise_floor: str = "probe"
    ratio_margin: bool = True
    blowup_rungs: int = 3

    def __post_init__(self):
        if isinstance(self.refine, bool) or not isinstance(self.refine, int) or not 2 <= self.refine <= 64:
            raise ValueError(f"verify.refine={self.refine!r} must be an integer in [2, 64]")
        if self.integrator is not None:
            if not isinstance(self.integrator, str):
                raise ValueError(f"verify.integrator={self.integrator!r} must be an integrator name")
            registry.integrators.check(self.integrator)
        if self.actuator_output is not None and self.actuator_output not in ACTUATOR_OUTPUTS:
            raise ValueError(f"verify.actuator_output={self.actuator_output!r} is not one of "
                             f"{', '.join(ACTUATOR_OUTPUTS)}")
        if self.current_switch is not None and self.current_switch not in CURRENT_SWITCHES:
            raise ValueError(f"verify.current_switch={self.current_switch!r} is not one of "
                             f"{', '.join(CURRENT_SWITCHES)}")
        if self.chaos_size not in CHAOS_SIZES:
            raise ValueError(f"verify.chaos_size={self.chaos_size!r} is not one of {', '.join(CHAOS_SIZES)}")
        if isinstance(self.levels, bool) or self.levels not in (2, 3):
            raise ValueError(f"verify.levels={self.levels!r} must be 2 or 3")
        for name, lo, hi, lo_open in (("time_rtol", 0.0, 1.0, True), ("time_atol_steps", 0.0, 1e6, False),
                                      ("chaos", 0.0, CHAOS_MAX, False), ("order_tol", 0.0, 10.0, True),
                                      ("settle_rtol", 0.0, 1.0, True)):
            v = getattr(self, name)
            ok = (not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
                  and (v > lo if lo_open else v >= lo) and v <= hi)
            if not ok:
                raise ValueError(f"verify.{name}={v!r} must be a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]")

        times = tuple(self.chaos_times) if isinstance(self.chaos_times, (list, tuple)) else ()
        ok = (len(times) > 0
              and all(not isinstance(t, bool) and isinstance(t, (int, float)) and math.isfinite(t) and t >= 0
                      for t in times) and len(set(times)) == len(times))
        if not ok:
            raise ValueError(f"verify.chaos_times={self.chaos_times!r} must be a non-empty list of distinct "
                             "times ≥ 0 s")
        object.__setattr__(self, "chaos_times", tuple(float(t) for t in times))
        self._check_ladder()

    def _check_ladder(self) -> None:
        """Refuse ladder settings out of range, or given without ``ladder`` (what runs is then not what was asked)."""
        if not isinstance(self.ladder, bool):
            raise ValueError(f"verify.ladder={self.ladder!r} must be true or false")
        if isinstance(self.rungs, bool) or not isinstance(self.rungs, int) or not 2 <= self.rungs <= RUNGS_MAX:
            raise ValueError(f"verify.rungs={self.rungs!r} must be an integer in [2, {RUNGS_MAX}] (the primary and "
                             "at least one finer rung)")
        if self.noise_floor not in NOISE_FLOORS:
            raise ValueError(f"verify.noise_floor={self.noise_floor!r} is not one of {', '.join(NOISE_FLOORS)}")
        if not isinstance(self.ratio_margin, bool):
            raise ValueError(f"verify.ratio_margin={self.ratio_margin!r} must be true or false")
        if (isinstance(self.blowup_rungs, bool) or not isinstance(self.blowup_rungs, int)
                or not 2 <= self.blowup_rungs <= RUNGS_MAX):
            raise ValueError(f"verify.blowup_rungs={self.blowup_rungs!r} must be an integer in [2, {RUNGS_MAX}] (the "
                             "rungs a diverged run needs; capped at verify.rungs)")
        if not self.ladder:
            if (self.rungs, self.noise_floor, self.ratio_margin, self.blowup_rungs) != (4, "probe", True, 3):
                raise ValueError("verify.rungs, verify.noise_floor, verify.ratio_margin and verify.blowup_rungs set "
                                 "the ladder: add ladder = true or leave them out")
            return
        if self.levels != 2:
            raise ValueError(f"verify.levels={self.levels} and verify.ladder: the ladder chooses its own levels "
                             "(rungs); leave levels out")
        other = [k for k in ("integrator", "actuator_output", "current_switch") if getattr(self, k) is not None]
        if other:
            raise ValueError(f"verify.ladder observes the order of the primary's own scheme: leave verify.{other[0]} "
                             "out (another fine scheme is checked with levels = 2 or 3)")
        if self.noise_floor == "probe" and self.chaos == 0:
            raise ValueError("verify.noise_floor='probe' floors each band by the chaos probe's shift, and "
                             "verify.chaos = 0 runs no probe: set chaos > 0 or noise_floor = 'none'")

    def check(self, cfg: RunConfig) -> None:
        """Refuse, before any compute, settings that cannot be verified with ``cfg`` (as the runs will use it)."""
        from funnel_jax.sim.driver import kick_log_index

        self.fine_config(cfg)
        if self.ladder and cfg.step_control is not None:
            raise ValueError("verify.ladder needs a fixed step (stepsize 'constant'): an error-controlled run has no "
                             "order to observe")
        if self.levels == 3 and cfg.step_control is not None:
            raise ValueError("verify.levels=3 needs a fixed step (stepsize 'constant'): an error-controlled run has no "
                             "order to observe")
        if self.chaos == 0:
            if self.chaos_size != "fixed":
                raise ValueError(f"verify.chaos_size={self.chaos_size!r} sizes the chaos probes, and verify.chaos = 0 "
                                 "runs none: set chaos > 0 (the smallest probe) or leave chaos_size out")
            return
        if self.chaos_size == "error" and not any(t > 0 for t in self.chaos_times):
            raise ValueError("verify.chaos_size='error' sizes the probes after t = 0 (at t = 0 the primary and the "
                             "fine run start from one state): give chaos_times a time > 0")
        late = [t for t in self.chaos_times if t >= cfg.tf]
        if late:
            raise ValueError(f"verify.chaos_times: {late[0]:g} s is not inside the run: each time must be in [0, tf) = "
                             f"[0, {cfg.tf:g}) s")
        if cfg.step_control is not None and any(t > 0 for t in self.chaos_times):
            raise ValueError("verify.chaos_times: a probe after t = 0 needs fixed steps (stepsize = 'constant'); "
                             "an error-controlled run takes chaos_times = [0]")
        # A probe after t = 0 applies at the first log time at or after its time: each needs one of its own before tf.
        at = {}
        for t in self.chaos_times:
            k = 0 if t == 0 else kick_log_index(t, cfg)
            if k >= cfg.n_logs:
                raise ValueError(f"verify.chaos_times: {t:g} s: the runs log every {cfg.log_interval:g} s, so the "
                                 f"first log time at or after it is tf = {cfg.tf:g} s; choose a time ≤ "
                                 f"{cfg.tf - cfg.log_interval:g} s")
            if k in at:
                raise ValueError(f"verify.chaos_times: {at[k]:g} s and {t:g} s both apply at "
                                 f"{k * cfg.log_interval:g} s (the runs log every {cfg.log_interval:g} s); keep one")
            at[k] = t

    def fine_config(self, cfg: RunConfig) -> RunConfig:
        """The fine run's settings: dt / refine, the fine scheme, everything else as cfg.

        An error-controlled primary (stepsize "pi") is checked at rtol / 10 and atol / 10 instead
        (its first trial step dt / refine); its error is then |T − T_fine| (no order to trust).
        """
        out = {k: getattr(self, k) for k in ("actuator_output", "current_switch") if getattr(self, k) is not None}
        if cfg.step_control is not None:
            ctl = cfg.step_control.replace(rtol=cfg.step_control.rtol / 10, atol=cfg.step_control.atol / 10)
            return cfg.replace(dt=cfg.dt / self.refine, step_control=ctl, integrator=self.integrator or cfg.integrator,
                               **out)
        try:
            return cfg.replace(dt=cfg.dt / self.refine, integrator=self.integrator or cfg.integrator, **out)
        except ValueError as e:
            raise ValueError(f"verify: the fine run's settings ({', '.join(f'{k}={v!r}' for k, v in out.items())}) "
                             f"do not apply to this run: {e}") from None

    def rung_config(self, cfg: RunConfig, k: int) -> RunConfig:
        """The ladder's rung k (0 = the primary): cfg at dt / refine^k."""
        return cfg if k == 0 else cfg.replace(dt=cfg.dt / self.refine**k)

    def finer_config(self, cfg: RunConfig) -> RunConfig:
        """The third level's settings (levels = 3): the fine run's scheme at dt / refine²."""
        return self.fine_config(cfg).replace(dt=cfg.dt / self.refine**2)

    def same_scheme(self, cfg: RunConfig) -> bool:
        """Whether the fine run is the primary's discretisation at a smaller step (else another scheme checks it)."""
        fine = self.fine_config(cfg)
        return (fine.integrator, fine.actuator_output, fine.current_switch) == (
            cfg.integrator, cfg.actuator_output, cfg.current_switch)

    def cost(self, cfg: RunConfig) -> float:
        """Cost of a verified batch in plain batches.

        Primary + probe + refine × the fine scheme's stages (+ refine² at 3 levels). A ladder's is its
        least, every run settled at the first rung (each run escalated to rung k adds refine^k / batch size).
        """
        fine = self.refine * components(self.fine_config(cfg)).integrator.stages / components(cfg).integrator.stages
        probes = len(self.chaos_times) if self.chaos > 0 else 0
        return 1.0 + probes + fine + (self.refine * fine if self.levels == 3 else 0)

    def most_cost(self, cfg: RunConfig) -> float:
        """Cost of a verified batch in plain batches when every run climbs the whole ladder (:meth:`cost` without one).

        Rung k ≥ 2 costs refine^(k−1) times rung 1 (the fine scheme at dt / refine^k).
        """
        if not self.ladder:
            return self.cost(cfg)
        fine = self.refine * components(self.fine_config(cfg)).integrator.stages / components(cfg).integrator.stages
        return self.cost(cfg) + fine * sum(self.refine ** (k - 1) for k in range(2, self.rungs))

    def error_factor(self, cfg: RunConfig) -> float:
        """|T_primary − T_fine| times this is the primary's estimated error (Richardson, module doc)."""
        if cfg.step_control is not None or not self.same_scheme(cfg):
            return 1.0
        p = components(cfg).integrator.order
        return self.refine**p / (self.refine**p - 1.0)


def from_table(table) -> Verification:
    """A [verify] table of a spec (keys: :data:`KEYS`)."""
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


@dataclasses.dataclass(frozen=True)
class Kick:
    """The mid-run probe's perturbation: a closed-loop state with its position and heading moved.

    x, y by chaos · max(‖p‖, 1 m) and ψ by chaos · max(|ψ|, 1 rad) at the state's own p and ψ, the
    rule :func:`perturbed` applies to the initial state. Hashable, so a driver can jit it statically.
    """

    chaos: float | tuple[float, ...]  # one relative size for all runs, or one per run of the batch (error-sized probes)

    def __call__(self, x):
        s = x.plant
        scale_p = jnp.maximum(jnp.hypot(s.x, s.y), 1.0)
        scale_psi = jnp.maximum(jnp.abs(s.psi), 1.0)
        c = self._size(s.x)
        return x._replace(plant=s._replace(x=s.x + c * scale_p, y=s.y + c * scale_p, psi=s.psi + c * scale_psi))

    def _size(self, like):
        """The size per run, shaped as ``like`` (a batch padded for the devices repeats its last run's size)."""
        if not isinstance(self.chaos, tuple):
            return self.chaos
        c = jnp.asarray(self.chaos, like.dtype)
        if jnp.ndim(like) == 0:
            return c[0]
        pad = like.shape[-1] - c.shape[0]
        return jnp.concatenate([c, jnp.repeat(c[-1:], pad)]) if pad > 0 else c


def error_sizes(primary, fine, k: int, floor: float) -> tuple[float, ...]:
    """Per run, the primary's relative distance to the fine run at log row k (position and heading); ≥ floor.

    primary, fine: RolloutResults of the same runs logged at the same times. The position's distance
    is relative to max(‖p‖, 1 m), the heading's to max(|ψ|, 1 rad), as :class:`Kick` scales; the size
    is the larger of the two, at most :data:`CHAOS_MAX`. A run whose state is not finite there (it
    diverged) gets the floor.
    """
    def row(r, f):
        return np.atleast_2d(np.asarray(getattr(r.log.plant, f), float))[:, k]

    x, y, psi = (row(primary, f) for f in ("x", "y", "psi"))
    d_p = np.hypot(x - row(fine, "x"), y - row(fine, "y")) / np.maximum(np.hypot(x, y), 1.0)
    d_psi = np.abs(psi - row(fine, "psi")) / np.maximum(np.abs(psi), 1.0)
    d = np.fmax(d_p, d_psi)
    return tuple(float(v) for v in np.clip(np.where(np.isfinite(d), d, floor), floor, CHAOS_MAX))


def run_verified(params: Params, cfg: RunConfig, v: Verification, run=None, **run_kw):
    """Simulate ``params`` with verification: (primary RolloutResult, columns of :func:`compare`).

    ``run`` is the rollout driver (funnel_jax.sim.driver.run by default); every run gets ``run_kw``.
    An ``on_segment(fraction)`` in it sees the fraction of the whole verified work done: each run's
    share is its number of steps (the fine run at dt / 2 counts twice the primary); with a ladder,
    the fraction of the most work the ladder can take (every run at every rung), 1 at its end. A
    single run (no batch axis) gives columns of length 1. With ``v.ladder`` the columns are those of
    :func:`compare_ladder`.
    """
    if run is None:
        from funnel_jax.sim.driver import run
    v.check(cfg)
    report = run_kw.pop("on_segment", None)
    if v.ladder:
        return _run_ladder(params, cfg, v, run, report, run_kw)
    plan, probes, sized = _plan(params, cfg, v)
    if v.levels == 3:
        plan["finer"] = (params, v.finer_config(cfg), {})
    total = sum(c.n_steps for _, c, _ in plan.values())
    out = _run_plan(plan, sized, cfg, v, run, run_kw, None if report is None else lambda s: report(s / total))
    primary = out["primary"]
    finer = _rows(out["finer"].metrics) if "finer" in out else None
    probe = [_rows(out[name].metrics) for name in probes] or None
    return primary, compare(_rows(primary.metrics), _rows(out["fine"].metrics), probe, cfg, v, finer=finer)


def _rows(m: dict) -> dict[str, np.ndarray]:
    """Metrics as (n,) arrays (a single run's as length 1)."""
    return {k: np.atleast_1d(np.asarray(a)) for k, a in m.items()}


def _plan(params: Params, cfg: RunConfig, v: Verification) -> tuple[dict, list[str], bool]:
    """(name → (params, cfg, driver extras) of the primary, the probes and the fine run in the order they run,
    the probes' names, whether the probes are sized by the fine run)."""
    # The probe at t = 0 has the primary's shapes and settings, so it reuses the compiled program; run
    # apart (not stacked in one batch with the primary) its numbers cannot touch the primary's. A later
    # probe is the primary's run kicked at its time (driver.run's ``kick``).
    # Error-sized probes read the fine run's state at their times, so the fine run goes before them.
    sized = v.chaos > 0 and v.chaos_size == "error"
    probes = [f"probe{j}" for j in range(len(v.chaos_times))] if v.chaos > 0 else []
    probe_plan = {name: (perturbed(params, v.chaos), cfg, {}) if t == 0 else (params, cfg, {"kick": (t, Kick(v.chaos))})
                  for t, name in zip(v.chaos_times, probes)}
    fine = {"fine": (params, v.fine_config(cfg), {})}
    return {"primary": (params, cfg, {}), **(fine | probe_plan if sized else probe_plan | fine)}, probes, sized


def _run_plan(plan: dict, sized: bool, cfg: RunConfig, v: Verification, run, run_kw: dict, report) -> dict:
    """Run a :func:`_plan` (name → RolloutResult); ``report(steps)``, if given, sees the steps done so far."""
    from funnel_jax.sim.driver import kick_log_index

    done, out = 0, {}
    for name, (p, c, extra) in plan.items():  # primary, probes, fine, finer (fine first for sized probes)
        if sized and "kick" in extra:
            t = extra["kick"][0]
            extra = {"kick": (t, Kick(error_sizes(out["primary"], out["fine"], kick_log_index(t, cfg), v.chaos)))}
        kw = dict(run_kw, **extra)
        if report is not None:
            kw["on_segment"] = lambda f, d=done, w=c.n_steps: report(d + f * w)
        out[name] = run(p, c, **kw)
        done += c.n_steps
    return out


def rung_lanes(n_runs: int, n_batch: int | None) -> int:
    """Lanes of a rung's gathered batch of ``n_runs`` runs: the next power of two, at least 2, at most
    max(n_batch, 2) (n_batch: the whole batch's size).

    Powers of two bound the programs a rung compiles to log2(batch) sizes, reused from chunk to
    chunk. At least 2 lanes: a batch of one lane is vectorised otherwise, and its last bits differ from
    the same run in any batch of two or more (each lane of which carries its run's own bits).
    """
    lanes = max(2, 1 << max(0, n_runs - 1).bit_length())
    return min(lanes, max(n_batch or 2, 2))


def gather_runs(params: Params, idx: np.ndarray, lanes: int) -> Params:
    """Runs ``idx`` of a batch as a batch of ``lanes`` of their own (padded by repeating the last run)."""
    from funnel_jax.params import batch_axes

    idx = np.asarray(idx, int)
    take = np.concatenate([idx, np.repeat(idx[-1:], lanes - len(idx))])
    return jax.tree_util.tree_map(lambda a, ax: a if ax is None else np.asarray(a)[take], params, batch_axes(params))


def _run_ladder(params: Params, cfg: RunConfig, v: Verification, run, report, run_kw: dict):
    """The ladder (module doc): primary, probes and rung 1 for all runs, then each finer rung for the runs
    the last rungs leave unsettled, gathered into a batch of :func:`rung_lanes`."""
    from funnel_jax.params import batch_size

    n_batch = batch_size(params)
    plan, probes, sized = _plan(params, cfg, v)
    # progress: the fraction of the most work (every run at every rung), reported monotonically
    most = sum(c.n_steps for _, c, _ in plan.values()) + sum(v.rung_config(cfg, k).n_steps
                                                              for k in range(2, v.rungs))
    state = {"done": 0.0}

    def steps(s):
        if report is not None:
            report(min(1.0, (state["done"] + s) / most))

    out = _run_plan(plan, sized, cfg, v, run, run_kw, steps)
    state["done"] = sum(c.n_steps for _, c, _ in plan.values())
    primary = out["primary"]
    probe = [_rows(out[name].metrics) for name in probes] or None
    rungs = [_rows(primary.metrics), _rows(out["fine"].metrics)]
    n = len(rungs[0]["violated"])
    used = np.full(n, 2)
    shifts, chaotic = _probe_shifts(rungs[0], rungs[1], probe, cfg, v)
    keys = VERDICTS + EVENT_TIMES + (("max_ratio",) if "max_ratio" in rungs[1] else ())
    for k in range(2, v.rungs):
        settled = _ladder_times(rungs, used, shifts, cfg, v)["settled"]
        idx = np.flatnonzero((used == k) & ~settled & ~chaotic)
        c = v.rung_config(cfg, k)
        if len(idx) == 0:
            break
        rung = {name: np.zeros(n, bool) if name in VERDICTS else np.full(n, np.nan) for name in keys}
        rungs.append(rung)
        lanes = rung_lanes(len(idx), n_batch)
        sub = params if n_batch is None else gather_runs(params, idx, lanes)
        w = c.n_steps * (1.0 if n_batch is None else min(1.0, lanes / n_batch))  # this rung's share of its most
        kw = dict(run_kw)
        if report is not None:
            kw["on_segment"] = lambda f, w=w: steps(f * w)
        got = _rows(run(sub, c, **kw).metrics)
        for name in keys:
            rung[name][idx] = got[name][:len(idx)]
        used[idx] = k + 1
        state["done"] += w
    if report is not None:
        report(1.0)
    return primary, compare_ladder(rungs, used, probe, cfg, v)


def _times_differ(a: np.ndarray, b: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Event times a, b (NaN = never) differ: one happened and the other not, or |a − b| > tol."""
    one = np.isnan(a) != np.isnan(b)
    return one | (np.nan_to_num(np.abs(a - b), nan=0.0) > tol)


def compare(primary: dict, fine: dict, probe: dict | list[dict] | None, cfg: RunConfig, v: Verification,
            finer: dict | None = None) -> dict[str, np.ndarray]:
    """Verification columns of a batch from the runs' metrics (name → (n,) arrays).

    Returns (one (n,) array each): ``fine_<verdict>``, ``fine_<time>`` and ``<time>_err`` (the
    primary's estimated error, s; NaN if the event happened in neither, inf if in one only) for
    the verdicts and event times; ``chaos_<time>_shift`` (|T_probe − T|, s) and ``chaotic`` when
    there is a probe; ``verdict_changed``, ``time_converged``, ``verify_status`` (STATUSES) and
    ``verified``; ``fine_max_ratio`` when the metrics have max_ratio. Where the metrics have the
    near-event times (metrics.finalize: near_violation_time, near_conv_time), also
    ``<time>_near_gap`` (|T − T_near|, s) for the first violation and the convergence time; where
    they have the far-event times (far_violation_time, far_conv_time), ``<time>_far_gap`` (|T − T_far|,
    s; ∞ where the event has no far time); and ``time_conditioned``: every such gap within the time's
    tolerance (else the time is "time not converged": a |ξ| larger or smaller by δ = near_margin would
    move it by more than the tolerance). With ``finer`` (the h / r² run, levels = 3) also
    ``finer_<verdict>``, ``finer_<time>`` and, when the finer run is the primary's scheme,
    ``<time>_order`` (the observed order, NaN where it is not defined).
    """
    if v.levels == 3 and cfg.step_control is not None:
        raise ValueError("verify.levels=3 needs a fixed step (stepsize 'constant'): an error-controlled run has no "
                         "order to observe")
    if (finer is None) != (v.levels == 2):
        raise ValueError(f"verify.levels={v.levels} needs {'no' if v.levels == 2 else 'a'} third-level run")
    factor = v.error_factor(cfg)
    same = v.same_scheme(cfg)  # three levels of one scheme observe its order; of another, settle the check
    atol = v.time_atol_steps * cfg.dt
    probes = [probe] if isinstance(probe, dict) else probe
    if probes is not None and len(probes) != len(v.chaos_times):
        raise ValueError(f"{len(probes)} probes for verify.chaos_times={v.chaos_times}: one per time")
    out: dict[str, np.ndarray] = {}
    changed = np.zeros(len(primary["violated"]), bool)
    for name in VERDICTS:
        out["fine_" + name] = np.asarray(fine[name], bool)
        changed |= np.asarray(primary[name], bool) != out["fine_" + name]
        if finer is not None:
            out["finer_" + name] = np.asarray(finer[name], bool)
            changed |= np.asarray(primary[name], bool) != out["finer_" + name]
    # The finer run's peak ratio max |ξ_i|/ν: its difference to the primary's is the error bar of the
    # funnel margin, which tells an undecidable verdict from a changed one (funnel_jax.analysis.outcomes).
    if "max_ratio" in fine:
        out["fine_max_ratio"] = np.asarray(fine["max_ratio"], float)
    converged = np.ones_like(changed)
    conditioned = np.ones_like(changed)
    chaotic = np.zeros_like(changed)
    flagged = [np.zeros_like(changed) for _ in probes or ()]  # per probe
    for name in EVENT_TIMES:
        a, b = np.asarray(primary[name], float), np.asarray(fine[name], float)
        out["fine_" + name] = b
        tol = np.maximum(v.time_rtol * np.abs(np.where(np.isnan(b), a, b)), atol)
        err = np.where(np.isnan(a) & np.isnan(b), np.nan,
                       np.where(np.isnan(a) != np.isnan(b), np.inf, np.abs(a - b) * factor))
        if finer is not None:
            c = out["finer_" + name] = np.asarray(finer[name], float)
            if same:
                err, ok = _three_level(a, b, c, tol, atol, cfg, v)
                out[name + "_order"] = _observed_order(a, b, c, v.refine)
            else:
                err, ok = _settled(a, b, c, atol, v)
        else:
            ok = ~(np.nan_to_num(err, nan=0.0) > tol)
        out[name + "_err"] = err
        converged &= ok
        # Conditioning: does a δ larger |ξ| (near) or a δ smaller one (far) move the time beyond its tolerance?
        for side, times in (("near", NEAR_TIMES), ("far", FAR_TIMES)):
            if times.get(name) in primary:
                other = np.asarray(primary[times[name]], float)
                # An event with no far time (the excursion never got δ past its threshold) is a graze: gap ∞.
                # (An event always has its near time: its threshold is lower.)
                none = np.inf if side == "far" else np.nan
                gap = np.where(np.isnan(a), np.nan, np.where(np.isnan(other), none, np.abs(a - other)))
                out[f"{name}_{side}_gap"] = gap
                well = ~(np.nan_to_num(gap, nan=0.0) > tol)
                conditioned &= well
                converged &= well
        if probes is not None:
            shifts = []
            for j, pr in enumerate(probes):
                c = np.asarray(pr[name], float)
                shifts.append(np.where(np.isnan(a) & np.isnan(c), np.nan,
                                       np.where(np.isnan(a) != np.isnan(c), np.inf, np.abs(a - c))))
                flagged[j] |= _times_differ(a, c, np.maximum(v.time_rtol * np.abs(a), atol))
            # the largest shift over the probes (NaN only where no probe has the event either)
            out[f"chaos_{name}_shift"] = np.fmax.reduce(shifts)
    if probes is not None:
        for j, pr in enumerate(probes):
            for name in VERDICTS:
                flagged[j] |= np.asarray(primary[name], bool) != np.asarray(pr[name], bool)
            chaotic |= flagged[j]
        out["chaotic"] = chaotic
        if len(probes) > 1 or v.chaos_times != (0.0,):
            at = np.full(len(chaotic), np.nan)
            for t, f in sorted(zip(v.chaos_times, flagged), key=lambda tf: -tf[0]):  # earliest wins
                at = np.where(f, t, at)
            out["chaotic_at"] = at
    status = np.where(changed, "verdict changed", np.where(chaotic, "chaotic",
                                                           np.where(~converged, "time not converged", "verified")))
    out.update(verdict_changed=changed, time_converged=converged, time_conditioned=conditioned,
               verify_status=status.astype(object),
               verified=status == "verified")
    return out


def _probe_shifts(primary: dict, fine: dict, probe: list[dict] | None, cfg: RunConfig,
                  v: Verification) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(time → the probes' largest shift |T_probe − T| (NaN where none has the event), the runs the probes flag)."""
    base = compare(primary, fine, probe, cfg, v)
    n = len(primary["violated"])
    return ({name: base.get(f"chaos_{name}_shift", np.full(n, np.nan)) for name in EVENT_TIMES},
            base.get("chaotic", np.zeros(n, bool)))


def _pick(rungs: list[dict], name: str, j: np.ndarray) -> np.ndarray:
    """Per run i, rungs[j_i][name][i]; NaN (False for a verdict) where j_i < 0."""
    stack = np.stack([np.asarray(r[name]) for r in rungs])
    got = stack[np.clip(j, 0, None), np.arange(stack.shape[1])]
    return np.where(j >= 0, got, False if stack.dtype == bool else np.nan)


def ladder_band(a, b, c, h: np.ndarray, shift, order: int, v: Verification) -> tuple[np.ndarray, np.ndarray,
                                                                                        np.ndarray]:
    """(band, GCI, the observed order where it was used) of the finest rung's event time c (s).

    a, b, c: the time at rungs k − 2, k − 1 and k (steps h r², h r and h; a NaN where there is no third rung
    or the event is not at it); h: the finest rung's step, s; shift: the probes' shift of the time (NaN = no
    event in either); order: the scheme's formal order. Grid convergence index (Roache 1998): the order
    p_obs = log(|a − b| / |b − c|) / log r where P_OBS_MIN < p_obs ≤ order + order_tol, with Fs = 1.25;
    else the formal order with Fs = 3; GCI = Fs |c − b| / (r^p − 1). The band is the largest of the GCI,
    the resolution time_atol_steps · h and, with noise_floor "probe", the probe's shift. NaN where neither
    b nor c has the event; inf where one of them only has it.
    """
    r = float(v.refine)
    p_obs = _observed_order(a, b, c, v.refine)
    sane = (p_obs > P_OBS_MIN) & (p_obs <= order + v.order_tol)  # NaN compares False: the formal order
    d = np.abs(c - b)
    p = np.where(sane, p_obs, order)
    gci = np.where(sane, GCI_FS[3], GCI_FS[2]) * d / (r**p - 1.0)
    floor = v.time_atol_steps * np.asarray(h, float)
    if v.noise_floor == "probe":
        floor = np.fmax(floor, np.nan_to_num(np.asarray(shift, float), nan=0.0))
    one, none = np.isnan(b) != np.isnan(c), np.isnan(b) & np.isnan(c)
    band = np.where(none, np.nan, np.where(one, np.inf, np.fmax(gci, floor)))
    gci = np.where(none, np.nan, np.where(one, np.inf, gci))
    return band, gci, np.where(sane, p_obs, np.nan)


def _ladder_times(rungs: list[dict], used: np.ndarray, shifts: dict, cfg: RunConfig, v: Verification) -> dict:
    """Each time's finest and coarser value, band, GCI, observed order and whether it is settled at the run's
    finest rung (``used`` rungs per run); ``settled``: every time settled and the last two rungs' verdicts equal.

    A time is settled where neither of the last two rungs has it, or both have it, they are within the
    tolerance max(time_rtol |T|, time_atol_steps · dt) of each other and the band is within it too. A run
    is settled where its verdicts and every time are, and (``ratio_margin``) its peak ratio did not move by
    its distance to 1, and (``blowup_rungs``) a diverged run took at least that many rungs.
    """
    order = components(cfg).integrator.order
    last = used - 1
    h = cfg.dt / float(v.refine) ** last
    atol = v.time_atol_steps * cfg.dt
    out = {}
    settled = np.ones(len(used), bool)
    for name in VERDICTS:
        settled &= _pick(rungs, name, last) == _pick(rungs, name, last - 1)
    for name in EVENT_TIMES:
        a, b, c = (_pick(rungs, name, last - j) for j in (2, 1, 0))
        band, gci, p_obs = ladder_band(a, b, c, h, shifts[name], order, v)
        tol = np.maximum(v.time_rtol * np.abs(c), atol)
        ok = np.isnan(band) | ((band <= tol) & (np.abs(c - b) <= tol))
        out[name] = {"finest": c, "coarser": b, "band": band, "gci": gci, "order": p_obs, "settled": ok}
        settled &= ok
    if v.ratio_margin and "max_ratio" in rungs[0]:  # the peak ratio moved past its margin to 1: not decided
        rk, rj = _pick(rungs, "max_ratio", last), _pick(rungs, "max_ratio", last - 1)
        with np.errstate(invalid="ignore"):
            settled &= ~(np.abs(rk - rj) >= np.abs(rk - 1.0))
    diverged = _pick(rungs, "diverged", last).astype(bool)
    settled &= ~diverged | (used >= min(v.blowup_rungs, v.rungs))  # a blow-up's time needs an observed order
    out["settled"] = settled
    return out


def compare_ladder(rungs: list[dict], used: np.ndarray, probe: dict | list[dict] | None, cfg: RunConfig,
                   v: Verification) -> dict[str, np.ndarray]:
    """Verification columns of a ladder (module doc, "The ladder") from the rungs' metrics.

    rungs: rung k's metrics (name → (n,) arrays; rung 0 the primary, rung 1 at dt / r for every run, later
    rungs valid only where ``used`` > k); used: (n,) the rungs each run took (≥ 2). Returns the columns of
    :func:`compare` against rung 1 (``fine_*``, the probes', the conditioning) with, per run: ``rungs``,
    ``finest_dt`` (s), ``finest_<verdict>``; per event time ``finest_<time>`` and ``coarser_<time>`` (the
    last two rungs), ``<time>_band`` (s, :func:`ladder_band`), ``<time>_order`` (the observed order where
    the band used it, else NaN) and ``<time>_err``, the primary's error, max(|T_primary − T_finest| + GCI,
    the noise floor's probe shift), which passes within max(time_rtol |T_finest|, time_atol_steps · dt);
    ``time_settled`` and the status, first that applies of "verdict changed" (a verdict differs at any
    rung), "chaotic", "time not settled" (unsettled at the last rung: the ladder ran out), "time not
    converged" (settled, but the primary's time is off by more than the tolerance, or ill-conditioned),
    "verified".
    """
    used = np.asarray(used, int)
    if len(rungs) < 2 or np.any(used < 2) or np.any(used > len(rungs)):
        raise ValueError(f"a ladder needs the primary and rung 1 for every run, and at most {len(rungs)} rungs a run")
    probes = [probe] if isinstance(probe, dict) else probe
    out = compare(rungs[0], rungs[1], probes, cfg, v)
    n = len(used)
    shifts = {name: out.get(f"chaos_{name}_shift", np.full(n, np.nan)) for name in EVENT_TIMES}
    chaotic = out.get("chaotic", np.zeros(n, bool))
    lt = _ladder_times(rungs, used, shifts, cfg, v)
    changed = np.zeros(n, bool)
    for name in VERDICTS:
        prim = np.asarray(rungs[0][name], bool)
        for k in range(1, len(rungs)):
            changed |= (used > k) & (np.asarray(rungs[k][name], bool) != prim)
        out["finest_" + name] = _pick(rungs, name, used - 1)
    atol = v.time_atol_steps * cfg.dt
    converged = out["time_conditioned"].copy()
    for name in EVENT_TIMES:
        t = lt[name]
        a, c = np.asarray(rungs[0][name], float), t["finest"]
        floor = np.nan_to_num(shifts[name], nan=0.0) if v.noise_floor == "probe" else np.zeros(n)
        with np.errstate(invalid="ignore"):
            err = np.where(np.isnan(a) & np.isnan(c), np.nan,
                           np.where(np.isnan(a) != np.isnan(c), np.inf, np.fmax(np.abs(a - c) + t["gci"], floor)))
        tol = np.maximum(v.time_rtol * np.abs(np.where(np.isnan(c), a, c)), atol)
        converged &= ~(np.nan_to_num(err, nan=0.0) > tol)
        out.update({f"finest_{name}": c, f"coarser_{name}": t["coarser"], f"{name}_band": t["band"],
                    f"{name}_order": t["order"], f"{name}_err": err})
    settled = lt["settled"]
    status = np.where(changed, "verdict changed", np.where(chaotic, "chaotic", np.where(
        ~settled, "time not settled", np.where(~converged, "time not converged", "verified"))))
    out.update(rungs=used.astype(np.int64), finest_dt=cfg.dt / float(v.refine) ** (used - 1), verdict_changed=changed,
               time_converged=converged, time_settled=settled, verify_status=status.astype(object),
               verified=status == "verified")
    return out


def _observed_order(a: np.ndarray, b: np.ndarray, c: np.ndarray, r: int) -> np.ndarray:
    """p_obs = log(|a − b| / |b − c|) / log r of times at h, h / r, h / r² (NaN where a difference is 0 or NaN)."""
    d1, d2 = np.abs(a - b), np.abs(b - c)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.log(d1 / d2) / np.log(r)
    return np.where(np.isfinite(p), p, np.nan)


def _three_level(a, b, c, tol, atol: float, cfg: RunConfig, v: Verification) -> tuple[np.ndarray, np.ndarray]:
    """(estimated error of the primary time a, whether it passes) from times at h, h / r, h / r² (module doc).

    tol: the tolerance of each time; atol: the resolution (time_atol_steps primary steps).
    """
    p = components(cfg).integrator.order
    one_only = (np.isnan(a) != np.isnan(b)) | (np.isnan(b) != np.isnan(c))
    none = np.isnan(a) & np.isnan(b) & np.isnan(c)
    d1, d2 = np.abs(a - b), np.abs(b - c)
    resolved = (d1 <= atol) & (d2 <= atol)  # both differences within a few steps: resolution, nothing to estimate
    p_obs = _observed_order(a, b, c, v.refine)
    asymptotic = np.abs(p_obs - p) <= v.order_tol
    richardson = d1 * v.refine**p / (v.refine**p - 1.0)
    # Outside the asymptotic regime the primary's error is at least its distance to the finest level.
    err = np.where(asymptotic, richardson, np.maximum(richardson, np.abs(a - c)))
    err = np.where(none, np.nan, np.where(one_only, np.inf, err))
    ok = none | (~one_only & (resolved | (asymptotic & (richardson <= tol))))
    return err, ok


def _settled(a, b, c, atol: float, v: Verification) -> tuple[np.ndarray, np.ndarray]:
    """(error of the primary time a, whether it passes) against a fine scheme at h / r (b) and h / r² (c).

    The check is settled where b and c are within max(settle_rtol |c|, atol); the primary's error is then its
    distance to the finer time, and it passes within max(time_rtol |c|, atol). Where they are not settled the
    error is at least their difference and the time does not pass: no step tried fixes it.
    """
    one_only = (np.isnan(a) != np.isnan(b)) | (np.isnan(b) != np.isnan(c))
    none = np.isnan(a) & np.isnan(b) & np.isnan(c)
    settled = np.abs(b - c) <= np.maximum(v.settle_rtol * np.abs(c), atol)
    err = np.where(settled, np.abs(a - c), np.maximum(np.abs(a - c), np.abs(b - c)))
    err = np.where(none, np.nan, np.where(one_only, np.inf, err))
    ok = none | (~one_only & settled & (err <= np.maximum(v.time_rtol * np.abs(c), atol)))
    return err, ok


def summary(df) -> dict:
    """Counts of each status and the verified fraction of a dataset with verification columns."""
    if "verify_status" not in df:
        raise ValueError("the dataset has no verification columns (run its sweep with a [verify] table)")
    counts = df["verify_status"].value_counts()
    return {"n_runs": int(len(df)), "verified_fraction": float(df["verified"].mean()),
            **{s: int(counts.get(s, 0)) for s in STATUSES}}
