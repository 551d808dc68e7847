"""Writing the report: a dataset's result from its judged sample, and the markdown of the JSON document.

:func:`assess` turns a :class:`~funnel_jax.study.precision.sample.Job` into its entry of the JSON (one
record per sampled row with its committed values, truth and confirmation, and the dataset's fraction right);
:func:`markdown` writes the report's markdown from that document, so that the report can be
written again from the JSON alone. :func:`outputs` names the two files; :func:`stale` tells an entry
whose dataset has been made again since.
"""
from __future__ import annotations

import json
import math
import os
import pathlib
from collections.abc import Mapping, Sequence

import numpy as np

from funnel_jax.study.precision.judge import (
    CONFIRM_RTOL,
    EVENT_OF,
    EVENT_TIMES,
    FLOOR,
    VERDICTS,
    as_arrays,
    fraction,
    judge,
    truth_config,
)
from funnel_jax.study.precision.sample import OUTCOMES, Job, confirm_subset


def report_stem(truth_output: str = "held", truth_switch: str = "stage") -> str:
    """The report's file name without suffix: ``verified_precision``, with ``_stagewise``, ``_located`` as apply."""
    return ("verified_precision" + ("" if truth_output == "held" else f"_{truth_output}")
            + ("" if truth_switch == "stage" else f"_{truth_switch}"))


def outputs(root: str | pathlib.Path, truth_output: str = "held",
                 truth_switch: str = "stage") -> tuple[pathlib.Path, pathlib.Path]:
    """The report's two files below the results root ``root``: (the markdown, the JSON) (:func:`report_stem`)."""
    stem = report_stem(truth_output, truth_switch)
    return pathlib.Path(root) / f"{stem}.md", pathlib.Path(root) / f"{stem}.json"


def _num(x):
    """A JSON-safe number: NaN and ±inf → None (None stays None)."""
    if x is None:
        return None
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    return x if math.isfinite(x) else None


def assess(job: Job) -> dict:
    """A dataset's result: one entry per sampled row with its truth, and the summary (needs every truth)."""
    rows, ids, committed = job.sample, job.ids, job.committed()
    done = [i in job.truth for i in ids]
    per_row = []
    j = job.judged()
    for r, i in enumerate(ids):
        e = {"run_id": i, "stratum": rows["stratum"].iloc[r],
             "committed": {k: _num(committed[k][r]) for k in VERDICTS + EVENT_TIMES},
             "truth": {k: _num(v) for k, v in job.truth[i].items()} if i in job.truth else None,
             "confirm": {k: _num(v) for k, v in job.confirm[i].items()} if i in job.confirm else None}
        if all(done):
            e["right"] = bool(j["right"][r])
            e["wrong"] = [k for k in VERDICTS + EVENT_TIMES if not j[k + "_ok"][r]]
            e["rel_err"] = {k: _num(j[k + "_rel_err"][r]) for k in EVENT_TIMES}
            e["tolerance_s"] = {k: _num(j[k + "_tol"][r]) for k in EVENT_TIMES}
        if i in job.truth and i in job.confirm:  # the truth's own error: dt / refine against dt / confirm_refine
            t, c = (as_arrays([x[i]], VERDICTS + EVENT_TIMES) for x in (job.truth, job.confirm))
            own = judge(t, c, job.dt / job.refine, rtol=CONFIRM_RTOL)
            e["truth_error"] = {k: _num(abs(t[k][0] - c[k][0])) if t[EVENT_OF[k]][0] and c[EVENT_OF[k]][0] else None
                                for k in EVENT_TIMES}
            e["truth_confirmed"] = bool(own["right"][0])
            mine = {k: v[r:r + 1] for k, v in committed.items()}
            e["right_against_confirm"] = bool(judge(mine, c, job.dt)["right"][0])
        per_row.append(e)
    cfg, output, switch = job.spec.cfg, job.truth_output, job.truth_switch
    out = {"spec_sha256": job.spec_sha256, "integration": integration_label(cfg),
           "truth": integration_label(truth_config(cfg, job.refine, output, switch)),
           "confirm": integration_label(truth_config(cfg, job.confirm_refine, output, switch)),
           "refine": job.refine, "confirm_refine": job.confirm_refine,
           "rows": job.n_rows, "verified": job.n_verified, "strata_verified": job.strata_verified,
           "sampled": len(ids), "sample_run_ids": ids, "confirm_run_ids": confirm_subset(job),
           "complete": bool(all(done)), "wall_s": round(job.wall_s, 1), "per_row": per_row}
    if all(done) and ids:
        k = int(j["right"].sum())
        rel = [x for e in per_row for x in e["rel_err"].values() if x is not None]
        out.update(right=k, **fraction(k, len(ids)), worst_rel_time_err=max(rel) if rel else None)
    return out


