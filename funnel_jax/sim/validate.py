"""Parameter names, overrides and domain checks, run before any compute starts.

Every field of the selected components' parameter classes is addressable as
``group.field`` (``controller.k1``) or, where the field name is unique among the groups,
by its bare name (``k1``). Per-axis fields (shape (2,)) take one value for both axes or two
values. The groups' classes are those of the ``params`` given (the selected plant,
controller and scenario: funnel_jax.sim.components.default_params); by default the paper's.
Each class declares the domain of each of its fields in its ``DOMAINS`` attribute.
"""
from __future__ import annotations

import difflib
import math
from typing import Any

import numpy as np

from funnel_jax.domains import describe as _describe
from funnel_jax.params import Params

GROUPS = dict(zip(Params._fields, (type(g) for g in Params())))  # the paper's classes (default components)


class ParamError(ValueError):
    """A parameter name or value outside what is allowed; the message names it."""


def groups_of(params: Params | None = None) -> dict[str, type]:
    """{group: parameter class} of ``params`` (default: the paper's components)."""
    return GROUPS if params is None else dict(zip(Params._fields, (type(g) for g in params)))


def field_index(params: Params | None = None) -> dict[str, tuple[str, str]]:
    """Name → (group, field) for the classes of ``params``: ``group.field`` always, bare ``field`` if unique."""
    index, seen = {}, {}
    for group, cls in groups_of(params).items():
        for f in cls._fields:
            index[f"{group}.{f}"] = (group, f)
            seen.setdefault(f, []).append(group)
    for f, groups in seen.items():
        if len(groups) == 1:
            index[f] = (groups[0], f)
    return index


FIELDS = field_index()


def domain(cls: type, field: str):
    """The domain of ``cls.field`` (its class's DOMAINS entry)."""
    try:
        return cls.DOMAINS[field]
    except (AttributeError, KeyError):
        raise ParamError(f"{cls.__name__}.{field} declares no domain (add it to {cls.__name__}.DOMAINS)") from None


def resolve(name: str, params: Params | None = None) -> tuple[str, str]:
    """(group, field) of a parameter name; unknown names suggest the closest valid one."""
    index = FIELDS if params is None else field_index(params)
    if name in index:
        return index[name]
    group, _, field = name.rpartition(".")
    same_field = [k for k in index if "." in k and k.rpartition(".")[2] == field] if group else []
    if same_field:  # the right field in another group (vessel.k1 → controller.k1) before a look-alike name
        close = same_field[:1]
    else:
        close = difflib.get_close_matches(name, list(index), n=1, cutoff=0.5)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ParamError(f"unknown parameter {name!r}{hint}")


