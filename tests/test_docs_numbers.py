"""Every number the README and docs/ quote from a committed dataset is that dataset's.

Each test recomputes a number from the datasets under results/ (parquet chunks read with
``load_dataset``, CSV and JSON tables; no simulation), finds the sentence that quotes it by a short
anchor unique in its file, reads the number there with a regular expression and compares it at the
precision it is written with. A dataset made again with other numbers fails here until its sentences
are restated.
"""
from __future__ import annotations

import functools
import json
import math
import pathlib
import re

import numpy as np
import pandas as pd
import pytest
from helpers import written

from funnel_jax.sweep import load_dataset

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
NUM = r"(\d+(?:\.\d+)?)"  # a number as the docs write it
DASH = "[–-]"  # a range's dash


# ---- reading the docs -------------------------------------------------------------------------------------




def same(what: str, value: float, scale: float = 1.0) -> None:
    """The written number ``what`` is ``value × scale`` rounded to the digits it is written with."""
    digits = len(what.split(".")[1]) if "." in what else 0
    assert f"{value * scale:.{digits}f}" == what, f"written {what}, the data say {value * scale:.{digits + 2}f}"


def says(name: str, anchor: str, pattern: str, *values: float, scale: float = 1.0, length: int = 400) -> None:
    """Each group of ``pattern`` after ``anchor`` is the matching value of ``values`` (× scale) as written."""
    got = written(name, anchor, pattern, length)
    assert len(got) == len(values), (got, values)
    for w, v in zip(got, values):
        same(w, v, scale)


def table_rows(name: str, header_start: str) -> list[list[str]]:
    """The body rows of the markdown table whose header line starts with ``header_start``, cells stripped."""
    lines = (ROOT / name).read_text(encoding="utf-8").splitlines()
    starts = [i for i, ln in enumerate(lines) if ln.startswith(header_start)]
    assert len(starts) == 1, f"{name}: {len(starts)} tables start with {header_start!r}"
    rows = []
    for ln in lines[starts[0] + 2:]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip().strip("|").split("|")])
    return rows


# ---- reading the data -------------------------------------------------------------------------------------


@functools.cache
def ds(name: str) -> pd.DataFrame:
    return load_dataset(RESULTS / name)


def safe(df: pd.DataFrame, level: str = "") -> pd.Series:
    """Neither left the funnel nor diverged, at the primary ('') or a check ('fine_', 'finer_')."""
    return ~df[level + "violated"].astype(bool) & ~df[level + "diverged"].astype(bool)


