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