def coerce(name: str, value: Any, params: Params | None = None) -> np.ndarray:
    """Value for field ``name`` at its canonical shape (per-axis: 1 or 2 numbers)."""
    group, field = resolve(name, params)
    default = np.asarray(getattr(groups_of(params)[group](), field))
    flat = value if isinstance(value, (list, tuple)) else [value]
    if any(isinstance(v, (bool, np.bool_, str, bytes)) for v in flat):  # TOML true is not 1, "5" is not 5
        raise ParamError(f"{group}.{field}: expected a number, got {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParamError(f"{group}.{field}: expected a number, got {value!r}") from None
    if default.ndim == 0:
        if arr.ndim != 0:
            raise ParamError(f"{group}.{field}: expected one number, got {value!r}")
        return arr
    if arr.ndim == 0 or arr.shape == (1,):
        return np.broadcast_to(arr.reshape(()), default.shape).copy()
    if arr.shape != default.shape:
        raise ParamError(f"{group}.{field}: expected 1 or {default.shape[0]} numbers, got shape {arr.shape}")
    return arr


def read_fragment(path: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(overrides ``{"group.field": value}``, run settings) of a TOML parameter fragment — the one loader.

    A fragment has [vessel], [controller], [scenario] and [metrics] tables and an optional [run]
    table (what `funnel-jax tune` writes; `simulate --params` and a sweep's ``params_file`` read it).

    Raises:
      ParamError naming the file and what is wrong with it.
    """
    import tomllib

    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise ParamError(f"no such file {path!r}") from None
    except IsADirectoryError:
        raise ParamError(f"{path}: is a directory, not a TOML file") from None
    except OSError as e:
        raise ParamError(f"cannot read {path!r}: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ParamError(f"{path}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as e:
        raise ParamError(f"{path}: not valid TOML: {e}") from None
    run = doc.pop("run", {})
    if not isinstance(run, dict):
        raise ParamError(f"{path}: 'run' must be a table [run]")
    overrides = {}
    for group, table in doc.items():
        if group not in Params._fields or not isinstance(table, dict):
            raise ParamError(f"{path}: unexpected key {group!r}; expected tables "
                             f"{', '.join(f'[{g}]' for g in Params._fields)} (and [run])")
        overrides.update({f"{group}.{k}": v for k, v in table.items()})
    return overrides, dict(run)


def parse_value(text: str) -> Any:
    """'8' → 8.0, '8,10' or '[8, 10]' → [8.0, 10.0], 'inf' → inf, 'pi/6' → π/6."""
    t = text.strip().strip("[]")
    parts = [p.strip() for p in t.split(",") if p.strip()]
    if not parts:
        raise ParamError(f"empty value {text!r}")

    def num(p: str) -> float:
        try:
            return float(p)
        except ValueError:
            pass
        if p.replace(" ", "") in ("pi", "-pi") or p.startswith(("pi/", "-pi/")):
            sign = -1.0 if p.startswith("-") else 1.0
            rest = p.lstrip("-")[2:]
            try:
                den = float(rest[1:]) if rest else 1.0
            except ValueError:
                raise ParamError(f"not a number: {p!r} (expected e.g. pi/6)") from None
            if den == 0:
                raise ParamError(f"not a number: {p!r} (division by zero)")
            return sign * math.pi / den
        raise ParamError(f"not a number: {p!r}")

    vals = [num(p) for p in parts]
    return vals[0] if len(vals) == 1 else vals


def set_param(params: Params, group: str, field: str, value, index: int | None = None) -> Params:
    """``params`` with ``group.field`` (or its entry ``index``) replaced by ``value`` — the one place that does it.

    Works on NumPy and traced values alike (tune sets values differentiably): a whole
    field takes ``value`` as is, or broadcast to the field's shape if it has fewer axes (a scalar
    for a per-axis field; a value with a leading batch axis is kept); an entry uses ``.at[index].set``.
    """
    import jax.numpy as jnp

    sub = getattr(params, group)
    if index is None:
        cur = getattr(sub, field)
        new = jnp.broadcast_to(value, np.shape(cur)) if np.ndim(value) < np.ndim(cur) else value
    else:
        new = jnp.asarray(getattr(sub, field)).at[index].set(value)
    return params._replace(**{group: sub._replace(**{field: new})})


def apply_overrides(params: Params, overrides: dict[str, Any]) -> Params:
    """A copy of ``params`` with ``{name: value}`` applied (values coerced, not yet validated).

    Names resolve among the classes of ``params`` (build it with components.default_params
    for components other than the paper's).
    """
    for name, value in overrides.items():
        group, field = resolve(name, params)
        params = set_param(params, group, field, coerce(name, value, params))
    return params


def check_value(group: str, field: str, value, cls: type | None = None) -> None:
    """Raise ParamError if any element of ``value`` is outside the field's domain.

    The domain is that of ``cls``, by default the paper's class of ``group``.
    """
    arr = np.asarray(value, dtype=np.float64)
    dom = domain(GROUPS[group] if cls is None else cls, field)
    lo, hi, lo_in, hi_in = dom
    bad = np.isnan(arr)
    if not (hi == math.inf and hi_in):  # only a domain closed at +inf (tau_max) admits inf
        bad |= ~np.isfinite(arr)
    if lo is not None:
        bad |= (arr < lo) if lo_in else (arr <= lo)
    if hi is not None:
        bad |= (arr > hi) if hi_in else (arr >= hi)
    if np.any(bad):
        first = arr[bad].flat[0] if arr.ndim else float(arr)
        allowed = _describe(dom)
        if lo is None and hi is None:  # no bounds: only a non-finite value is refused
            raise ParamError(f"{group}.{field} = {first:g}: must be a finite number")
        raise ParamError(f"{group}.{field} = {first:g} is outside the allowed range {allowed}")


def validate_params(params: Params, cfg=None) -> None:
    """Check every field (batched or not) against its domain and the cross-field rules.

    With the run settings ``cfg``, also a class's rules that need them (``check_run``, e.g.
    the sampling period a whole multiple of dt).

    Raises:
      ParamError naming the field and its allowed range.
    """
    for group, sub in zip(Params._fields, params):
        for field in sub._fields:
            check_value(group, field, getattr(sub, field), type(sub))
        rule = getattr(type(sub), "check", None)  # a class's cross-field rule: a message or None
        msg = rule(sub) if rule is not None else None
        if msg:
            raise ParamError(msg)
        run_rule = getattr(type(sub), "check_run", None)
        msg = run_rule(sub, cfg) if run_rule is not None and cfg is not None else None
        if msg:
            raise ParamError(msg)


def initial_error(params: Params, controller: str = "paper", scenario: str | None = None) -> np.ndarray:
    """Initial tracking error ξ(0) of eq (8) of the controller's tracked point, shape (..., 2), m (NumPy).

    ``scenario`` names the scenario whose reference p_d(0) is used; None = ``simulation-a``.
    """
    from funnel_jax import registry

    sc = params.scenario
    psi = np.asarray(sc.psi0, dtype=np.float64)
    c, s = np.cos(psi), np.sin(psi)
    cp = type(params.controller)(*(np.asarray(a, np.float64) for a in params.controller))
    px, py = registry.controllers.get(controller).tracked_point(
        np.asarray(sc.x0, np.float64), np.asarray(sc.y0, np.float64), c, s, cp)
    reference = registry.scenarios.get(scenario or "simulation-a").reference
    p_d = np.asarray(reference(np.float64(0.0), sc).p)  # (2, ...) reference at t = 0
    ex, ey = px - p_d[0], py - p_d[1]
    return np.stack(np.broadcast_arrays(c * ex + s * ey, -s * ex + c * ey), axis=-1)


def initially_inside(params: Params, controller: str = "paper", scenario: str | None = None) -> np.ndarray:
    """Whether |ξ_i(0)| < ϱ0 on both axes (the task's funnel at t = 0), bool (...)."""
    xi0 = initial_error(params, controller, scenario)
    return np.all(np.abs(xi0) < np.asarray(params.metrics.rho_0)[..., None], axis=-1)


def unread(params: Params, cfg) -> set[str]:
    """``group.field`` names of ``params`` that a run with ``cfg`` never reads (no path from the value to any output).

    Found by tracing one step of the rollout (with l ≠ 1 allowed, so every code path a value
    could select is there) and removing dead code: what is left reads exactly the used inputs.
    """
    import jax
    from jax.interpreters import partial_eval as pe

    from funnel_jax.sim.rollout import rollout

    probe = cfg.replace(tf=cfg.dt, log_interval=cfg.dt, l_is_one=False, norm_times=(cfg.dt,))
    flat, treedef = jax.tree_util.tree_flatten(params)
    key = (probe, treedef, tuple(np.shape(a) for a in flat))  # the trace sees shapes, never values
    if key not in _UNREAD:
        closed = jax.make_jaxpr(lambda *leaves: rollout(jax.tree_util.tree_unflatten(treedef, leaves), probe))(
            *(np.asarray(a, np.float64) for a in flat))
        _, used = pe.dce_jaxpr(closed.jaxpr, [True] * len(closed.jaxpr.outvars))
        names = [f"{g}.{f}" for g, sub in zip(Params._fields, params) for f in sub._fields]
        _UNREAD[key] = frozenset(n for n, u in zip(names, used) if not u)
    return set(_UNREAD[key])


_UNREAD: dict = {}  # unread()'s answers by (probe config, parameter structure, shapes): a trace takes ~1 s


def check_read(names, params: Params, cfg, where: str = "") -> None:
    """Raise ParamError if a name in ``names`` is a parameter the run with ``cfg`` never reads."""
    names = list(names)
    if not names:
        return
    dead = unread(params, cfg)
    for n in names:
        group, field = resolve(n.split("[")[0], params)
        if f"{group}.{field}" in dead:
            raise ParamError(
                f"{where}{n!r} is never read by plant {cfg.plant!r} / controller {cfg.controller!r} / scenario "
                f"{cfg.scenario!r} (current_layout {cfg.current_layout!r}; control {cfg.control!r}, sensor "
                f"{cfg.sensor!r}, actuator {cfg.actuator!r}): varying it changes nothing")
