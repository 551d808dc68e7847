"""Static run settings: the choices that select code paths or fix array shapes.

A :class:`RunConfig` is hashable and is passed to jitted functions as a static
argument; changing it recompiles, changing any :class:`~funnel_jax.params.Params`
value does not.
"""
from __future__ import annotations

import dataclasses
import math

from funnel_jax import domains, registry

# The built-in component names of the paper's study (registry.<kind>.names() lists every registered one).
PLANTS = ("vessel", "design-model")
CONTROLLERS = ("paper", "no-funnel", "lookahead")
INTEGRATORS = ("euler", "rk4")
DTYPES = ("float64", "float32")
CURRENT_LAYOUTS = ("sectors", "uniform", "none")
CONTROLS = ("continuous", "sampled")
STEPSIZES = ("constant", "pi")  # the spec key / option ``stepsize``: RunConfig.step_control None or a PIController
# The error-controlled mode's flat settings (spec keys of [base], command-line options): ``stepsize`` and the
# fields of PIController, of the same names. funnel_jax.sim.inputs.build_run assembles them into step_control.
STEP_SETTINGS = ("stepsize", "rtol", "atol", "dtmin", "dtmax", "max_steps", "safety", "factor_min", "factor_max",
                 "pi_beta1", "pi_beta2")
# Their domains (funnel_jax.domains): the tolerances, the shortest step and the PI controller's factors and gains.
STEP_DOMAINS = {
    "rtol": domains.UNIT, "atol": domains.NONNEG, "dtmin": domains.POS, "safety": (0.0, 1.0, False, True),
    "factor_min": (0.0, 1.0, False, False), "factor_max": (1.0, None, False, False), "pi_beta1": domains.POS,
    "pi_beta2": domains.NONNEG,
}
ACTUATOR_OUTPUTS = ("held", "stagewise")
CURRENT_SWITCHES = ("stage", "located")


