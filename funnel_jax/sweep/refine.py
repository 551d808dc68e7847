"""Grids refined at the boundary: the runs of each level from the results of the levels before.

A sweep with a ``[refine]`` table (:class:`funnel_jax.sweep.spec.Refinement`) runs its coarse grid
first (level 0). Level ℓ = 1 … levels then looks at the cells of level ℓ − 1 — the coarse cells at
level 1, the quarters (halves per axis) of a split cell after that — and splits those whose corner
runs differ in outcome class (:mod:`funnel_jax.sweep.classes`) or in one of the counted event times
by more than ``time_rtol``; its runs are the points of the split cells' half-spacing lattice not run
before (in 2-D the midpoints of the edges and the centre). Each level halves the spacing, so
``levels`` levels on n points per axis reach (n − 1)·2^levels + 1; logspace axes are halved in log.

Everything is indexed on that finest grid: a run's ``i_<axis>`` columns are its indices there, and
a cell of level ℓ spans 2^(levels − ℓ) of its steps. The other axes of the sweep (ψ0 values, a
seed) are kept: each combination of their values is a *slice* refined on its own. A level's plan is
a pure function of the spec and the rows of the levels before it, so a resumed sweep plans the same.
"""
from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np
import pandas as pd

from funnel_jax.sweep.classes import CELL_ORDER, CLASSES, classify
from funnel_jax.sweep.plan import LEVEL, index_column
from funnel_jax.sweep.spec import SweepSpec


class Geometry(NamedTuple):
    """What a refined dataset's rows need to be placed and drawn: its refined axes, finest grid, levels.

    ``fine[k]`` (float64, shape (N_k,)) are axis ``axes[k]``'s values on the finest grid;
    ``log[k]`` whether that axis was refined in log space.
    """

    axes: tuple[str, ...]
    fine: tuple[np.ndarray, ...]
    log: tuple[bool, ...]
    levels: int

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(f) for f in self.fine)

    def to_json(self) -> dict:
        """The geometry as the manifest keeps it (floats written exactly: JSON repr round-trips)."""
        return {"levels": self.levels, "axes": list(self.axes), "log": list(self.log),
                "fine": {a: [float(v) for v in f] for a, f in zip(self.axes, self.fine)}}

    @classmethod
    def from_json(cls, doc: dict) -> Geometry:
        axes = tuple(doc["axes"])
        return cls(axes, tuple(np.asarray(doc["fine"][a], dtype=np.float64) for a in axes),
                   tuple(bool(v) for v in doc["log"]), int(doc["levels"]))


def geometry(spec: SweepSpec) -> Geometry:
    """The geometry of a refined spec (ValueError for a spec without [refine])."""
    r = spec.refine
    if r is None:
        raise ValueError(f"sweep {spec.name!r} has no [refine] table")
    return Geometry(r.axes, r.fine, r.log, r.levels)


def _slice_axes(spec: SweepSpec) -> list[int]:
    """Positions of the axes that are not refined (each combination of their values is one slice)."""
    return [j for j, a in enumerate(spec.axes) if not (len(a.names) == 1 and a.names[0] in spec.refine.axes)]


def _slice_columns(spec: SweepSpec) -> list[str]:
    return [n for j in _slice_axes(spec) for n in spec.axes[j].names]


def times_differ(a: np.ndarray, b: np.ndarray, rtol: float) -> np.ndarray:
    """Whether event times a and b (s, NaN = the event never happened) differ: one happened and not the
    other, or both did and |a − b| > rtol · max(|a|, |b|)."""
    na, nb = np.isnan(a), np.isnan(b)
    with np.errstate(invalid="ignore"):
        far = np.abs(a - b) > rtol * np.maximum(np.abs(a), np.abs(b))
    return (na != nb) | (~na & ~nb & far)


def _corner_views(arr: np.ndarray, s: int) -> tuple[list[np.ndarray], tuple[int, ...]]:
    """The 2^D corner arrays of the cells of size s of a D-dim lattice (leading D axes), and the cells per axis."""
    d = len(arr.shape) if arr.ndim else 0
    sub = arr[(slice(None, None, s),) * d]
    m = tuple(n - 1 for n in sub.shape[:d])
    views = [sub[tuple(slice(o, o + k) for o, k in zip(off, m))] for off in itertools.product((0, 1), repeat=d)]
    return views, m


