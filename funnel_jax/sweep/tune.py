"""Gradient-based gain tuning through the closed-loop rollout, with optax.

The loss (docs/guide/tuning.md) is a weighted sum of time averages over the horizon T:

    L = w_s · safety/T + w_t · (ISE_1 + ISE_2)/T + w_c · band_time/T + w_e · effort/T + w_d · divergence
        + w_sat · saturated/T + w_x · excess/T + w_r · rate/T     (hardware terms, sampled loop only)

- safety = ∫ Σ_i softplus(κ(|ξ_i|/ν − 1 + m))/κ dt: smooth, grows as |ξ_i| approaches the funnel
  within the margin m (``MetricParams.safety_margin``, ``safety_sharpness``);
- ISE: tracking error ∫ξ_i² dt;
- band_time = ∫ Σ_i σ((|ξ_i| − ε)/(s ε)) dt: smooth time spent outside the convergence band ε,
  a surrogate of the finite-time convergence time;
- effort = ∫‖τ‖² dt;
- divergence = (T − t_div)/T for a run that diverged at t_div (0 otherwise): its metrics freeze at
  divergence, so without this term an early blow-up would lower the loss. It is piecewise constant
  (no gradient); it only makes such steps worse, weight w_d = 100 by default.
- hardware terms, from the sampled loop's thrusters (funnel_jax.sim.sampled, metrics
  ``time_saturated_soft``, ``tau_excess``, ``tau_rate_use``), with τ_c the commanded τ:
  saturated = ∫ Σ_i σ((|τ_c,i| − τ_sat,i)/(s τ_sat,i)) dt, a logistic surrogate of the time saturated
  (the hard one has zero slope; s = ``metrics.band_softness``);
  excess = ∫ Σ_i (max(|τ_c,i| − τ_sat,i, 0)/τ_sat,i)² dt, the commanded thrust beyond τ_sat (C¹);
  rate = ∫ Σ_i (τ̇_c,i / r_i)² dt, actuator rate use (r_i = ``rate_max_i``, or τ_sat,i/T_c where unlimited).
  Weights 0 by default, and a zero weight adds nothing (not even 0 · term): every earlier loss is
  unchanged bit for bit. A non-zero weight needs thrusters: [base] control = "sampled" with an actuator
  that has limits (a SpecError otherwise; the continuous loop has none).

Over a batch of scenarios (robust axes), the per-run losses are reduced by their mean or a soft
maximum T_s·log mean exp(L/T_s). Tuned parameters live in bounds through a smooth
reparametrisation: value = lo·(hi/lo)^σ(u) (log-scaled sigmoid) for lo > 0, else lo + (hi−lo)·σ(u).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
import pandas as pd

from funnel_jax.config import RunConfig, specialise
from funnel_jax.sim.devices import jit, mesh, on_each_device, pad_batch, param_specs
from funnel_jax.params import Params, batch_size
from funnel_jax.sim.rollout import rollout, rollout_batch
from funnel_jax.sweep.plan import batch_params, plan_table
from funnel_jax.sweep.spec import Axis, SpecError, SweepSpec, _unknown, load_toml, parse_axis, parse_base, target
from funnel_jax.sim.validate import ParamError, check_value, groups_of, set_param

TUNE_KEYS = {"params", "bounds", "optimizer", "learning_rate", "optimizer_args", "steps", "clip_norm",
             "block_steps", "checkpoint", "truncate_blocks", "max_bad_steps", "gradient"}
GRADIENT_MODES = ("auto", "reverse", "forward")
# "auto" takes forward mode up to this many scalar parameters and reverse mode above: forward costs
# ≈ 0.20 s + 0.03 s per parameter on the bench's problem, reverse a flat ≈ 0.44 s, so they cross at
# n ≈ 10 (results/bench/bench.md, "gradient of the tuning loss"; 2-core Xeon, 64 runs × 10⁴ steps).
FORWARD_MAX_PARAMS = 8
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
    except Exception as e:  # noqa: BLE001 (optax raises TypeError, ValueError, …)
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
    _unknown(tune, TUNE_KEYS, "tune")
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
    _unknown(bounds_doc, set(names), "tune.bounds")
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
    _unknown(loss_doc, LOSS_KEYS, "loss")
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


# ---- loss --------------------------------------------------------------------------------------


HARDWARE_METRICS = {"saturation": "time_saturated_soft", "excess": "tau_excess", "rate": "tau_rate_use"}


def loss_terms(metrics: dict, cfg: RunConfig) -> dict[str, jax.Array]:
    """Per-run loss terms (time averages over the horizon); the hardware ones where the loop has them (sampled)."""
    T = cfg.tf
    # A diverged run's metrics freeze, so without this term diverging early would *lower* the loss.
    lost = jnp.where(metrics["diverged"], (T - jnp.nan_to_num(metrics["divergence_time"])) / T, 0.0)
    terms = {"safety": metrics["safety_penalty"] / T, "tracking": (metrics["ise_1"] + metrics["ise_2"]) / T,
             "convergence": metrics["band_time"] / T, "effort": metrics["effort"] / T, "divergence": lost}
    terms.update({k: metrics[m] / T for k, m in HARDWARE_METRICS.items() if m in metrics})
    return terms


def total(terms: dict, w: LossWeights) -> jax.Array:
    """The weighted sum; a hardware term with weight 0 is left out (so 0 · inf cannot make it NaN)."""
    out = (w.safety * terms["safety"] + w.tracking * terms["tracking"] + w.convergence * terms["convergence"]
           + w.effort * terms["effort"] + w.divergence * terms["divergence"])
    for k in HARDWARE_TERMS:
        if getattr(w, k):  # static: parse_tune_spec made sure the loop has the term
            out = out + getattr(w, k) * terms[k]
    return out


def robust_params(spec: TuneSpec) -> Params | None:
    """Base params batched over the robust axes (None when there are none)."""
    if not spec.robust:
        return None
    sw = SweepSpec("robust", "", "", spec.cfg, spec.base, spec.robust, 1)
    return batch_params(sw, plan_table(sw))


def loss_config(spec: TuneSpec) -> RunConfig:
    """The spec's RunConfig, specialised to l = 1 when the base has it and l is not tuned."""
    if any(target(n, spec.base).field == "l" for n in spec.names):
        return spec.cfg
    return specialise(spec.cfg, spec.base)


