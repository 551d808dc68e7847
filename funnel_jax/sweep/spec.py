"""Sweep specifications (TOML): parsing and validation, before any compute starts.

A spec is a base run plus axes::

    name = "quick"                      # dataset directory results/<name>/ by default
    description = "k1 x k2 around Table 2, 20 s"
    chunk_size = 64                     # runs per vmapped call (the last chunk is padded)
    compact = false                     # true: a chunk's diverged runs leave it (driver.run(compact=True))

    [base]                              # static settings (RunConfig) …
    plant = "vessel"                    # components by name (or module:factory), as RunConfig
    controller = "lookahead"
    tf = 20.0
    [base.params]                       # … and fixed parameter overrides
    k2 = 39.5
    conv_eps = 0.5

    [[axis]]                            # axes combine as a product …
    name = "k1"
    linspace = [2.0, 12.0, 8]
    [[axis]]                            # … an axis with several names is zipped
    names = ["x0", "y0"]
    lhs = { low = [-10.0, -10.0], high = [10.0, 10.0], n = 16, seed = 1 }

    [verify]                            # optional: every run repeated at dt / refine (funnel_jax.sim.verify)
    refine = 2
    integrator = "rk4"                  # the fine run's scheme (default: the base's)
    chaos_times = [0, 90]               # chaos probes: the state moved at t = 0 and at the log time ≥ 90 s

    [refine]                            # optional: a grid refined at the boundary (funnel_jax.sweep.refine)
    levels = 3                          # each level halves the spacing: 9 × 9 becomes an effective 65 × 65
    axes = ["x0", "y0"]                 # linspace / logspace axes (1 to 3); the other axes are kept as they are
    times = ["divergence_time"]         # event times that split a cell too (default none: the classes only) …
    time_rtol = 0.05                    # … when its corners' times differ by more than this, relative

Axis kinds: ``values`` (a list; a list of lists for zipped names), ``linspace`` /
``logspace`` ([start, stop, num]; logspace in decades), ``random`` (uniform),
``lhs`` (Latin hypercube) and ``sobol`` (scrambled Sobol'), the last three as
``{ low, high, n, seed }``. Parameter names are those of ``funnel-jax simulate --set``;
``k1`` sets both axes of a per-axis gain, ``k1[0]`` / ``k1[1]`` one of them.
"""
from __future__ import annotations

import dataclasses
import difflib
import hashlib
import math
import re
import tomllib
from typing import Any

import numpy as np

from funnel_jax import domains
from funnel_jax.config import STEP_SETTINGS, RunConfig
from funnel_jax.params import Params
from funnel_jax.sim.inputs import InputError, build_run
from funnel_jax.sim.validate import ParamError, check_read, groups_of, resolve

TOP_KEYS = {"name", "description", "chunk_size", "compact", "base", "axis", "verify", "refine"}
BASE_KEYS = {"plant", "controller", "integrator", "scenario", "dt", "tf", "dtype", "current_layout", "norm_times",
             "params", "params_file", "control", "sensor", "actuator", "actuator_output", "current_switch", "profile",
             *STEP_SETTINGS}  # the error-controlled mode: stepsize = "pi" and its controller's settings
AXIS_KEYS = {"name", "names", "values", "linspace", "logspace", "random", "lhs", "sobol"}
SAMPLERS = ("values", "linspace", "logspace", "random", "lhs", "sobol")
SAMPLER_KEYS = {"low", "high", "n", "seed"}
LOGSPACE_MAX_DECADE = 308  # 10^308 is the largest power of ten a float64 holds
REFINE_KEYS = {"levels", "axes", "times", "time_rtol"}
REFINE_TIMES = ("first_violation_time", "divergence_time", "conv_time")  # event times that may split a cell
REFINE_MAX_LEVELS = 12
REFINE_MAX_POINTS = 1 << 24  # points of the finest lattice of one slice (one value of every other axis)
REFINE_TIME_RTOL = 0.05


class SpecError(ValueError):
    """A sweep spec that cannot be run; the message names the key and what is allowed."""


# Parameters added after datasets were committed, with their defaults. While a run has the default they are
# left out of its hashes (the run hash of sweep.plan, the manifest's params digest), so the hashes of datasets
# made before the field existed stay valid.
LATER_FIELDS = {"metrics.near_margin": 0.01}


def at_later_default(name: str, a) -> bool:
    """Whether parameter ``group.field`` is one of :data:`LATER_FIELDS` at its default (every run of ``a``)."""
    return name in LATER_FIELDS and bool(np.all(np.asarray(a) == LATER_FIELDS[name]))


