"""Options and helpers shared by the commands.

Only light modules are imported here (argparse, the registry, the run settings' names): a
command's ``--help`` and its argument errors come before JAX is imported. Each command imports
what it computes with inside its ``run``.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from funnel_jax import registry
from funnel_jax.config import (
    ACTUATOR_OUTPUTS,
    CONTROLS,
    CURRENT_LAYOUTS,
    CURRENT_SWITCHES,
    DTYPES,
    STEP_SETTINGS,
    STEPSIZES,
    RunConfig,
)
from funnel_jax.model.profiles import PROFILES

if TYPE_CHECKING:
    from funnel_jax.params import Params

RUN_KEYS = {"plant", "controller", "integrator", "scenario", "dt", "tf", "dtype", "log_interval", "current_layout",
            "norm_times", "control", "sensor", "actuator", "actuator_output", "current_switch", *STEP_SETTINGS}

# The built-in component names, for --help without importing the components (which import JAX);
# tests/test_cli_study.py checks them against the registries. Plug-ins show up through their entry points.
BUILTIN_NAMES = {
    "plant": ("design-model", "otter", "vessel"),
    "controller": ("lookahead", "los", "no-funnel", "paper", "pid"),
    "integrator": ("bosh3", "euler", "heun", "midpoint", "rk4", "ros23", "tsit5"),
    "scenario": ("simulation-a",),
    "sensor": ("exact", "noisy"),
    "actuator": ("ideal", "lag"),
}

PLUGIN_NOTE = ("module-qualified names are imported from the current folder too (as `python -m` does), "
               "e.g. --controller mylaws:pd next to mylaws.py")


def known_names(reg: registry.Registry) -> tuple[str, ...]:
    """The built-in names of ``reg``'s kind and its installed entry points, without importing any component."""
    from importlib import metadata

    try:
        eps = {ep.name for ep in metadata.entry_points(group=reg.group)}
    except Exception:  # a broken distribution's metadata must not break --help
        eps = set()
    return tuple(sorted(set(BUILTIN_NAMES.get(reg.kind, ())) | eps))


def component_help(reg: registry.Registry, default: str) -> str:
    """'one of a, b, c or package.module:factory (default x)' (built-in names and entry points)."""
    return f"one of {', '.join(known_names(reg))} or package.module:factory (default {default})"


class UsageError(Exception):
    """Bad input: reported as 'error: …' with exit status 2, before any compute."""


def add_run_options(p: argparse.ArgumentParser, tf: float | None = None) -> None:
    """--plant, --controller, … and --set / --params."""
    g = p.add_argument_group("run settings (static)")
    g.add_argument("--plant", metavar="NAME", help="plant: " + component_help(registry.plants, "vessel"))
    g.add_argument("--controller", metavar="NAME", help="controller: " + component_help(registry.controllers, "paper"))
    g.add_argument("--integrator", metavar="NAME", help="integrator: " + component_help(registry.integrators, "euler"))
    g.add_argument("--scenario", metavar="NAME", help="scenario: " + component_help(registry.scenarios, "simulation-a"))
    g.add_argument("--dt", type=float, help="step, s (default 0.001)")
    g.add_argument("--tf", type=float, default=tf, help=f"final time, s (default {tf or 1800})")
    g.add_argument("--dtype", choices=DTYPES, help="float64 (default) or float32")
    g.add_argument("--log-interval", type=float, help="trajectory log interval, s (default 0.1)")
    g.add_argument("--current-layout", choices=CURRENT_LAYOUTS, help="water-current zones (default sectors)")
    g.add_argument("--control", choices=CONTROLS,
                   help="continuous (default) or sampled (every sensor.control_period, τ held)")
    g.add_argument("--sensor", metavar="NAME",
                   help="sensor (sampled control): " + component_help(registry.sensors, "exact"))
    g.add_argument("--actuator", metavar="NAME",
                   help="actuator (sampled control): " + component_help(registry.actuators, "ideal"))
    g.add_argument("--actuator-output", choices=ACTUATOR_OUTPUTS,
                   help="what the integrator's stages see of the actuator's output (sampled control): held (its value "
                        "at the step's end, the default: first order in dt) or stagewise (its value at each stage's "
                        "time)")
    g.add_argument("--current-switch", choices=CURRENT_SWITCHES,
                   help="where the current changes zone inside a step (fixed steps): stage (each stage's own "
                        "zone, the default) or located (the crossing located and the step redone in two parts)")
    g.add_argument("--profile", metavar="NAME", help="vehicle profile (run settings and parameters; yours override "
                                                     "it): " + ", ".join(sorted(PROFILES)))
    g = p.add_argument_group("error-controlled steps (RunConfig.step_control; the keys of a spec's [base])")
    g.add_argument("--stepsize", choices=STEPSIZES,
                   help="constant (the fixed step --dt, the default) or pi (each run its own step, chosen by a PI "
                        "controller; --dt is the first trial step; needs an integrator with an error estimate: "
                        "bosh3, tsit5, ros23)")
    g.add_argument("--rtol", type=float, help="relative tolerance of the scaled step error (default 1e-6)")
    g.add_argument("--atol", type=float, help="absolute tolerance of the scaled step error (default 1e-8)")
    g.add_argument("--dtmin", type=float, help="a run whose step would shrink below this stops (status 1), s "
                                               "(default 1e-9)")
    g.add_argument("--dtmax", type=float, help="longest step, s (default inf: no bound)")
    g.add_argument("--max-steps", type=int, help="a run that has made this many steps stops (status 2; default 1e7)")
    g.add_argument("--safety", type=float, help="safety factor of the step-size ratio (default 0.9)")
    g.add_argument("--factor-min", type=float, help="least step-size ratio h_new / h (default 0.2)")
    g.add_argument("--factor-max", type=float, help="largest step-size ratio h_new / h (default 10)")
    g.add_argument("--pi-beta1", type=float, help="the PI controller's gain β1 (default 0.7)")
    g.add_argument("--pi-beta2", type=float, help="the PI controller's gain β2 (default 0.4)")
    g = p.add_argument_group("parameters")
    g.add_argument("--params", metavar="FILE.toml", action="append", default=[],
                   help="TOML fragment with [vessel], [controller], [scenario], [metrics] (and [run]) tables; "
                        "the output of `funnel-jax tune` works as is (its [run] table holds the tuning's settings; "
                        "an option wins over it, with a note; another plant or controller is an error)")
    g.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                   help="override one parameter, e.g. --set k1=8 --set controller.k2=39.5,30 --set psi0=pi/6")