def make_loss(spec: TuneSpec) -> Callable[[dict], tuple[jax.Array, dict]]:
    """loss(u) → (scalar loss, aux dict of per-term means and the diverged fraction).

    A robust batch runs through the lock-step batch path (:func:`funnel_jax.sim.rollout.rollout_batch`,
    the trailing layout), split over all local devices as :func:`funnel_jax.sim.driver.run` splits a
    sweep (padded by repeating its last member; the padding is left out of the reduction).
    The gradient flows through the same program (results/bench: the gradient section).
    """
    base_b = robust_params(spec)
    cfg, w = loss_config(spec), spec.weights

    def per_run(m):
        terms = loss_terms(m, cfg)
        return total(terms, w), terms, m["diverged"]

    if base_b is None:
        def loss(u):
            L, terms, div = per_run(rollout(apply_values(spec.base, values(spec, u)), cfg).metrics)
            return L, {**terms, "diverged": div.astype(L.dtype)}

        return loss

    n_devices = len(jax.local_devices())
    base_b, n_real = pad_batch(base_b, n_devices) if n_devices > 1 else (base_b, batch_size(base_b))
    run = lambda p: rollout_batch(p, cfg).metrics
    if n_devices > 1:
        m = mesh()
        run = on_each_device(run, m, (param_specs(base_b),))

    def loss(u):
        p = jax.tree_util.tree_map(jnp.asarray, apply_values(base_b, values(spec, u)))
        L, terms, div = jax.tree_util.tree_map(lambda a: a[:n_real], per_run(run(p)))
        red = jnp.mean(L) if w.reduce == "mean" else \
            w.temperature * (jax.nn.logsumexp(L / w.temperature) - jnp.log(L.shape[0]))
        return red, {**{k: jnp.mean(v) for k, v in terms.items()}, "diverged": jnp.mean(div.astype(L.dtype))}

    return loss


