"""The continuous paper_gains map's numbers in results/paper_gains.md, the notebook and the docs are its dataset's."""
import json
import pathlib
import re

import numpy as np
import pytest
from helpers import passage

from funnel_jax.sweep import load_dataset

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOSSIER = "results/paper_gains.md"
NUM = r"(\d+(?:\.\d+)?)"
DASH = "[–-]"


@pytest.fixture(scope="module")
def df():
    return load_dataset(ROOT / "results" / "paper_gains")


def _notebook_text() -> str:
    nb = json.loads((ROOT / "notebooks" / "safe_set_coverage.ipynb").read_text(encoding="utf-8"))
    return re.sub(r"\s+", " ", "\n".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "markdown"))


def _numbers(text: str, pattern: str) -> list[float]:
    m = re.search(pattern, text)
    assert m, (pattern, text[:300])
    return [float(g) for g in m.groups()]


def _close(written: list[float], values: list[float], digits: list[int]) -> None:
    for w, v, d in zip(written, values, digits):
        assert abs(w - v) <= 0.5 * 10 ** -d * (1 + 1e-9), (written, values)


def test_the_dossier_states_the_datasets_times_at_every_rung(df):
    quarter = df[df.rungs == 3]
    t = passage(DOSSIER, "**No pair is safe", 900)
    assert df.diverged.all() and df.fine_diverged.all() and df.finest_diverged.all()
    got = _numbers(t, rf"{NUM}{DASH}{NUM} s, median {NUM} s, at RK4 1 ms")
    _close(got, [df.divergence_time.min(), df.divergence_time.max(), df.divergence_time.median()], [0, 0, 0])
    got = _numbers(t, rf"{NUM}{DASH}{NUM} s, median {NUM} s, at 0.5 ms; {NUM}{DASH}{NUM} s, median {NUM} s, at "
                      rf"0.25 ms \(the {NUM} runs")
    f, q = df.fine_divergence_time, quarter.finest_divergence_time
    _close(got, [f.min(), f.max(), f.median(), q.min(), q.max(), q.median(), len(quarter)], [0] * 7)
    early = (df.finest_divergence_time - df.divergence_time) / df.finest_divergence_time
    got = _numbers(t, rf"early by a median {NUM} % and by up to {NUM} %, within 5 % in\s+{NUM} %")
    _close(got, [100 * early.median(), 100 * early.max(), 100 * (early.abs() <= 0.05).mean()], [1, 1, 0])