def split_cells(ran: np.ndarray, code: np.ndarray, times: np.ndarray, s: int, rtol: float) -> np.ndarray:
    """Which cells of size s (in finest-grid steps) of one slice are split: all corners run, and they differ.

    ``ran`` (bool), ``code`` (int, the class index) and each of ``times`` (float, s; shape (T,) + lattice)
    live on the finest lattice (shape (N_1, …, N_D)). Returns a bool array over the cells, shape
    ((N_k − 1)/s for each axis). Corners differ when their classes are not all equal or, for a counted
    time, some pair differs (:func:`times_differ`).
    """
    rs, m = _corner_views(ran, s)
    cs, _ = _corner_views(code, s)
    ready = np.logical_and.reduce(rs)
    differ = np.logical_or.reduce([c != cs[0] for c in cs])
    for t in times:
        ts, _ = _corner_views(t, s)
        for a, b in itertools.combinations(ts, 2):
            differ |= times_differ(a, b, rtol)
    return ready & differ


def new_points(split: np.ndarray, ran: np.ndarray, s: int) -> np.ndarray:
    """Indices (P, D) on the finest lattice of the points of split cells (size s) at spacing s / 2 not run yet.

    In C order of the lattice (the last refined axis fastest).
    """
    d, h = split.ndim, s // 2
    m = split.shape
    half = np.zeros(tuple(2 * k + 1 for k in m), dtype=bool)
    for off in itertools.product((0, 1, 2), repeat=d):
        half[tuple(slice(o, o + 2 * k, 2) for o, k in zip(off, m))] |= split
    fine = np.zeros(ran.shape, dtype=bool)
    fine[(slice(None, None, h),) * d] = half
    return np.argwhere(fine & ~ran)


def _lattices(spec: SweepSpec, rows: pd.DataFrame, times: tuple[str, ...]):
    """Per slice of ``rows``: (slice values, ran, class code, times) on the finest lattice.

    Slices come in the C order of the axes that are not refined; a slice without rows is skipped.
    """
    r = spec.refine
    shape = tuple(len(f) for f in r.fine)
    cols = _slice_columns(spec)
    codes = classify(rows).cat.codes.to_numpy() if len(rows) else np.zeros(0, dtype=np.int8)
    idx = rows[[index_column(a) for a in r.axes]].to_numpy(np.int64)
    keys = [tuple(v) for v in rows[cols].to_numpy(np.float64)] if cols else [()] * len(rows)
    members: dict[tuple, list[int]] = {}
    for i, k in enumerate(keys):
        members.setdefault(k, []).append(i)
    tvals = rows[list(times)].to_numpy(np.float64) if times else np.zeros((len(rows), 0))
    for key in _slice_keys(spec):
        sel = np.asarray(members.get(key, []), dtype=np.int64)
        if not len(sel):
            continue
        at = tuple(idx[sel].T)
        ran = np.zeros(shape, dtype=bool)
        code = np.full(shape, -1, dtype=np.int64)
        tl = np.full((len(times),) + shape, np.nan)
        ran[at] = True
        code[at] = codes[sel]
        for k in range(len(times)):
            tl[k][at] = tvals[sel, k]
        yield key, ran, code, tl


def _slice_keys(spec: SweepSpec) -> list[tuple]:
    """The value tuples (over :func:`_slice_columns`) of every slice, in C order."""
    js = _slice_axes(spec)
    sizes = [len(spec.axes[j].values) for j in js]
    if not sizes:
        return [()]
    idx = np.indices(sizes).reshape(len(sizes), -1).T
    return [tuple(float(v) for j, i in zip(js, row) for v in spec.axes[j].values[i]) for row in idx]


def level_plan(spec: SweepSpec, done: pd.DataFrame, level: int) -> pd.DataFrame:
    """The runs of refinement level ``level`` (1 … levels) given the rows ``done`` of the levels before.

    ``done`` needs the swept columns, the ``i_<axis>`` index columns, ``_run_id`` and the metrics the
    outcome classes and counted times are read from (violated, diverged, max_ratio, …). Returns the
    plan rows as :func:`funnel_jax.sweep.plan.plan_table` does (``_run_id`` numbered on from ``done``'s,
    the swept columns, ``level``, ``i_<axis>``), in the C order of the axes with the refined ones on
    their finest grid; empty when no cell splits.
    """
    r = spec.refine
    if r is None or not 1 <= level <= r.levels:
        raise ValueError(f"level {level} is not a refinement level of {spec.name!r} (1 … "
                         f"{r.levels if r else 0})")
    s = 1 << (r.levels - level + 1)  # the size of the cells of level − 1, in finest-grid steps
    cols = _slice_columns(spec)
    pts, keys = [], []
    for key, ran, code, tl in _lattices(spec, done, r.times):
        p = new_points(split_cells(ran, code, tl, s, r.time_rtol), ran, s)
        pts.append(p)
        keys.extend([key] * len(p))
    p = np.concatenate(pts) if pts else np.zeros((0, len(r.axes)), dtype=np.int64)
    out = {}
    for c, name in enumerate(r.axes):
        out[name] = r.fine[c][p[:, c]]
    kv = np.asarray(keys, dtype=np.float64).reshape(len(p), len(cols))
    for c, name in enumerate(cols):
        out[name] = kv[:, c]
    # C order of the spec's axes: a slice axis by its position among its values, a refined one by its fine index
    order_keys = []
    for a in spec.axes:
        if len(a.names) == 1 and a.names[0] in r.axes:
            order_keys.append(p[:, r.axes.index(a.names[0])])
        else:
            pos = {tuple(float(v) for v in row): i for i, row in enumerate(a.values)}
            order_keys.append(np.array([pos[tuple(row)] for row in np.column_stack([out[n] for n in a.names])],
                                       dtype=np.int64).reshape(len(p)))
    order = np.lexsort(order_keys[::-1]) if order_keys else np.arange(len(p))
    first = int(done["_run_id"].max()) + 1 if len(done) else 0
    table = {"_run_id": np.arange(first, first + len(p), dtype=np.int64)}
    for name in spec.columns:
        table[name] = np.asarray(out[name], dtype=np.float64)[order]
    table[LEVEL] = np.full(len(p), level, dtype=np.int64)
    for c, name in enumerate(r.axes):
        table[index_column(name)] = p[order, c].astype(np.int64)
    return pd.DataFrame(table)


