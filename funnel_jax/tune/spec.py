"""The tuning spec: which parameters are tuned, in which bounds, with which optimiser and loss weights.

A tuning spec is TOML (sweeps/tune_*.toml, docs/guide/tuning.md): ``[base]`` as a sweep's, ``[tune]``
(the parameters, their bounds, the optax optimiser and its step), ``[loss]`` (the weights of
:mod:`funnel_jax.tune.loss`) and ``[[robust]]`` axes (the batch of scenarios the loss is reduced over).
:func:`parse_tune_spec` refuses bad input with a SpecError naming the key, before anything runs.

Tuned parameters live in bounds through a smooth reparametrisation, so that the optimiser works on
unconstrained u: value = lo·(hi/lo)^σ(u) (log-scaled sigmoid) for lo > 0, else lo + (hi−lo)·σ(u).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from funnel_jax.config import RunConfig
from funnel_jax.params import Params
from funnel_jax.sim.validate import ParamError, check_value, groups_of, set_param
from funnel_jax.sweep.plan import batch_params, plan_table
from funnel_jax.sweep.spec import (
    Axis,
    SpecError,
    SweepSpec,
    load_toml,
    parse_axis,
    parse_base,
    target,
    unknown_keys,
)

TUNE_KEYS = {"params", "bounds", "optimizer", "learning_rate", "optimizer_args", "steps", "clip_norm",
             "block_steps", "checkpoint", "truncate_blocks", "max_bad_steps", "gradient"}
GRADIENT_MODES = ("auto", "reverse", "forward")
LOSS_KEYS = {"safety", "tracking", "convergence", "effort", "divergence", "saturation", "excess", "rate", "reduce",
             "temperature"}
HARDWARE_TERMS = ("saturation", "excess", "rate")  # from the sampled loop's actuator (funnel_jax.sim.sampled)
TOP_KEYS = {"name", "description", "base", "tune", "loss", "robust"}


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms and the batch reduction."""

    safety: float = 10.0
    tracking: float = 1.0
    convergence: float = 0.1
    effort: float = 1e-10
    divergence: float = 100.0
    saturation: float = 0.0  # smooth time saturated (hardware; sampled loop)
    excess: float = 0.0  # commanded thrust beyond τ_sat (hardware)
    rate: float = 0.0  # actuator rate use (hardware)
    reduce: str = "mean"  # or "softmax"
    temperature: float = 1.0


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """A parsed tuning spec."""

    name: str
    text: str
    cfg: RunConfig
    base: Params
    names: tuple[str, ...]
    bounds: dict[str, tuple[float, float]]
    optimizer: str
    learning_rate: float
    optimizer_args: dict
    steps: int
    clip_norm: float
    weights: LossWeights
    robust: tuple[Axis, ...]
    max_bad_steps: int = 5
    gradient: str = "auto"  # automatic differentiation mode, see value_and_grad


def block_steps_for(n_steps: int) -> int:
    """The divisor of n_steps closest to √n_steps (checkpoint block length)."""
    root = math.isqrt(n_steps)
    for d in range(root, 0, -1):
        if n_steps % d == 0:
            lo = d
            break
    hi = n_steps // lo
    return lo if abs(lo - math.sqrt(n_steps)) <= abs(hi - math.sqrt(n_steps)) else hi


# optax factories that take a learning rate first but cannot run in this loop (their update needs more).
UNSUPPORTED_OPTIMIZERS = {"lbfgs", "polyak_sgd", "scale_by_lbfgs"}


def _num(x, where: str, *, positive: bool = False, nonneg: bool = False, integer: bool = False):
    """A number (not a boolean, not a string) for key ``where``; SpecError otherwise."""
    from funnel_jax.sim.preflight import PreflightError, number

    try:
        return number(x, where, positive=positive, nonneg=nonneg, integer=integer)
    except PreflightError as e:
        raise SpecError(str(e)) from None


def _table(doc: dict, key: str) -> dict:
    t = doc.get(key, {})
    if not isinstance(t, dict):
        raise SpecError(f"{key}: expected a table [{key}]")
    return t


