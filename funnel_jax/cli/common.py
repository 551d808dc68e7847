"""Options and helpers shared by the commands."""
from __future__ import annotations

import argparse
import sys
from typing import Any

from funnel_jax import registry
from funnel_jax.sim.components import default_params
from funnel_jax.config import CONTROLS, CURRENT_LAYOUTS, DTYPES, RunConfig
from funnel_jax.model.profiles import PROFILES, ProfileError
from funnel_jax.model.profiles import apply as apply_profile
from funnel_jax.params import Params
from funnel_jax.sim.validate import ParamError, apply_overrides, check_read, parse_value, read_fragment, validate_params

RUN_KEYS = {"plant", "controller", "integrator", "scenario", "dt", "tf", "dtype", "log_interval", "current_layout",
            "norm_times", "control", "sensor", "actuator"}


def component_help(reg: registry.Registry, default: str) -> str:
    """'one of a, b, c or package.module:factory (default x)' from the registry."""
    return f"one of {', '.join(reg.names())} or package.module:factory (default {default})"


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
    g.add_argument("--control", choices=CONTROLS, help="continuous (default) or sampled (every sensor.control_period, τ held)")
    g.add_argument("--sensor", metavar="NAME", help="sensor (sampled control): " + component_help(registry.sensors, "exact"))
    g.add_argument("--actuator", metavar="NAME",
                   help="actuator (sampled control): " + component_help(registry.actuators, "ideal"))
    g.add_argument("--profile", metavar="NAME", help="vehicle profile (run settings and parameters; yours override "
                                                     "it): " + ", ".join(sorted(PROFILES)))
    g = p.add_argument_group("parameters")
    g.add_argument("--params", metavar="FILE.toml", action="append", default=[],
                   help="TOML fragment with [vessel], [controller], [scenario], [metrics] (and [run]) tables; "
                        "the output of `funnel-jax tune` works as is")
    g.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                   help="override one parameter, e.g. --set k1=8 --set controller.k2=39.5,30 --set psi0=pi/6")


def load_toml_params(path: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(parameter overrides, run settings) of a TOML parameter fragment (validate.read_fragment)."""
    try:
        return read_fragment(path)
    except ParamError as e:
        raise UsageError(f"--params: {e}") from None


def build(args: argparse.Namespace, base_cfg: RunConfig | None = None) -> tuple[Params, RunConfig]:
    """Params and RunConfig from the options, validated; raises UsageError."""
    overrides: dict[str, Any] = {}
    run: dict[str, Any] = {}
    try:
        for path in args.params:
            o, r = load_toml_params(path)
            overrides.update(o)
            run.update(r)
        for item in args.set:
            if "=" not in item:
                raise UsageError(f"--set {item!r}: expected NAME=VALUE")
            name, value = item.split("=", 1)
            overrides[name.strip()] = parse_value(value)
    except ParamError as e:
        raise UsageError(str(e)) from None
    unknown = set(run) - RUN_KEYS
    if unknown:
        raise UsageError(f"[run] has unknown keys {sorted(unknown)}; allowed: {sorted(RUN_KEYS)}")
    for key in RUN_KEYS:
        v = getattr(args, key, None)
        if v is not None:
            run[key] = v
    user_names = list(overrides)
    try:
        run, overrides = apply_profile(getattr(args, "profile", None), run, overrides)
    except ProfileError as e:
        raise UsageError(str(e)) from None
    try:
        cfg = (base_cfg or RunConfig()).replace(**run)
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None
    if "norm_times" in run:  # given by the user: must lie in the horizon (the defaults beyond it read NaN)
        from funnel_jax.sim.preflight import check_norm_times

        check_norm_times(run["norm_times"], cfg.tf, "[run] norm_times")
    try:  # the names resolve among the selected components' parameters
        params = apply_overrides(default_params(cfg), overrides)
        validate_params(params, cfg)
        check_read(user_names, params, cfg, "--set/--params ")
    except ParamError as e:
        raise UsageError(str(e)) from None
    return params, cfg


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


def fail(msg: str) -> int:
    print(f"funnel-jax: error: {msg}", file=sys.stderr)
    return 2
