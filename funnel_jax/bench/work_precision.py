"""Work-precision bench: the error of each integrator against a tight reference, over its warm wall time.

The standard comparison of ODE solvers (Hairer & Wanner; DiffEqBenchmarks), on the runs the maps
are made of: 64 runs taken from the committed datasets results/paper_gains (paper controller, 32
runs) and results/lookahead_verified + results/initial_conditions_verified (lookahead controller,
16 + 16), stratified over each dataset's verdicts (violated, diverged, converged) so that diverging,
violating and safe runs are all present. Each controller family is one batch and one curve.

Methods: the project's fixed-step Euler and RK4 at several dt, its embedded pairs bosh3 and tsit5
under the PI controller (funnel_jax.sim.adaptive) at several rtol, and diffrax's Tsit5, Dopri5 and
(the paper family, stiff) Kvaerno5 with a PIDController, vmapped over the same runs on the same
closed loop (funnel_jax.bench.work_precision_methods). Reference: RK4 at ``ref_dt`` (0.05 ms),
checked against RK4 at 2 ``ref_dt``.

Errors per method against the reference (:func:`errors`): the fraction of runs whose verdicts
(violated, diverged, converged) are equal; worst and median relative error of the first-violation,
divergence and convergence times over the runs where both have the event, relative to
max(|T_ref|, :data:`T_FLOOR`) (so that "≤ 1 %" is the maps' verification rule max(1 % |T|, 2 steps
of 1 ms)); worst relative error of max |ξ|/ν and worst final-position error (m) over the runs
neither diverged.

Writes OUT/work_precision.{json,md,png} (funnel_jax.bench.work_precision_report).
"""
from __future__ import annotations

import pathlib
import time
from collections.abc import Callable

import jax
import numpy as np

from funnel_jax.bench.timing import machine
from funnel_jax.bench.work_precision_methods import GRID_DT, program
from funnel_jax.config import PIController

ROOT = pathlib.Path(__file__).resolve().parents[2]
T_FLOOR = 0.2  # s: event times are compared relative to max(|T_ref|, T_FLOOR) (1 % of it = 2 ms)
MAP_TIME_RTOL = 0.01  # "the accuracy the maps need": verdicts all equal, event times within 1 %
DATASETS = {"paper": (("paper_gains", 32),),
            "lookahead": (("lookahead_verified", 16), ("initial_conditions_verified", 16))}
TF = 5.0  # s, the default horizon (module doc of work_precision_report: what the full horizon would cost)
REF_DT = 5e-5  # s
RTOLS = (1e-3, 3e-4, 1e-4, 1e-6, 1e-8)  # every error-controlled method, the project's and diffrax's, at the same rtol
# attempted steps per run of an error-controlled method (then it stops: status 2 / diffrax's 'max_steps_reached')
MAX_STEPS = 100_000


def methods(family: str, quick: bool = False) -> list[tuple[str, str, object]]:
    """(kind, integrator / solver, dt or rtol) in the order they run (a budget cut drops the tail)."""
    if quick:
        return [("fixed", "euler", 1e-3), ("fixed", "rk4", 1e-3)]
    m = [("fixed", "rk4", 1e-3), ("fixed", "euler", 1e-3)]
    m += [("pi", "bosh3", r) for r in RTOLS]
    m += [("diffrax", "Tsit5", r) for r in RTOLS]
    m += ([("fixed", "rk4", dt) for dt in (2e-3, 5e-4, 2.5e-4, 1.25e-4)]
          + [("fixed", "euler", dt) for dt in (2e-3, 5e-4, 2.5e-4)])
    m += [("pi", "tsit5", r) for r in RTOLS]
    m += [("diffrax", "Dopri5", r) for r in RTOLS]
    if family == "paper":  # the stiff family: the project's linearly implicit pair, and diffrax's implicit one
        m += [("pi", "ros23", r) for r in (1e-3, 1e-4)]
        m += [("diffrax", "Kvaerno5", r) for r in (1e-3, 1e-5)]
    return m


