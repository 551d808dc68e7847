"""The refined maps' numbers in docs/results/maps.md are their datasets' and manifests'."""
import json
import pathlib
import re

import numpy as np
from helpers import passage

from funnel_jax.analysis.maps import refined_outcome_grid
from funnel_jax.sweep import load_dataset
from funnel_jax.sweep.classes import CLASSES
from funnel_jax.sweep.refine import Geometry

ROOT = pathlib.Path(__file__).resolve().parent.parent
MAPS = "docs/results/maps.md"
NUM = r"(\d+(?:\.\d+)?)"


def _close(written, values, digits):
    for w, v, d in zip(written, values, digits):
        assert abs(float(w) - v) <= 0.5 * 10 ** -d * (1 + 1e-9), (written, values)


def test_the_lookahead_map_at_its_effective_resolution():
    d = ROOT / "results" / "lookahead_refined"
    m = json.loads((d / "_manifest.json").read_text())
    assert m["refine"]["complete"] and m["refine"]["levels"] == 3
    geom = Geometry.from_json(m["refine"])
    df = load_dataset(d)
    assert geom.shape == (65, 65) and (df.rungs >= 2).all()  # every run checked, at least at dt / 2
    t = passage(MAPS, "- **The look-ahead map at 65 × 65**", 900)
    got = re.search(rf"{NUM} runs, {NUM} % of the uniform grid's 4225, {NUM} verified \({NUM} %\), made in {NUM} min",
                    t)
    assert got, t
    _close(got.groups(), [len(df), 100 * len(df) / 4225, df.verified.sum(), 100 * df.verified.mean(),
                          m["made"]["wall_s"] / 60], [0, 1, 0, 1, 0])
    g = refined_outcome_grid(df, "lookahead", "k1", geom, [])  # rows k1, columns L
    safe = g.to_numpy() == CLASSES.index("safe")
    got = re.search(rf"On the finest grid {NUM} of the 4225 points are safe; every point with L ≥ {NUM} m is safe "
                    rf"for every k1", t)
    assert got, t
    cols_safe = safe.all(axis=0)  # an L column safe at every k1
    first = next(j for j in range(len(cols_safe)) if cols_safe[j:].all())
    _close(got.groups(), [safe.sum(), g.columns[first]], [0, 2])
    assert not cols_safe[first - 1]
    made = m["made"]["calls"][0]["machine"]
    assert (made["cpu"], made["cores"]) == ("AMD EPYC", 2) and "2-core AMD EPYC" in t
    assert np.isin(df.level.unique(), [0, 1, 2, 3]).all()
    readme = passage("README.md", "from L ≈ 0.3 m on on an 8 × 8 grid", 120)
    _close(re.search(rf"from L ≥ {NUM} m on the 65 × 65 map", readme).groups(), [g.columns[first]], [2])