@dataclasses.dataclass(frozen=True)
class Target:
    """Where a swept column goes: Params group, field, and per-axis index (None = all)."""

    group: str
    field: str
    index: int | None


@dataclasses.dataclass(frozen=True)
class Axis:
    """One axis of the sweep: column names and their values, shape (n, len(names))."""

    names: tuple[str, ...]
    values: np.ndarray


@dataclasses.dataclass(frozen=True)
class Refinement:
    """A [refine] table: which grid axes are refined, how often, and what splits a cell.

    ``fine`` holds each refined axis's values at the finest resolution, (num − 1)·2^levels + 1 of
    them (logspace axes spaced in log); the axis of the spec keeps every 2^levels-th, its coarse grid.
    ``axes`` are in the order of the spec's axes.
    """

    levels: int
    axes: tuple[str, ...]
    fine: tuple[np.ndarray, ...]
    log: tuple[bool, ...]
    times: tuple[str, ...] = ()
    time_rtol: float = REFINE_TIME_RTOL

    @property
    def stride(self) -> int:
        """Fine-grid points per coarse spacing: 2^levels."""
        return 1 << self.levels


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated sweep spec."""

    name: str
    description: str
    text: str
    cfg: RunConfig
    base: Params
    axes: tuple[Axis, ...]
    chunk_size: int
    verify: Any = None  # funnel_jax.sim.verify.Verification of a [verify] table, or None
    refine: Refinement | None = None  # a [refine] table: the grid refined at the boundary
    compact: bool = False  # a chunk's diverged runs leave its batch as it shrinks (the same numbers)

    @property
    def digest(self) -> str:
        """sha256 of the spec text: identifies the sweep for --resume."""
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def params_digest(self) -> str:
        """sha256 of the base parameters' values: what a ``params_file`` brings in, which the text does not show."""
        h = hashlib.sha256()
        for group, sub in zip(self.base._fields, self.base):
            for field, leaf in zip(sub._fields, sub):
                a = np.ascontiguousarray(np.asarray(leaf, dtype=np.float64))
                if at_later_default(f"{group}.{field}", a):
                    continue
                h.update(str(a.shape).encode())
                h.update(a.tobytes())
        return h.hexdigest()

    @property
    def parsed_digest(self) -> str:
        """sha256 of the parsed spec (:func:`parsed_digest`).

        The same for texts that differ only in comments or layout.
        """
        return parsed_digest(self.text)

    @property
    def n_runs(self) -> int:
        """Runs of the product of the axes (of a refined sweep: its coarse grid, level 0)."""
        return int(np.prod([len(a.values) for a in self.axes])) if self.axes else 1

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(n for a in self.axes for n in a.names)


def parsed_digest(text: str) -> str | None:
    """sha256 of the TOML ``text`` parsed and written canonically (keys sorted); None if it does not parse.

    Two spec texts with the same digest describe the same sweep: they differ only in comments,
    whitespace, key order or number spelling.
    """
    import json

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return None
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()


def unknown_keys(keys, allowed, where: str) -> None:
    """Raise SpecError for the first of ``keys`` not in ``allowed`` (table ``where``), suggesting the closest one."""
    for k in keys:
        if k not in allowed:
            close = difflib.get_close_matches(k, sorted(allowed), n=1, cutoff=0.5)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise SpecError(f"{where}: unknown key {k!r}{hint} (allowed: {', '.join(sorted(allowed))})")


_INDEXED = re.compile(r"^(?P<base>[A-Za-z_.][A-Za-z0-9_.]*)\[(?P<i>\d+)\]$")


def target(name: str, params: Params | None = None) -> Target:
    """Resolve a column name such as ``k1``, ``controller.k1`` or ``k1[1]`` (among the classes of ``params``)."""
    m = _INDEXED.match(name)
    base, index = (m["base"], int(m["i"])) if m else (name, None)
    try:
        group, field = resolve(base, params)
    except ParamError as e:
        raise SpecError(f"axis: {e}") from None
    shape = np.shape(getattr(groups_of(params)[group](), field))
    if index is not None and (not shape or index >= shape[0]):
        raise SpecError(f"axis {name!r}: {group}.{field} has {'no' if not shape else shape[0]} per-axis entries")
    return Target(group, field, index)


def _number(x, where: str) -> float:
    """``x`` as a float if it is a number below or at +inf (funnel_jax.domains.check); SpecError naming ``where``."""
    try:
        return float(domains.check(x, where, (None, math.inf, False, True)))
    except domains.DomainError as e:
        raise SpecError(str(e)) from None


