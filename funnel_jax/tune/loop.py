"""The optimiser loop: optax steps on the tuning loss, saved after every step, and the tuned gains as best.toml.

:func:`run_tune` steps the spec's optax optimiser (with gradient clipping) on the loss of
:mod:`funnel_jax.tune.loss`, skips and reports non-finite steps, and saves its state after every step
(:data:`STATE_FILE`), so that an interrupted tuning continues where it stopped. :func:`best_toml` writes
the best parameters as a TOML fragment that ``funnel-jax simulate --params`` replays.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pandas as pd

from funnel_jax.config import RunConfig
from funnel_jax.sim.devices import jit
from funnel_jax.sweep.spec import SpecError, target
from funnel_jax.tune.loss import make_loss, value_and_grad
from funnel_jax.tune.spec import TuneSpec, initial_u, values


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
    except Exception:  # the spec parsed once already; a profile is optional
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
        lines.append("# tuned robustly over "
                     + ", ".join(f"{'/'.join(a.names)} ({len(a.values)} values)" for a in spec.robust)
                     + "; the base values are below")
    lines.append("[run]  # the tuning's run settings: `funnel-jax simulate --params` replays them")
    lines += [f"{k} = {_toml_value(v)}" for k, v in run_table(spec).items()]
    for g, fields in groups.items():
        lines.append(f"[{g}]")
        for f, v in fields.items():
            lines.append(f"{f} = {v.tolist()!r}" if v.ndim else f"{f} = {float(v)!r}")
    return "\n".join(lines) + "\n"