def fill_classes(ran: np.ndarray, code: np.ndarray, levels: int) -> np.ndarray:
    """The class index of every point of one slice's finest lattice (NaN where none is known).

    A point that was run keeps its own class; a point inside a cell that was not split, all of
    whose corners were run in one class, takes that class (the smallest such cell first). Points
    of a cell whose corners differ and that was never split (an unfinished sweep) stay NaN.
    """
    out = np.where(ran, code, -1).astype(np.int64)
    for level in range(levels, -1, -1):  # the smallest cells first
        s = 1 << (levels - level)
        rs, m = _corner_views(ran, s)
        cs, _ = _corner_views(code, s)
        agree = np.logical_and.reduce(rs) & np.logical_and.reduce([c == cs[0] for c in cs])
        for cell in np.argwhere(agree):
            region = tuple(slice(int(c) * s, int(c) * s + s + 1) for c in cell)
            view = out[region]
            view[view < 0] = cs[0][tuple(cell)]
    return np.where(out >= 0, out, np.nan)


def worst(codes: np.ndarray, axis: int | tuple[int, ...]) -> np.ndarray:
    """The class a map cell shows for several class indices (NaN ignored): the first of the cell order."""
    rank = np.array([CELL_ORDER.index(c) for c in CLASSES], dtype=float)  # class index -> rank
    r = np.where(np.isnan(codes), np.inf, rank[np.nan_to_num(codes, nan=0).astype(int)])
    best = np.min(r, axis=axis)
    back = np.array([CLASSES.index(c) for c in CELL_ORDER], dtype=float)  # rank -> class index
    return np.where(np.isinf(best), np.nan, back[np.where(np.isinf(best), 0, best).astype(int)])


def fine_classes(df: pd.DataFrame, geom: Geometry, by: list[str]) -> dict[tuple, np.ndarray]:
    """{slice: class-index lattice on the finest grid (NaN unknown)} of a refined dataset (:func:`fill_classes`).

    ``by`` are the swept columns that are not refined (ψ0, a seed): each combination of their values
    found in ``df`` is one slice, keyed by the tuple of those values (floats; () without such columns).
    """
    codes = classify(df).cat.codes.to_numpy()
    idx = df[[index_column(a) for a in geom.axes]].to_numpy(np.int64)
    groups = df.groupby(list(by), sort=True).indices if by else {(): np.arange(len(df))}
    out = {}
    for key, sel in groups.items():
        key = key if isinstance(key, tuple) else (key,)
        ran = np.zeros(geom.shape, dtype=bool)
        code = np.full(geom.shape, -1, dtype=np.int64)
        at = tuple(idx[sel].T)
        ran[at] = True
        code[at] = codes[sel]
        out[tuple(float(k) for k in key)] = fill_classes(ran, code, geom.levels)
    return out


def leaf_cells(ran: np.ndarray, levels: int) -> list[tuple[int, np.ndarray]]:
    """(level, lower-corner indices (C, D)) of the cells of one slice that were not split (all corners run,
    no run inside at a finer level), from the coarse cells down."""
    leaves = []
    for level in range(levels + 1):
        s = 1 << (levels - level)
        rs, m = _corner_views(ran, s)
        ready = np.logical_and.reduce(rs)
        if s > 1:  # split: its centre was run
            centre = ran[tuple(slice(s // 2, s // 2 + k * s, s) for k in m)]
            ready &= ~centre
        leaves.append((level, np.argwhere(ready) * s))
    return leaves


__all__ = ["Geometry", "fill_classes", "fine_classes", "geometry", "leaf_cells", "level_plan", "new_points",
           "split_cells", "times_differ", "worst"]