def check_selection(families, only) -> None:
    """Refuse an unknown family or method name (before any compute), naming the allowed ones."""
    names = sorted({m[1] for f in DATASETS for m in methods(f)})
    for what, given, allowed in (("family", families, list(DATASETS)), ("method", only or (), names)):
        bad = [g for g in given if g not in allowed]
        if bad:
            raise ValueError(f"unknown {what} {bad[0]!r} (allowed: {', '.join(allowed)})")


def label(kind: str, name: str, setting) -> str:
    if kind == "fixed":
        return f"{name} {setting * 1e3:g} ms"
    return f"{'diffrax ' if kind == 'diffrax' else ''}{name} rtol {setting:.0e}"


# ---- the runs ----

def _stratified(df, n: int) -> np.ndarray:
    """Row positions of n runs: every verdict class (violated, diverged, converged) present, evenly spaced within it."""
    cls = df[["violated", "diverged", "converged"]].astype(int).astype(str).agg("".join, axis=1).to_numpy()
    names, counts = np.unique(cls, return_counts=True)
    take = np.minimum(counts, 1) if n >= len(names) else np.zeros(len(names), int)
    while take.sum() < min(n, len(df)):  # the rest in proportion to the classes' sizes
        room = counts - take
        take[np.argmax(np.where(room > 0, counts / (take + 1), -1))] += 1
    rows = []
    for name, k in zip(names, take):
        pos = np.flatnonzero(cls == name)
        rows += list(pos[np.unique(np.linspace(0, len(pos) - 1, k).round().astype(int))]) if k else []
    return np.sort(np.asarray(rows, int))


def family_runs(family: str, n_scale: float = 1.0, root: pathlib.Path = ROOT):
    """(RunConfig of the family's first dataset, batched Params, table of the chosen rows) for one family."""
    from funnel_jax.analysis import load_dataset
    from funnel_jax.params import batch_axes
    from funnel_jax.sweep.plan import batch_params
    from funnel_jax.sweep.spec import parse_spec

    parts, tables, cfg = [], [], None
    for name, n in DATASETS[family]:
        path = root / "results" / name
        spec = parse_spec((path / "_spec.toml").read_text(), name)
        df = load_dataset(path)
        rows = df.iloc[_stratified(df, max(1, round(n * n_scale)))]
        cfg = cfg or spec.cfg
        p = batch_params(spec, rows)
        k = len(rows)
        parts.append(jax.tree_util.tree_map(lambda a, ax: np.broadcast_to(np.asarray(a, float), (k,) + np.shape(a))
                                            if ax is None else np.asarray(a, float), p, batch_axes(p)))
        t = rows[["_run_id", *spec.columns, "violated", "diverged", "converged"]].copy()
        t.insert(0, "dataset", name)
        tables.append(t)
    import pandas as pd

    def merge(*leaves):
        a = np.concatenate(leaves)
        return a[0] if np.all(a == a[:1]) else a  # a value shared by every run stays unbatched

    return cfg, jax.tree_util.tree_map(merge, *parts), pd.concat(tables, ignore_index=True)


# ---- the errors ----

def _rel(a: np.ndarray, b: np.ndarray, floor: float) -> np.ndarray:
    return np.abs(a - b) / np.maximum(np.abs(b), floor)