def value_and_grad(loss: Callable[[dict], tuple[jax.Array, dict]], mode: str = "auto"):
    """u ↦ ((loss, aux), gradient) of ``loss`` by reverse- or forward-mode automatic differentiation.

    reverse: one backward pass through the (checkpointed) rollout, whatever the number n of
    parameters. forward: n tangents pushed through one forward pass together (jax.jvp batched
    over the unit vectors), with no backward pass and no checkpoint recomputation; its cost grows
    with n but for a few parameters it is the cheaper one (results/bench: the gradient section).
    auto (the default): forward for n ≤ FORWARD_MAX_PARAMS scalar parameters, reverse above; n is
    read from u's shapes when the function is traced. All give the same gradient up to rounding.
    """
    if mode not in GRADIENT_MODES:
        raise ValueError(f"mode={mode!r} must be one of {GRADIENT_MODES}")
    reverse = jax.value_and_grad(loss, has_aux=True)

    def forward(u):
        flat, unravel = jax.flatten_util.ravel_pytree(u)
        basis = jnp.eye(flat.size, dtype=flat.dtype)
        push = lambda e: jax.jvp(lambda x: loss(unravel(x)), (flat,), (e,))
        (value, aux), (dvalue, _) = jax.vmap(push, out_axes=((None, None), (0, 0)))(basis)
        return (value, aux), unravel(dvalue)

    if mode == "reverse":
        return reverse
    if mode == "forward":
        return forward
    return lambda u: (forward if auto_mode(u) == "forward" else reverse)(u)


def auto_mode(u) -> str:
    """The mode "auto" takes for parameters ``u`` (a pytree): forward for ≤ FORWARD_MAX_PARAMS scalars."""
    n = sum(int(np.size(a)) for a in jax.tree_util.tree_leaves(u))
    return "forward" if n <= FORWARD_MAX_PARAMS else "reverse"


@dataclasses.dataclass
class TuneResult:
    """History (one row per step) and the best parameters found."""

    history: pd.DataFrame
    best: dict[str, np.ndarray]
    best_loss: float
    initial_loss: float


def _flat(vals: dict) -> dict[str, float]:
    out = {}
    for n, v in vals.items():
        a = np.asarray(v, dtype=np.float64)
        if a.ndim == 0:
            out[n] = float(a)
        else:
            out.update({f"{n}[{i}]": float(x) for i, x in enumerate(a)})
    return out


STATE_FILE = "_tune_state.npz"