def _bound(x, k: int, where: str) -> np.ndarray:
    """low / high of a sampler: one number (every name) or a list of k numbers (one per name)."""
    items = x if isinstance(x, list) else [x]
    if len(items) not in (1, k):
        raise SpecError(f"{where}: expected 1 or {k} numbers (one per name), got {len(items)}")
    vals = np.array([_number(v, where) for v in items])
    if not np.all(np.isfinite(vals)):
        raise SpecError(f"{where}: {x!r} must be finite")
    return np.broadcast_to(vals, (k,))


def _sample(kind: str, arg: Any, k: int, where: str) -> np.ndarray:
    """Values of one axis with k names, shape (n, k)."""
    if kind == "values":
        if not isinstance(arg, list) or not arg:
            raise SpecError(f"{where}.values: expected a non-empty list")
        rows = [r if isinstance(r, list) else [r] for r in arg] if k > 1 else [[r] for r in arg]
        if any(len(r) != k for r in rows):
            raise SpecError(f"{where}.values: every entry must have {k} numbers (one per name)")
        return np.array([[_number(x, f"{where}.values") for x in r] for r in rows])
    if kind in ("linspace", "logspace"):
        if k != 1:
            raise SpecError(f"{where}.{kind}: only for a single name; zip several names with values/lhs/sobol/random")
        if not isinstance(arg, list) or len(arg) != 3:
            raise SpecError(f"{where}.{kind}: expected [start, stop, num]")
        start, stop = _number(arg[0], where), _number(arg[1], where)
        num = arg[2]
        if not isinstance(num, int) or isinstance(num, bool) or num < 1:
            raise SpecError(f"{where}.{kind}: num must be an integer ≥ 1, got {num!r}")
        if kind == "logspace" and max(start, stop) > LOGSPACE_MAX_DECADE:
            raise SpecError(f"{where}.logspace = [{start:g}, {stop:g}, {num}]: 10^{max(start, stop):g} overflows a "
                            f"float64 (start and stop are decades, at most {LOGSPACE_MAX_DECADE}); did you mean "
                            f"linspace = [{start:g}, {stop:g}, {num}]?")
        f = np.linspace if kind == "linspace" else np.logspace
        with np.errstate(over="raise", under="ignore"):
            try:
                return f(start, stop, num)[:, None]
            except FloatingPointError:
                raise SpecError(
                    f"{where}.{kind} = [{start:g}, {stop:g}, {num}]: the values overflow a float64") from None
    if not isinstance(arg, dict):
        raise SpecError(f"{where}.{kind}: expected a table {{ low, high, n, seed }}")
    unknown_keys(arg, SAMPLER_KEYS, f"{where}.{kind}")
    for key in ("low", "high", "n"):
        if key not in arg:
            raise SpecError(f"{where}.{kind}: missing {key!r}")
    low, high = (_bound(arg[key], k, f"{where}.{kind}.{key}") for key in ("low", "high"))
    n, seed = arg["n"], arg.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SpecError(f"{where}.{kind}.seed must be an integer ≥ 0, got {seed!r}")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise SpecError(f"{where}.{kind}.n must be an integer ≥ 1, got {n!r}")
    if np.any(high <= low):
        raise SpecError(f"{where}.{kind}: high must be > low")
    if kind == "random":
        u = np.random.default_rng(seed).random((n, k))
    else:
        from scipy.stats import qmc

        eng = qmc.LatinHypercube(d=k, seed=seed) if kind == "lhs" else qmc.Sobol(d=k, scramble=True, seed=seed)
        u = eng.random(n)
    return low + (high - low) * u