def _optimizer(name, lr: float, args) -> None:
    """Refuse an optimiser name that is not an optax optimiser, or arguments it does not take."""
    import inspect

    if not isinstance(name, str) or name.startswith("_") or not callable(getattr(optax, name, None)):
        raise SpecError(f"tune.optimizer: {name!r} is not an optax optimiser (e.g. adam, sgd, adamw, lion)")
    f = getattr(optax, name)
    try:
        params = list(inspect.signature(f).parameters)
    except (TypeError, ValueError):
        params = []
    if not params or params[0] != "learning_rate" or name in UNSUPPORTED_OPTIMIZERS:
        raise SpecError(f"tune.optimizer: {name!r} is not an optimiser that takes a learning rate "
                        "(e.g. adam, sgd, adamw, lion; gradient clipping is tune.clip_norm)")
    if not isinstance(args, dict):
        raise SpecError("tune.optimizer_args: expected a table, e.g. { b1 = 0.9 }")
    unknown = sorted(set(args) - set(params[1:]))
    if unknown:
        raise SpecError(f"tune.optimizer_args: optax.{name} takes no {', '.join(map(repr, unknown))} "
                        f"(it takes {', '.join(params[1:])})")
    for k, v in args.items():
        if isinstance(v, (dict, list, str)):
            raise SpecError(f"tune.optimizer_args.{k} = {v!r}: expected a number or true/false")
    try:
        opt = f(lr, **args)
        opt.update({"u": jnp.zeros(2)}, opt.init({"u": jnp.zeros(2)}), {"u": jnp.zeros(2)})
    except Exception as e:  # optax raises TypeError, ValueError, …
        raise SpecError(f"tune.optimizer_args: optax.{name}({args}) fails: {type(e).__name__}: {e}") from None


def parse_tune_spec(text: str, default_name: str = "tune") -> TuneSpec:
    """Parse a tuning spec (TOML); raises SpecError naming the key."""
    from funnel_jax.sweep.spec import check_distinct_targets

    doc = load_toml(text, TOP_KEYS)
    name = doc.get("name", default_name)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "._-" for c in name):
        raise SpecError(f"name: {name!r} must be letters, digits, '.', '_' or '-'")
    cfg, base = parse_base(doc.get("base", {}))
    tune = _table(doc, "tune")
    unknown_keys(tune, TUNE_KEYS, "tune")
    names = tune.get("params", ["k1", "k2", "beta"])
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise SpecError(f"tune.params = {names!r}: expected a non-empty list of parameter names")
    names = tuple(names)
    for n in names:
        target(n, base)
    check_distinct_targets(list(names), "tune.params", base)
    bounds_doc = tune.get("bounds", {})
    if not isinstance(bounds_doc, dict):
        raise SpecError("tune.bounds: expected a table, e.g. { k1 = [0.5, 64.0] }")
    unknown_keys(bounds_doc, set(names), "tune.bounds")
    bounds = {}
    for n in names:
        t = target(n, base)
        default = DEFAULT_BOUNDS.get(t.field)
        if n not in bounds_doc and default is None:
            raise SpecError(f"tune.bounds: give bounds for {n!r}, e.g. {n} = [low, high]")
        pair = bounds_doc.get(n, default)
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise SpecError(f"tune.bounds.{n} = {pair!r}: expected [low, high]")
        lo, hi = (_num(v, f"tune.bounds.{n}") for v in pair)
        if not lo < hi:
            raise SpecError(f"tune.bounds.{n}: low {lo} must be < high {hi}")
        try:
            check_value(t.group, t.field, [lo, hi], groups_of(base)[t.group])
        except ParamError as e:
            raise SpecError(f"tune.bounds.{n}: {e}") from None
        bounds[n] = (float(lo), float(hi))
    n_steps = cfg.n_steps
    block = tune.get("block_steps", 0)
    block = _num(block, "tune.block_steps", integer=True, nonneg=True) or block_steps_for(n_steps)
    if n_steps % block:
        raise SpecError(f"tune.block_steps = {block!r} must divide the {n_steps} integration steps")
    checkpoint = tune.get("checkpoint", True)
    if not isinstance(checkpoint, bool):
        raise SpecError(f"tune.checkpoint = {checkpoint!r}: expected true or false")
    truncate = _num(tune.get("truncate_blocks", 0), "tune.truncate_blocks", integer=True, nonneg=True)
    try:
        cfg = cfg.replace(log_interval=block * cfg.dt, checkpoint=checkpoint, truncate_blocks=truncate)
    except ValueError as e:
        raise SpecError(f"tune: {e}") from None
    lr = _num(tune.get("learning_rate", 0.05), "tune.learning_rate", positive=True)
    steps = _num(tune.get("steps", 50), "tune.steps", integer=True, positive=True)
    clip = _num(tune.get("clip_norm", 1.0), "tune.clip_norm", positive=True)
    max_bad = _num(tune.get("max_bad_steps", 5), "tune.max_bad_steps", integer=True, positive=True)
    mode = tune.get("gradient", "auto")
    if mode not in GRADIENT_MODES:
        raise SpecError(f"tune.gradient = {mode!r} must be one of {', '.join(map(repr, GRADIENT_MODES))}")
    opt = tune.get("optimizer", "adam")
    opt_args = tune.get("optimizer_args", {})
    _optimizer(opt, float(lr), opt_args)
    loss_doc = _table(doc, "loss")
    unknown_keys(loss_doc, LOSS_KEYS, "loss")
    for k, v in loss_doc.items():
        if k == "reduce":
            if v not in ("mean", "softmax"):
                raise SpecError(f"loss.reduce = {v!r} must be 'mean' or 'softmax'")
        elif k == "temperature":
            _num(v, "loss.temperature", positive=True)
        else:
            _num(v, f"loss.{k}", nonneg=True)
    weights = LossWeights(**{k: (v if k == "reduce" else float(v)) for k, v in loss_doc.items()})
    robust_doc = doc.get("robust", [])
    if not isinstance(robust_doc, list):
        raise SpecError("robust: expected an array of tables [[robust]]")
    robust = tuple(parse_axis(i, a) for i, a in enumerate(robust_doc))
    rnames = [n for a in robust for n in a.names]
    check_distinct_targets(rnames, "robust", base)
    check_distinct_targets(list(names) + rnames, "tune.params and robust", base)
    if robust:
        from funnel_jax.sweep.plan import check_plan

        sw = SweepSpec("robust", "", "", cfg, base, robust, 1)
        check_plan(sw, plan_table(sw))  # every robust value in its domain (SpecError naming it)
    _check_hardware_terms(weights, cfg, base, robust)
    return TuneSpec(name, text, cfg, base, names, bounds, opt, float(lr),
                    dict(opt_args), steps, float(clip), weights, robust, int(max_bad), mode)


