"""Work-precision bench outputs: work_precision.json (every point), .md (tables, headline), .png (error vs wall time).

All three are written atomically (a temporary file in the same folder, then os.replace).
"""
from __future__ import annotations

import json
import os
import pathlib
import tempfile

import numpy as np

FULL_TF = 1800.0  # s, the maps' horizon (paper_gains, lookahead_verified)
KINDS = (("verdicts", "1 − fraction of verdicts equal"), ("time_worst", "worst relative event-time error"),
         ("position_worst_m", "worst final-position error, m"),
         ("max_ratio_worst", "worst relative error of max |ξ|/ν"))


COLORS = {"euler": "tab:green", "rk4": "tab:red", "bosh3": "tab:purple", "tsit5": "tab:brown", "Tsit5": "tab:orange",
          "Dopri5": "tab:blue", "Kvaerno5": "tab:gray"}


def _plain(o):
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _atomic(path: pathlib.Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _clean(o):
    """NaN/inf → None everywhere (strict JSON)."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, (np.generic, np.ndarray)):
        return _clean(_plain(o))
    return o


def _f(v, fmt="{:.2e}") -> str:
    return "–" if v is None else fmt.format(v)


def _err_value(p: dict, kind: str):
    e = p.get("errors")
    if e is None:
        return None
    return 1.0 - e["verdicts_equal"] if kind == "verdicts" else e[kind]


def headline(doc: dict, fam: str, strict: bool = False) -> dict:
    """Fastest project method and diffrax configuration at the maps' accuracy, and the speed-ups.

    strict: also max |ξ|/ν within the same relative tolerance (for a horizon without events).
    """
    pts = [p for p in doc["points"] if p["family"] == fam and "errors" in p]
    tol = doc["map_time_rtol"]
    ok = [p for p in pts if p["errors"]["map_accuracy"]
          and (not strict or (p["errors"]["max_ratio_worst"] or 0.0) <= tol)]
    own = min((p for p in ok if p["kind"] != "diffrax"), key=lambda p: p["wall_s"], default=None)
    dfx = min((p for p in ok if p["kind"] == "diffrax"), key=lambda p: p["wall_s"], default=None)
    rk4 = next((p for p in pts
                if p["kind"] == "fixed" and p["method"] == "rk4" and abs(p["setting"] - 1e-3) < 1e-12), None)
    # RK4 at the same accuracy: the cheapest RK4 step of the grid that reaches it (fixed steps, events on the step grid,
    # as the maps run today), so that the speed-up compares equal accuracy, not a faster but wrong RK4.
    rk4_ok = min((p for p in ok if p["kind"] == "fixed" and p["method"] == "rk4"), key=lambda p: p["wall_s"],
                 default=None)
    h = {"fastest_project": own and own["label"], "fastest_project_wall_s": own and own["wall_s"],
         "rk4_1ms_wall_s": rk4 and rk4["wall_s"], "rk4_1ms_at_map_accuracy": rk4 and rk4["errors"]["map_accuracy"],
         "rk4_at_accuracy": rk4_ok and rk4_ok["label"], "rk4_at_accuracy_wall_s": rk4_ok and rk4_ok["wall_s"],
         "fastest_diffrax": dfx and dfx["label"], "fastest_diffrax_wall_s": dfx and dfx["wall_s"]}
    h["speedup_over_rk4_1ms"] = rk4["wall_s"] / own["wall_s"] if own and rk4 else None
    h["speedup_over_rk4_at_accuracy"] = rk4_ok["wall_s"] / own["wall_s"] if own and rk4_ok else None
    h["speedup_over_diffrax"] = dfx["wall_s"] / own["wall_s"] if own and dfx else None
    return h


def _selection(doc: dict) -> str:
    """The command's --families / --methods, when the bench ran a subset."""
    out = ""
    if doc.get("families_asked"):
        out += " --families " + " ".join(doc["families_asked"])
    if doc.get("only"):
        out += " --methods " + " ".join(doc["only"])
    return out


def _devices_line(machine: dict) -> str:
    devs = machine.get("jax_devices") or []
    if len(devs) < 2:
        return "- Devices: every method on one JAX device."
    return (f"- Devices: {len(devs)} JAX devices ({', '.join(devs)}); every method's batch is split over them (its "
            "program per device on its share of the runs, shard_map; diffrax's vmapped solve too), except ros23 and "
            "diffrax's Kvaerno5, which run on one (funnel_jax.sim.solvers.rosenbrock, Solver.splittable: an LU inside "
            "the loop hung when split).")


def _md(doc: dict) -> str:
    m = doc["machine"]
    L = ["# Work–precision: error against the reference over warm wall time", "",
         f"Made by `funnel-jax bench --work-precision{_selection(doc)}` (funnel_jax/bench/work_precision.py) on "
         f"{m['cpu']}, {m['cores']} cores, {m['simd_f64_lanes']} float64 SIMD lanes, JAX {m['jax']}"
         f"{', quick mode (a smoke test, not a result)' if doc['quick'] else ''}. "
         f"Wall times vary between runs of this bench (±30 % was seen on a machine shared with other work).", ""]
    fams = doc["families"]
    L += ["## Sizes", "",
          "- Runs: " + ", ".join(f"{f} {v['n_runs']}" for f, v in fams.items())
          + " (one batch and one curve per controller "
          "family), taken from results/paper_gains (paper) and results/lookahead_verified + "
          "results/initial_conditions_verified (lookahead), stratified over each dataset's verdicts; the rows are "
          "listed in work_precision.json (`families.*.runs`).",
          f"- Horizon: tf = {doc['tf']:g} s of Simulation A from t = 0 (the datasets use 1800 s and 200 s; see below).",
          f"- Reference: RK4 at {doc['ref_dt'] * 1e3:g} ms, checked against RK4 at {2 * doc['ref_dt'] * 1e3:g} ms.",
          f"- Timing: warm, best of {doc['repeats']} calls of the compiled program; compile time (ahead-of-time "
          f"`lower().compile()`) apart. Whole bench {doc['total_s']:.0f} s (budget {doc['budget_s']:g} s: no "
          "method starts that its previous setting's time says would end after it).",
          _devices_line(m),
          "- Tolerances of the error-controlled methods: atol = 1e-2 · rtol; first trial step 1 ms; diffrax steps "
          "also land on the scenario's switch times inside the horizon (PIDController jump_ts).", ""]
    L += ["## Reference and horizon", ""]
    for f, v in fams.items():
        r = v["reference"]
        full = v["n_runs"] * (FULL_TF / doc["ref_dt"]) / r["run_steps_per_s"]
        c = r["coarser_errors"]
        L.append(f"- **{f}**: {r['method']} took {r['wall_s']:.1f} s for {v['n_runs']} runs × {doc['tf']:g} s "
                 f"({r['run_steps_per_s']:.3g} run-steps/s, compile {r['compile_s']:.1f} s): over the full 1800 s it "
                 f"would take ≈ {full / 3600:.1f} h, hence the shorter horizon. Against {r['coarser']}: verdicts "
                 f"{c['verdicts_equal']:.3f} equal, worst event-time error {c['time_worst']:.2e}, final position "
                 f"{_f(c['position_worst_m'])} m, max |ξ|/ν {_f(c['max_ratio_worst'])}. Reference outcomes in "
                 f"[0, {doc['tf']:g}] s: {v['reference_outcomes']} of {v['n_runs']}.")
    L += ["", "Errors smaller than the reference's own difference to its coarser level (above) are not resolved by "
          "this reference.", "",
          "Events are compared only where both the method and the reference have them (the verdicts count the "
          "rest). Relative time errors are |T − T_ref| / max(|T_ref|, "
          f"{doc['t_floor']:g} s), so that ≤ 1 % is the maps' verification rule max(1 % |T|, 2 steps of 1 ms). "
          "Final position and max |ξ|/ν: over the runs neither diverged.", ""]
    L += ["## Headline: the accuracy the maps need", "",
          "\"The accuracy the maps need\": all verdicts equal to the reference's and every event time within 1 %.", ""]
    for f, strict in [(f, st) for f in fams for st in (False, True)]:
        h = headline(doc, f, strict)
        out = fams[f]["reference_outcomes"]
        what = f"{f}, also max |ξ|/ν within 1 %" if strict else f
        if not strict and not any(out.values()):
            L.append(f"- **{f}**: the reference has no violation, divergence or convergence in [0, {doc['tf']:g}] s, "
                     "so this criterion is met by any method whose runs stay finite and inside; the next line adds "
                     "max |ξ|/ν within 1 %, which does tell the methods apart.")
        if h["fastest_project"] is None:
            L.append(f"- **{what}**: no method of the project reached it in this run.")
            continue
        s = (f"- **{what}**: fastest project method **{h['fastest_project']}** ({h['fastest_project_wall_s']:.3g} s); "
             f"RK4 at 1 ms {_f(h['rk4_1ms_wall_s'], '{:.3g}')} s "
             f"({'at' if h['rk4_1ms_at_map_accuracy'] else 'not at'} map accuracy), speed-up "
             f"{_f(h['speedup_over_rk4_1ms'], '{:.2f}')}×; ")
        s += (f"the cheapest RK4 at that accuracy **{h['rk4_at_accuracy']}** ({h['rk4_at_accuracy_wall_s']:.3g} s), "
              f"speed-up {_f(h['speedup_over_rk4_at_accuracy'], '{:.2f}')}×; " if h["rk4_at_accuracy"] else
              "no RK4 step of the grid reached it; ")
        s += (f"fastest diffrax configuration at that accuracy **{h['fastest_diffrax']}** "
              f"({h['fastest_diffrax_wall_s']:.3g} s), speed-up {_f(h['speedup_over_diffrax'], '{:.2f}')}×."
              if h["fastest_diffrax"] else "no diffrax configuration reached it.")
        for base, x in (("RK4 at 1 ms", h["speedup_over_rk4_1ms"]),
                        ("RK4 at that accuracy", h["speedup_over_rk4_at_accuracy"]),
                        ("diffrax", h["speedup_over_diffrax"])):
            if x is not None:
                s += f" ≥ 3× over {base}: **{'met' if x >= 3 else 'not met'}**."
        L.append(s)
    L += [""]
    for f in fams:
        L += [f"## {f}", "",
              "| method | wall s | compile s | steps mean / max | verdicts equal | "
              "first violation worst / median (n) | divergence worst / median (n) | convergence worst / median (n) | "
              "max \\|ξ\\|/ν worst | position worst m | map accuracy | status |",
              "|---|---:|---:|---|---:|---|---|---|---:|---:|---|---|"]
        for p in sorted((p for p in doc["points"] if p["family"] == f),
                        key=lambda p: (p["kind"], p["method"], -p["setting"])):
            if "error" in p:
                L.append(f"| {p['label']} | failed: {p['error'][:120]} |||||||||||")
                continue
            e = p["errors"]

            def t(k):
                return f"{_f(e[k + '_worst'])} / {_f(e[k + '_median'])} ({e[k + '_n']})"

            st = ", ".join(f"{k}: {v}" for k, v in p.get("status_counts", {}).items())
            L.append(f"| {p['label']} | {p['wall_s']:.3g} | {p['compile_s']:.1f} | {p['steps_mean']:.0f} / "
                     f"{p['steps_max']:.0f} | {e['verdicts_equal']:.3f} | {t('first_violation_time')} | "
                     f"{t('divergence_time')} | {t('conv_time')} | {_f(e['max_ratio_worst'])} | "
                     f"{_f(e['position_worst_m'])} | {'yes' if e['map_accuracy'] else 'no'} | {st} |")
        L.append("")
    stopped = [f"{p['family']} {p['label']} "
               f"({', '.join(f'{v} at status {k}' for k, v in p['status_counts'].items() if k != '0')})"
               for p in doc["points"] if any(k != "0" for k in p.get("status_counts", {}))]
    if stopped:
        L += ["Error-controlled points with runs that stopped early (the project's status 1: the step would have to "
              "shrink below dtmin = 1e-9 s, 2: max_steps; diffrax's RESULTS code 1: max_steps reached) — their "
              "metrics cover only [0, t_stop], which is what moves their convergence times and positions: "
              + "; ".join(stopped) + ".", ""]
    if doc["skipped"]:
        L += ["Skipped (the budget was spent): " + ", ".join(f"{p['family']} {p['label']}" for p in doc["skipped"]), ""]
    L += ["## What diffrax is compared on", "",
          "diffrax integrates the project's own field (`closed_loop` as an ODETerm on the SimState pytree, vmapped "
          "over the runs, `ForwardMode` adjoint, an Event that stops a run at max |x_j| ≥ blowup). It has no hook for "
          "the project's per-step metrics, so its dense output is sampled every "
          f"{doc['grid_dt'] * 1e3:g} ms (SaveAt ts) and the project's accumulators (funnel_jax.sim.metrics) are "
          "folded over the samples: max |ξ|/ν and the verdicts are those of the samples (a violation shorter than "
          "the spacing between samples can be missed), the first violation and the convergence crossing are "
          "located between samples on the cubic Hermite interpolant of ξ, ξ̇ (as the project's adaptive rollout "
          "does inside its steps), and the divergence time is the first sample after diffrax stopped (event, or "
          "a failed solve: status ≠ 0 in the table is diffrax's RESULTS code), so it is quantised to the sample "
          "spacing. The sampling and the metric fold are inside the timed program. Compared on everything in the "
          "table; the integrals (IAE, effort, time outside) are not compared for any method. diffrax's error norm "
          "is its default RMS over all state components, as the project's (HNW I §II.4), and its PIDController "
          "runs with its defaults (pcoeff 0, icoeff 1: an integral controller, safety 0.9, factors [0.2, 10]), the "
          "project's with Gustafsson's PI gains β1, β2 = 0.7, 0.4. The project's fixed-step rollouts fold their "
          "metrics at every step (event times on the step grid); its adaptive rollout locates the first violation "
          "and the convergence crossing inside its steps and the divergence on the Hermite interpolant.", ""]
    return "\n".join(L)


def _png(doc: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fams = list(doc["families"])
    fig, axes = plt.subplots(len(fams), len(KINDS), figsize=(4.2 * len(KINDS), 3.6 * len(fams)), squeeze=False)
    for i, f in enumerate(fams):
        pts = [p for p in doc["points"] if p["family"] == f and "errors" in p]
        curves = sorted({(p["kind"], p["method"]) for p in pts})
        for j, (kind, title) in enumerate(KINDS):
            ax = axes[i][j]
            for c in curves:
                cp = sorted((p for p in pts if (p["kind"], p["method"]) == c), key=lambda p: p["wall_s"])
                w = [p["wall_s"] for p in cp]
                v = [_err_value(p, kind) for p in cp]
                v = [1e-16 if x is None or x == 0 else x for x in v]  # zero (or nothing to compare) drawn at 1e-16
                ax.plot(w, v, "o-" if c[0] != "diffrax" else "s--", color=COLORS.get(c[1]),
                        label=f"{'diffrax ' if c[0] == 'diffrax' else ''}{c[1]}")
            if kind == "time_worst":
                ax.axhline(doc["map_time_rtol"], color="grey", lw=0.8, ls=":")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("warm wall time, s")
            ax.set_title(f"{f}: {title}", fontsize=9)
            if j == 0:
                ax.legend(fontsize=7)
    fig.suptitle(f"Work–precision, {doc['machine']['cpu']}, tf = {doc['tf']:g} s (1e-16 = no error)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=110)
    plt.close(fig)


def write(doc: dict, out: pathlib.Path, log=print) -> pathlib.Path:
    """work_precision.{json,md,png} in ``out``; returns the md's path."""
    doc = dict(doc, headline={f: headline(doc, f) for f in doc["families"]},
               headline_strict={f: headline(doc, f, True) for f in doc["families"]})
    doc = _clean(json.loads(json.dumps(doc, default=_plain)))
    md = out / "work_precision.md"

    def text(s):
        return lambda tmp: pathlib.Path(tmp).write_text(s)

    _atomic(out / "work_precision.json", text(json.dumps(doc, indent=1, allow_nan=False)))
    _atomic(out / "work_precision.png", lambda tmp: _png(doc, tmp))
    _atomic(md, text(_md(doc)))
    log(f"wrote {md} (and .json, .png)")
    return md