def parse_axis(i: int, table: Any, params: Params | None = None) -> Axis:
    where = f"axis[{i}]"
    if not isinstance(table, dict):
        raise SpecError(f"{where}: expected a table ([[axis]])")
    unknown_keys(table, AXIS_KEYS, where)
    if ("name" in table) == ("names" in table):
        raise SpecError(f"{where}: give exactly one of 'name' or 'names'")
    names = [table["name"]] if "name" in table else table["names"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise SpecError(f"{where}.names: expected a non-empty list of parameter names")
    for n in names:
        target(n, params)
    kinds = [k for k in SAMPLERS if k in table]
    if len(kinds) != 1:
        raise SpecError(f"{where}: give exactly one of {', '.join(SAMPLERS)}")
    values = _sample(kinds[0], table[kinds[0]], len(names), where)
    if len(values) == 0:
        raise SpecError(f"{where}: the axis is empty")
    return Axis(tuple(names), values)


def parse_refine(table: Any, axes_doc: list, axes: tuple[Axis, ...]) -> tuple[Refinement, tuple[Axis, ...]]:
    """The Refinement of a [refine] table and the axes with each refined one on its coarse grid.

    ``axes_doc`` are the [[axis]] tables, ``axes`` their parsed values. Raises SpecError naming
    ``refine.<key>`` and what is allowed, before any compute.
    """
    if not isinstance(table, dict):
        raise SpecError("refine: expected a table [refine]")
    unknown_keys(table, REFINE_KEYS, "refine")
    if "levels" not in table:
        raise SpecError(f"refine: missing 'levels' (an integer in [1, {REFINE_MAX_LEVELS}]: each halves the spacing)")
    levels = table["levels"]
    if not isinstance(levels, int) or isinstance(levels, bool) or not 1 <= levels <= REFINE_MAX_LEVELS:
        raise SpecError(f"refine.levels: {levels!r} must be an integer in [1, {REFINE_MAX_LEVELS}]")
    names = table.get("axes")
    if not isinstance(names, list) or not 1 <= len(names) <= 3 or not all(isinstance(n, str) for n in names):
        raise SpecError(f"refine.axes: {names!r} must be a list of 1 to 3 axis names, e.g. [\"x0\", \"y0\"]")
    if len(set(names)) != len(names):
        raise SpecError(f"refine.axes: {names!r} names an axis twice")
    grid = {}  # name -> (axis position, kind, [start, stop, num])
    for i, t in enumerate(axes_doc):
        kind = next((k for k in SAMPLERS if k in t), None)
        for n in axes[i].names:
            grid[n] = (i, kind, t.get(kind))
    for n in names:
        if n not in grid:
            raise SpecError(f"refine.axes: {n!r} is not an axis of this sweep (axes: {', '.join(grid)})")
        i, kind, arg = grid[n]
        if kind not in ("linspace", "logspace") or len(axes[i].names) != 1:
            raise SpecError(f"refine.axes: {n!r} is a {kind} axis; only a linspace or logspace grid axis can be "
                            "refined (the other axes are kept as they are)")
        if arg[2] < 2:
            raise SpecError(f"refine.axes: {n!r} has {arg[2]} value; a refined axis needs at least 2 (one cell)")
    times = table.get("times", [])
    if not isinstance(times, list) or any(t not in REFINE_TIMES for t in times) or len(set(times)) != len(times):
        raise SpecError(f"refine.times: {times!r} must be a list of distinct event times among "
                        f"{', '.join(REFINE_TIMES)} (default [], the outcome classes only)")
    rtol = table.get("time_rtol", REFINE_TIME_RTOL)
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float)) or not (math.isfinite(rtol) and rtol > 0):
        raise SpecError(f"refine.time_rtol: {rtol!r} must be a finite number > 0 (a relative tolerance of "
                        "event times)")
    order = sorted(names, key=lambda n: grid[n][0])  # as the axes of the spec
    stride = 1 << levels
    size = 1
    fine, log, new_axes = [], [], list(axes)
    for n in order:
        i, kind, (start, stop, num) = grid[n]
        size *= (num - 1) * stride + 1
        if size > REFINE_MAX_POINTS:
            raise SpecError(f"refine.levels: {levels} makes a finest grid of more than {REFINE_MAX_POINTS} points "
                            f"over {', '.join(order)}; lower levels or the axes' num")
        with np.errstate(over="raise", under="ignore"):
            try:
                f = (np.linspace if kind == "linspace" else np.logspace)(float(start), float(stop),
                                                                         (num - 1) * stride + 1)
            except FloatingPointError:
                raise SpecError(f"axis[{i}].{kind}: the refined values overflow a float64") from None
        fine.append(f)
        log.append(kind == "logspace")
        new_axes[i] = Axis(axes[i].names, f[::stride, None].copy())
    refine = Refinement(levels, tuple(order), tuple(fine), tuple(log), tuple(times), float(rtol))
    return refine, tuple(new_axes)


def segmented(cfg: RunConfig) -> tuple[RunConfig, int]:
    """(cfg logging every tf / k, k) for the first k of 20, 10, 8, 5, 4, 2 that divides the steps; else (cfg, 1).

    A sweep's chunks run with these settings: the log times are its progress and early-stop
    granularity, and where the mid-run chaos probes apply (funnel_jax.sim.verify).
    """
    for k in (20, 10, 8, 5, 4, 2):
        try:
            return cfg.replace(log_interval=cfg.tf / k), k
        except ValueError:
            continue
    return cfg, 1