def test_the_dossier_states_the_statuses_the_verified_runs_and_the_chattering(df):
    st = df.verify_status.value_counts()
    t = passage(DOSSIER, "**Status of the runs.**", 700)
    got = _numbers(t, rf"{NUM} of 256 \({NUM} %\) are verified. Of the others, {NUM} have a verdict changed")
    _close(got, [df.verified.sum(), 100 * df.verified.mean(), st["verdict changed"]], [0, 1, 0])
    assert f"{st['time not settled']} are *time not settled*" in t and f"{st['time not converged']} are *time not " \
        "converged*" in t and f"and {st['chaotic']} are chaotic" in t
    _close(_numbers(t, rf"The probe flags {NUM} runs in all; its largest shift of a divergence time is {NUM} s"),
           [df.chaotic.sum(), np.nanmax(np.abs(df.chaos_divergence_time_shift))], [0, 1])
    v = df[df.verified]
    t = passage(DOSSIER, "**The verified runs.**", 200)
    _close(_numbers(t, rf"Divergence times {NUM}{DASH}{NUM} s \(median {NUM} s\); {NUM} of the {NUM}"),
           [v.divergence_time.min(), v.divergence_time.max(), v.divergence_time.median(), v.violated.sum(), len(v)],
           [0] * 5)
    t = passage(DOSSIER, "**Chattering**", 500)
    tv = df.tau_u_tv_rate
    got = _numbers(t, rf"median {NUM} × 10⁸ N/s \({NUM} × 10⁷ – {NUM} × 10⁸\)")
    _close(got, [tv.median() / 1e8, tv.min() / 1e7, tv.max() / 1e8], [1, 1, 1])
    _close(_numbers(t, rf"τ_r a median {NUM} × 10⁶ N m/s"), [df.tau_r_tv_rate.median() / 1e6], [1])
    by_k1 = df.groupby("k1").tau_u_tv_rate.median()
    assert by_k1.iloc[0] > by_k1.iloc[len(by_k1) // 2] > by_k1.iloc[-1] * 0.9  # "falling as k1 grows"


def test_the_dossier_and_performance_page_give_the_manifests_wall_time():
    made = json.loads((ROOT / "results" / "paper_gains" / "_manifest.json").read_text())["made"]
    minutes = made["wall_s"] / 60
    for name, anchor in ((DOSSIER, "Wall time (the manifest's `made`):"),
                         ("docs/results/performance.md", "| `sweeps/paper_gains.toml` (256 × 1800 s")):
        _close(_numbers(passage(name, anchor, 400), rf"{NUM} min"), [minutes], [1])
    assert made["calls"][0]["machine"]["cpu"] == "AMD EPYC" and made["calls"][0]["machine"]["cores"] == 2


def test_the_notebook_reads_both_paper_law_maps_from_their_datasets(df):
    t = _notebook_text()
    quarter = df[df.rungs == 3]
    i = t.index("**Reading** (checked dataset: 256 pairs")
    r = t[i:i + 1200]
    got = _numbers(r, rf"{NUM}{DASH}{NUM} s at 1 ms \({NUM}{DASH}{NUM} s at 0.25 ms\)")
    _close(got, [df.divergence_time.min(), df.divergence_time.max(), quarter.finest_divergence_time.min(),
                 quarter.finest_divergence_time.max()], [0] * 4)
    _close(_numbers(r, rf"{NUM} % of the runs at 1 ms, {NUM} % at 0.5 ms. {NUM} % of the runs pass every check, "
                       rf"and {NUM} are \*time not settled\*"),
           [100 * df.violated.mean(), 100 * df.fine_violated.mean(), 100 * df.verified.mean(),
            (df.verify_status == "time not settled").sum()], [1, 1, 1, 0])
    _close(_numbers(r, rf"by a median {NUM} × 10⁸ N/s"), [df.tau_u_tv_rate.median() / 1e8], [1])
    dg = load_dataset(ROOT / "results" / "paper_gains_digital")
    i = t.index("**Reading.** At T_c = 1 ms")
    r = t[i:i + 700]
    gap = ((dg.divergence_time - dg.finest_divergence_time).abs() / dg.finest_divergence_time).median()
    got = _numbers(r, rf"at {NUM}{DASH}{NUM} s \(median {NUM} s\), and {NUM} leave the funnel first; .* within a "
                      rf"median {NUM} % of the finest plant step's, and {NUM} runs are verified")
    _close(got, [dg.divergence_time.min(), dg.divergence_time.max(), dg.divergence_time.median(), dg.violated.sum(),
                 100 * gap, dg.verified.sum()], [0, 0, 0, 0, 2, 0])
    assert dg.diverged.all() and dg.fine_diverged.all() and dg.finest_diverged.all()
    table = load_dataset(ROOT / "results" / "digital_table2")
    rates = {round(float(tc) * 1e3): [float(r.divergence_time), float(r.fine_divergence_time),
                                     float(r.finer_divergence_time)]
             for tc, (_, r) in zip(table["sensor.control_period"], table.iterrows())}
    got = _numbers(t[t.index("The sampling rate matters"):][:400],
                   rf"diverge at {NUM}{DASH}{NUM} s with T_c = 1 ms, at {NUM}{DASH}{NUM} s with T_c = 10 ms and at "
                   rf"once with T_c = 20 ms \({NUM}{DASH}{NUM} s\)")
    _close(got, [min(rates[1]), max(rates[1]), min(rates[10]), max(rates[10]), min(rates[20]), max(rates[20])],
           [0, 0, 0, 0, 2, 2])
