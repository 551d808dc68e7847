"""Flatten :class:`~funnel_jax.params.Params` into one float64 row per run, for the peers.

The peers read parameters by name from a (B, P) matrix; the column of every
field is fixed at import from the default Params' tree order, so a Numba kernel
sees the offsets as compile-time constants.
"""
from __future__ import annotations

import jax
import numpy as np

from funnel_jax.params import Params, broadcast_batch


def _layout() -> dict[str, tuple[int, int]]:
    out, off = {}, 0
    for group, sub in zip(Params._fields, Params()):
        for field, leaf in zip(type(sub)._fields, sub):
            size = int(np.size(leaf))
            out[f"{group}.{field}"] = (off, size)
            off += size
    return out


LAYOUT = _layout()
N_PARAMS = sum(size for _, size in LAYOUT.values())


def col(name: str) -> int:
    """First column of field ``group.field``."""
    return LAYOUT[name][0]


def pack(params: Params, n: int) -> np.ndarray:
    """(n, N_PARAMS) float64 matrix: row i holds run i's parameters (shared leaves repeated)."""
    leaves = jax.tree_util.tree_leaves(broadcast_batch(params, n))
    return np.ascontiguousarray(np.concatenate([np.asarray(a, np.float64).reshape(n, -1) for a in leaves], axis=1))


# Accumulator layout shared by the peers (one row per run); see funnel_jax.sim.metrics.MetricsAcc.
ACC_FIELDS = (
    ("max_ratio", 2), ("first_violation", 2), ("time_outside", 2), ("time_outside_any", 1),
    ("last_exceed", 2), ("iae", 2), ("ise", 2), ("effort", 1), ("max_tau", 2), ("max_r", 1),
    ("max_v", 1), ("diverged", 1), ("divergence_time", 1), ("safety", 1), ("band_time", 1),
)


def _acc_layout() -> dict[str, int]:
    out, off = {}, 0
    for name, size in ACC_FIELDS:
        out[name] = off
        off += size
    out["norm_at"] = off
    return out


ACC = _acc_layout()


def n_acc(n_norm: int) -> int:
    return ACC["norm_at"] + n_norm


def init_acc(n: int, n_norm: int) -> np.ndarray:
    """Empty accumulators, as funnel_jax.sim.metrics.init_metrics: NaN times, -inf last exceedance."""
    a = np.zeros((n, n_acc(n_norm)))
    for name, size in (("first_violation", 2), ("divergence_time", 1)):
        a[:, ACC[name]:ACC[name] + size] = np.nan
    a[:, ACC["last_exceed"]:ACC["last_exceed"] + 2] = -np.inf
    a[:, ACC["norm_at"]:] = np.nan
    return a


def finalize(acc: np.ndarray, t_final: float, norm_times) -> dict[str, np.ndarray]:
    """The named metrics of funnel_jax.sim.metrics.finalize, from peer accumulators (B, n_acc)."""
    def g(name, i=0):
        return acc[:, ACC[name] + i]

    diverged = g("diverged") > 0.5
    m = {}
    for i in (0, 1):
        a = str(i + 1)
        last = g("last_exceed", i)
        m["max_ratio_" + a] = g("max_ratio", i)
        m["first_violation_time_" + a] = g("first_violation", i)
        m["time_outside_" + a] = g("time_outside", i)
        m["converged_" + a] = (last < t_final) & ~diverged
        m["conv_time_" + a] = np.where(m["converged_" + a], np.maximum(last, 0.0), np.nan)
        m["iae_" + a] = g("iae", i)
        m["ise_" + a] = g("ise", i)
    m["max_ratio"] = np.maximum(m["max_ratio_1"], m["max_ratio_2"])
    m["time_outside"] = g("time_outside_any")
    m["converged"] = m["converged_1"] & m["converged_2"]
    m["effort"] = g("effort")
    m["max_abs_tau_u"] = g("max_tau", 0)
    m["max_abs_tau_r"] = g("max_tau", 1)
    m["max_abs_r"] = g("max_r")
    m["max_abs_v"] = g("max_v")
    for j, tn in enumerate(norm_times):
        m[f"err_norm_at_{float(tn):g}"] = acc[:, ACC["norm_at"] + j]
    m["diverged"] = diverged
    m["divergence_time"] = g("divergence_time")
    m["safety_penalty"] = g("safety")
    m["band_time"] = g("band_time")
    return m


def norm_steps(norm_times, dt: float, n_steps: int) -> np.ndarray:
    """Step index of each norm time, -1 beyond the horizon (as funnel_jax.sim.loop.norm_steps)."""
    idx = np.round(np.asarray(norm_times, np.float64) / dt).astype(np.int64)
    return np.where(idx <= n_steps, idx, -1).astype(np.int64)