def parse_base(table: Any, where: str = "base") -> tuple[RunConfig, Params]:
    """RunConfig and Params of a [base] table (run settings, profile, params_file, [base.params]).

    One path with the command line's (funnel_jax.sim.inputs.build_run); a run logs once per tf unless
    the table says otherwise. Raises SpecError naming ``where`` and the key.
    """
    if not isinstance(table, dict):
        raise SpecError(f"{where}: expected a table [{where}]")
    unknown_keys(table, BASE_KEYS, where)
    run = {k: v for k, v in table.items() if k not in ("params", "params_file", "profile")}
    run.setdefault("log_interval", run.get("tf", RunConfig.tf))
    if not isinstance(table.get("params", {}), dict):
        raise SpecError(f"{where}.params: expected a table [{where}.params] of parameter = value")
    overrides = {}
    for k, v in table.get("params", {}).items():
        if isinstance(v, dict):  # [base.params.controller] style
            overrides.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            overrides[k] = v
    if "params_file" in table and not isinstance(table["params_file"], str):
        raise SpecError(f"{where}.params_file: expected a path (str), got {table['params_file']!r}")
    files = [table["params_file"]] if "params_file" in table else []
    try:
        cfg, params = build_run(run, overrides, table.get("profile"), files)
    except InputError as e:
        raise SpecError(f"{where}.{e.field}: {e}" if e.field else f"{where}: {e}") from None
    return cfg, params


def load_toml(text: str, allowed: set[str]) -> dict:
    """TOML text as a dict whose top-level keys are all in ``allowed``; SpecError otherwise."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"not valid TOML: {e}") from None
    unknown_keys(doc, allowed, "spec")
    return doc


def check_distinct_targets(names: list[str], where: str, params: Params | None = None) -> None:
    """Refuse two names that set the same field: ``k1`` and ``controller.k1``, or ``k1`` and ``k1[0]``."""
    seen: dict[tuple[str, str], list[tuple[str, int | None]]] = {}
    for n in names:
        t = target(n, params)
        for other, idx in seen.get((t.group, t.field), []):
            if idx is None or t.index is None or idx == t.index:
                same = f"{n!r} appears twice" if other == n else f"{other!r} and {n!r} both set {t.group}.{t.field}"
                raise SpecError(f"{where}: {same}; give each parameter one axis (zip values with names = [...])")
        seen.setdefault((t.group, t.field), []).append((n, t.index))


def parse_spec(text: str, default_name: str = "sweep") -> SweepSpec:
    """Parse and validate a sweep spec (TOML text). Raises SpecError."""
    doc = load_toml(text, TOP_KEYS)
    name = doc.get("name", default_name)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise SpecError(f"name: {name!r} must be letters, digits, '.', '_' or '-'")
    chunk = doc.get("chunk_size", 256)
    if not isinstance(chunk, int) or isinstance(chunk, bool) or not 1 <= chunk <= 1 << 20:
        raise SpecError(f"chunk_size: {chunk!r} must be an integer in [1, 1048576]")
    cfg, params = parse_base(doc.get("base", {}))
    cfg = cfg.replace(log_interval=cfg.tf)  # sweeps keep metrics only: one log interval
    compact = doc.get("compact", False)
    if not isinstance(compact, bool):
        raise SpecError(f"compact: {compact!r} must be true or false")
    if compact and cfg.step_control is not None:
        raise SpecError("compact = true: the error-controlled mode runs its batch as a queue of lanes already "
                        "(stepsize = \"pi\"); drop compact")
    axes_doc = doc.get("axis", [])
    if not isinstance(axes_doc, list):
        raise SpecError("axis: expected an array of tables [[axis]]")
    axes = tuple(parse_axis(i, t, params) for i, t in enumerate(axes_doc))
    cols = [n for a in axes for n in a.names]
    try:  # an axis the selected components never read would silently vary nothing
        check_read(cols, params, cfg, "axis ")
    except ParamError as e:
        raise SpecError(str(e)) from None
    check_distinct_targets(cols, "axis", params)
    refine = None
    if "refine" in doc:  # the grid refined at the boundary (funnel_jax.sweep.refine)
        refine, axes = parse_refine(doc["refine"], axes_doc, axes)
    verify = None
    if "verify" in doc:  # every run repeated at a finer integration (funnel_jax.sim.verify)
        from funnel_jax.sim.verify import from_table

        try:
            verify = from_table(doc["verify"])
            verify.check(segmented(cfg)[0])  # the settings a chunk runs with (its log times place the probes)
        except ValueError as e:
            raise SpecError(str(e)) from None
    return SweepSpec(name, str(doc.get("description", "")), text, cfg, params, axes, chunk, verify, refine, compact)
