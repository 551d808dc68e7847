"""Tables out of rollouts: trajectory DataFrames, metric rows, atomic parquet files."""
from __future__ import annotations

import errno
import json
import math
import os
import pathlib
import tempfile

import jax
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from funnel_jax.sim.loop import LogRecord

BASE_COLUMNS = "t x y psi u v r x_d y_d xi_1 xi_2 xi_dot_1 xi_dot_2 nu tau_u tau_r".split()
TRAJECTORY_COLUMNS = BASE_COLUMNS + (
    "s_1 s_2 s_dot_1 s_dot_2 z_1 z_2 rho_1 rho_2"
).split() + [f"theta_{i}_{j}" for i in (1, 2) for j in range(1, 10)] + ["zone", "err_norm"]
"""The columns of a run of the funnel law (its signals S, Ṡ, z, ρ̂, θ̂ between τ and the zone)."""


def signal_columns(name: str, a: np.ndarray) -> dict[str, np.ndarray]:
    """Columns of one logged signal of shape (n_rows, *shape): ``name``, ``name_1``, ``name_1_1``, … (1-based)."""
    if a.ndim == 1:
        return {name: a}
    return {f"{name}_" + "_".join(str(i + 1) for i in idx): a[(slice(None),) + idx] for idx in np.ndindex(a.shape[1:])}


def trajectory_frame(log: LogRecord) -> pd.DataFrame:
    """One run's logged trajectory as a DataFrame, SI units.

    Columns: :data:`BASE_COLUMNS`, then the controller's signals flattened in name order
    (a pytree dict is sorted; :func:`signal_columns`), then ``zone`` and ``err_norm``; for the
    funnel law they are :data:`TRAJECTORY_COLUMNS`, in that (the paper's) order.
    """
    log = jax.tree_util.tree_map(np.asarray, log)
    out, p = log.out, log.plant
    cols = {
        "t": log.t, "x": p.x, "y": p.y, "psi": p.psi, "u": p.u, "v": p.v, "r": p.r,
        "x_d": log.p_d[:, 0], "y_d": log.p_d[:, 1],
        "xi_1": out.xi[:, 0], "xi_2": out.xi[:, 1],
        "xi_dot_1": out.xi_dot[:, 0], "xi_dot_2": out.xi_dot[:, 1],
        "nu": log.nu, "tau_u": out.tau[:, 0], "tau_r": out.tau[:, 1],
    }
    for name, a in out.signals.items():
        for col, v in signal_columns(name, a).items():
            if col in cols:
                raise ValueError(f"controller signal column {col!r} clashes with a standard column")
            cols[col] = v
    cols["zone"] = log.zone.astype(np.int8)
    cols["err_norm"] = np.hypot(out.xi[:, 0], out.xi[:, 1])
    order = TRAJECTORY_COLUMNS if set(cols) == set(TRAJECTORY_COLUMNS) else list(cols)
    return pd.DataFrame(cols, columns=order)


def metrics_dict(metrics: dict) -> dict:
    """Metrics of one run as plain Python values (bool, float; NaN for 'never')."""
    out = {}
    for k, v in metrics.items():
        a = np.asarray(v)
        out[k] = bool(a) if a.dtype == bool else float(a)
    return out


def metrics_json(metrics: dict) -> str:
    """JSON text of :func:`metrics_dict`, NaN written as null."""
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
             for k, v in metrics_dict(metrics).items()}
    return json.dumps(clean, indent=2, sort_keys=True)


def metrics_frame(metrics: dict) -> pd.DataFrame:
    """Batched metrics (each value shape (B,)) as a DataFrame, one row per run."""
    return pd.DataFrame({k: np.asarray(v) for k, v in metrics.items()})


# An OSError of these kinds while writing a result is the environment's (disk full, quota, I/O error,
# read-only or size limit): :class:`WriteError` names the file instead of a traceback.
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS, errno.EFBIG})


class WriteError(OSError):
    """A result file could not be written (disk full, quota exceeded, I/O error); nothing half-written is left.

    ``path`` is the file that was being written; the message names it and the reason.
    """

    def __init__(self, err: int, reason: str, path: pathlib.Path, hint: str = ""):
        super().__init__(err, reason)
        self.path, self.reason, self.hint = pathlib.Path(path), reason, hint

    def __str__(self) -> str:
        return f"cannot write {self.path}: {self.reason}" + (f"; {self.hint}" if self.hint else "")

    def with_hint(self, hint: str) -> "WriteError":
        return WriteError(self.errno, self.reason, self.path, hint)


def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _write_atomic(path: str | os.PathLike, write) -> pathlib.Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it into place."""
    path = pathlib.Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        write(tmp)
        os.chmod(tmp, _umask_mode())  # mkstemp makes 0600; results are meant to be shared
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            pathlib.Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError) and e.errno in WRITE_ERRNOS and not isinstance(e, WriteError):
            raise WriteError(e.errno, e.strerror or os.strerror(e.errno), path) from e
        raise
    return path


def write_parquet_atomic(df: pd.DataFrame, path: str | os.PathLike, metadata: dict | None = None) -> pathlib.Path:
    """Write ``df`` to ``path`` via a temporary file and a rename (never half-written).

    ``metadata`` (str → JSON-able) is stored in the parquet schema metadata.
    """
    table = pa.Table.from_pandas(df, preserve_index=False)
    if metadata:
        meta = dict(table.schema.metadata or {})
        meta.update({k.encode(): (v if isinstance(v, str) else json.dumps(v, sort_keys=True)).encode()
                     for k, v in metadata.items()})
        table = table.replace_schema_metadata(meta)
    return _write_atomic(path, lambda tmp: pq.write_table(table, tmp))


def write_text_atomic(text: str, path: str | os.PathLike) -> pathlib.Path:
    """Write a text file via a temporary file and a rename."""
    return _write_atomic(path, lambda tmp: pathlib.Path(tmp).write_text(text, encoding="utf-8"))
