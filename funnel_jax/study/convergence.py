"""Convergence study: verdicts and event times of representative runs of each example sweep against dt.

For each sweep spec, :func:`representative` picks a few runs spread over its plan; each is simulated
with Euler and RK4 at a ladder of steps (:data:`LADDER`), and the finest RK4 step is the reference.
Sweeps with the same static settings run together in one batch (:func:`study_group`).
A chaos probe of the reference (initial state moved by 1e-10, funnel_jax.sim.verify.perturbed) gives
the reproducibility floor: where the loop is chaotic, no step brings event times closer to the
reference than the probe does, and only verdicts and statistics of times are meaningful.

``funnel-jax study convergence [OUT] [SPEC ...]`` writes the rows (one per run × scheme × step), the
table and the figure into OUT (:func:`outputs`; default results/convergence). This study chose the example
sweeps' integration (docs/guide/verification.md).
"""
from __future__ import annotations

import pathlib
import time

import numpy as np
import pandas as pd

from funnel_jax.sim.driver import run as run_rollout
from funnel_jax.sim.verify import EVENT_TIMES, VERDICTS, perturbed
from funnel_jax.sweep import parse_spec
from funnel_jax.sweep.plan import batch_params, plan_table
from funnel_jax.sweep.spec import segmented

LADDER = {"euler": (1e-3, 5e-4, 2.5e-4, 1.25e-4), "rk4": (2e-3, 1e-3, 5e-4, 2.5e-4)}
REFERENCE = ("rk4", 2.5e-4)
SPECS = ("paper_gains", "lookahead", "model_mismatch", "funnel_shape", "initial_conditions", "tuned_neighbourhood")
RTOL = 0.05  # the event-time tolerance of funnel_jax.sim.verify's default
ROWS, TABLE, FIGURE = "convergence.parquet", "convergence.md", "convergence.png"  # the files written into OUT


def outputs(out: str | pathlib.Path) -> tuple[pathlib.Path, pathlib.Path, pathlib.Path]:
    """The files the study writes into ``out``: (the rows, the table, the figure)."""
    out = pathlib.Path(out)
    return out / ROWS, out / TABLE, out / FIGURE


def representative(spec, k: int = 6) -> pd.DataFrame:
    """k runs of the plan at evenly spaced run ids (the first and the last included)."""
    plan = plan_table(spec)
    idx = np.unique(np.linspace(0, len(plan) - 1, min(k, len(plan))).round().astype(int))
    return plan.iloc[idx].reset_index(drop=True)


def join_params(params_list, sizes):
    """One batch of several batches' Params (every leaf broadcast to its batch, then concatenated).

    Args:
      params_list: Params of the same structure, each batched (or broadcast) over its own runs.
      sizes: the number of runs of each, in order.
    Returns:
      Params of sum(sizes) runs, every leaf batched; runs of several sweeps then share one driver call.
    """
    import jax
    import jax.numpy as jnp

    from funnel_jax.params import leaf_axes

    def full(p, n):
        leaves, treedef = jax.tree_util.tree_flatten(p)
        return [jnp.asarray(a) if ax == 0 else jnp.broadcast_to(jnp.asarray(a), (n,) + jnp.shape(a))
                for a, ax in zip(leaves, leaf_axes(p))], treedef

    parts = [full(p, n) for p, n in zip(params_list, sizes)]
    leaves = [jnp.concatenate(col) for col in zip(*(lv for lv, _ in parts))]
    return jax.tree_util.tree_unflatten(parts[0][1], leaves)


def _key(spec):
    """Specs whose runs can share a batch: the same static settings but for the norm times."""
    return spec.cfg.replace(norm_times=())