def build(args: argparse.Namespace, base_cfg: RunConfig | None = None) -> tuple[Params, RunConfig]:
    """Params and RunConfig from the options, validated (funnel_jax.sim.inputs.build_run); raises UsageError.

    The [run] settings of the --params files apply under the options: an option wins, and a line on
    stderr names each setting it changes (a tuning's best.toml replays the tuning's run; ``--tf 20``
    takes a quick look at it). A plant or controller other than a file's is refused: its parameters
    belong to them.
    """
    from funnel_jax.sim.inputs import InputError, build_run
    from funnel_jax.sim.validate import ParamError, parse_value

    overrides: dict[str, Any] = {}
    for item in args.set:
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected NAME=VALUE")
        name, value = item.split("=", 1)
        try:
            overrides[name.strip()] = parse_value(value)
        except ParamError as e:
            raise UsageError(str(e)) from None
    run = {key: getattr(args, key) for key in sorted(RUN_KEYS) if getattr(args, key, None) is not None}

    def note(line):
        print(f"funnel-jax: note: {line}", file=sys.stderr)

    try:
        cfg, params = build_run(run, overrides, getattr(args, "profile", None), args.params, base=base_cfg,
                                note=note)
    except InputError as e:
        raise UsageError(_in_cli_words(e)) from None
    return params, cfg


def _in_cli_words(e: Exception) -> str:
    """An input error of funnel_jax.sim.inputs as the command line names its source: --tf, --params, --set."""
    field, msg = getattr(e, "field", None), str(e)
    if field in RUN_KEYS or field == "profile":
        return f"--{field.replace('_', '-')} {msg}"
    if field == "params":
        return f"--set/--params {msg}"
    if field == "params_file":
        return f"--params: {msg}"
    if field == "norm_times":
        return f"[run] {msg}"
    return msg


def read_spec(path: str) -> str:
    """Text of a spec file; UsageError if it cannot be read."""
    try:
        with open(path, encoding="utf-8") as f:
            return f.read()
    except IsADirectoryError:
        raise UsageError(f"cannot read spec {path}: is a directory, not a TOML file") from None
    except OSError as e:
        raise UsageError(f"cannot read spec {path}: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise UsageError(f"cannot read spec {path}: not UTF-8 text (byte {e.start}); save it as UTF-8") from None


def fail(msg: str, code: int = 2) -> int:
    print(f"funnel-jax: error: {msg}", file=sys.stderr)
    return code


class PlainProgress:
    """Progress as plain lines on stderr, for a log file (Slurm, CI) where a bar would not show.

    ``update(done)`` prints ``funnel-jax: WHAT: 40 % (720 of 1800 UNIT), 12 s, ≈ 18 s left`` when
    ``interval`` seconds have passed since the last line or a further tenth of the work is done
    (and at the end). ``interval`` defaults to $FUNNEL_JAX_PROGRESS_INTERVAL, else 10 s.
    """

    def __init__(self, total: float, what: str, unit: str, interval: float | None = None,
                 log: Callable[[str], None] | None = None, clock: Callable[[], float] = time.monotonic,
                 t0: float | None = None):
        env = os.environ.get("FUNNEL_JAX_PROGRESS_INTERVAL")
        try:
            self.interval = float(interval if interval is not None else (env or 10.0))
        except ValueError:
            self.interval = 10.0
        self.total, self.what, self.unit = float(total), what, unit
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.clock = clock
        self.t0 = self.last = clock() if t0 is None else t0
        self.tenth = 0
        self.finished = False

    def update(self, done: float) -> None:
        if self.finished or self.total <= 0:
            return
        now = self.clock()
        frac = min(1.0, done / self.total)
        tenth = int(frac * 10 + 1e-9)
        first = not hasattr(self, "_first")
        if not first and frac < 1.0 and now - self.last < self.interval and tenth <= self.tenth:
            return
        self.last, self.tenth = now, max(tenth, self.tenth)
        spent = now - self.t0
        if first:  # the first report comes after the compilation: the rate is measured from here on
            self._first = (now, done)
            left = " (compiled)"
        else:
            t1, d1 = self._first
            rate = (done - d1) / (now - t1) if now > t1 and done > d1 else 0.0
            left = f", ≈ {duration((self.total - done) / rate)} left" if 0 < frac < 1 and rate > 0 else ""
        self.log(f"funnel-jax: {self.what}: {frac:.0%} ({done:g} of {self.total:g} {self.unit}), "
                 f"{duration(spent)}{left}")
        self.finished = frac >= 1.0


def duration(s: float) -> str:
    """A duration of ``s`` seconds in words: minutes to a tenth from a minute on, else seconds to a tenth."""
    return f"{s / 60:.1f} min" if s >= 60 else f"{s:.1f} s"