def errors(res: dict, ref: dict, t_floor: float = T_FLOOR) -> dict:
    """The errors of one method's summary ``res`` against the reference's (module doc)."""
    out: dict = {}
    same = np.ones(len(ref["diverged"]), bool)
    for k in ("violated", "diverged", "converged"):
        eq = np.asarray(res[k], bool) == np.asarray(ref[k], bool)
        out[f"{k}_equal"] = float(eq.mean())
        same &= eq
    out["verdicts_equal"] = float(same.mean())
    for k in ("first_violation_time", "divergence_time", "conv_time"):
        a, b = np.asarray(res[k], float), np.asarray(ref[k], float)
        both = np.isfinite(a) & np.isfinite(b)
        r = _rel(a[both], b[both], t_floor)
        out[f"{k}_n"] = int(both.sum())
        out[f"{k}_worst"] = float(r.max()) if r.size else None
        out[f"{k}_median"] = float(np.median(r)) if r.size else None
    live = ~np.asarray(res["diverged"], bool) & ~np.asarray(ref["diverged"], bool)
    d = np.hypot(res["x"] - ref["x"], res["y"] - ref["y"])[live]
    out["position_n"] = int(live.sum())
    out["position_worst_m"] = float(d.max()) if d.size else None
    r = _rel(np.asarray(res["max_ratio"], float)[live], np.asarray(ref["max_ratio"], float)[live], 1e-12)
    out["max_ratio_worst"] = float(r.max()) if r.size else None
    times = [out[f"{k}_worst"] for k in ("first_violation_time", "divergence_time", "conv_time")]
    out["time_worst"] = max([t for t in times if t is not None], default=0.0)
    out["map_accuracy"] = bool(out["verdicts_equal"] == 1.0 and out["time_worst"] <= MAP_TIME_RTOL)
    return out


# ---- the bench ----

def estimated_s(points: list[dict], family: str, kind: str, name: str, repeats: int) -> float:
    """Seconds the method's next setting will take: its last measured setting's compile + repeats × wall (0 if none).

    The settings of a method run from the loosest to the tightest, so this is a lower bound (Kvaerno5 took
    237 s a call at rtol 1e-3 and as long at 1e-5, both at max_steps).
    """
    done = [p for p in points if p["family"] == family and p["kind"] == kind and p["method"] == name and "wall_s" in p]
    return done[-1]["compile_s"] + repeats * done[-1]["wall_s"] if done else 0.0


def _config(base, tf: float, kind: str, name: str, setting):
    cfg = base.replace(tf=tf, log_interval=tf, norm_times=(), dt=1e-3, integrator="euler", step_control=None)
    if kind == "fixed":
        return cfg.replace(integrator=name, dt=setting)
    if kind == "pi":
        ctl = (base.step_control or PIController()).replace(rtol=setting, atol=setting * 1e-2, max_steps=MAX_STEPS)
        return cfg.replace(integrator=name, step_control=ctl)
    return cfg.replace(integrator="rk4")  # diffrax: only the field's settings and the first trial step cfg.dt matter


def _measure(kind, name, setting, cfg, params, repeats: int, log) -> tuple[dict, float, float]:
    prog_setting = (name, setting, setting * 1e-2) if kind == "diffrax" else None
    run, compile_s = program(kind, cfg, params, prog_setting, MAX_STEPS)
    walls, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = run()
        walls.append(time.perf_counter() - t0)
    log(f"  {label(kind, name, setting)}: compile {compile_s:.1f} s, warm {min(walls):.3g} s")
    return res, compile_s, min(walls)