def verdicts_kept(df: pd.DataFrame) -> pd.Series:
    """The verdicts survive the finer step and the probes (analysis.verdicts_verified, written out)."""
    ok = ~df.verdict_changed.astype(bool)
    for t in ("first_violation_time", "divergence_time"):
        ok &= ~np.isinf(df[f"chaos_{t}_shift"].astype(float))
    return ok


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of k successes in n trials (95 %)."""
    p = k / n
    mid, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (mid - half) / (1 + z * z / n), (mid + half) / (1 + z * z / n)


def xi1_minus_l(df: pd.DataFrame) -> pd.Series:
    """ξ1(0) − L = x0 cos ψ0 + y0 sin ψ0 exactly, for headings that are multiples of π/2 (p_d(0) = 0)."""
    quarter = np.round(df.psi0 / (np.pi / 2)).astype(int) % 4
    assert np.allclose(df.psi0 % (np.pi / 2), 0) | np.allclose(df.psi0 % (np.pi / 2), np.pi / 2)
    c, s = np.array([1, 0, -1, 0])[quarter], np.array([0, 1, 0, -1])[quarter]
    return c * df.x0 + s * df.y0


def xi1_float(df: pd.DataFrame, lookahead: float = 1.0) -> pd.Series:
    """ξ1(0) as floating point computes it: Rᵀ(p + L(cos ψ, sin ψ) − p_d(0)), eq (8) at the look-ahead point."""
    c, s = np.cos(df.psi0), np.sin(df.psi0)
    return c * (df.x0 + lookahead * c) + s * (df.y0 + lookahead * s)


# ---- README.md and docs/index.md --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["README.md", "docs/index.md"])
def test_the_headline_figure_caption_gives_the_verified_share_of_paper_gains(name):
    df = ds("paper_gains")
    assert df.diverged.all() and df.fine_diverged.all() and not safe(df).any()  # "no pair is safe, all diverge"
    says(name, "256 gain pairs around Table 2 over", r"\((\d+) of (\d+) verified", df.verified.sum(), len(df))


def test_readme_paper_gains_divergence_ranges():
    df = ds("paper_gains")
    quarter = df[df.rungs == 3]  # the runs that climbed to 0.25 ms
    assert (quarter.finest_dt == 0.25e-3).all()
    says("README.md", "with every one of 256 gain pairs around them",
         rf"\({NUM}{DASH}{NUM} s at RK4 1 ms, {NUM}{DASH}{NUM} s at 0.25 ms",
         df.divergence_time.min(), df.divergence_time.max(), quarter.finest_divergence_time.min(),
         quarter.finest_divergence_time.max())


def test_simulation_a_vessel_times_at_the_converged_check():
    v = pd.read_csv(RESULTS / "paper" / "verified.csv").set_index(["plant", "controller"])
    says("README.md", "with Table 2's gains (at", rf"{NUM} s with RK4 at 0.25 ms",
         v.loc[("vessel", "paper"), "fine_divergence_time"])
    says("docs/results/maps.md", "| \"`no-funnel` diverges at 18.6 s\" |", rf"with RK4 at 0.25 ms at {NUM} s",
         v.loc[("vessel", "no-funnel"), "fine_divergence_time"])
    says("docs/results/maps.md", "On the vessel the convergence time is", rf"{NUM} s with RK4 against {NUM} s",
         v.loc[("vessel", "lookahead"), "fine_conv_time"], v.loc[("vessel", "lookahead"), "conv_time"])
    summary = pd.read_csv(RESULTS / "paper" / "summary.csv")
    end = summary[(summary.plant == "vessel") & (summary.controller == "lookahead")].err_norm_at_1800.item()
    says("README.md", "inside the funnel for the whole 1800 s, ending at", rf"{NUM} mm", end, scale=1e3)


def test_readme_lookahead_is_safe_from_l_03_for_every_mass_and_shape():
    df = ds("lookahead_verified")
    ok = df.groupby("lookahead").apply(lambda g: safe(g).all(), include_groups=False)
    first = min(L for L in ok.index if ok[ok.index >= L].all())  # from here on every L is safe at every k1
    says("README.md", "it is safe for every k1 ∈ [1, 64]", rf"from L ≈ {NUM} m on", first)
    assert safe(ds("model_mismatch_verified")).all() and safe(ds("funnel_shape_verified")).all()


def test_the_safe_set_rule_and_its_tie_in_the_readme():
    df = ds("initial_conditions_verified")
    e = xi1_minus_l(df)
    says("README.md", "over 200 s no start with ξ₁(0) ≤ L diverges",
         rf"\({NUM} of {NUM}, the {NUM} with ξ₁\(0\) = L exactly among them\), {NUM} of the {NUM} with ξ₁\(0\) > L do",
         (e <= 0).sum(), len(df), (e == 0).sum(), df.diverged[e > 0].sum(), (e > 0).sum())
    assert not df.diverged[e <= 0].any()


def test_readme_small_asv_design_and_table_2():
    cand = ds("asv_small_candidates")
    table2 = cand[(cand["k1[0]"] == 8.0) & (cand["beta_theta[0]"] == 20.0)]
    says("README.md", "only because the thrusters saturate (", rf"\({NUM} % of the 1800 s\)",
         (table2.time_saturated / 1800).median(), scale=100)
    d = ds("asv_small_design")
    k = int(safe(d).sum())
    says("README.md", "(Table 2: 20 / 8) it is safe in", rf"in {NUM} of {NUM} seeds", k, len(d))
    says("README.md", "over all 1800 s (P(safe) ≥", rf"≥ {NUM}, Wilson", wilson(k, len(d))[0])
    says("README.md", "Wilson 95 %) with a thruster saturated", rf"saturated {NUM} % of the time, every run verified",
         (d.time_saturated / 1800).median(), scale=100)
    assert d.verified.all()
    design = ds("laws_asv_small/eval_lookahead_design")
    says("README.md", "own start, though, and from only", rf"only {NUM} of {NUM} starts", safe(design).sum(),
         len(design))


def test_readme_every_law_at_its_tuned_gains():
    pid, look = ds("laws_asv_small/eval_pid_tuned"), ds("laws_asv_small/eval_lookahead_tuned")
    start = ds("laws_asv_small/eval_lookahead_start")
    says("README.md", "the look-ahead PID keeps", rf"keeps {NUM} of {NUM} starts", safe(pid).sum(), len(pid))
    says("README.md", "`lookahead` 36 (", rf"`lookahead` {NUM} \({NUM} at half the step; {NUM} at its untuned start\)",
         safe(look).sum(), safe(look, "fine_").sum(), safe(start).sum())
    for law in ("los", "paper"):
        assert safe(ds(f"laws_asv_small/eval_{law}_tuned")).sum() == 0  # "LOS guidance none", "the paper's law none"


def test_readme_otter_low_gains_over_1800_s():
    df = ds("otter_tuned_candidates")
    q, h = df[df.k1 == 0.25], df[df.k1 == 0.5]
    says("README.md", "With k1 = 0.25 the look-ahead law stays in for all 1800 s",
         rf"in all {NUM} gain sets tried, with k1 = 0.5 in {NUM} of {NUM}", safe(q).sum(), safe(h).sum(), len(h))
    assert safe(q).all() and len(q) == 16
    out = h[~safe(h)]
    says("README.md", "β_θ, leave the funnel at", rf"at {NUM} s and diverge at {NUM} and {NUM} s",
         out.first_violation_time.min(), *sorted(out.divergence_time))
    assert out.first_violation_time.max() == pytest.approx(out.first_violation_time.min(), abs=0.05)
    assert (out["beta_theta[0]"] == 20.0).all()


@functools.cache
def bench(machine: str = "") -> pd.DataFrame:
    doc = json.loads((RESULTS / "bench" / machine / "bench.json").read_text())
    return pd.DataFrame(doc["cases"])


def bench_ratios(b: pd.DataFrame, integrator: str, batch_min: int) -> np.ndarray:
    """funnel_jax float64 against the Numba prange peer of the same integrator and controller."""
    out = []
    for ctrl, g in b.groupby("controller"):
        peer = g[(g.impl == "numba-prange") & (g.integrator == integrator)].run_steps_per_s.max()
        me = g[(g.impl == "funnel_jax") & (g.integrator == integrator) & (g.dtype == "float64")
               & (g.batch >= batch_min)]
        out += list(me.run_steps_per_s / peer)
    return np.array(out)


def test_readme_and_performance_speed_from_the_bench():
    b = bench()
    jx = b[(b.impl == "funnel_jax") & (b.dtype == "float64") & (b.batch >= 1024)]
    euler, rk4 = jx[jx.integrator == "euler"], jx[jx.integrator == "rk4"]
    says("README.md", "a batch of ≥ 1024 runs steps at", rf"{NUM}{DASH}{NUM} × 10⁷ run-steps/s with Euler",
         euler.run_steps_per_s.min(), euler.run_steps_per_s.max(), scale=1e-7)
    says("docs/results/performance.md", "- **float64, batch ≥ 1024**:", rf"{NUM}{DASH}{NUM} × 10⁷ run-steps/s",
         euler.run_steps_per_s.min(), euler.run_steps_per_s.max(), scale=1e-7)
    r = bench_ratios(b, "euler", 1024)
    says("README.md", "run-steps/s with Euler,", rf"{NUM}{DASH}{NUM}× a Numba", r.min(), r.max())
    says("docs/index.md", "a float64 batch runs", rf"{NUM}{DASH}{NUM}× faster", r.min(), r.max())
    numpy = b[b.impl == "numpy-batch"].set_index("controller").run_steps_per_s
    vs_numpy = euler.run_steps_per_s.to_numpy() / numpy[euler.controller].to_numpy()
    says("README.md", "over the same batch and", rf"and {NUM}{DASH}{NUM}× vectorised", vs_numpy.min(), vs_numpy.max())
    says("README.md", "with RK4, the maps' integration,", rf"{NUM}{DASH}{NUM} × 10⁶, {NUM}{DASH}{NUM}×",
         rk4.run_steps_per_s.min() * 1e-6, rk4.run_steps_per_s.max() * 1e-6, *sorted(bench_ratios(b, "rk4", 1024)))
    amd = bench("amd-epyc")
    ea, ra = bench_ratios(amd, "euler", 1024), bench_ratios(amd, "rk4", 1024)
    says("README.md", "the lead over Numba is smaller:", rf"{NUM}{DASH}{NUM}× with Euler, {NUM}{DASH}{NUM}× with RK4",
         ea.min(), ea.max(), ra.min(), ra.max())


def test_gradient_costs_from_the_bench():
    cases = pd.DataFrame(json.loads((RESULTS / "bench" / "bench.json").read_text())["gradient"]["cases"])
    says("README.md", "a gradient of the tuning loss costs", rf"{NUM}{DASH}{NUM} s for 64 runs", cases.auto_s.min(),
         cases.auto_s.max())
    says("README.md", "for 64 runs × 10⁴ steps,", rf"{NUM}{DASH}{NUM}× faster than finite differences",
         cases.auto_speedup.min(), cases.auto_speedup.max())
    rows = table_rows("docs/results/performance.md", "| n parameters |")
    assert [int(r[0]) for r in rows] == cases.n_params.tolist()
    for r, (_, c) in zip(rows, cases.iterrows()):
        got = [re.findall(NUM, cell) for cell in r[1:]]
        assert r[1].startswith(c.auto_mode)
        for (t, x), (vt, vx) in zip(got[:3], [(c.auto_s, c.auto_speedup), (c.reverse_s, c.reverse_speedup),
                                             (c.forward_s, c.forward_speedup)]):
            same(t, vt)
            same(x, vx)
        same(got[3][0], c.fd_s)


# ---- docs/results/maps.md ---------------------------------------------------------------------------------


MAPS = "docs/results/maps.md"


def test_the_table_of_every_checked_dataset_is_the_data():
    rows = table_rows(MAPS, "| dataset | runs | verified (every check)")
    assert len(rows) == 21
    fractions = []
    for r in rows:
        df = ds(r[0].split("`")[1])
        st = df.verify_status.value_counts()
        n, v = len(df), int(df.verified.sum())
        fractions.append(v / n)
        assert int(r[1]) == n, r[0]
        assert r[2] == f"{v} ({100 * v / n:.1f}%)", r[0]
        assert [int(x) for x in r[3:7]] == [st.get("verdict changed", 0), st.get("chaotic", 0),
                                            st.get("time not converged", 0), st.get("time not settled", 0)], r[0]
        assert r[7] == f"{100 * (safe(df) == safe(df, 'fine_')).mean():.1f}%", r[0]
    says(MAPS, "A run that passes every check is *verified*; per dataset that is", rf"{NUM}{DASH}{NUM} % of the runs",
         min(fractions), max(fractions), scale=100)


def test_maps_paper_gains():
    df = ds("paper_gains")
    quarter = df[df.rungs == 3]  # the runs that climbed to 0.25 ms
    early = (df.finest_divergence_time - df.divergence_time) / df.finest_divergence_time
    says(MAPS, "- all 256 runs diverge at every step of the escalating check, at",
         rf"at {NUM}{DASH}{NUM} s \(median {NUM} s\) with RK4 at 1 ms,\s+{NUM}{DASH}{NUM} s \(median {NUM} s\) "
         rf"at 0.5 ms and {NUM}{DASH}{NUM} s \(median {NUM} s\) at 0.25 ms \(the {NUM} runs",
         df.divergence_time.min(), df.divergence_time.max(), df.divergence_time.median(),
         df.fine_divergence_time.min(), df.fine_divergence_time.max(), df.fine_divergence_time.median(),
         quarter.finest_divergence_time.min(), quarter.finest_divergence_time.max(),
         quarter.finest_divergence_time.median(), len(quarter), length=600)
    says(MAPS, "against each run's finest rung the 1 ms time is early by a median",
         rf"median {NUM} % and by up to {NUM} %, within\s+5 % in {NUM} %",
         early.median(), early.max(), (early.abs() <= 0.05).mean(), scale=100)
    first = df.loc[df.divergence_time.idxmin()]
    says(MAPS, "the shortest-lived pair is", rf"k1 = {NUM},\s+k2 = {NUM}", first.k1, first.k2)
    st = df.verify_status.value_counts()
    changed = (df.violated != df.fine_violated) | (df.violated != df.finest_violated)
    says(MAPS, "pass every check; the rest fail on the violated verdict",
         rf"in\s+{NUM} %: {NUM} % violate first at 1 ms, {NUM} % at 0.5 ms\)",
         changed.mean(), df.violated.mean(), df.fine_violated.mean(), scale=100)
    says(MAPS, "- 42 runs (", rf"{NUM} runs \({NUM} %\) pass every check", df.verified.sum(), df.verified.mean() * 100)
    says(MAPS, "are *time not settled* (", rf"settled\* \({NUM}: .* not converged to 5 % \({NUM}\),\s+or are chaotic "
         rf"\({NUM}\)", st["time not settled"], st["time not converged"], st["chaotic"], length=300)
    says(MAPS, "the last panel is the chattering", rf"median\s+{NUM} × 10⁸ N/s", df.tau_u_tv_rate.median(), scale=1e-8)
    lead = (df.divergence_time - df.first_violation_time)[df.violated]
    says(MAPS, "In the checked map", rf"map {NUM} % violate first at 1 ms, {NUM} % at 0.5 ms, a median {NUM} s",
         df.violated.mean() * 100, df.fine_violated.mean() * 100, lead.median())
    says(MAPS, "an Euler artifact: with RK4 at 1 ms no pair diverges before", rf"before {NUM} s",
         df.divergence_time.min())
    says(MAPS, "| \"divergence times from 0.012 to 721 s\" |", rf"{NUM}{DASH}{NUM} s \(not settled: at 0.25 ms "
         rf"{NUM}{DASH}{NUM} s\)", df.divergence_time.min(), df.divergence_time.max(),
         quarter.finest_divergence_time.min(), quarter.finest_divergence_time.max())
    assert df.diverged.all() and df.fine_diverged.all() and df.finest_diverged.all()
    unsettled = df.verify_status == "time not settled"  # its verdicts held at every rung, a time did not settle
    assert not df.time_settled[unsettled].any() and not changed[unsettled].any() and (df.rungs[unsettled] == 3).all()


def test_maps_safe_set_of_initial_conditions_with_its_tie():
    df = ds("initial_conditions_verified")
    e, inside, ok = xi1_minus_l(df), df._initially_inside, safe(df)
    below, tie, above = e < 0, e == 0, e > 0
    says(MAPS, "With ξ1(0) < L (", rf"\({NUM} starts\) no start diverges, and {NUM} of the {NUM} inside",
         below.sum(), (ok & inside)[below].sum(), inside[below].sum())
    says(MAPS, "with ξ1(0) > L,",
         rf"{NUM} of {NUM} starts diverge \({NUM} at the check\) and only {NUM} of {NUM} inside",
         df.diverged[above].sum(), above.sum(), df.fine_diverged[above].sum(), (ok & inside)[above].sum(),
         inside[above].sum())
    says(MAPS, "The tie is on the safe side: the", rf"the {NUM} starts with ξ1\(0\) = L exactly", tie.sum())
    says(MAPS, "do not diverge, and", rf"and {NUM} of the {NUM} inside the square are safe", (ok & inside)[tie].sum(),
         inside[tie].sum())
    assert not df.diverged[below | tie].any()
    f = xi1_float(df) < 1.0  # the rule as floating point evaluates it
    says(MAPS, "(Computed in floating point,", rf"puts {NUM} of the ties below L and {NUM} at or above it",
         (f & tie).sum(), (~f & tie).sum())
    says(MAPS, "at or above it: the split",
         rf"split {NUM} / {NUM} of the notebook, with {NUM} of {NUM} and {NUM} of {NUM}",
         f.sum(), (~f).sum(), (ok & inside)[f].sum(), inside[f].sum(), (ok & inside)[~f].sum(), inside[~f].sum())
    says(MAPS, "The safe / unsafe verdict is the same at 0.05 ms for", rf"for {NUM} of {NUM} runs",
         (ok == safe(df, "fine_")).sum(), len(df))


def test_maps_initial_conditions_what_did_not_survive():
    df = ds("initial_conditions_verified")
    e = xi1_minus_l(df)
    far = df.divergence_time < 1.0  # the starts that blow up at once at 0.5 ms
    assert (e[far] >= 30).all()
    says(MAPS, "Euler does that down to 0.25 ms. At RK4 0.5 ms",
         rf"{NUM} far starts \(ξ1\(0\) − L ≥ 30 m\) still blow up within {NUM} s", far.sum(),
         df.divergence_time[far].max())
    says(MAPS, "at 0.05 ms those survive", rf"survive {NUM}{DASH}{NUM} s", df.fine_divergence_time[far].min(),
         df.fine_divergence_time[far].max())
    later = df.diverged & ~far
    says(MAPS, "Most ξ1(0) > L starts do diverge, after", rf"after {NUM}{DASH}{NUM} s", df.divergence_time[later].min(),
         df.divergence_time[later].max())
    moved = later & (df.chaos_divergence_time_shift > 0.05 * df.divergence_time)
    says(MAPS, "the probe moves 16 of those", rf"moves {NUM} of those {NUM} divergence times by more than 5 % "
         rf"\(a median {NUM} s\)", moved.sum(), later.sum(), df.chaos_divergence_time_shift[moved].median())


def test_maps_lookahead_model_mismatch_funnel_shape_and_neighbourhood():
    la = ds("lookahead_verified")
    big = la[la.lookahead >= 0.28]  # "L ≥ 0.29 m": the grid's 0.287 m and up
    says(MAPS, "(`lookahead`): ",
         rf"{NUM} of {NUM} runs with\s+L ≥ 0.29 m are safe at both steps, and {NUM} of them verified",
         (safe(big) & safe(big, "fine_")).sum(), len(big), (safe(big) & big.verified).sum())
    med = la.groupby("lookahead").conv_time.median()
    says(MAPS, "the convergence time falls from a median", rf"median {NUM} s \(L = 0.1 m\) to {NUM} s \(L = 4 m\)",
         med.iloc[0], med.iloc[-1])
    small = la[np.isclose(la.lookahead, 0.1)]
    says(MAPS, "| \"at L = 0.1 m nothing is safe\"",
         rf"at RK4 1 ms {NUM} of {NUM} k1 are safe, at 0.5 ms {NUM} of {NUM}",
         safe(small).sum(), len(small), safe(small, "fine_").sum(), len(small))
    blow = small[small.diverged & ~small.fine_diverged]
    says(MAPS, "the three largest k1 blow up within", rf"within {NUM} ms at 1 ms only", blow.divergence_time.max(),
         scale=1e3)
    assert len(blow) == 3 and set(blow.k1) == set(sorted(small.k1)[-3:])
    l017 = la[np.isclose(la.lookahead, 0.169381, rtol=1e-4)]
    late = l017[safe(l017) & l017.fine_diverged]
    says(MAPS, "At L = 0.17 m", rf"At L = 0.17 m {NUM} run safe at 1 ms diverges after {NUM} s at 0.5 ms",
         len(late), late.fine_divergence_time.max())
    mm = ds("model_mismatch_verified")
    says(MAPS, "is safe against the fixed nominal D̂** (`model_mismatch`):", rf"{NUM} of {NUM}, all verified",
         safe(mm).sum(), len(mm))
    assert mm.verified.all()
    says(MAPS, "all verified; max |ξ|/ν stays the initial", rf"initial {NUM}", mm.max_ratio.max())
    says(MAPS, "| `model_mismatch`: \"max \\|ξ\\|/ν ≤ 0.38\" |", rf"\| {NUM} \(the initial ratio\)", mm.max_ratio.max())
    fs = ds("funnel_shape_verified")
    says(MAPS, "(`funnel_shape`): all", rf"all {NUM} extreme shapes are safe and verified", len(fs))
    assert safe(fs).all() and fs.verified.all()
    ten = fs[fs.rho_0 == 10.0] if "rho_0" in fs else fs[fs["rho0"] == 10.0]
    says(MAPS, "| `funnel_shape`: \"closest approach", rf"\| {NUM}, the initial", ten.max_ratio.max())
    tn = ds("tuned_neighbourhood")
    says(MAPS, "(`tuned_neighbourhood`): all",
         rf"all {NUM} runs are verified, safe and converged; the convergence time "
         rf"is {NUM}{DASH}{NUM} s", len(tn), tn.conv_time.min(), tn.conv_time.max())
    assert tn.verified.all() and safe(tn).all() and tn.converged.all()
    says(MAPS, "| `tuned_neighbourhood`: \"convergence in 2.5–3.5 s\" |", rf"\| {NUM}{DASH}{NUM} s", tn.conv_time.min(),
         tn.conv_time.max())


def test_maps_baselines_and_sensor_noise():
    c = {law: ds(f"comparison/{law}") for law in ("pid", "no-funnel", "los", "paper", "lookahead")}
    says(MAPS, "(`results/comparison`, 7 × 7 starts, ψ0 = π/6): `pid` keeps", rf"keeps {NUM} of {NUM}",
         safe(c["pid"]).sum(), len(c["pid"]))
    nf = c["no-funnel"]
    assert nf.diverged.all()
    says(MAPS, "`no-funnel` diverges in all 49 (", rf"\({NUM}{DASH}{NUM} s; {NUM}{DASH}{NUM} s at 0.05 ms\)",
         nf.divergence_time.min(), nf.divergence_time.max(), nf.fine_divergence_time.min(),
         nf.fine_divergence_time.max())
    says(MAPS, "anti-windup, default gains; not tuned) keeps", rf"keeps {NUM} of {NUM}; {NUM} of those {NUM} runs are "
         "verified", safe(c["los"]).sum(), len(c["los"]), sum(c[k].verified.sum() for k in ("pid", "no-funnel", "los")),
         sum(len(c[k]) for k in ("pid", "no-funnel", "los")))
    p, la = c["paper"], c["lookahead"]
    says(MAPS, "| with RK4 at 0.5 ms", rf"{NUM} paper run and no lookahead run diverges", p.diverged.sum())
    assert not la.diverged.any()
    says(MAPS, "diverges within 300 s; they keep",
         rf"keep {NUM} % and {NUM} % of the starts in the funnel \({NUM} % and "
         rf"{NUM} %", safe(p).mean(), safe(la).mean(), (safe(p) == safe(p, "fine_")).mean(),
         (safe(la) == safe(la, "fine_")).mean(), scale=100)
    sn = ds("sensor_noise")
    cell = sn[np.isclose(sn.sigma_p, 0.2) & (sn.k1 == 8.0)]
    says(MAPS, "| `sensor_noise`: \"at 10× the noise",
         rf"{NUM} of {NUM} at Euler 1 ms, {NUM} of {NUM} at the RK4 0.5 ms",
         (~safe(cell)).sum(), len(cell), (~safe(cell, "fine_")).sum(), len(cell))
    assert (~safe(cell, "finer_")).sum() == (~safe(cell, "fine_")).sum()  # "(and at 0.25 ms)"


# ---- docs/results/real-boat.md ----------------------------------------------------------------------------


BOAT = "docs/results/real-boat.md"
SAMPLED = ("realistic_gains", "realistic_seeds", "control_rate", "sensor_noise", "realistic_gains_paper")


def pct0(x: float) -> str:
    return f"{100 * x:.0f} %"


def test_real_boat_verdicts_table_and_shares():
    rows = table_rows(BOAT, "| dataset | runs | verdicts verified |")
    assert [r[0].strip("`") for r in rows] == list(SAMPLED)
    for r in rows:
        df = ds(r[0].strip("`"))
        kept, v = verdicts_kept(df), df.verified
        assert r[1:] == [str(len(df)), f"{kept.sum()} ({pct0(kept.mean())})", f"{v.sum()} ({pct0(v.mean())})",
                         str(safe(df).sum()), str(safe(df, "fine_").sum()), str(safe(df, "finer_").sum())], r[0]
    v = [ds(n).verified.mean() for n in SAMPLED]
    k = [verdicts_kept(ds(n)).mean() for n in SAMPLED]
    says(BOAT, "realisation), and by five chaos probes.",
         rf"{NUM}{DASH}{NUM} % of each dataset's runs pass every check \(\*verified\*\), {NUM}{DASH}{NUM} %",
         min(v), max(v), min(k), max(k), scale=100)


def test_real_boat_mid_run_probes():
    dfs = [ds(n) for n in SAMPLED]
    mid = [df.chaotic_at > 0 for df in dfs]
    says(BOAT, "The probes mid-run are the first to flag", rf"flag {NUM}, {NUM}, {NUM}, {NUM} and {NUM} runs",
         *[m.sum() for m in mid])
    otherwise = [(m & ~df.verdict_changed & df.time_converged).sum() for m, df in zip(mid, dfs)]
    says(BOAT, "(`chaotic_at` > 0);", rf"{NUM}, {NUM}, {NUM}, {NUM} and {NUM} of those pass", *otherwise)
    t0 = [(~df.verdict_changed & ~(df.chaotic_at == 0) & df.time_converged).sum() for df in dfs]
    says(BOAT, "the mid-run probes take the verified counts from",
         rf"from {NUM}, {NUM}, {NUM}, {NUM} and {NUM} to {NUM}, {NUM}, {NUM}, {NUM} and {NUM}",
         *t0, *[df.verified.sum() for df in dfs])


def test_real_boat_answers_on_the_sampled_maps():
    rg, rs = ds("realistic_gains"), ds("realistic_seeds")
    assert safe(rg).all() and safe(rg, "fine_").all() and safe(rg, "finer_").all() and rg.converged.all()
    says(BOAT, "all converge (max |ξ|/ν ≤",
         rf"≤ {NUM}, the initial {NUM} for most; median ‖ξ\(300 s\)‖ = {NUM} m, worst "
         rf"{NUM} m", rg.max_ratio.max(), rg.max_ratio.median(), rg.err_norm_at_300.median(),
         rg.err_norm_at_300.max())
    says(BOAT, "16 of 16 safe per point bounds P(safe) ≥", rf"≥ {NUM} only", wilson(16, 16)[0])
    says(BOAT, "gains and at (1, 4):", rf"{NUM} of {NUM} safe at both, \*\*P\(safe\) ≥ {NUM}\*\*",
         safe(rs[rs.k1 == 8.0]).sum(), (rs.k1 == 8.0).sum(), wilson(80, 80)[0])
    assert safe(rs).all()
    says(BOAT, "thrusters are saturated for", rf"for {NUM} s of the 300 s \(median over the grid; {NUM} s at \(1, 4\)",
         rg.time_saturated.median(), rs[rs.k1 == 1.0].time_saturated.median())
    cr = ds("control_rate")
    slow = cr[np.isclose(cr.control_period, 0.2) & (cr.k1 == 8.0)]
    k = int((~safe(slow)).sum())
    says(BOAT, "at **T_c = 0.2 s**", rf"{NUM} of {NUM} leave the funnel \(at ≈ {NUM} s", k, len(slow),
         slow.first_violation_time.median())
    says(BOAT, "after the switch to the arc;",
         rf"P\(violation\) {NUM}, Wilson {NUM}{DASH}{NUM}; at the RK4 0.5 ms and 0.25 ms checks {NUM} "
         rf"of {NUM}", k / len(slow), *wilson(k, len(slow)), (~safe(slow, "fine_")).sum(), len(slow))
    assert (~safe(slow, "finer_")).sum() == (~safe(slow, "fine_")).sum()
    assert safe(cr[cr.k1 == 1.0]).all() and safe(cr[(cr.k1 == 8.0) & (cr.control_period < 0.15)]).all()
    sn = ds("sensor_noise")

    def cell(scale_p, k1):
        return sn[np.isclose(sn.sigma_p, scale_p) & (sn.k1 == k1)]

    assert all(safe(cell(sp, k1), lv).all() for sp in (0.005, 0.01, 0.02, 0.04, 0.1) for k1 in (8.0, 1.0)
               for lv in ("", "fine_", "finer_"))  # 16/16 up to 5×
    t10, o10 = cell(0.2, 8.0), cell(0.2, 1.0)
    says(BOAT, "Table 2's gains keep 14 of 16", rf"keep {NUM} of {NUM} safe at 1 ms but \*\*only {NUM} of {NUM}",
         safe(t10).sum(), len(t10), safe(t10, "fine_").sum(), len(t10))
    assert (safe(t10, "finer_").sum() == safe(t10, "fine_").sum()
            and all(safe(o10, lv).all() for lv in ("", "fine_", "finer_")))
    t20, o20 = cell(0.4, 8.0), cell(0.4, 1.0)
    assert all(t20[lv + "violated"].all() for lv in ("", "fine_", "finer_"))
    says(BOAT, "violates in 16/16 at all three and diverges in",
         rf"in {NUM}/16 at 1 ms, {NUM}/16 and {NUM}/16 at the checks",
         t20.diverged.sum(), t20.fine_diverged.sum(), t20.finer_diverged.sum())
    says(BOAT, "while (1, 4) violates in", rf"in {NUM}/16 at 1 ms, {NUM}/16 at 0.5 ms and {NUM}/16 at 0.25 ms",
         o20.violated.sum(), o20.fine_violated.sum(), o20.finer_violated.sum())
    fifty = sn[np.isclose(sn.sigma_p, 1.0)]
    assert all(fifty[lv + "violated"].all() for lv in ("", "fine_", "finer_"))


def test_real_boat_paper_law_on_the_asv():
    df = ds("realistic_gains_paper")
    assert df.violated.all() and df.fine_violated.all() and (~df.finer_violated).sum() == 1
    says(BOAT, "(first violation", rf"{NUM}{DASH}{NUM} s, median {NUM} s", df.first_violation_time.min(),
         df.first_violation_time.max(), df.first_violation_time.median())
    to_fine = ((df.fine_first_violation_time - df.first_violation_time).abs() / df.fine_first_violation_time).median()
    between = ((df.finer_first_violation_time - df.fine_first_violation_time).abs()
               / df.fine_first_violation_time).median()
    says(BOAT, "the checks move a run's first-violation time by a median",
         rf"median {NUM} % from the primary's and by a "
         rf"median {NUM} % from each other", to_fine, between, scale=100)
    assert not df.converged.any()
    says(BOAT, "none converges at 1 ms; median ‖ξ(300 s)‖ =", rf"= {NUM} m", df.err_norm_at_300.median())
    d1 = df.diverged
    says(BOAT, "m. 34 runs (",
         rf"{NUM} runs \({NUM} %, all at the two largest k1, {NUM} and {NUM}\) diverge at 1 ms, {NUM} "
         rf"at the 0.5 ms check and {NUM} at the 0.25 ms check; {NUM} of the 34 diverge at 0.5 ms too, "
         rf"and {NUM} of the 26",
         d1.sum(), d1.mean() * 100, *sorted(df.k1.unique())[-2:], df.fine_diverged.sum(), df.finer_diverged.sum(),
         (d1 & df.fine_diverged).sum(), (df.fine_diverged & df.finer_diverged).sum())
    assert set(df.k1[d1]) <= set(sorted(df.k1.unique())[-2:])


ASV_SETS = {  # the whole-run table's rows: (dataset, k1[0], beta_theta[0])
    "Table 2: 8, 39.5, 20 / 8": ("asv_small_candidates", 8.0, 20.0),
    "Table 2, β_θ ÷ 10": ("asv_small_candidates", 8.0, 2.0),
    "0.25, 1, Table 2's β_θ": ("asv_small_candidates", 0.25, 20.0),
    "**0.25, 1, β_θ ÷ 10 (2 / 0.8)**": ("asv_small_candidates", 0.25, 2.0),
    "0.25, 1, β_θ ÷ 100": ("asv_small_candidates", 0.25, 0.2),
    "tuned from Table 2: 1.54 / 4.53, 17.3 / 23.2, 0.33 / 0.16": ("asv_small_tuned", 1.539003, 0.330403),
    "**tuned from the low-gain point: 0.40 / 0.36, 0.65 / 1.67, 3.75 / 1.55**": ("asv_small_tuned", 0.396478, 3.746920),
    "**from the neighbourhood map: 1, 1, 1 / 0.4**": ("asv_small_design", 1.0, 1.0),
}


def asv_set(label: str) -> pd.DataFrame:
    name, k1, beta = ASV_SETS[label]
    df = ds(name)
    return df[np.isclose(df["k1[0]"], k1, rtol=1e-5) & np.isclose(df["beta_theta[0]"], beta, rtol=1e-5)]


def test_real_boat_whole_run_table():
    rows = table_rows(BOAT, "| gain set (k1, k2, β_θ per axis) |")
    assert [r[0] for r in rows] == list(ASV_SETS)
    for r in rows:
        df = asv_set(r[0])
        assert len(df) == 80, r[0]
        k = int(safe(df).sum())
        lo, hi = wilson(k, 80)
        assert r[1] == str(k) and r[3] == str(verdicts_kept(df).sum()), r[0]
        assert r[2] == (f"[{lo:.3f}, 1]" if k == 80 else f"{k / 80:.3f} [{lo:.3f}, {hi:.3f}]"), r[0]
        sat = df.time_saturated / 1800
        med, worst = re.findall(NUM, r[4])
        same(med, sat.median(), 100)
        same(worst, sat.max(), 100)
        iae = re.findall(NUM, r[6])[0]
        same(iae, (df.iae_1 + df.iae_2).median())


def test_real_boat_whole_run_checks_and_the_table_2_rates():
    sets = [asv_set(label) for label in ASV_SETS]
    says(BOAT, "80 noise seeds per gain set, **every run checked** (", rf"; {NUM} of the {NUM} runs pass every check",
         sum(s.verified.sum() for s in sets), sum(len(s) for s in sets))
    says(BOAT, "all 80 of every set but Table 2's two,",
         rf"two, {NUM} and {NUM}, and the one tuned from Table 2, {NUM}",
         sets[0].verified.sum(), sets[1].verified.sum(), sets[5].verified.sum())
    assert all(s.verified.all() for i, s in enumerate(sets) if i not in (0, 1, 5))
    low = sets[1]
    says(BOAT, "makes the loop worse:",
         rf"{NUM} of {NUM} leave the funnel at 1 ms \({NUM} of them then diverge\) and {NUM} "
         "at 0.5 ms", low.violated.sum(), len(low), (low.violated & low.diverged).sum(), low.fine_violated.sum())
    probe_only = ~verdicts_kept(low) & ~low.verdict_changed
    says(BOAT, "not the same runs;", rf"{NUM} of the {NUM} verdicts change with the step and {NUM} more flip only",
         low.verdict_changed.sum(), len(low), probe_only.sum())


def test_real_boat_neighbourhood():
    nb = ds("asv_small_neighbourhood")
    assert safe(nb).all() and verdicts_kept(nb).all() and len(nb) == 200
    nb = nb.assign(k1=nb.k1.round(2))  # the grid's 0.0625 … 1 (stored as 0.062503 …)
    sat = nb.groupby(["k1", "beta_theta[0]"]).time_saturated.median() / 1800
    inner = sat[(sat.index.get_level_values(0) <= 0.51) & (sat.index.get_level_values(1) <= 4.0)]
    says(BOAT, "Saturation stays at", rf"at {NUM}{DASH}{NUM} % for", inner.min(), inner.max(), scale=100)
    says(BOAT, "and rises at the edge:",
         rf"edge: {NUM} % at k1 = 1 with β_θ = 4 / 1.6, {NUM}{DASH}{NUM} % at β_θ = 8 / 3.2",
         sat.loc[(1.0, 4.0)], sat.loc[(0.5, 8.0)], sat.loc[(1.0, 8.0)], scale=100)
    at = nb[nb["beta_theta[0]"] == 1.0]
    iae = (at.iae_1 + at.iae_2).groupby(at.k1).median()
    says(BOAT, "Tracking improves with k1 (at β_θ = 1 / 0.4,", rf"IAE {NUM} → {NUM} m s", iae.iloc[0], iae.iloc[-1],
         length=60)


def test_real_boat_otter_maps():
    g = ds("otter_gains")
    ok = safe(g)
    says(BOAT, "every run checked at RK4 0.5 ms with a chaos probe,", rf"probe, {NUM} of {NUM} verified",
         g.verified.sum(), len(g))
    assert ok[g.k1 == 0.25].all() and not ok[g.k1 >= 4].any()
    says(BOAT, "every set with k1 = 0.25 and", rf"and {NUM} of {NUM} with k1 = 0.5", ok[g.k1 == 0.5].sum(),
         (g.k1 == 0.5).sum())
    left = g[(g.k1 >= 4) & g.violated]
    says(BOAT, "none with k1 ≥ 4 does (they leave at", rf"at {NUM}{DASH}{NUM} s\)", left.first_violation_time.min(),
         left.first_violation_time.max())
    c = ds("otter_tuned_candidates")
    says(BOAT, "`sweeps/otter_tuned_candidates.toml`), the",
         rf"the {NUM} that were safe to 400 s stay in, converge and "
         rf"end within {NUM}{DASH}{NUM} m", safe(c).sum(), c.err_norm_at_1800[safe(c)].min(),
         c.err_norm_at_1800[safe(c)].max())
    assert (safe(c) == safe(c, "fine_")).all() and c.converged[safe(c)].all()
    best = c[(c.k1 == 0.25) & np.isclose(c.k2, 1.234375) & (c["beta_theta[0]"] == 2.0)]
    says(BOAT, "β_θ = 2 / 0.8 keeps max_t ∣ξ_i∣/ν at", rf"at {NUM} \(right after", best.max_ratio.item())


LAWS = [("pid", "start"), ("pid", "tuned"), ("los", "start"), ("los", "tuned"), ("paper", "start"), ("paper", "tuned"),
        ("lookahead", "start"), ("lookahead", "tuned"), ("lookahead", "design")]


def test_real_boat_every_law_at_its_tuned_gains_table():
    rows = table_rows(BOAT, "| law | gains | safe of 49 (RK4 1 ms) |")
    assert [r[0] for r in rows] == [law for law, _ in LAWS]
    total = 0
    for r, (law, gains) in zip(rows, LAWS):
        df = ds(f"laws_asv_small/eval_{law}_{gains}")
        total += df.verified.sum()
        k = int(safe(df).sum())
        assert r[2].strip("*") == str(k) and r[4] == str(verdicts_kept(df).sum()), (law, gains)
        lo, hi = wilson(k, len(df))
        p, a, b = re.findall(NUM, r[3].strip("*"))
        same(p, k / len(df)) if p != "0" else None
        same(a, lo)
        same(b, hi)
        if not r[5].startswith("0"):
            same(re.findall(NUM, r[5])[0], (df.time_saturated / 1800).median(), 100)
        iae = (df.iae_1 + df.iae_2).median()
        if "×" not in r[6]:
            same(r[6].strip("*"), iae)
        end = r[7].strip("*")
        same(end, df.err_norm_at_1800.median())
    says(BOAT, "and the chaos probe; 380 of the", rf"{NUM} of the {NUM} runs verified", total, 49 * len(LAWS))


def test_real_boat_laws_prose():
    lt, ls = ds("laws_asv_small/eval_los_tuned"), ds("laws_asv_small/eval_los_start")
    says(BOAT, "200 s switch (median", rf"median {NUM} s, max \|ξ\|/ν {NUM}{DASH}{NUM}, about {NUM} s outside",
         lt.first_violation_time.median(), lt.max_ratio.min(), lt.max_ratio.max(), lt.time_outside.median())
    says(BOAT, "At its defaults it leaves too, later and", rf"at a median {NUM} s, max \|ξ\|/ν {NUM}{DASH}{NUM}",
         ls.first_violation_time.median(), ls.max_ratio.min(), ls.max_ratio.max())
    assert ls.violated.all() and lt.violated.all()
    n = {g: ds(f"laws_asv_small/eval_lookahead_{g}") for g in ("start", "tuned", "design")}
    says(BOAT, "At RK4 0.5 ms it is",
         rf"it is {NUM} at the tuning's start \({NUM} at 1 ms\), {NUM} tuned \({NUM}\) and {NUM} "
         rf"at the design \({NUM}\)", safe(n["start"], "fine_").sum(), safe(n["start"]).sum(),
         safe(n["tuned"], "fine_").sum(), safe(n["tuned"]).sum(), safe(n["design"], "fine_").sum(),
         safe(n["design"]).sum())
    for g in ("start", "tuned"):
        pid = ds(f"laws_asv_small/eval_pid_{g}")
        assert safe(pid).sum() == safe(pid, "fine_").sum()
    d = n["design"]
    lost = d[~safe(d)]
    says(BOAT, "but only from 29 of these 49 starts. The starts it loses leave the funnel early (",
         rf"early \({NUM}{DASH}{NUM} s, most before 60 s\)", lost.first_violation_time.min(),
         lost.first_violation_time.max())
    assert (lost.first_violation_time < 60).mean() > 0.5


def test_real_boat_comparison_table():
    rows = table_rows(BOAT, "| law | runs | verified | safe verdict same at the finer step |")
    for r in rows:
        df = ds(f"comparison/{r[0]}")
        ok = safe(df)
        assert r[1] == str(len(df)), r[0]
        assert r[2:7] == [f"{df.verified.mean():.0%}", f"{(ok == safe(df, 'fine_')).mean():.0%}", f"{ok.mean():.0%}",
                          f"{ok[df.verified].sum()}/{df.verified.sum()}", f"{df.diverged.mean():.0%}"], r[0]
    v = [ds(f"comparison/{r[0]}").verified.mean() for r in rows]
    says(BOAT, "and a chaos probe,", rf"probe, {NUM}{DASH}{NUM} % verified", min(v), max(v), scale=100)


def test_real_boat_the_goal_is_met_by_low_gains_and_learning_rates():
    sets = [asv_set(label) for label in list(ASV_SETS)[3:5]] + [asv_set(list(ASV_SETS)[6])]
    assert all(safe(s).all() for s in sets)
    med = [s.time_saturated.median() for s in sets]
    pct, lo, hi = written(BOAT, "with a thruster saturated for",
                          rf"for {NUM} % of the run \(a median {NUM}{DASH}{NUM} s of 1800 s\)")
    same(pct, min(med) / 1800, 100)
    same(pct, max(med) / 1800, 100)
    same(lo, min(med))
    same(hi, max(med))
    peak = [s.max_abs_tau_cmd_u.median() for s in sets]
    says(BOAT, "The commanded thrust still peaks at", rf"at {NUM}{DASH}{NUM} N", round(min(peak), -1),
         round(max(peak), -1))


# ---- docs/results/simulation-a.md and the Otter's summary ------------------------------------------------


def test_simulation_a_table_is_the_summary():
    summary = pd.read_csv(RESULTS / "paper" / "summary.csv").set_index(["plant", "controller"])
    rows = table_rows("docs/results/simulation-a.md", "| plant | controller | diverged at |")
    assert len(rows) == len(summary)
    for r in rows:
        m = summary.loc[(r[0], r[1])]
        assert (r[2] == "no") == (not m.diverged) and (r[3] == "no") == (not m.violated), r[:2]
        if m.diverged:
            same(re.findall(NUM, r[2])[0], m.divergence_time)
            same(re.findall(NUM, r[3])[0], m.first_violation_time)
        same(r[4], m.max_ratio)
        if m.converged:
            t1, t2 = re.findall(NUM, r[5])
            same(t1, m.conv_time_1)
            same(t2, m.conv_time_2)
    v = pd.read_csv(RESULTS / "paper" / "verified.csv").set_index(["plant", "controller"])
    for r in table_rows("docs/results/simulation-a.md", "| plant | controller | status |")[:3]:
        m = v.loc[(r[0], r[1])]
        assert r[2] == m.verify_status, r[:2]
        if m.diverged:
            a, b = re.findall(NUM, r[3])
            same(a, m.divergence_time)
            same(b, m.fine_divergence_time)
        else:
            a, b = re.findall(NUM, r[5])
            same(a, m.conv_time)
            same(b, m.fine_conv_time)
    design = summary.loc["design-model"]
    assert (not design.violated.any() and design.converged.all()
            and (design[["conv_time_1", "conv_time_2"]] < 1).all().all())


def test_the_otter_table_is_its_summary():
    s = pd.read_csv(RESULTS / "otter" / "summary.csv")
    s = s[s.thrust_limits == "real"].set_index(["controller", "m_hat"])
    rows = {r[0]: r for r in table_rows(BOAT, "| law | D̂ | thrust | left the funnel at |")}
    for law in ("paper", "lookahead"):
        left, div, ratio = (re.findall(NUM, rows_for) for rows_for in
                            [r[3:6] for r in table_rows(BOAT, "| law | D̂ | thrust | left the funnel at |")
                             if r[0] == law and r[2] == "real"][0])
        for i, m_hat in enumerate(("paper", "otter")):
            m = s.loc[(law, m_hat)]
            same(left[i], m.first_violation_time)
            same(div[i], m.divergence_time)
            same(ratio[i], m.max_ratio)
    assert set(rows) >= {"paper", "lookahead", "pid (baseline)", "los (baseline)"}
    for law, key in (("pid (baseline)", "pid"), ("los (baseline)", "los")):
        m = s.loc[(key, "paper")]
        same(re.findall(NUM, rows[law][3])[0], m.first_violation_time)
        assert rows[law][4] == "never" and not m.diverged
        same(re.findall(NUM, rows[law][5])[0], m.max_ratio)
