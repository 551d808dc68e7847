"""Every number docs/guide/ and docs/reference/ quote from a committed dataset is that dataset's.

As in ``tests/test_docs_numbers.py``: each test recomputes a number from results/ (parquet chunks read with
``load_dataset``, the JSON and markdown tables the studies and benches wrote; no simulation), finds the
sentence that quotes it by a short anchor unique in its file and compares it at the precision it is written
with. Numbers those pages give from a measurement that was not kept as a dataset say so in their sentence.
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
from helpers import passage, written

from funnel_jax.sweep import load_dataset

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
NUM = r"(-?\d+(?:\.\d+)?)"  # a number as the docs write it
DASH = "[–-]"  # a range's dash
VER = "docs/guide/verification.md"


# ---- reading the docs -------------------------------------------------------------------------------------




def same(what: str, value: float, scale: float = 1.0) -> None:
    """The written number ``what`` is ``value × scale`` rounded to the digits it is written with."""
    digits = len(what.split(".")[1]) if "." in what else 0
    v = float(value) * scale
    ok = f"{v:.{digits}f}" == what or abs(v - float(what)) <= 0.5 * 10 ** -digits * (1 + 1e-9)  # a tie either way
    assert ok, f"written {what}, the data say {v:.{digits + 2}f}"


def says(name: str, anchor: str, pattern: str, *values: float, scale: float = 1.0, length: int = 400) -> None:
    """Each group of ``pattern`` after ``anchor`` is the matching value of ``values`` (× scale) as written."""
    got = written(name, anchor, pattern, length)
    assert len(got) == len(values), (got, values)
    for w, v in zip(got, values):
        same(w, v, scale)


def md_rows(path: pathlib.Path | str, header_start: str) -> list[list[str]]:
    """The body rows of the markdown table whose header line starts with ``header_start``, cells stripped."""
    lines = pathlib.Path(path).read_text(encoding="utf-8").splitlines()
    starts = [i for i, ln in enumerate(lines) if ln.startswith(header_start)]
    assert len(starts) == 1, f"{path}: {len(starts)} tables start with {header_start!r}"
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


def safe(df: pd.DataFrame) -> pd.Series:
    return ~df.violated.astype(bool) & ~df.diverged.astype(bool)


@functools.cache
def precision(report: str = "verified_precision") -> dict:
    """The datasets of a committed precision report (results/<report>.json)."""
    return json.loads((RESULTS / f"{report}.json").read_text())["datasets"]


def score(report: str, dataset: str) -> tuple[int, int, float, float]:
    e = precision(report)[dataset]
    return e["right"], e["sampled"], e["wilson_low"], e["wilson_high"]


def row(report: str, dataset: str, run_id: int) -> dict:
    (r,) = [r for r in precision(report)[dataset]["per_row"] if r["run_id"] == run_id]
    return r


def wrong_ids(report: str, dataset: str) -> list[int]:
    return sorted(r["run_id"] for r in precision(report)[dataset]["per_row"] if not r["right"])


def rel_errs(report: str, dataset: str, quantity: str, wrong_only: bool = True) -> list[float]:
    rows = precision(report)[dataset]["per_row"]
    return [r["rel_err"][quantity] for r in rows if (not wrong_only or not r["right"])
            and r["rel_err"].get(quantity) is not None and r["rel_err"][quantity] > 0.05]


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    mid, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (mid - half) / (1 + z * z / n), (mid + half) / (1 + z * z / n)


@functools.cache
def bench(machine: str = "") -> dict:
    return json.loads((RESULTS / "bench" / machine / "bench.json").read_text())


def bench_cases(machine: str = "") -> pd.DataFrame:
    return pd.DataFrame(bench(machine)["cases"])


@functools.cache
def convergence() -> pd.DataFrame:
    return pd.read_parquet(RESULTS / "convergence" / "convergence.parquet")


@functools.cache
def stiffness() -> dict:
    return json.loads((RESULTS / "convergence" / "stiffness.json").read_text())


# ---- docs/guide/sweeps.md ---------------------------------------------------------------------------------


@pytest.mark.parametrize("spec, dataset", [
    ("paper_gains.toml", "paper_gains"), ("initial_conditions.toml", "initial_conditions_verified"),
    ("lookahead.toml", "lookahead_verified"), ("model_mismatch.toml", "model_mismatch_verified"),
    ("funnel_shape.toml", "funnel_shape_verified"), ("tuned_neighbourhood.toml", "tuned_neighbourhood")])
def test_the_example_sweeps_runs_and_verified_counts(spec, dataset):
    df = ds(dataset)
    says("docs/guide/sweeps.md", f"| `{spec}` |",
         rf"\| {NUM} × \d+ s, RK4 [\d.]+ ms, checked[^|]*\({NUM} verified\) \|", len(df), df.verified.sum())


def test_the_comparison_and_sampled_sweeps_counts():
    laws = ["lookahead", "los", "no-funnel", "paper", "pid"]
    ver = [ds(f"comparison/{law}").verified.sum() for law in laws]
    assert {len(ds(f"comparison/{law}")) for law in laws} == {49}
    says("docs/guide/sweeps.md", "| `comparison/<law>.toml` |", rf"5 × 49 × 300 s, RK4 0.5 ms, checked at 0.05 ms "
         rf"\({NUM}{DASH}{NUM} of 49 verified\)", min(ver), max(ver))
    names = ["realistic_gains", "realistic_gains_paper", "realistic_seeds", "control_rate", "sensor_noise"]
    n = [len(ds(x)) for x in names]
    share = [ds(x).verified.mean() for x in names]
    says("docs/guide/sweeps.md", "safety as a probability over sensor-noise seeds",
         rf"\| {NUM}{DASH}{NUM} × 300 s, Euler 1 ms, checked [^|]*\({NUM}{DASH}{NUM} % verified\)",
         min(n), max(n), min(share) * 100, max(share) * 100)
    a, b = ds("realistic_seeds_rk4"), ds("realistic_seeds_stagewise_check")
    assert len(a) == len(b) == 160
    says("docs/guide/sweeps.md", "| `realistic_seeds_rk4.toml`, `realistic_seeds_stagewise_check.toml` |",
         rf"\| 160 × 300 s, checked \({NUM} and {NUM} verified\)", a.verified.sum(), b.verified.sum(), length=600)


# ---- docs/guide/verification.md: stiffness and the convergence study --------------------------------------


def test_stiffness_figures():
    paper, look = stiffness()["vessel/paper, Table 2 gains"], stiffness()["vessel/lookahead, Table 2 gains"]
    corner = stiffness()["vessel/paper, k1 = 64, k2 = 400"]
    says(VER, "The closed loop of the paper is stiff", rf"reach {NUM} × 10³ 1/s with Table 2's gains under the "
         rf"paper's law and {NUM} × 10⁴ 1/s under the look-ahead law", max(paper["stiffest_abs_lambda"]) / 1e3,
         max(look["stiffest_abs_lambda"]) / 1e4)
    says(VER, "gives the physical reason:", rf"reach {NUM} × 10⁴ 1/s \(Euler needs dt < {NUM} ms\).*corner {NUM} × 10⁵",
         max(look["stiffest_abs_lambda"]) / 1e4, min(look["euler_max_dt"]) * 1e3,
         max(corner["stiffest_abs_lambda"]) / 1e5)
    says("docs/reference/numerics.md", "(`funnel-jax study stiffness`) reach",
         rf"reach −{NUM} × 10⁴ 1/s on the Table 2", max(look["stiffest_abs_lambda"]) / 1e4)


def _pct(cell: str) -> float:
    return float(cell.rstrip("%").strip()) / 100


def test_the_convergence_table_is_the_studys():
    study = {(r[0], r[1], r[2]): r for r in md_rows(RESULTS / "convergence" / "convergence.md", "| sweep |")}

    def check(sweep, integ, dt, cell):
        r = study[(sweep, integ, dt)]
        m = re.match(rf"(?:{NUM} ms: )?(\d)/6(?:, {NUM} ?%)?", cell)
        assert m, cell
        assert int(m[2]) == round(float(r[4]) * 6), (sweep, integ, dt, cell, r)
        if m[3] is not None:
            same(m[3], float(r[6]), 100)

    for cells in md_rows(ROOT / VER, "| sweep | Euler 1 ms |"):
        sweep = cells[0].strip("`")
        check(sweep, "euler", "1", cells[1].replace("verdicts agree ", "").replace("event times up to ", ""))
        finest = re.match(rf"{NUM} ms", cells[2])[1]
        check(sweep, "euler", finest, cells[2])
        check(sweep, "rk4", "1", cells[3])
        ref = re.match(rf"RK4 {NUM} ms", cells[4])[1]
        assert (sweep, "rk4 *ref*", ref) in study, cells
        if "(" in cells[4]:  # the next coarser RK4 row
            check(sweep, "rk4", re.search(rf"\({NUM} ms", cells[4])[1], re.search(r"\((.*)\)", cells[4])[1])
        probe = study[(sweep, "probe (of ref)", ref)]
        if cells[5] == "0":
            assert float(probe[6]) == 0 and float(probe[4]) == 1
        else:
            m = re.search(rf"{NUM} %", cells[5])
            same(m[1], float(probe[6]), 100)
            if "verdicts" in cells[5]:
                assert int(re.search(r"(\d)/6", cells[5])[1]) == round(float(probe[4]) * 6)


def test_the_convergence_studys_divergence_times():
    c = convergence()
    pg = c[(c.sweep == "paper_gains") & ~c.probe]
    ref = pg[(pg.integrator == "rk4") & (pg.dt == 0.00025)].set_index("_run_id").divergence_time
    e = pg[(pg.integrator == "euler") & (pg.dt == 0.000125)].set_index("_run_id").divergence_time
    early = 1 - e / ref[e.index]
    e1 = pg[(pg.integrator == "euler") & (pg.dt == 0.001)].set_index("_run_id").divergence_time
    says(VER, "- On `paper_gains`, Euler's divergence times are",
         rf"are {NUM}{DASH}{NUM} % early even at 0\.125 ms \(at 1 ms {NUM}{DASH}{NUM} %\).*at {NUM}{DASH}{NUM} s",
         early.min() * 100, early.max() * 100, (1 - e1 / ref[e1.index]).min() * 100,
         (1 - e1 / ref[e1.index]).max() * 100, ref.min(), ref.max())
    ic = c[(c.sweep == "initial_conditions") & ~c.probe]
    ahead = ic.x0 * np.cos(ic.psi0) + ic.y0 * np.sin(ic.psi0) > 0
    fast = ic[ahead & ((ic.integrator == "euler") | (ic.dt == 0.002))]
    assert fast.diverged.all()
    says(VER, "- On `initial_conditions`, every Euler step", rf"blow up within {NUM}{DASH}{NUM} ms the (\d) picks",
         fast.divergence_time.min() * 1e3, fast.divergence_time.max() * 1e3,
         ahead[(ic.integrator == "rk4") & (ic.dt == 0.0005)].sum())
    assert not ic[(ic.integrator == "rk4") & (ic.dt == 0.0005)].diverged.any()  # "keeps them for the whole 200 s"


def test_the_initial_conditions_check_at_a_tenth_of_the_step():
    df = ds("initial_conditions_verified")
    fast = df[df.diverged & (df.divergence_time <= 0.011 + 1e-9)]
    assert fast.fine_diverged.all()
    for name, anchor in ((VER, "what the six missed: RK4 at 0.5 ms"), ("docs/reference/model.md", "How fast they")):
        says(name, anchor, rf"within {NUM} ms.*?{NUM}{DASH}{NUM} s at 0\.05 ms", fast.divergence_time.max() * 1e3,
             fast.fine_divergence_time.min(), fast.fine_divergence_time.max())
    says(VER, "what the six missed: RK4 at 0.5 ms", rf"starts \({NUM} blow up", len(fast))
    lv = ds("lookahead_verified")
    low = lv[lv.lookahead < 0.3]
    assert not low.verified.all() and lv[(lv.lookahead > 0.25) & (lv.lookahead < 0.5)].verified.all()
    says(VER, "nor RK4 at 1 ms for `lookahead` below", rf"below L ≈ {NUM} m", 0.3)


# ---- the digital law and the continuous one at Table 2 ----------------------------------------------------


def test_the_digital_laws_observed_order_and_the_continuous_times():
    d = ds("digital_table2")
    r = d[np.isclose(d["sensor.control_period"], 0.001)].iloc[0]
    t = [r.divergence_time, r.fine_divergence_time, r.finer_divergence_time]
    p_obs = math.log(abs(t[0] - t[1]) / abs(t[1] - t[2])) / math.log(2)
    says(VER, "the observed order is noise (", rf"\(−{NUM} for the 1 ms", -p_obs)
    v = pd.read_csv(RESULTS / "paper" / "verified.csv").set_index(["plant", "controller"])
    pg = ds("paper_gains")
    quarter = pg[pg.rungs == 3].finest_divergence_time  # the runs the escalating check took to 0.25 ms
    says(VER, "The continuous loop at the same gains diverges at",
         rf"at {NUM} s with RK4 at 0\.25 ms.*at {NUM}{DASH}{NUM} s with RK4 at 1 ms and {NUM}{DASH}{NUM} s at 0\.25 ms",
         v.loc[("vessel", "paper"), "fine_divergence_time"], pg.divergence_time.min(), pg.divergence_time.max(),
         quarter.min(), quarter.max())


# ---- the sampled-loop datasets: verified counts and precision ---------------------------------------------

SAMPLED = ["realistic_gains", "realistic_seeds", "control_rate", "sensor_noise", "realistic_gains_paper"]


def test_the_sampled_loops_verified_counts_after_located_crossings():
    p = passage(VER, "The primary columns did not change, bit for bit. Verified rows:", 300)
    for name in SAMPLED:
        m = re.search(rf"`{name}`\s+(\d+) → (\d+)", p)
        assert m, (name, p)
        assert int(m[2]) == ds(name).verified.sum(), (name, m[0])


def test_the_located_precision_report():
    rep = "verified_precision_stagewise_located"
    p = passage(VER, "dt/20): `realistic_gains`, `realistic_seeds` and `sensor_noise`", 300)
    for name in ("realistic_gains", "realistic_seeds", "sensor_noise"):
        assert score(rep, name)[:2] == (40, 40)
    assert score(rep, "control_rate")[:2] == (39, 40) and "`control_rate` 39/40" in p
    k, n, lo, hi = score(rep, "realistic_gains_paper")
    says(VER, "dt/20): `realistic_gains`, `realistic_seeds` and `sensor_noise`",
         rf"40/40 \(Wilson 95 % \[{NUM}, {NUM}\]\).*?law \*\*(\d+)/(\d+)\*\* \({NUM} %, \[{NUM}, {NUM}\];",
         *wilson(40, 40), k, n, 100 * k / n, lo, hi)
    right = sum(score(rep, x)[0] for x in SAMPLED)
    total = sum(score(rep, x)[1] for x in SAMPLED)
    says(VER, "the ≥ 95 % floor is not met on the fraction); pooled", rf"pooled {NUM} of {NUM} \(\[{NUM}, {NUM}\]\)",
         right, total, *wilson(right, total))
    assert wrong_ids(rep, "realistic_gains_paper") == [40, 192, 252] and wrong_ids(rep, "control_rate") == [241]
    r252, r192, r40 = (row(rep, "realistic_gains_paper", i) for i in (252, 192, 40))
    r241 = row(rep, "control_rate", 241)
    says(VER, "- `realistic_gains_paper` 252 and 192: first violations",
         rf"violations {NUM} % and {NUM} % from the truth, which dt/20 confirms \({NUM} s; {NUM} → {NUM} s\)",
         r252["rel_err"]["first_violation_time"] * 100, r192["rel_err"]["first_violation_time"] * 100,
         r252["confirm"]["first_violation_time"], r192["truth"]["first_violation_time"],
         r192["confirm"]["first_violation_time"])
    says(VER, "- `realistic_gains_paper` 40 (", rf"40 \({NUM} %\) and `control_rate` 241 \(a convergence at {NUM} s "
         rf"that the dt/10 truth puts at {NUM} s\): dt/20 agrees with the committed values \({NUM} s, {NUM} s\)",
         r40["rel_err"]["first_violation_time"] * 100, r241["committed"]["conv_time"], r241["truth"]["conv_time"],
         r40["confirm"]["first_violation_time"], r241["confirm"]["conv_time"])


def test_the_stagewise_stage_precision_report():
    rep = "verified_precision_stagewise"
    for name in ("realistic_gains", "realistic_seeds", "sensor_noise"):
        assert score(rep, name)[:2] == (40, 40)
    errs = rel_errs(rep, "realistic_gains_paper", "first_violation_time")
    says(VER, "the same labels score 40/40 on", rf"{NUM}/40 on `control_rate` and {NUM}/40 on the paper's law "
         rf"\(first violations {NUM}{DASH}{NUM} % off\)", score(rep, "control_rate")[0],
         score(rep, "realistic_gains_paper")[0], min(errs) * 100, max(errs) * 100)


def test_the_sampled_loops_held_truth_rerun():
    rep = "verified_precision"
    calls = json.loads((RESULTS / f"{rep}.json").read_text())["calls"]
    (call,) = [c for c in calls if c["command"].startswith("funnel-jax study precision --datasets realistic_gains "
                                                           "realistic_gains_paper realistic_seeds sensor_noise "
                                                           "control_rate --confirm 1 --budget 0")]
    r412, r108 = row(rep, "realistic_gains", 412), row(rep, "realistic_seeds", 108)
    errs = rel_errs(rep, "realistic_gains_paper", "first_violation_time")
    assert score(rep, "control_rate")[:2] == score(rep, "sensor_noise")[:2] == (12, 12)
    assert wrong_ids(rep, "realistic_gains") == [412] and wrong_ids(rep, "realistic_seeds") == [108]
    says(VER, "control_rate --confirm 1 --budget 0 --resume`,",
         rf"`, {NUM} min, .*`realistic_gains` {NUM}/12 \(run 412 converges at {NUM} s, the truth at {NUM} s and "
         rf"dt/20 at {NUM} s\), `realistic_seeds` {NUM}/12 \(run 108: {NUM} s against {NUM} s, dt/20 {NUM} s\), "
         rf"and the paper's law {NUM}/12 \(first violations {NUM}{DASH}{NUM} % off\)", call["wall_s"] / 60,
         score(rep, "realistic_gains")[0], r412["committed"]["conv_time"], r412["truth"]["conv_time"],
         r412["confirm"]["conv_time"], score(rep, "realistic_seeds")[0], r108["committed"]["conv_time"],
         r108["truth"]["conv_time"], r108["confirm"]["conv_time"], score(rep, "realistic_gains_paper")[0],
         min(errs) * 100, max(errs) * 100, length=700)
    loc = "verified_precision_stagewise_located"
    says(VER, "crossings; `verified_precision_stagewise_located.md`, 40 rows each)",
         rf"give {NUM}/40 .*?, {NUM}/40 \(`control_rate`\) and {NUM}/40", score(loc, "realistic_gains")[0],
         score(loc, "control_rate")[0], score(loc, "realistic_gains_paper")[0])


def test_realistic_seeds_at_rk4_and_with_a_stagewise_check():
    rk, eu, sc = ds("realistic_seeds_rk4"), ds("realistic_seeds"), ds("realistic_seeds_stagewise_check")
    assert (rk._pset_hash.size == 160) and (rk.seed.to_numpy() == eu.seed.to_numpy()).all()
    for v in ("violated", "diverged", "converged"):
        assert (rk[v].to_numpy() == eu[v].to_numpy()).all()
    assert safe(rk).all() and rk.converged.all()
    off = (np.abs(rk.conv_time.to_numpy() - eu.conv_time.to_numpy()) > 0.05 * eu.conv_time.to_numpy()).sum()
    r41 = row("verified_precision_stagewise", "realistic_seeds_rk4", 41)
    assert wrong_ids("verified_precision_stagewise", "realistic_seeds_rk4") == [41]
    says(VER, "the same verdicts for all 160 runs as Euler's dataset",
         rf"{NUM} of 160 convergence times differ from Euler's by more than 5 %, {NUM} runs are verified.*finds "
         rf"{NUM}/12 right\. The wrong row \(run 41\) is again a convergence at about {NUM} s that the truth at dt/10 "
         rf"puts at {NUM} s and dt/20 at {NUM} s", off, rk.verified.sum(),
         score("verified_precision_stagewise", "realistic_seeds_rk4")[0], r41["committed"]["conv_time"],
         r41["truth"]["conv_time"], r41["confirm"]["conv_time"], length=600)
    s = sc.set_index("_run_id")
    says(VER, "checked by RK4 at 0.5 ms whose stages see the thrusters'", rf"\): {NUM} runs verified",
         s.verified.sum())
    assert (s.loc[[32, 45, 61, 73, 115], "verify_status"] == "time not converged").all() and s.verified[76]
    k, n, lo, hi = score("verified_precision_stagewise", "realistic_seeds_stagewise_check")
    says(VER, "- **The precision study:**", rf"{NUM}/{NUM} of its verified rows right .*\(Wilson \[{NUM}, {NUM}\]\)",
         k, n, lo, hi)


# ---- the continuous datasets' precision -------------------------------------------------------------------


def test_the_precision_of_initial_conditions_and_tuned_neighbourhood():
    rep = "verified_precision"
    k, n, lo, hi = score(rep, "tuned_neighbourhood")
    says(VER, "--confirm 0 --resume`, 6 min on the 2-core AMD EPYC):", rf"`tuned_neighbourhood` {NUM}/{NUM} "
         rf"\(Wilson \[{NUM}, {NUM}\]\)", k, n, lo, hi)
    df = ds("initial_conditions_verified")
    k, n, lo, hi = score(rep, "initial_conditions_verified")
    r206, r318 = row(rep, "initial_conditions_verified", 206), row(rep, "initial_conditions_verified", 318)
    assert wrong_ids(rep, "initial_conditions_verified") == [206, 318]
    says(VER, "partly beside a precision study), and the study judges it against",
         rf"{NUM} of the {NUM} runs are verified.*\*\*{NUM}/{NUM}\*\* \({NUM} %, Wilson \[{NUM}, {NUM}\];.*run 206 "
         rf"converges at {NUM} s of 200 s in the truth.*run 318 diverges at {NUM} s in the dataset",
         df.verified.sum(), len(df), k, n, 100 * k / n, lo, hi, r206["truth"]["conv_time"],
         r318["committed"]["divergence_time"], length=800)
    assert r318["confirm"]["diverged"] is False and r206["confirm"]["converged"] is False  # the 0.0125 ms row


def test_the_precision_of_the_1800_s_maps():
    rep = "verified_precision"
    assert score(rep, "model_mismatch_verified")[:2] == (16, 16) == (16, len(ds("model_mismatch_verified")))
    assert score(rep, "funnel_shape_verified")[:2] == (12, 12) == (12, len(ds("funnel_shape_verified")))
    calls = json.loads((RESULTS / f"{rep}.json").read_text())["calls"]
    (call,) = [c for c in calls if c["command"].startswith("funnel-jax study precision --datasets lookahead_verified")]
    k, n, lo, hi = score(rep, "lookahead_verified")
    r = row(rep, "lookahead_verified", 12)
    lv = ds("lookahead_verified").set_index("_run_id").loc[12]
    says(VER, "measured again on a sample of 12", rf"--resume`, {NUM} min beside .*: {NUM}/{NUM} right \(Wilson "
         rf"\[{NUM}, {NUM}\]\).*run 12 \(L = {NUM} m, k1 = {NUM}\), is safe and converged at {NUM} s .*leaves the "
         rf"funnel at {NUM} s and diverges at {NUM} s", call["wall_s"] / 60, k, n, lo, hi, lv.lookahead,
         lv["k1[0]"] if "k1[0]" in lv else lv.k1, r["committed"]["conv_time"], r["truth"]["first_violation_time"],
         r["truth"]["divergence_time"], length=700)


def test_the_paper_gains_checked_by_the_escalating_check():
    rep = "verified_precision"
    df = ds("paper_gains")
    k, n, lo, hi = score(rep, "paper_gains")
    entry = precision(rep)["paper_gains"]
    assert entry["truth"] == "rk4 0.1 ms" and entry["spec_sha256"] == json.loads(
        (RESULTS / "paper_gains" / "_manifest.json").read_text())["spec_sha256"]  # judged on the committed dataset
    says(VER, "**Checked by the escalating check**", rf"0.25 ms for the {NUM} not settled there\), {NUM} of the {NUM} "
         rf"runs are verified and {NUM} are \*time not settled\*", (df.rungs == 3).sum(), df.verified.sum(), len(df),
         (df.verify_status == "time not settled").sum(), length=300)
    says(VER, "Judged against RK4 at 0.1 ms (`funnel-jax study precision --datasets paper_gains",
         rf"the truth 2.5× finer than the finest rung, {NUM} min beside two sweeps\): \*\*{NUM}/{NUM}\*\* \({NUM} %, "
         rf"Wilson \[{NUM}, {NUM}\]\)", entry["wall_s"] / 60, k, n, 100 * k / n, lo, hi, length=300)
    assert 0.1e-3 * 2 <= df.finest_dt.min() * 1.0001  # the truth at least twice as fine as the finest rung
    wrong = [r for r in entry["per_row"] if not r["right"]]
    div = sorted(r["run_id"] for r in wrong if r["wrong"] == ["divergence_time"])
    errs = [row(rep, "paper_gains", i)["rel_err"]["divergence_time"] * 100 for i in div]
    says(VER, "The wrong rows are divergence times", rf"times {NUM}{DASH}{NUM} % early \(runs {NUM}, {NUM} and {NUM},",
         min(errs), max(errs), *div)
    early = [r["run_id"] for r in wrong if r["wrong"] == ["first_violation_time"]]
    added = [r["run_id"] for r in wrong if r["wrong"] == ["violated"] and r["truth"]["violated"]]
    assert len(early) == 1 and len(added) == 1 and len(wrong) == len(div) + 2
    says(VER, "within 5 %), a first violation", rf"a first violation {NUM} % early \({NUM}\), and a first violation "
         rf"the truth has and the map does not \({NUM}\)",
         row(rep, "paper_gains", early[0])["rel_err"]["first_violation_time"] * 100, early[0], added[0])
    assert all(r["committed"]["diverged"] and r["truth"]["diverged"] for r in entry["per_row"])  # "every one diverges"
    says("docs/results/maps.md", "against RK4 at 0.1 ms (40 of the 42 verified runs",
         rf"\({NUM} of the {NUM} verified runs, .* and {NUM} are right; the wrong ones have divergence times "
         rf"{NUM}{DASH}{NUM} % early", n, df.verified.sum(), k, min(errs), max(errs))


def test_the_twelve_row_samples_of_the_other_datasets():
    rep = "verified_precision"
    for name in ("otter_gains", "otter_tuned_candidates", "comparison/los", "comparison/pid", "realistic_seeds_rk4"):
        assert score(rep, name)[:2] == (12, 12), name
    assert score(rep, "otter_tuned")[:2] == (3, 3) == (3, ds("otter_tuned").verified.sum())
    calls = json.loads((RESULTS / f"{rep}.json").read_text())["calls"]
    (call,) = [c for c in calls if c["command"].startswith("funnel-jax study precision --datasets otter_gains")]
    says(VER, "**The comparison grids, the Otter and two `realistic_seeds` variants**", rf"--confirm 0`, {NUM} min",
         call["wall_s"] / 60)
    r48 = row(rep, "realistic_seeds_stagewise_check", 48)
    assert wrong_ids(rep, "realistic_seeds_stagewise_check") == [48]
    says(VER, "and `realistic_seeds_stagewise_check` (run 48:", rf"convergence at {NUM} s, the truth's at {NUM} s",
         r48["committed"]["conv_time"], r48["truth"]["conv_time"])


def test_the_comparison_grids_checked_at_a_tenth_of_the_step():
    rep = "verified_precision"
    calls = json.loads((RESULTS / f"{rep}.json").read_text())["calls"]
    start = "funnel-jax study precision --datasets comparison/lookahead"
    (call,) = [c for c in calls if c["command"].startswith(start)]
    for law in ("lookahead", "los", "paper", "pid"):
        assert score(rep, f"comparison/{law}")[:2] == (12, 12), law
    nf = precision(rep)["comparison/no-funnel"]["per_row"]
    wrong = [r for r in nf if not r["right"]]
    times = [r for r in wrong if "divergence_time" in r["wrong"]]
    (gone,) = [r for r in wrong if "diverged" in r["wrong"]]
    says(VER, "--confirm 0 --budget 0 --resume`, ", rf"--resume`, {NUM} min\): .*`no-funnel` \*\*{NUM}/12\*\*, its "
         rf"divergence times \({NUM}{DASH}{NUM} s\) {NUM}{DASH}{NUM} % from the truth's and one divergence \(run "
         rf"{NUM}, {NUM} s\)", call["wall_s"] / 60, score(rep, "comparison/no-funnel")[0],
         min(r["committed"]["divergence_time"] for r in times), max(r["committed"]["divergence_time"] for r in times),
         min(r["rel_err"]["divergence_time"] for r in times) * 100,
         max(r["rel_err"]["divergence_time"] for r in times) * 100, gone["run_id"],
         gone["committed"]["divergence_time"], length=600)


# ---- what verification costs ------------------------------------------------------------------------------


def test_the_cost_of_verification_and_of_an_rk4_step():
    cases = json.loads((RESULTS / "bench" / "verification.json").read_text())["cases"]
    f = [cases[k]["factor"] for k in ("lookahead, euler 1 ms", "lookahead, rk4 1 ms", "lookahead, rk4 0.5 ms")]
    (sampled,) = [v["factor"] for k, v in cases.items() if "asv-small" in k]
    says(VER, "a verified batch costs", rf"\*\*{NUM}×\*\* the plain one at Euler 1 ms, \*\*{NUM}×\*\* at RK4 1 ms, "
         rf"\*\*{NUM}×\*\* at RK4 0\.5 ms and \*\*{NUM}×\*\* for the sampled", *f, sampled)
    b = bench_cases()
    j = b[(b.impl == "funnel_jax") & (b.dtype == "float64") & (b.batch == 1024)]
    j = j.set_index(["controller", "integrator"]).run_steps_per_s
    ratio = [j[(c, "euler")] / j[(c, "rk4")] for c in ("paper", "lookahead")]
    for r in ratio:  # both laws
        says(VER, "and an RK4 step costs", rf"costs {NUM} Euler steps at batch 1024", r)


# ---- docs/guide/tuning.md ---------------------------------------------------------------------------------


def test_gradient_memory_from_the_bench():
    g = bench()["gradient"]
    mem = g["memory"]
    says("docs/guide/tuning.md", "so its memory grows like √N:", rf"√N: {NUM} / {NUM} / {NUM} MB .* against {NUM} / "
         rf"{NUM} MB without", *(m["checkpoint_mb"] for m in mem), *(m["plain_mb"] for m in mem[:2]))
    fwd = [c["forward_memory_mb"] for c in g["cases"]]
    says("docs/guide/tuning.md", "Forward mode needs no checkpoint memory", rf"\({NUM}{DASH}{NUM} MB\)", min(fwd),
         max(fwd))


def test_forward_against_reverse_mode_in_studies_md():
    cases = bench()["gradient"]["cases"]
    n = np.array([c["n_params"] for c in cases], float)
    fwd, rev = np.array([c["forward_s"] for c in cases]), np.array([c["reverse_s"] for c in cases])
    slope, icpt = np.polyfit(n, fwd, 1)
    says("docs/reference/studies.md", "forward mode cost ≈",
         rf"≈ {NUM} s \+ {NUM} s per parameter \([^)]*\) and reverse mode a flat ≈ {NUM} s \({NUM}{DASH}{NUM} s\), "
         rf"so they cross at n ≈ {NUM}", icpt, slope, rev.mean(), rev.min(), rev.max(), (rev.mean() - icpt) / slope)


def test_the_hardware_tunings():
    s = json.loads((RESULTS / "tune_asv_small" / "summary.json").read_text())
    tuned = ds("asv_small_tuned")
    k1 = tuned["k1[0]"].round(2)
    says("docs/guide/tuning.md", "lowered the loss from", rf"from {NUM} to {NUM} in {NUM} steps, but it left a "
         rf"thruster saturated {NUM} % of the run", s["initial_loss"], s["best_loss"], s["steps"],
         (tuned[k1 == 1.54].time_saturated / 1800).median() * 100, length=200)
    h = pd.read_parquet(RESULTS / "tune_asv_small_refine" / "history.parquet")
    best = int(h.loss.idxmin())
    r = json.loads((RESULTS / "tune_asv_small_refine" / "summary.json").read_text())
    start = ds("asv_small_candidates")
    start = start[(start["k1[0]"] == 0.25) & (start["beta_theta[0]"] == 2.0)]
    says("docs/guide/tuning.md", "its best step is the", rf"the {NUM}nd of {NUM} \(tracking {NUM} % lower at the same "
         rf"{NUM} % saturation\)", h.step[best], r["steps"], (1 - h.tracking[best] / h.tracking[0]) * 100,
         (start.time_saturated / 1800).median() * 100)
    assert round((tuned[k1 == 0.4].time_saturated / 1800).median() * 100, 1) == 0.3





# ---- the other pages --------------------------------------------------------------------------------------


def test_real_boat_sweep_size():
    df = ds("realistic_gains")
    per = df.groupby(["k1", "k2"]).size()
    says("docs/guide/real-boat.md", "funnel-jax sweep sweeps/realistic_gains.toml", rf"# {NUM} runs, {NUM} seeds per "
         "gain pair", len(df), per.max())
    assert per.min() == per.max()


def test_cluster_throughput_per_device():
    b = bench_cases()
    devices = len(bench()["machine"]["jax_devices"])
    e = b[(b.impl == "funnel_jax") & (b.dtype == "float64") & (b.integrator == "euler")]
    big = e[e.batch >= 512 * devices]
    says("docs/guide/cluster.md", "Small chunks cost throughput:", rf"reaches {NUM} × 10⁷ Euler run-steps/s per device "
         rf"from 512 runs per device on", big.run_steps_per_s.min() / devices, scale=1e-7)


def test_float32_against_float64():
    f32 = bench()["float32"]
    says("docs/reference/numerics.md", "The two agree to", rf"\({NUM} mm in position after 2 s in the bench's check\)",
         max(v["position_m"] for v in f32.values()), scale=1e3)


def test_ros23_table_and_the_queue_on_the_amd_epyc():
    rows = {r[0]: r for r in md_rows(RESULTS / "bench" / "amd-epyc" / "stiff" / "work_precision.md", "| method |")}
    for cells in md_rows(ROOT / "docs" / "reference" / "numerics.md", "| method | wall s |"):
        name = cells[0].replace("1e-3", "1e-03").replace("1e-4", "1e-04")
        r = rows[name]
        same(cells[1], float(r[1]))
        assert cells[2].replace(" ", "") == r[3].replace(" ", ""), (cells, r)
    wp = (RESULTS / "bench" / "amd-epyc" / "work_precision.md").read_text()
    m = re.search(r"- \*\*lookahead\*\*: fastest project method \*\*tsit5 rtol 3e-04\*\* \(([\d.]+) s\).*?the cheapest "
                  r"RK4 at that accuracy \*\*rk4 0\.125 ms\*\* \(([\d.]+) s\), speed-up ([\d.]+)×", wp)
    says("docs/reference/numerics.md", "it beat RK4 at 0.125 ms only once", rf"\({NUM} against {NUM} s, {NUM}×;",
         float(m[1]), float(m[2]), float(m[3]))