def integration_label(cfg) -> str:
    """A run's integration in words, e.g. "rk4 0.1 ms, stagewise thrusters" (the report's columns)."""
    stagewise = ", stagewise thrusters" if cfg.actuator_output == "stagewise" else ""
    located = ", located zone crossings" if cfg.current_switch == "located" else ""
    return f"{cfg.integrator} {cfg.dt * 1e3:g} ms{stagewise}{located}"


def machine_line() -> str:
    """A short name of this machine (CPU model, cores, JAX version) for callers without the bench's.

    The command passes funnel_jax.bench.timing.machine()'s line instead (a study never imports bench).
    """
    import platform

    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, JAX {jax.__version__}"


def _fmt_t(x) -> str:
    return "never" if x is None else f"{x:.4g} s"


def _fmt(x, spec: str = ".3g", none: str = "—") -> str:
    return none if x is None else format(x, spec)


def _calls(calls: Sequence[Mapping]) -> str:
    """`cmd` (12.3 min), then `cmd --resume` (4.5 min): the calls that made the report, in order."""
    return ", then ".join(f"`{c['command']}` ({c['wall_s'] / 60:.1f} min)" for c in calls)


def markdown(doc: dict) -> str:
    """The report's markdown from its JSON document (:func:`outputs`: the two files)."""
    s = doc["settings"]
    lines = ["# The precision of \"verified\": sampled verified rows against a finer RK4 step", "",
             f"Made by {_calls(doc['calls'])} (funnel_jax/study/precision/) on {doc['machine']}. The machine was "
             "shared with other work while it ran (the load average at the end of each call is in the JSON).", "",
             "## What is measured", "",
             f"For each dataset below `results/` with verification columns, up to {s['sample']} rows labelled "
             "*verified* are drawn at random (seed "
             f"{s['seed']}), stratified by verdict class ({' / '.join(OUTCOMES)}, each converged or not: "
             "every class once while the sample allows, the rest in proportion). Each is re-run with the dataset's "
             f"own spec (plant, controller, scenario, tf, norm_times, parameters), only the integration changed: RK4 "
             f"at dt / {s['refine']} is the **truth**; up to {s['confirm']} rows per dataset are also run at dt / "
             f"{s['confirm_refine']} (the *confirmation*: first the rows the truth calls wrong, then a stratified "
             "draw), "
             "and the difference is the truth's own error. A dataset whose own check is already that fine (dt / 5 or "
             "finer) gets a truth twice as fine as its finest check and a confirmation twice as fine again, so that no "
             "label is judged against the run that made it; the *truth* and *confirm* columns give each dataset's "
             "steps." + (
                 " On the sampled-loop datasets the truth's thrusters are **stagewise** (`actuator_output = "
                 "\"stagewise\"`): each RK4 stage sees the thrusters' output at its own time, the rate-limited lag "
                 "solved in closed form, where the datasets hold it over each step at its end value. The same model "
                 "as dt → 0, integrated at RK4's order instead of the held output's first order; "
                 f"`{report_stem()}.md` has the truth with held thrusters."
                 if s.get("truth_actuator_output", "held") == "stagewise" else "") + (
                 " Its zone crossings are **located** (`current_switch = \"located\"`): the current of Simulation A "
                 "jumps where the vessel crosses into another zone, and the truth locates each crossing and splits its "
                 "step there, where the datasets let each stage take its own zone (a jump integrated at first order, "
                 "an error of about 1e-6 m at each crossing that the loop amplifies). "
                 f"`{report_stem('stagewise')}.md` has the truth that integrates across the jumps."
                 if s.get("truth_current_switch", "stage") == "located" else ""), "",
             f"A row is **right** when its committed verdicts (violated, diverged, converged) equal the truth's and "
             f"each event time (first violation, divergence, convergence) is within max({s['time_rtol']:.0%} "
             f"|T_truth|, {s['time_atol_steps']:g} primary steps) of the truth's. An event time is compared where its "
             "verdict holds in both (a run that never converged has no convergence time). The relative time error "
             f"is |T − T_truth| / max(|T_truth|, {s['time_atol_steps']:g} steps / {s['time_rtol']:.0%}), so ≤ "
             f"{s['time_rtol']:.0%} exactly where a time passes. **Floor: ≥ {FLOOR:.0%} right per dataset**, "
             "judged on the fraction; the Wilson 95 % interval says how much a sample of this size "
             "can tell (with all of n right its lower bound is n / (n + 3.84): 0.76 for 12, and ≥ 0.95 needs 73).", ""]
    ds = doc["datasets"]
    done = {k: v for k, v in ds.items() if v.get("complete") and v.get("sampled")}
    lines += ["## Per dataset", "",
              "| dataset | integration | truth | rows | verified | sampled | right | fraction right | Wilson 95 % "
              "| worst rel. time error | floor ≥ 95 % "
              "| wrong rows: truth confirmed / not confirmed / not run at the confirm step |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in done.items():
        wrong_rows = [e for e in v["per_row"] if not e["right"]]
        checked = [e.get("truth_confirmed") for e in wrong_rows]
        split = (f"{checked.count(True)} / {checked.count(False)} / {checked.count(None)}" if wrong_rows else "—")
        lines.append(f"| {name}{' (**stale**)' if v.get('stale') else ''} | {v['integration']} | {v['truth']} | "
                     f"{v['rows']} | {v['verified']} | {v['sampled']} | "
                     f"{v['right']} | {v['fraction']:.1%} | [{v['wilson_low']:.2f}, {v['wilson_high']:.2f}] | "
                     f"{_fmt(v['worst_rel_time_err'], '.1%')} | {'met' if v['floor_met'] else '**not met**'} | "
                     f"{split} |")
    lines += ["", "*Floor* is judged against the truth (its step in the *truth* column), the floor's truth. The last "
                  "column says how far that truth holds where it calls a row wrong: *confirmed* where the confirmation "
                  "gives the same verdicts and times within 1 %; *not confirmed* where it does not, so that the row's "
                  "event time is not settled by either step (the judgement of that row is then open, and the label "
                  "*verified* claims a precision the run does not have at any step tried)."]
    if not done:
        lines.append("| (none finished yet) | | | | | | | | | | |")
    if done:
        k, n = sum(v["right"] for v in done.values()), sum(v["sampled"] for v in done.values())
        f = fraction(k, n)
        met = sum(bool(v["floor_met"]) for v in done.values())
        wrong_rows = [e for v in done.values() for e in v["per_row"] if not e["right"]]
        run20 = [e for e in wrong_rows if "truth_confirmed" in e]
        conf = [e for e in run20 if e["truth_confirmed"]]
        lines += ["", f"Of the {len(wrong_rows)} wrong rows, {len(run20)} were also run at the confirmation's step: "
                      f"{len(conf)} with the truth confirmed "
                      f"({sum(not e['right_against_confirm'] for e in conf)} of them "
                      f"wrong against the confirmation too), {len(run20) - len(conf)} where the confirmation "
                      f"moves the truth by more than 1 % or changes a verdict "
                      f"({sum(e['right_against_confirm'] for e in run20 if not e['truth_confirmed'])} of them right "
                      f"against the confirmation)."]
        lines += ["", f"All sampled rows together: {k} of {n} right ({f['fraction']:.1%}, Wilson 95 % "
                      f"[{f['wilson_low']:.2f}, {f['wilson_high']:.2f}]); the floor is met by {met} of {len(done)} "
                      "datasets. (The pooled figure weighs datasets by their sample, not by their size.)"]
    wrong = [(name, e) for name, v in done.items() for e in v["per_row"] if not e["right"]]
    lines += ["", "## The wrong rows", ""]
    if wrong:
        lines += ["| dataset | run id | stratum | quantity | committed | truth | tolerance | rel. error "
                  "| confirmation |", "|---|---|---|---|---|---|---|---|---|"]
        for name, e in wrong:
            for q in e["wrong"]:
                c, t, f = e["committed"][q], e["truth"][q], (e["confirm"] or {}).get(q, "not run")
                if q in VERDICTS:
                    lines.append(f"| {name} | {e['run_id']} | {e['stratum']} | {q} | {c} | {t} | | | {f} |")
                else:
                    has = e["confirm"] is not None and e["confirm"][EVENT_OF[q]]
                    f = _fmt_t(f if has else None) if e["confirm"] is not None else f
                    lines.append(f"| {name} | {e['run_id']} | {e['stratum']} | {q} | {_fmt_t(c)} | {_fmt_t(t)} | "
                                 f"{_fmt_t(e['tolerance_s'][q])} | {_fmt(e['rel_err'][q], '.1%')} | {f} |")
    else:
        lines.append("None.")
    lines += ["", "## The truth's own error", "",
              "The truth (dt / 10, or its column above) against the confirmation (dt / 20, or twice as fine as the "
              "truth) "
              f"on the subset; *confirmed*: verdicts equal and event times within max({CONFIRM_RTOL:.0%}, 2 of the "
              "truth's steps). *Right against the confirmation*: the criterion above with the confirmation as the "
              "truth.", "",
              "| dataset | confirm | rows run | truth confirmed | worst \\|T(truth) − T(confirm)\\| "
              "| right against the "
              "confirmation | right against the truth |", "|---|---|---|---|---|---|---|"]
    for name, v in done.items():
        conf = [e for e in v["per_row"] if "truth_confirmed" in e]
        if not conf:
            why = "budget" if v.get("confirm_not_run") else "none asked"
            lines.append(f"| {name} | {v['confirm']} | 0 ({why}) | | | | |")
            continue
        errs = [x for e in conf for x in e["truth_error"].values() if x is not None]
        lines.append(f"| {name} | {v['confirm']} | {len(conf)} | {sum(e['truth_confirmed'] for e in conf)} | "
                     f"{_fmt(max(errs) if errs else None, '.3g')} s | "
                     f"{sum(e['right_against_confirm'] for e in conf)} | "
                     f"{sum(e['right'] for e in conf)} |")
    confirmed = [(name, e) for name, v in done.items() for e in v["per_row"] if "truth_confirmed" in e]
    if confirmed:
        lines += ["", "Each row run at both (the rows the truth calls wrong come first in the subset):", "",
                  "| dataset | run id | right against the truth | right against the confirmation | truth confirmed | "
                  "first violation truth → confirmation | divergence | convergence |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, e in confirmed:
            cells = []
            for q in EVENT_TIMES:
                t, c = e["truth"][q], e["confirm"][q]
                ok_t, ok_c = e["truth"][EVENT_OF[q]], e["confirm"][EVENT_OF[q]]
                cells.append("never" if not (ok_t or ok_c) else
                             f"{_fmt_t(t if ok_t else None)} → {_fmt_t(c if ok_c else None)}")
            lines.append(f"| {name} | {e['run_id']} | {'yes' if e['right'] else 'no'} | "
                         f"{'yes' if e['right_against_confirm'] else 'no'} | "
                         f"{'yes' if e['truth_confirmed'] else '**no**'} | "
                         + " | ".join(cells) + " |")
    lines += ["", "## Sampled strata", "", "| dataset | verified rows per stratum | sampled per stratum |",
              "|---|---|---|"]
    for name, v in done.items():
        got: dict[str, int] = {}
        for e in v["per_row"]:
            got[e["stratum"]] = got.get(e["stratum"], 0) + 1
        lines.append(f"| {name} | " + "; ".join(f"{k}: {c}" for k, c in v["strata_verified"].items()) + " | "
                     + "; ".join(f"{k}: {c}" for k, c in sorted(got.items())) + " |")
    old_entries = {k: v["stale"] for k, v in done.items() if v.get("stale")}
    if old_entries:
        lines += ["", "## Stale entries", "", "Measured on a dataset that has been made again since; its figures "
                  "above are "
                  "of the earlier dataset:", ""] + [f"- **{k}**: {why}" for k, why in old_entries.items()]
    rest = {k: v for k, v in ds.items() if k not in done}
    if rest:
        lines += ["", "## Not in the table", ""]
        for name, v in rest.items():
            lines.append(f"- **{name}**: {v.get('left_out') or v.get('truth_not_run') or 'not finished'}")
    stem = report_stem(s.get("truth_actuator_output", "held"), s.get("truth_current_switch", "stage"))
    lines += ["", "Per-row numbers (committed, truth, confirmation, tolerances, relative errors): "
                  f"`results/{stem}.json`.",
              ""]
    return "\n".join(lines)


def stale(root: pathlib.Path, name: str, entry: Mapping) -> str | None:
    """Why a report entry no longer describes its dataset (made again from another spec since), or None.

    An entry is measured on the dataset of one spec (``spec_sha256``); a dataset re-made from a changed
    spec has other labels, so the entry's figures are of a dataset that no longer exists.
    """
    manifest = root / name / "_manifest.json"
    if "spec_sha256" not in entry or not manifest.exists():
        return None
    now = json.loads(manifest.read_text(encoding="utf-8")).get("spec_sha256", "")
    if now == entry["spec_sha256"]:
        return None
    return (f"the dataset was made again from another spec after this entry (spec sha256 {now[:12]}…, the entry's "
            f"{entry['spec_sha256'][:12]}…): re-run `funnel-jax study precision --datasets {name} --resume`")

