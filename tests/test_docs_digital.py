"""The digital law's numbers in the README and the verification guide are those of results/digital_table2."""
import math
import pathlib
import re

import pytest

from funnel_jax.sweep import load_dataset

ROOT = pathlib.Path(__file__).resolve().parent.parent
GUIDE = ROOT / "docs" / "guide" / "verification.md"
README = ROOT / "README.md"


@pytest.fixture(scope="module")
def table():
    df = load_dataset(ROOT / "results" / "digital_table2")
    return {round(float(tc) * 1e3): r for tc, (_, r) in zip(df["sensor.control_period"], df.iterrows())}


def _times(r, name):
    return [float(r[name]), float(r["fine_" + name]), float(r["finer_" + name])]


def _section(path: pathlib.Path, anchor: str, length: int = 1500) -> str:
    text = path.read_text(encoding="utf-8")
    i = text.index(anchor)
    return re.sub(r"\s+", " ", text[i:i + length])  # the sentences as read, whatever the line breaks


def test_every_control_period_of_the_table_diverges_at_every_plant_step(table):
    assert sorted(table) == [1, 10, 20]
    for r in table.values():
        assert bool(r.diverged) and bool(r.fine_diverged) and bool(r.finer_diverged)


def test_the_guides_table_is_the_datasets(table):
    text = GUIDE.read_text(encoding="utf-8")
    text = text[text.index("| T_c | divergence at RK4 1 / 0.5 / 0.25 ms"):][:900]
    for tc, r in table.items():
        row = next(ln for ln in text.splitlines() if ln.startswith(f"| {tc} ms |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        digits = 2 if tc < 15 else 4
        assert cells[1] == " / ".join(f"{t:.{digits}f}" for t in _times(r, "divergence_time")) + " s", row
        if math.isnan(float(r.first_violation_time)):
            assert cells[3].startswith("none"), row
        else:
            assert cells[3] == " / ".join(f"{t:.1f}" for t in _times(r, "first_violation_time")) + " s", row


def test_the_guides_and_readmes_ranges_are_the_datasets(table):
    one, ten, twenty = (_times(table[k], "divergence_time") for k in (1, 10, 20))
    guide = _section(GUIDE, "- At **T_c = 1 ms** every step", 1200)
    assert f"({min(one):.1f}–{max(one):.1f} s)" in guide
    assert "same divergence within 0.1 %" in guide and max(one) / min(one) - 1 < 0.0015
    fv = _times(table[1], "first_violation_time")
    assert f"within 1.1 % ({min(fv):.1f}–{max(fv):.1f} s)" in guide and max(fv) / min(fv) - 1 < 0.0115
    assert f"diverges at {min(ten):.1f}–{max(ten):.1f} s" in guide
    assert f"({min(twenty):.2f}–{max(twenty):.2f} s)" in guide
    assert all(0.06 <= t < 0.1 for t in twenty)  # the fourth or fifth sample of 20 ms
    readme = _section(README, "- **As a computer runs it**", 600)
    m = re.search(r"diverge at (\d+)–(\d+) s with T_c = 1 ms", readme)
    assert m and (int(m[1]), int(m[2])) == (round(min(one)), round(max(one))), readme
    m = re.search(r"at (\d+)–(\d+) s with\s+T_c = 10 ms", readme)
    assert m and (int(m[1]), int(m[2])) == (round(min(ten)), round(max(ten))), readme
    assert f"({min(twenty):.2f}–{max(twenty):.2f} s, the fourth or fifth sample)" in readme
    sim_a = _section(ROOT / "docs" / "results" / "simulation-a.md", "The 719 s is not settled either", 600)
    m = re.search(r"Table 2's gains diverge at (\d+)–(\d+) s at every plant\s+step from 1 to 0.25 ms", sim_a)
    assert m and (int(m[1]), int(m[2])) == (round(min(one)), round(max(one))), sim_a
    m = re.search(r"sampled at T_c = 10 ms at (\d+)–(\d+) s", sim_a)
    assert m and (int(m[1]), int(m[2])) == (round(min(ten)), round(max(ten))), sim_a
    assert f"({min(twenty):.2f}–{max(twenty):.2f} s, the fourth or fifth sample" in sim_a


# ---- the paper-law datasets on the digital law ---------------------------------------------------------------


def _ds(name):
    return load_dataset(ROOT / "results" / name)


def _safe(df, level=""):
    return ~df[level + "violated"].astype(bool) & ~df[level + "diverged"].astype(bool)


@pytest.fixture(scope="module")
def gains():
    return _ds("paper_gains_digital")


def test_every_digital_gain_pair_diverges_at_every_rung(gains):
    assert len(gains) == 256
    assert gains.diverged.all() and gains.fine_diverged.all() and gains.finest_diverged.all()


def test_the_readmes_digital_gain_map_is_the_data(gains):
    text = re.sub(r"\s+", " ", README.read_text(encoding="utf-8"))
    t, rel = gains.divergence_time, (gains.divergence_time - gains.finest_divergence_time).abs() / \
        gains.finest_divergence_time
    assert f"at {t.min():.0f}–{t.max():.0f} s (median {t.median():.0f} s), {int(gains.violated.sum())} of them" in text
    n_ok = int(gains.verified.sum())
    assert f"within {100 * rel.max():.1f} % (median {100 * rel.median():.2f} %), and {n_ok} of" in text


def test_the_guides_digital_table_is_the_data(gains):
    sec = _section(GUIDE, "### The paper's law on the digital law, mapped", 4000)
    for name in ("paper_gains_digital", "comparison_digital/paper", "comparison_digital/no-funnel",
                 "realistic_gains_paper_digital"):
        df = _ds(name)
        st = df.verify_status.value_counts()
        row = re.search(rf"\| `{re.escape(name)}` \([^|]*\) \| (\d+) \| (\d+) \| (\d+) \|", sec)
        assert row, name
        assert [int(x) for x in row.groups()] == [len(df), int(df.verified.sum()), int(st.get("time not settled", 0))]
    t = gains.divergence_time
    assert f"at {t.min():.0f}–{t.max():.0f} s (median {t.median():.0f} s); {int(gains.violated.sum())} leave" in sec
    rel = (t - gains.finest_divergence_time).abs() / gains.finest_divergence_time
    shift = gains.chaos_divergence_time_shift / t
    assert f"within {100 * rel.max():.1f} % for every gain pair (median {100 * rel.median():.2f} %)" in sec
    assert f"by a median {100 * shift.median():.3f} %" in sec
    cp, cc = _ds("comparison_digital/paper"), _ds("comparison/paper")
    m = cp.merge(cc, on=["x0", "y0"], suffixes=("", "_c"))
    same = int((_safe(m) == (~m.violated_c.astype(bool) & ~m.diverged_c.astype(bool))).sum())
    assert f"continuous loop for {same} of 49 starts" in sec
    early = cp.divergence_time[cp.divergence_time < 1]
    span = f"{early.min():.2f}–{early.max():.2f} s"
    assert f"{int(_safe(cp).sum())} safe; the three farthest starts blow up at {span}" in sec
    readme = re.sub(r"\s+", " ", README.read_text(encoding="utf-8"))
    assert f"verdict for {same}, but blows up at {span} from the three farthest" in readme
    assert int((cp.divergence_time < 1).sum()) == 3 and not (cc.divergence_time < 1).any()
    nf = _ds("comparison_digital/no-funnel")
    late = nf.divergence_time[nf.divergence_time > 1]
    assert nf.diverged.all()
    fast = nf.divergence_time[nf.divergence_time < 1]
    assert len(fast) == 2
    assert f"{len(late)} at {late.min():.0f}–{late.max():.0f} s, the two farthest at " \
           f"{fast.min():.2f}–{fast.max():.2f} s" in sec
    rg = _ds("realistic_gains_paper_digital")
    assert not rg.violated.any() and not rg.diverged.any() and f"keeps all {len(rg)} gain pairs" in sec
    assert _ds("realistic_gains_paper").violated.all()


def test_the_guides_digital_precision_is_the_studys():
    import json

    doc = json.loads((ROOT / "results" / "verified_precision.json").read_text(encoding="utf-8"))["datasets"]
    sec = _section(GUIDE, "**Precision** (`funnel-jax study precision`, 12 sampled", 2600)
    names = ("realistic_gains_paper_digital", "comparison_digital/no-funnel", "comparison_digital/paper",
             "paper_gains_digital")
    got = [(doc[n]["right"], doc[n]["sampled"]) for n in names]
    assert got == [(12, 12)] * 4 and "12 of 12 right for each of the four, 48 of 48 in all" in sec
    worst = max(doc[n]["worst_rel_time_err"] for n in names)
    assert f"the worst time within {100 * worst:.1f} % of the truth's" in sec
    cp = _ds("comparison_digital/paper").set_index("_run_id").loc[47]
    assert cp.verify_status == "time not settled" and "Run 47 is now *time not settled*" in sec
    row = _ds("paper_gains_digital").set_index("_run_id").loc[173]
    assert f"peak ratios of {row.max_ratio:.3f} and {row.fine_max_ratio:.3f}" in sec
    assert row.verify_status == "verified" and row.rungs == 3 and bool(row.finest_violated)
    assert f"(at {row.finest_first_violation_time:.2f} s)" in sec and 173 not in doc["paper_gains_digital"][
        "sample_run_ids"]


def test_the_guides_digital_cost_is_the_manifests():
    import json

    sec = _section(GUIDE, "**Cost.** In work a ladder pays", 1400)
    names = ("comparison_digital/paper", "comparison_digital/no-funnel", "realistic_gains_paper_digital",
             "paper_gains_digital")
    walls = [json.loads((ROOT / "results" / n / "_manifest.json").read_text(encoding="utf-8"))["made"]["wall_s"]
             for n in names]
    assert "the committed datasets (with both, made beside the whole test suite) " + ", ".join(
        f"{w / 60:.1f}" for w in walls[:3]) + f" and {walls[3] / 60:.1f} min" in sec
    climbed = [int((_ds(n).rungs == 3).sum()) for n in names]
    assert f"here {climbed[3]} of 256 in `paper_gains_digital`" in sec
    assert f"{climbed[0]} of 49, {climbed[1]} of 49 and {climbed[2]} of 36 in the others" in sec