def run(out_dir="results/bench", log: Callable[[str], None] = print, quick: bool = False, tf: float | None = None,
        ref_dt: float | None = None, repeats: int = 2, budget_s: float = 2400.0, families=("paper", "lookahead"),
        only: tuple[str, ...] | None = None):
    """Run the bench and write out_dir/work_precision.{json,md,png}; returns the md's path.

    quick: a few runs, a 0.1 s horizon, Euler and RK4 at 1 ms against RK4 at 0.5 ms (a smoke test).
    tf: the horizon, s (default :data:`TF`; quick 0.1). ref_dt: the reference's RK4 step (default
    :data:`REF_DT`; quick 5e-4). budget_s: no method starts that would end after this many seconds,
    judged by what its previous setting in the family took (:func:`estimated_s`; the ones left are
    listed as skipped). families: the controller families (keys of :data:`DATASETS`). only: the
    methods to run, by name (euler, rk4, bosh3, tsit5, ros23, Tsit5, Dopri5, Kvaerno5; None = all).
    """
    from funnel_jax.bench import work_precision_report as report

    check_selection(families, only)
    tf = tf if tf is not None else (0.1 if quick else TF)
    ref_dt = ref_dt if ref_dt is not None else (5e-4 if quick else REF_DT)
    start = time.perf_counter()
    doc = {"machine": machine(), "tf": tf, "ref_dt": ref_dt, "repeats": repeats, "grid_dt": GRID_DT,
           "t_floor": T_FLOOR, "map_time_rtol": MAP_TIME_RTOL, "quick": quick, "budget_s": budget_s,
           "families": {}, "points": [], "skipped": [],
           "families_asked": list(families) if tuple(families) != tuple(DATASETS) else None,
           "only": list(only) if only else None}
    state = {}
    # the references first, then the methods in turn for every family (a budget cut hits all alike)
    for fam in families:
        base, params, table = family_runs(fam, 0.125 if quick else 1.0)
        n = len(table)
        log(f"{fam}: {n} runs, tf {tf:g} s; reference RK4 {ref_dt * 1e3:g} ms")
        refs = {}
        for dt in (ref_dt, 2 * ref_dt):
            cfg = _config(base, tf, "fixed", "rk4", dt)
            res, c, w = _measure("fixed", "rk4", dt, cfg, params, 1, log)
            refs[dt] = (res, c, w, cfg.n_steps)
        ref = refs[ref_dt][0]
        conv = errors(refs[2 * ref_dt][0], ref)
        outcome = {k: int(np.sum(ref[k])) for k in ("violated", "diverged", "converged")}
        doc["families"][fam] = {
            "n_runs": n, "runs": table.to_dict("records"), "reference": {
                "method": f"rk4 {ref_dt * 1e3:g} ms", "wall_s": refs[ref_dt][2], "compile_s": refs[ref_dt][1],
                "steps": refs[ref_dt][3], "run_steps_per_s": n * refs[ref_dt][3] / refs[ref_dt][2],
                "coarser": f"rk4 {2 * ref_dt * 1e3:g} ms", "coarser_wall_s": refs[2 * ref_dt][2],
                "coarser_errors": conv}, "reference_outcomes": outcome,
            "base": {"controller": base.controller, "plant": base.plant, "scenario": base.scenario,
                     "current_layout": base.current_layout, "dtype": base.dtype},
            "reference_summary": {k: np.asarray(v).tolist() for k, v in ref.items()}}
        log(f"  reference outcomes {outcome}; against the coarser level: verdicts {conv['verdicts_equal']:.3f} equal, "
            f"worst time {conv['time_worst']:.2e}, position {conv['position_worst_m']}")
        state[fam] = (base, params, ref)
    queue = [(i, fam, m) for fam in families for i, m in enumerate(methods(fam, quick)) if only is None or m[1] in only]
    for _, fam, (kind, name, setting) in sorted(queue, key=lambda q: q[0]):
        base, params, ref = state[fam]
        point = {"family": fam, "kind": kind, "method": name, "setting": setting, "label": label(kind, name, setting)}
        elapsed, est = time.perf_counter() - start, estimated_s(doc["points"], fam, kind, name, repeats)
        if elapsed + est > budget_s:
            doc["skipped"].append(point)
            log(f"  {fam} {point['label']}: skipped (budget {budget_s:g} s: {elapsed:.0f} s spent"
                + (f", its previous setting took {est:.0f} s)" if est else ")"))
            continue
        log(f"{fam}:")
        cfg = _config(base, tf, kind, name, setting)
        try:
            res, c, w = _measure(kind, name, setting, cfg, params, repeats, log)
        except Exception as e:  # a method that fails is a result too
            point.update(error=f"{type(e).__name__}: {e}"[:400])
            doc["points"].append(point)
            log(f"  {point['label']}: failed: {point['error']}")
            continue
        steps = np.asarray(res["steps"], float)
        point.update(wall_s=w, compile_s=c, steps_mean=float(steps.mean()), steps_max=float(steps.max()),
                     errors=errors(res, ref))
        if "status" in res:
            point["status_counts"] = {str(int(s)): int(k)
                                      for s, k in zip(*np.unique(res["status"], return_counts=True))}
        doc["points"].append(point)
    doc["total_s"] = time.perf_counter() - start
    return report.write(doc, pathlib.Path(out_dir), log)