def _save_state(path, spec: TuneSpec, step: int, u, state, rows, best, best_loss, first, bad) -> None:
    """Everything needed to continue after ``step`` (atomically: temporary file + rename)."""
    import hashlib
    import json
    import os
    import pathlib
    import tempfile

    leaves = jax.tree_util.tree_leaves((u, state))
    meta = {"spec_sha256": hashlib.sha256(spec.text.encode()).hexdigest(), "next_step": step, "rows": rows,
            "best": None if best is None else {k: np.asarray(v).tolist() for k, v in best.items()},
            "best_loss": best_loss if math.isfinite(best_loss) else None, "first": first, "bad": bad}
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
                     **{f"leaf_{i}": np.asarray(x) for i, x in enumerate(leaves)})
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def load_state(path, spec: TuneSpec, template) -> tuple:
    """(next step, u, optimiser state, rows, best, best_loss, first, bad) saved by a run of this spec.

    Raises:
      SpecError: the file is not a tuning state, or one of another spec.
    """
    import hashlib
    import json

    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            leaves = [z[f"leaf_{i}"] for i in range(len(z.files) - 1)]
    except (OSError, ValueError, KeyError) as e:
        raise SpecError(f"{path}: not a readable tuning state ({e}); remove it to start afresh") from None
    if meta.get("spec_sha256") != hashlib.sha256(spec.text.encode()).hexdigest():
        raise SpecError(f"{path}: saved by a run of another tuning spec; --resume needs the same spec")
    treedef = jax.tree_util.tree_structure(template)
    if treedef.num_leaves != len(leaves):
        raise SpecError(f"{path}: saved with another optimiser state layout; remove it to start afresh")
    u, state = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(x) for x in leaves])
    best = None if meta["best"] is None else {k: np.asarray(v) for k, v in meta["best"].items()}
    best_loss = math.inf if meta["best_loss"] is None else meta["best_loss"]
    return meta["next_step"], u, state, meta["rows"], best, best_loss, meta["first"], meta["bad"]


def run_tune(spec: TuneSpec, log: Callable[[str], None] = print, progress: bool = False, *,
             state_path=None, resume: bool = False, log_every: int = 0) -> TuneResult:
    """Optimise the spec's parameters; non-finite steps are skipped and reported.

    Args:
      spec: the tuning spec.
      log: where messages go.
      progress: a tqdm bar (for a terminal).
      state_path: if given, the optimiser state, parameters and history are saved there after every
        step (:data:`STATE_FILE` in the CLI's output directory), so an interrupted run loses nothing.
      resume: continue from ``state_path`` (same spec; a larger ``steps`` continues further).
      log_every: with no bar, log a line every this many steps (0: never).
    """
    from tqdm import tqdm

    opt = optax.chain(optax.clip_by_global_norm(spec.clip_norm),
                      getattr(optax, spec.optimizer)(spec.learning_rate, **spec.optimizer_args))
    vg = jit(value_and_grad(make_loss(spec), spec.gradient))
    u = initial_u(spec)
    state = opt.init(u)
    rows, best, best_loss, first, bad, start = [], None, math.inf, None, 0, 0
    if resume and state_path is not None:
        import pathlib

        if pathlib.Path(state_path).exists():
            start, u, state, rows, best, best_loss, first, bad = load_state(state_path, spec, (u, state))
            rows = rows[:start]
            log(f"resuming at step {start} of {spec.steps} ({state_path})")
    for step in tqdm(range(start, spec.steps + 1), desc=spec.name, disable=not progress,
                     initial=start, total=spec.steps + 1):
        (L, aux), g = vg(u)
        L = float(L)
        gnorm = float(optax.tree.norm(g)) if hasattr(optax, "tree") else float(optax.global_norm(g))
        finite = math.isfinite(L) and math.isfinite(gnorm)
        vals = values(spec, u)
        rows.append({"step": step, "loss": L, **{k: float(v) for k, v in aux.items()},
                     **_flat(vals), "grad_norm": gnorm, "finite": finite})
        if first is None:
            first = L
        if log_every and not progress and (step % log_every == 0 or step == spec.steps):
            log(f"step {step}/{spec.steps}: loss {L:.6g}, best {min(best_loss, L if finite else math.inf):.6g}, "
                f"|grad| {gnorm:.3g}")
        if not finite:
            bad += 1
            log(f"step {step}: non-finite loss ({L}) or gradient norm ({gnorm}); update skipped "
                f"(diverged fraction {float(aux['diverged']):.2f})")
            if state_path is not None:
                _save_state(state_path, spec, step + 1, u, state, rows, best, best_loss, first, bad)
            if bad >= spec.max_bad_steps:
                log(f"stopping: {bad} non-finite steps")
                break
            continue
        if L < best_loss:
            best_loss, best = L, {k: np.asarray(v) for k, v in vals.items()}
        if step == spec.steps:
            break
        updates, state = opt.update(g, state, u)
        u = optax.apply_updates(u, updates)
        if state_path is not None:
            _save_state(state_path, spec, step + 1, u, state, rows, best, best_loss, first, bad)
    if best is None:
        raise RuntimeError("tuning found no finite loss; shorten the horizon or change the bounds")
    return TuneResult(pd.DataFrame(rows), best, best_loss, first)


