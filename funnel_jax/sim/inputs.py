"""One path from user input to a run: run settings, a profile, parameter files and overrides → (RunConfig, Params).

Both front ends, the command line (funnel_jax.cli.common) and sweep specs (funnel_jax.sweep.spec), call
:func:`build_run`, so a setting means the same wherever it is written. The layers, lowest first:

1. the named vehicle profile (funnel_jax.model.profiles): its run settings and parameters;
2. the parameter files (``--params``, a spec's ``params_file``: what `funnel-jax tune` writes), in order;
3. the caller's own run settings and parameter overrides (options, ``--set``, ``[base]``, ``[base.params]``).

A higher layer wins. A run setting of the caller's that differs from a file's ``[run]`` is reported through
``note`` (one line each), except ``plant`` and ``controller``: a file's parameters belong to its plant and
controller, so another one is refused. Every parameter name the user wrote must be read by the run
(funnel_jax.sim.validate.check_read), except a profile's own name at the profile's own value: a profile sets
every sensor and actuator figure of its vehicle, whether or not the selected law reads each of them.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from funnel_jax.config import STEP_SETTINGS, STEPSIZES, PIController, RunConfig
from funnel_jax.params import Params

OWNED_BY_FILE = ("plant", "controller")  # a parameter file's parameters belong to its plant and controller
# The run settings a caller writes: RunConfig's fields, the step control flat (config.STEP_SETTINGS: stepsize and
# the PIController's fields, assembled by build_run) and l_is_one left out (set by config.specialise).
RUN_FIELDS = (frozenset(RunConfig.__dataclass_fields__) - {"l_is_one", "step_control"}) | frozenset(STEP_SETTINGS)


class InputError(ValueError):
    """Bad input, found before any compute. ``field``: the setting it concerns (None: the input as a whole).

    The message names the value and what is allowed; a front end puts its own name of ``field`` in front.
    """

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field


def same_setting(a: Any, b: Any) -> bool:
    """Whether two run-setting values are the same setting (1 and 1.0 are; lists compare element-wise)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same_setting(x, y) for x, y in zip(a, b))
    if (isinstance(a, (int, float)) and isinstance(b, (int, float))
            and not isinstance(a, bool) and not isinstance(b, bool)):
        return float(a) == float(b) or (math.isnan(a) and math.isnan(b))
    return a == b


def show(v: Any) -> str:
    """A setting's value as the user would write it: 'paper', 0.001, [10.0, 20.0]."""
    return repr(v) if isinstance(v, str) else (f"{v:g}" if isinstance(v, float) else str(v))


def read_params_files(paths: Sequence[str]) -> tuple[dict[str, Any], dict[str, Any], dict[str, str]]:
    """(parameter overrides, [run] settings, {setting: the file that set it}) of parameter files, in order.

    Later files' parameters win; two files that set one [run] setting differently are refused.
    """
    from funnel_jax.sim.validate import ParamError, read_fragment

    overrides: dict[str, Any] = {}
    run: dict[str, Any] = {}
    source: dict[str, str] = {}
    for path in paths:
        try:
            o, r = read_fragment(path)
        except ParamError as e:
            raise InputError(str(e), "params_file") from None
        overrides.update(o)
        for k, v in r.items():
            if k in run and not same_setting(run[k], v):
                raise InputError(f"{source[k]} sets [run] {k} = {show(run[k])}, {path} sets {show(v)}; give one of "
                                 "them", "params_file")
            run[k], source[k] = v, path
    return overrides, run, source


def _profile_value(prof, name: str, value: Any) -> bool:
    """Whether ``name = value`` is the profile's own setting of that parameter."""
    if prof is None or name not in prof.params:
        return False
    try:
        return np.array_equal(np.asarray(prof.params[name], np.float64), np.asarray(value, np.float64))
    except (TypeError, ValueError):
        return False


def _step_control(flat: dict[str, Any], base: PIController | None) -> PIController | None:
    """RunConfig.step_control from the flat step settings (config.STEP_SETTINGS) over ``base``'s.

    ``stepsize`` "pi" gives a PIController of the given fields (the others ``base``'s, else the defaults),
    "constant" None; without ``stepsize``, ``base``'s mode. A controller's field given with the constant step
    is refused: a tolerance that changes nothing would still change the run's hash.
    """
    stepsize = flat.pop("stepsize", "constant" if base is None else "pi")
    if stepsize not in STEPSIZES:
        raise ValueError(f"stepsize={stepsize!r} is not one of {', '.join(STEPSIZES)}")
    ctl = (base or PIController()).replace(**flat)  # validated in either mode, so a typo shows at once
    if stepsize == "pi":
        return ctl
    if flat:
        name = next(k for k in STEP_SETTINGS if k in flat)
        raise InputError(f"{name} is read only by the error-controlled mode: set stepsize = \"pi\" or remove {name}")
    return None