def study_group(specs, k: int = 6, log=print, ladder=None, reference=None) -> pd.DataFrame:
    """Rows of sweeps with the same static settings (``_key``), simulated together in one batch.

    Every representative run at every rung of ``ladder`` (default LADDER), plus the probe of the
    ``reference`` (default REFERENCE; it must be a rung of the ladder).
    """
    ladder, reference = ladder or LADDER, reference or REFERENCE
    picks = [representative(s, k).assign(sweep=s.name) for s in specs]
    params = join_params([batch_params(s, r) for s, r in zip(specs, picks)], [len(r) for r in picks])
    rows = pd.concat(picks, ignore_index=True)
    base, segments = segmented(specs[0].cfg)
    names = "+".join(s.name for s in specs)
    frames = []

    def one(cfg, p, label):
        t0 = time.perf_counter()
        m = run_rollout(p, cfg, segments=segments, stop_when_all_diverged=True).metrics
        out = rows.copy()
        for name in VERDICTS + EVENT_TIMES:
            out[name] = np.asarray(m[name])
        frames.append(out.assign(**label, wall_s=time.perf_counter() - t0))
        log(f"  {names}: {label['integrator']} dt = {label['dt'] * 1e3:g} ms{' probe' if label['probe'] else ''} "
            f"({frames[-1].wall_s.iloc[0]:.0f} s)")

    for scheme, dts in ladder.items():
        for dt in dts:
            one(base.replace(integrator=scheme, dt=dt), params, {"integrator": scheme, "dt": dt, "probe": False})
    one(base.replace(integrator=reference[0], dt=reference[1]), perturbed(params, 1e-10),
        {"integrator": reference[0], "dt": reference[1], "probe": True})
    return pd.concat(frames, ignore_index=True)


def against_reference(df: pd.DataFrame) -> pd.DataFrame:
    """Per sweep, scheme and step: verdicts agreeing with the reference, and event-time errors.

    Columns: ``verdicts_agree`` (fraction of runs whose three verdicts all equal the reference's),
    ``time_err_median`` / ``time_err_max`` (relative |T − T_ref| / T_ref over the events both have;
    an event only one of them has counts as a verdict change), ``converged`` (all verdicts agree and
    max error ≤ RTOL). The probe's row is the reproducibility floor.
    """
    out = []
    for sweep, d in df.groupby("sweep", sort=False):
        p = d[d.probe].iloc[0]  # the reference is the rung its probe was run at
        ref = d[(d.integrator == p["integrator"]) & (d["dt"] == p["dt"]) & ~d.probe].set_index("_run_id")
        for (scheme, dt, probe), g in d.groupby(["integrator", "dt", "probe"], sort=False):
            is_ref = scheme == p["integrator"] and dt == p["dt"] and not probe
            g = g.set_index("_run_id").loc[ref.index]
            agree = np.ones(len(g), bool)
            for v in VERDICTS:
                agree &= g[v].to_numpy(bool) == ref[v].to_numpy(bool)
            errs = []
            for t in EVENT_TIMES:
                a, b = g[t].to_numpy(float), ref[t].to_numpy(float)
                both = ~np.isnan(a) & ~np.isnan(b) & (b > 0)
                errs.append(np.abs(a[both] - b[both]) / b[both])
            e = np.concatenate(errs) if errs else np.array([])
            out.append({"sweep": sweep, "integrator": scheme, "dt_ms": dt * 1e3, "probe": bool(probe),
                        "reference": bool(is_ref),
                        "runs": len(g), "verdicts_agree": agree.mean(),
                        "time_err_median": float(np.median(e)) if e.size else np.nan,
                        "time_err_max": float(np.max(e)) if e.size else np.nan,
                        "wall_s": float(g.wall_s.iloc[0])})
    res = pd.DataFrame(out)
    res["converged"] = (res.verdicts_agree == 1.0) & ~(res.time_err_max > RTOL)
    return res


def table(res: pd.DataFrame, command: str) -> str:
    lines = ["# Convergence of verdicts and event times against the step", "",
             f"`{command}`. Representative runs of each example sweep (evenly spaced run ids of its plan), "
             "reference: the finest RK4 step of each sweep (the row marked *ref*; its own error is judged by the "
             "next coarser RK4 row). *verdicts agree*: fraction of runs "
             "whose violated / diverged / converged verdicts all equal the reference's; *time error*: "
             "|T − T_ref| / T_ref over the first-violation, divergence and convergence times both runs have. "
             "The *probe* row is the reference from an initial state moved by 1e-10: where its error is large "
             "the loop is chaotic and event times are reproducible only as statistics.", "",
             "| sweep | integrator | dt ms | runs | verdicts agree | time error median | time error max | "
             f"converged (≤ {RTOL:.0%}) | wall s |", "|---|---|---:|---:|---:|---:|---:|---|---:|"]
    for r in res.itertuples():
        name = "probe (of ref)" if r.probe else r.integrator + (" *ref*" if r.reference else "")
        lines.append(f"| {r.sweep} | {name} | {r.dt_ms:g} | {r.runs} | {r.verdicts_agree:.2f} | "
                     f"{r.time_err_median:.2e} | {r.time_err_max:.2e} | {'yes' if r.converged else 'no'} | "
                     f"{r.wall_s:.0f} |")
    return "\n".join(lines) + "\n"


