"""The plan of a sweep: one row per run, and the batched Params of any slice of it."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pandas as pd

from funnel_jax.config import STEP_SETTINGS, flat_settings, step_settings
from funnel_jax.params import Params, canonical_ndim
from funnel_jax.sim.validate import ParamError, initially_inside, set_param, validate_params
from funnel_jax.sweep.spec import SpecError, SweepSpec, at_later_default, target

LEVEL = "level"  # a refined sweep's column: the refinement level that ran the row (0: the coarse grid)


def index_column(name: str) -> str:
    """The column of a refined sweep that holds a refined axis's index on the finest grid (``i_x0``)."""
    return f"i_{name}"


def plan_table(spec: SweepSpec) -> pd.DataFrame:
    """Product of the axes (zipped names within an axis), in C order: the last axis varies fastest.

    Columns: ``_run_id`` then one column per swept name (float64). A refined sweep's plan is its
    coarse grid, level 0 (the levels after it: :func:`funnel_jax.sweep.refine.level_plan`), with the
    columns ``level`` (0) and, per refined axis, its index on the finest grid (``i_x0``, int64).
    """
    sizes = [len(a.values) for a in spec.axes]
    idx = np.indices(sizes).reshape(len(sizes), -1) if sizes else np.zeros((0, 1), dtype=int)
    cols = {"_run_id": np.arange(spec.n_runs, dtype=np.int64)}
    for j, axis in enumerate(spec.axes):
        for c, name in enumerate(axis.names):
            cols[name] = axis.values[idx[j], c]
    if spec.refine is not None:
        cols[LEVEL] = np.zeros(spec.n_runs, dtype=np.int64)
        for name in spec.refine.axes:
            j = next(j for j, a in enumerate(spec.axes) if a.names == (name,))
            cols[index_column(name)] = idx[j].astype(np.int64) * spec.refine.stride
    return pd.DataFrame(cols)


def batch_params(spec: SweepSpec, rows: pd.DataFrame) -> Params:
    """Params with a leading batch axis of len(rows) on every swept field."""
    n = len(rows)
    groups = {g: getattr(spec.base, g) for g in Params._fields}
    fields: dict[tuple[str, str], np.ndarray] = {}
    for name in spec.columns:
        t = target(name, spec.base)
        key = (t.group, t.field)
        if key not in fields:
            base = np.asarray(getattr(groups[t.group], t.field), dtype=np.float64)
            fields[key] = np.broadcast_to(base, (n,) + base.shape).copy()
        col = rows[name].to_numpy(np.float64)
        if t.index is None:
            fields[key][...] = col.reshape((n,) + (1,) * (fields[key].ndim - 1))
        else:
            fields[key][:, t.index] = col
    params = spec.base
    for (group, field), value in fields.items():
        params = set_param(params, group, field, value)
    return params


def check_plan(spec: SweepSpec, plan: pd.DataFrame) -> np.ndarray:
    """Validate every run's parameters; return whether each starts inside the funnel.

    Raises:
      SpecError naming the parameter, its allowed range and the first offending run.
    """
    params = batch_params(spec, plan)
    try:
        validate_params(params, spec.cfg)
    except ParamError as e:
        raise SpecError(f"swept values: {e}") from None
    inside = np.asarray(initially_inside(params, spec.cfg.controller, spec.cfg.scenario), dtype=bool)
    return np.broadcast_to(inside, (len(plan),)).copy()  # no swept initial condition: one value for all


# Run settings and parameter groups of the sampled loop: left out of the hash while
# at their defaults / unread, so every earlier dataset's _pset_hash stays what it was.
SAMPLED_SETTINGS = {"control": "continuous", "sensor": "exact", "actuator": "ideal", "actuator_output": "held",
                    "current_switch": "stage"}
SAMPLED_GROUPS = ("sensor", "actuator")
# The error-controlled mode's settings are hashed flat, under their spec keys (config.STEP_SETTINGS: stepsize and
# the PIController's fields), and likewise left out while at their defaults (all of them for the constant step).
STEP_DEFAULTS = step_settings(None)


def _hashed_settings(cfg) -> dict:
    d = flat_settings(cfg)
    for k, default in {**SAMPLED_SETTINGS, **{k: STEP_DEFAULTS[k] for k in STEP_SETTINGS}}.items():
        if k in d and d[k] == default:
            del d[k]
    return d


def pset_hashes(spec: SweepSpec, plan: pd.DataFrame) -> np.ndarray:
    """Stable 16-hex-digit hash of each run's full parameter set and static settings."""
    params = batch_params(spec, plan)
    cfg = json.dumps(_hashed_settings(spec.cfg), sort_keys=True)
    flat = []
    for group, sub, nd_sub in zip(Params._fields, params, canonical_ndim(params)):
        if group in SAMPLED_GROUPS and spec.cfg.control == "continuous":  # never read: as before they existed
            continue
        for field, leaf, nd in zip(sub._fields, sub, nd_sub):
            a = np.asarray(leaf, dtype=np.float64)
            if at_later_default(f"{group}.{field}", a):
                continue  # added after datasets were committed, at its default: hashed as before it existed
            if a.ndim == nd:  # not swept: shared by every run
                a = np.broadcast_to(a, (len(plan),) + a.shape)
            flat.append((f"{group}.{field}", a.reshape(len(plan), -1)))
    out = np.empty(len(plan), dtype=object)
    for i in range(len(plan)):
        h = hashlib.sha256(cfg.encode())
        for name, a in flat:
            h.update(name.encode())
            h.update(np.ascontiguousarray(a[i]).tobytes())
        out[i] = h.hexdigest()[:16]
    return out.astype(str)


__all__ = ["LEVEL", "SpecError", "batch_params", "check_plan", "index_column", "plan_table", "pset_hashes"]