def _check_hardware_terms(w: LossWeights, cfg: RunConfig, base: Params, robust: tuple[Axis, ...]) -> None:
    """SpecError for a hardware term weighted where it is 0 by construction (no thrusters, or no limits).

    The terms come from the sampled loop's actuator: the continuous loop has none, the ideal actuator
    has no limits, and an axis without τ_sat (and, for the rate, without rate_max) adds nothing. The
    limits are read from the base and from every robust value (a robust axis may set them).
    """
    weighted = [k for k in HARDWARE_TERMS if getattr(w, k) > 0]
    if not weighted:
        return
    where = f"loss.{weighted[0]} = {getattr(w, weighted[0])!r}"
    if cfg.control != "sampled":
        raise SpecError(f"{where}: the hardware terms ({', '.join(HARDWARE_TERMS)}) need thrusters, i.e. the sampled "
                        "loop: [base] control = \"sampled\" and actuator = \"lag\" (or profile = \"asv-small\"); "
                        "the continuous loop has none, so the term would be 0")
    if cfg.actuator == "ideal":
        raise SpecError(f"{where}: the ideal actuator has no limits (never saturated), so the term would be 0; "
                        "use actuator = \"lag\" with tau_sat (or profile = \"asv-small\")")
    acts = [base.actuator]
    if robust:
        sw = SweepSpec("robust", "", "", cfg, base, robust, 1)
        acts.append(batch_params(sw, plan_table(sw)).actuator)
    sat = any(np.any(np.isfinite(np.asarray(a.tau_sat, np.float64))) for a in acts)
    rate = sat or any(np.any(np.isfinite(np.asarray(a.rate_max, np.float64))) for a in acts)
    for k in weighted:
        if not (rate if k == "rate" else sat):
            need = "tau_sat or rate_max" if k == "rate" else "tau_sat"
            raise SpecError(f"loss.{k} = {getattr(w, k)!r}: actuator.{need} is inf on both axes, so the term "
                            f"would be 0; set actuator.{need} (e.g. profile = \"asv-small\")")


DEFAULT_BOUNDS = {"k1": (0.5, 64.0), "k2": (1.0, 400.0), "beta": (0.005, 1.0), "zeta": (0.05, 5.0),
                  "lookahead": (0.1, 5.0), "rho_inf": (0.02, 2.0), "rho_0": (5.0, 50.0)}


# ---- reparametrisation -------------------------------------------------------------------------


def to_value(u: jax.Array, lo: float, hi: float) -> jax.Array:
    """Bounded value of the unconstrained u (log-scaled sigmoid when lo > 0)."""
    s = jax.nn.sigmoid(u)
    return lo * (hi / lo) ** s if lo > 0 else lo + (hi - lo) * s


def to_unconstrained(v: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Inverse of :func:`to_value` (v clipped just inside the bounds)."""
    s = np.log(v / lo) / np.log(hi / lo) if lo > 0 else (v - lo) / (hi - lo)
    s = np.clip(s, 1e-6, 1 - 1e-6)
    return np.log(s / (1 - s))


def initial_u(spec: TuneSpec) -> dict[str, jax.Array]:
    """Unconstrained starting point from the base parameters."""
    out = {}
    for n in spec.names:
        t = target(n, spec.base)
        v = np.asarray(getattr(getattr(spec.base, t.group), t.field), dtype=np.float64)
        v = v if t.index is None else v[t.index]
        out[n] = jnp.asarray(to_unconstrained(v, *spec.bounds[n]))
    return out


def values(spec: TuneSpec, u: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """Bounded parameter values of u."""
    return {n: to_value(u[n], *spec.bounds[n]) for n in spec.names}


def apply_values(base: Params, vals: dict[str, jax.Array]) -> Params:
    """Params with the tuned values substituted (differentiably)."""
    for n, v in vals.items():
        t = target(n, base)
        base = set_param(base, t.group, t.field, v, t.index)
    return base