def build_run(
    run: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    profile: str | None = None,
    params_files: Sequence[str] = (),
    *,
    base: RunConfig | None = None,
    note: Callable[[str], None] | None = None,
) -> tuple[RunConfig, Params]:
    """The RunConfig and Params of one input, validated before any compute.

    Args:
      run: the caller's run settings (RunConfig field names; the error-controlled mode's flat keys too).
      overrides: the caller's parameter overrides, ``{name: value}`` (funnel_jax.sim.validate names).
      profile: a vehicle profile's name (funnel_jax.model.profiles), or None for the files' [run] profile, if any.
      params_files: TOML parameter files (funnel_jax.sim.validate.read_fragment), applied in order.
      base: the settings underneath everything (default RunConfig()).
      note: called with one line for each of the caller's run settings that differs from a file's [run].
    Returns:
      (cfg, params): the static settings and the parameters, every name resolved and read.
    Raises:
      InputError naming the setting or parameter and what is allowed.
    """
    from funnel_jax.model.profiles import ProfileError
    from funnel_jax.model.profiles import get as get_profile
    from funnel_jax.sim.components import default_params
    from funnel_jax.sim.preflight import PreflightError, check_norm_times
    from funnel_jax.sim.validate import ParamError, apply_overrides, check_read, validate_params

    run, overrides = dict(run or {}), dict(overrides or {})
    file_overrides, file_run, source = read_params_files(params_files)
    file_profile = file_run.pop("profile", None)
    for key in OWNED_BY_FILE:
        if key in run and key in file_run and not same_setting(run[key], file_run[key]):
            raise InputError(f"{show(run[key])} contradicts [run] {key} = {show(file_run[key])} of "
                             f"{source[key]}: its parameters belong to its {key}; use its {key} or another file", key)
    if profile is not None and file_profile is not None and profile != file_profile and note is not None:
        note(f"profile {profile!r} instead of [run] profile = {file_profile!r} of {source['profile']}")
    for key in sorted(set(run) & set(file_run)):
        if not same_setting(run[key], file_run[key]) and note is not None:
            note(f"{key} = {show(run[key])} instead of [run] {key} = {show(file_run[key])} of {source[key]}")
    profile = profile if profile is not None else file_profile
    try:
        prof = None if profile is None else get_profile(profile)
    except (ProfileError, TypeError) as e:
        raise InputError(str(e) if isinstance(e, ProfileError) else f"expected a profile name, got {profile!r}",
                         "profile") from None
    for key in sorted(prof.fixed if prof else ()):
        for layer, where in ((file_run, f"[run] of {source.get(key)}"), (run, "the run settings")):
            if key in layer and not same_setting(layer[key], prof.run[key]):
                raise InputError(f"{key} = {show(layer[key])} in {where}, but profile {profile!r} runs "
                                 f"{key} = {show(prof.run[key])}: drop {key} or the profile", key)
    settings = {**(prof.run if prof else {}), **file_run, **run}
    unknown = sorted(set(settings) - RUN_FIELDS)
    if unknown:
        raise InputError(f"unknown keys {unknown} among the run settings; allowed: {sorted(RUN_FIELDS)}")
    base = base or RunConfig()
    try:
        step_control = _step_control({k: settings.pop(k) for k in STEP_SETTINGS if k in settings}, base.step_control)
        cfg = base.replace(**settings, step_control=step_control)
    except (ValueError, TypeError) as e:
        raise InputError(str(e)) from None
    if "norm_times" in settings:  # given: must lie in the horizon (the defaults beyond it read NaN)
        try:
            check_norm_times(settings["norm_times"], cfg.tf, "norm_times")
        except PreflightError as e:
            raise InputError(str(e), "norm_times") from None
    given = {**file_overrides, **overrides}
    try:  # the names resolve among the selected components' parameters
        params = apply_overrides(default_params(cfg), {**(prof.params if prof else {}), **given})
        validate_params(params, cfg)
        check_read([n for n, v in given.items() if not _profile_value(prof, n, v)], params, cfg)
    except ParamError as e:
        raise InputError(str(e), "params") from None
    return cfg, params