@dataclasses.dataclass(frozen=True)
class PIController:
    """Error-controlled steps chosen by Gustafsson's PI step-size controller: the value of ``RunConfig.step_control``.

    Each run of a batch gets its own step size (funnel_jax.sim.adaptive; the rule itself is
    funnel_jax.sim.solvers.stepsize): a step is accepted when its scaled error ε ≤ 1, and the next step is
    h · safety · ε^(-β1/k) · ε_prev^(β2/k), clipped to [factor_min, factor_max] (Hairer & Wanner, Solving
    ODEs II, §IV.2, "PI step size control"). Spec keys and command-line options stay flat (``stepsize = "pi"``,
    ``rtol = 1e-6``, …; funnel_jax.sim.inputs.build_run). Hashable: a RunConfig holding it stays a static
    argument.

    Attributes:
      rtol, atol: relative and absolute tolerance of the scaled step error.
      dtmin: a run whose step would have to shrink below this stops with solver_status 1, s.
      dtmax: longest step, s (inf: no bound; steps also end on the log, norm and switch times).
      max_steps: a run that has made this many steps (accepted + rejected) stops with solver_status 2.
      safety, factor_min, factor_max: safety factor and bounds of the step-size ratio h_new / h.
      pi_beta1, pi_beta2: the PI controller's gains β1, β2 (Hairer & Wanner II §IV.2: 0.7, 0.4).
    """

    rtol: float = 1e-6
    atol: float = 1e-8
    dtmin: float = 1e-9
    dtmax: float = math.inf
    max_steps: int = 10_000_000
    safety: float = 0.9
    factor_min: float = 0.2
    factor_max: float = 10.0
    pi_beta1: float = 0.7
    pi_beta2: float = 0.4

    def __post_init__(self):
        for name, dom in STEP_DOMAINS.items():
            domains.check(getattr(self, name), name, dom)
        if self.rtol == 0 and self.atol == 0:
            raise ValueError("rtol and atol are both 0: at least one tolerance must be > 0")
        if not domains.is_number(self.dtmax) or not self.dtmax > self.dtmin:
            raise ValueError(f"dtmax={self.dtmax!r} must be a number > dtmin={self.dtmin!r} (inf: no bound), s")
        domains.check(self.max_steps, "max_steps", (1, None, True, False), integer=True)

    def replace(self, **changes) -> "PIController":
        """A copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)


def step_settings(step_control: PIController | None) -> dict:
    """The flat settings (:data:`STEP_SETTINGS`) of a step control: ``stepsize`` and the controller's fields.

    None (the constant step) gives "constant" and PIController's defaults. The run hash (funnel_jax.sweep.plan,
    which leaves out the settings at their defaults) and the run_config written with a result read these.
    """
    ctl = PIController() if step_control is None else step_control
    return {"stepsize": "constant" if step_control is None else "pi",
            **{f.name: getattr(ctl, f.name) for f in dataclasses.fields(ctl)}}


def flat_settings(cfg: "RunConfig") -> dict:
    """``dataclasses.asdict(cfg)`` with ``step_control`` written as its flat settings (:func:`step_settings`)."""
    d = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        d.update(step_settings(value) if f.name == "step_control" else {f.name: value})
    return d


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Static settings of a rollout.

    Components are named through their registries (funnel_jax.registry): a registered
    name, a module-qualified ``package.module:factory`` or an entry point.

    Attributes:
      plant: "vessel" (eqs 1-2), "design-model" (eq 5 exact, heading frozen), … (registry.plants).
      controller: "paper" (eqs 8-26), "no-funnel" (tanh(χ²) → 1), "lookahead", … (registry.controllers).
      integrator: "euler" (the paper's MATLAB setup), "heun", "midpoint" or "rk4" (registry.integrators).
      scenario: "simulation-a" (Section 5.1), … (registry.scenarios).
      control: "continuous" (the controller evaluated at every integrator stage, its states
        integrated with the plant's: the paper's setting, the default) or "sampled" (evaluated
        every T_c = ``sensor.control_period`` with τ held in between, its states integrated by
        forward Euler at T_c; funnel_jax.sim.sampled).
      sensor: "exact" or "noisy", … (registry.sensors); only with control = "sampled".
      actuator: "ideal" or "lag" (saturation, rate limit, first-order lag), … (registry.actuators);
        only with control = "sampled".
      actuator_output: what the plant sees of the actuator's output within one integration step
        (control = "sampled"). "held" (the default): the output at the step's end, held over the
        step; the plant then sees a staircase and the loop converges at first order in dt whatever
        the integrator. "stagewise": each stage of the integrator gets the output at its own time,
        from the actuator's closed form over the step (the same values at the step ends), so an RK
        scheme keeps its order between control samples. The same model as dt → 0; only the
        discretisation differs (funnel_jax.model.actuators).
      current_switch: where the integrator lets the water current change zone (fixed steps, either
        loop; funnel_jax.sim.zones). "stage" (the default): each stage takes the zone of its own
        position, so a step across a zone boundary integrates a jump (first order in dt). "located":
        the zone of the step's start is held for the whole step; where the step ends in another zone,
        the crossing is located by bisection (40 halvings of the step, each an integrator step from the
        start) and the step is redone in two parts, the second in the new zone.
        Needs a scenario whose current depends on the position only through its zone
        (``Scenario.current_by_zone``). The continuous loop's controller states are integrated with the
        plant's, so there the whole closed loop is split.
      dt: integration step, s.
      tf: final time, s (a whole number of log intervals).
      dtype: "float64" (faithful reproduction) or "float32".
      log_interval: time between logged trajectory rows, s (a whole number of steps).
      current_layout: "sectors" (zones Z1-Z4 by atan2(y, x)), "uniform" (Z1 everywhere), "none".
      norm_times: times at which the error norm ‖ξ‖ is recorded as a metric, s.
      checkpoint: rematerialise each log interval in the backward pass (jax.checkpoint on the
        inner scan): gradient memory ~ (n_logs + steps_per_log) carries instead of n_steps.
        Choose log_interval ≈ √n_steps · dt for the √N law. No effect on values.
      truncate_blocks: truncated backpropagation: stop gradients through the carry every this
        many log intervals (0 = never). Values are unchanged; gradients become local in time.
      l_is_one: static promise that the exponent l of eqs (18)-(21) is 1 in every run, so
        x^(2l-1) = x and (2l-1)|x|^(2l-2) = 1 are used without pow calls (the same numbers,
        faster). :func:`specialise` sets it when the parameter values show l = 1; you
        need not set it yourself.
      step_control: None (the default: the fixed-step rollout at ``dt``) or a :class:`PIController`
        (error-controlled steps, funnel_jax.sim.adaptive: each run its own step size, chosen by a PI
        controller; ``dt`` is then the first trial step). A PIController needs an integrator with an error
        estimate (``bosh3``, ``tsit5``, ``ros23``: funnel_jax.sim.solvers) and control = "continuous".
        Spec keys and options stay flat: ``stepsize = "pi"`` with ``rtol``, ``atol``, … (STEP_SETTINGS).
    """

    plant: str = "vessel"
    controller: str = "paper"
    integrator: str = "euler"
    dt: float = 1e-3
    tf: float = 1800.0
    dtype: str = "float64"
    log_interval: float = 0.1
    current_layout: str = "sectors"
    norm_times: tuple[float, ...] = (10.0, 100.0, 1000.0, 1800.0)
    checkpoint: bool = False
    truncate_blocks: int = 0
    l_is_one: bool = False
    scenario: str = "simulation-a"
    control: str = "continuous"
    sensor: str = "exact"
    actuator: str = "ideal"
    actuator_output: str = "held"
    current_switch: str = "stage"
    step_control: PIController | None = None

    def __post_init__(self):
        for name, reg in (("plant", registry.plants), ("controller", registry.controllers),
                          ("integrator", registry.integrators), ("scenario", registry.scenarios),
                          ("sensor", registry.sensors), ("actuator", registry.actuators)):
            value = getattr(self, name)
            if not isinstance(value, str):
                raise ValueError(f"{name}={value!r} must be a name (str)")
            reg.check(value)  # UnknownComponent (a ValueError) names the closest one
        for name, allowed in (
            ("dtype", DTYPES),
            ("current_layout", CURRENT_LAYOUTS),
            ("control", CONTROLS),
            ("actuator_output", ACTUATOR_OUTPUTS),
            ("current_switch", CURRENT_SWITCHES),
        ):
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"{name}={value!r} is not one of {', '.join(allowed)}")
        for name in ("dt", "tf", "log_interval"):
            domains.check(getattr(self, name), name, domains.POS, unit="s")
        nt = self.norm_times
        if not isinstance(nt, (list, tuple)) or not all(domains.is_number(t) and domains.contains(domains.NONNEG, t)
                                                         for t in nt):
            raise ValueError(f"norm_times={nt!r} must be a list of finite times ≥ 0 (seconds)")
        object.__setattr__(self, "norm_times", tuple(float(t) for t in nt))
        domains.check(self.truncate_blocks, "truncate_blocks", domains.NONNEG, integer=True)
        if self.control == "continuous" and (self.sensor != "exact" or self.actuator != "ideal"):
            raise ValueError(f"sensor={self.sensor!r} / actuator={self.actuator!r} need control='sampled' "
                             "(the continuous path has exact sensors and ideal actuators)")
        if self.step_control is not None and self.current_switch != "stage":
            raise ValueError(f"current_switch={self.current_switch!r} needs fixed steps (stepsize='constant'): the "
                             "error-controlled loop lets its controller shrink the step across a zone boundary")
        if self.control == "continuous" and self.actuator_output != "held":
            raise ValueError(f"actuator_output={self.actuator_output!r} needs control='sampled' "
                             "(the continuous path has no actuator)")
        if self.log_interval < self.dt:
            raise ValueError(f"log_interval={self.log_interval} must be ≥ dt={self.dt}")
        _whole("log_interval / dt", self.log_interval / self.dt)
        _whole("tf / log_interval", self.tf / self.log_interval)
        self._check_step_control()

    def _check_step_control(self) -> None:
        """The error-controlled mode's needs (the controller's own settings are checked by PIController)."""
        if self.step_control is None:
            return
        if not isinstance(self.step_control, PIController):
            raise ValueError(f"step_control={self.step_control!r} must be None (the constant step at dt) or a "
                             "PIController")
        if self.control != "continuous":
            raise ValueError(f"stepsize='pi' needs control='continuous' (the sampled loop's held "
                             f"command is not supported with error-controlled steps yet), not {self.control!r}")
        if integrator_of(self.integrator).error_order is None:
            raise ValueError(f"stepsize='pi' needs an integrator with an error estimate "
                             f"(bosh3, tsit5, ros23), not integrator={self.integrator!r}")
        if self.checkpoint or self.truncate_blocks:
            raise ValueError("stepsize='pi' runs forward only (a while loop has no reverse-mode "
                             "derivative): checkpoint and truncate_blocks must be off")

    @property
    def stepsize(self) -> str:
        """The spec key that selects step_control: "constant" (None) or "pi" (a PIController)."""
        return "constant" if self.step_control is None else "pi"

    @property
    def steps_per_log(self) -> int:
        """Integration steps between logged rows."""
        return round(self.log_interval / self.dt)

    @property
    def n_logs(self) -> int:
        """Logged intervals; the trajectory has n_logs + 1 rows (t = 0 … tf)."""
        return round(self.tf / self.log_interval)

    @property
    def n_steps(self) -> int:
        """Total integration steps."""
        return self.n_logs * self.steps_per_log

    def replace(self, **changes) -> "RunConfig":
        """A copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)


def integrator_of(name: str):
    """The solver value of the integrator ``name`` (funnel_jax.sim.solvers.base.Solver), resolved once and cached.

    The same value as ``components(cfg).integrator`` (funnel_jax.sim.components): the registry adapts a
    plug-in's one-function Integrator when the name is first resolved.
    """
    return registry.integrators.get(name)


def _whole(what: str, ratio: float) -> None:
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, abs(ratio)) or round(ratio) < 1:
        raise ValueError(f"{what} = {ratio:.12g} must be a whole number ≥ 1")


def specialise(cfg: RunConfig, params) -> RunConfig:
    """``cfg`` with ``l_is_one`` set from the values of ``params.controller.l`` when they are known.

    Under tracing (the values unknown, e.g. inside a user's jit or grad) cfg is returned
    unchanged. Raises ValueError if cfg promises l = 1 and a value differs.
    """
    import numpy as np

    if not hasattr(params.controller, "l"):  # a controller without the exponent l
        return cfg
    try:
        l_values = np.asarray(params.controller.l, dtype=np.float64)
    except Exception:  # a tracer: values unknown at trace time
        return cfg
    one = bool(np.all(l_values == 1.0))
    if cfg.l_is_one and not one:
        raise ValueError("RunConfig.l_is_one=True but controller.l is not 1 in every run")
    return cfg.replace(l_is_one=one) if one != cfg.l_is_one else cfg