# The run settings a best.toml replays (its [run] table): always these, and the others where they differ
# from RunConfig's defaults. log_interval is left out (a logging choice: the tuning logs at tf).
RUN_ALWAYS = ("plant", "controller", "scenario", "integrator", "dt", "tf", "control")
RUN_IF_SET = ("dtype", "current_layout", "sensor", "actuator", "norm_times")


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else repr(v)


def run_table(spec: TuneSpec) -> dict[str, Any]:
    """The [run] settings of a tuning: what ``funnel-jax simulate --params best.toml`` replays."""
    cfg, default = spec.cfg, RunConfig()
    run = {k: getattr(cfg, k) for k in RUN_ALWAYS}
    run.update({k: getattr(cfg, k) for k in RUN_IF_SET if getattr(cfg, k) != getattr(default, k)})
    if "norm_times" in run:
        run["norm_times"] = list(run["norm_times"])
    try:
        import tomllib

        profile = tomllib.loads(spec.text).get("base", {}).get("profile")
    except Exception:  # noqa: BLE001 (the spec parsed once already; a profile is optional)
        profile = None
    if isinstance(profile, str):
        run["profile"] = profile
    return run


def best_toml(spec: TuneSpec, res: TuneResult) -> str:
    """The best parameters as a TOML fragment for `simulate --params` and a sweep's `params_file`.

    Holds the tuned values, every other parameter of the tuning's base that differs from the
    defaults (its [base.params], profile, params_file), and a [run] table with the tuning's run
    settings (:func:`run_table`), so that ``simulate --params best.toml`` replays the tuned run.
    """
    from funnel_jax.sim.components import default_params

    groups: dict[str, dict[str, Any]] = {}
    defaults = default_params(spec.cfg)
    for g in spec.base._fields:  # the base's own settings (not the tuned ones: those follow)
        b, d = getattr(spec.base, g), getattr(defaults, g, None)
        for f in getattr(b, "_fields", ()):
            try:
                bv = np.asarray(getattr(b, f), dtype=np.float64)
                dv = np.asarray(getattr(d, f), dtype=np.float64) if d is not None else None
            except (TypeError, ValueError):
                continue
            if dv is None or bv.shape != dv.shape or not np.array_equal(bv, dv, equal_nan=True):
                groups.setdefault(g, {})[f] = bv
    for n, v in res.best.items():
        t = target(n, spec.base)
        cur = np.asarray(getattr(getattr(spec.base, t.group), t.field), dtype=np.float64).copy()
        if t.index is None:
            cur = np.broadcast_to(v, cur.shape).copy()
        else:
            cur[t.index] = v
        groups.setdefault(t.group, {})[t.field] = cur
    lines = [f"# funnel-jax tune {spec.name}: loss {res.initial_loss:.6g} → {res.best_loss:.6g}"]
    if spec.robust:
        lines.append("# tuned robustly over " + ", ".join(f"{'/'.join(a.names)} ({len(a.values)} values)" for a in spec.robust)
                     + "; the base values are below")
    lines.append("[run]  # the tuning's run settings: `funnel-jax simulate --params` replays them")
    lines += [f"{k} = {_toml_value(v)}" for k, v in run_table(spec).items()]
    for g, fields in groups.items():
        lines.append(f"[{g}]")
        for f, v in fields.items():
            lines.append(f"{f} = {v.tolist()!r}" if v.ndim else f"{f} = {float(v)!r}")
    return "\n".join(lines) + "\n"