FLOOR = 1e-5  # errors below are drawn at it (a probe that moves nothing, a run identical to the reference)


def figure(res: pd.DataFrame, path: pathlib.Path) -> None:
    from funnel_jax.analysis.plots import plt

    sweeps = list(dict.fromkeys(res.sweep))
    fig, axes = plt.subplots(1, len(sweeps), figsize=(3.6 * len(sweeps), 3.6), constrained_layout=True, squeeze=False)
    for ax, s in zip(axes[0], sweeps):
        d = res[res.sweep == s]
        for scheme, marker in (("euler", "o"), ("rk4", "s")):
            g = d[(d.integrator == scheme) & ~d.probe & ~d.reference]
            ax.loglog(g.dt_ms, np.maximum(g.time_err_max, FLOOR), marker + "-", label=f"{scheme} max")
            bad = g[g.verdicts_agree < 1]
            ax.scatter(bad.dt_ms, np.maximum(bad.time_err_max.fillna(1.0), FLOOR), s=120, facecolors="none",
                       edgecolors="r", zorder=3)
        p = d[d.probe]
        if len(p) and np.isfinite(p.time_err_max.iloc[0]):
            ax.axhline(max(p.time_err_max.iloc[0], FLOOR), color="k", ls=":", label="chaos probe (floor)")
        ax.axhline(RTOL, color="0.6", ls="--", label=f"{RTOL:.0%}")
        ax.set_title(s, fontsize=9)
        ax.set_xlabel("dt [ms]")
        ax.set_ylim(FLOOR / 2, 3.0)
        ax.set_xticks([0.125, 0.25, 0.5, 1, 2], ["⅛", "¼", "½", "1", "2"])
        ax.minorticks_off()
    axes[0][0].set_ylabel("max relative event-time error vs the finest RK4\n(red ring: a verdict differs)")
    axes[0][0].legend(fontsize=7)
    fig.savefig(path, dpi=110)


def run(out: str | pathlib.Path = "results/convergence", specs: list[str] | tuple[str, ...] = (), *,
        ladder: dict | None = None, reference: tuple[str, float] = REFERENCE, sources: list[str] | None = None,
        command: str = "funnel-jax study convergence", log=lambda s: print(s, flush=True)) -> int:
    """Run the study of ``specs`` (sweep names or spec paths; default :data:`SPECS`) into OUT, or, with
    ``sources``, report the rows of those files (:data:`ROWS` of earlier calls). ``command`` is named in the table."""
    from funnel_jax.sim.io import write_parquet_atomic

    ladder = dict(ladder or LADDER)
    if reference[1] not in ladder["rk4"]:
        ladder["rk4"] = tuple(ladder["rk4"]) + (reference[1],)
    out, names = pathlib.Path(out), list(specs) or SPECS
    out.mkdir(parents=True, exist_ok=True)
    if sources:
        df = pd.concat([pd.read_parquet(f) for f in sources], ignore_index=True)
        write_parquet_atomic(df, outputs(out)[0])
        return _report(df, out, command)
    parsed = []
    for name in names:
        path = pathlib.Path(name if name.endswith(".toml") else f"sweeps/{name}.toml")
        parsed.append(parse_spec(path.read_text(), default_name=path.stem))
    groups: dict = {}
    for spec in parsed:
        groups.setdefault(_key(spec), []).append(spec)
    frames = []
    for group in groups.values():
        log(f"{' + '.join(s.name for s in group)}: {group[0].cfg.tf:g} s")
        frames.append(study_group(group, log=log, ladder=ladder, reference=reference))
        df = pd.concat(frames, ignore_index=True)
        write_parquet_atomic(df, outputs(out)[0])  # finished groups survive an interrupt
    return _report(df, out, command)


def _report(df: pd.DataFrame, out: pathlib.Path, command: str) -> int:
    from funnel_jax.sim.io import write_text_atomic

    _, md, png = outputs(out)
    res = against_reference(df)
    write_text_atomic(table(res, command.strip()), md)
    figure(res, png)
    print(md)
    return 0
