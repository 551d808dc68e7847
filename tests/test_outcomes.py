"""Outcome classes of runs and cells (funnel_jax.analysis.outcomes), on constructed datasets."""
import numpy as np
import pandas as pd

from funnel_jax.analysis.outcomes import CLASSES, classify, fig_outcome_map, outcome_counts, outcome_grid


def _df(**cols):
    n = len(next(iter(cols.values())))
    base = dict(violated=[False] * n, diverged=[False] * n, max_ratio=[0.5] * n)
    base.update(cols)
    return pd.DataFrame(base)


def test_a_run_that_diverges_inside_the_funnel_is_never_safe():
    df = _df(violated=[False, True, False, True], diverged=[False, False, True, True], max_ratio=[0.5, 1.4, 0.7, 2.0])
    assert list(classify(df).astype(str)) == ["safe", "left funnel", "diverged", "left funnel"]


def test_a_margin_inside_its_error_bar_is_undecidable_and_a_changed_verdict_unverified():
    df = _df(violated=[False, True, False, False, False], diverged=[False] * 5,
             max_ratio=[0.999, 1.0005, 0.999, 0.6, 0.6], fine_max_ratio=[0.9995, 0.9990, 0.99999, 0.6, 0.6],
             verdict_changed=[False, True, False, True, False], chaotic=[False, False, False, False, True])
    # run 0: margin 1e-3 > error 5e-4 → decided; run 1: margin 5e-4 < error 1.5e-3 → undecidable (not
    # "verdict changed"); run 2: margin 1e-3 > 9.9e-4 → decided; run 3: verdict changed; run 4: chaotic.
    assert list(classify(df).astype(str)) == ["safe", "undecidable", "safe", "unverified", "unverified"]
    assert outcome_counts(df) == {"safe": 2, "left funnel": 0, "diverged": 0, "undecidable": 1, "unverified": 2}


def test_a_cell_shows_its_worst_or_unknown_run_and_the_map_draws():
    df = _df(k1=[1, 1, 2, 2], k2=[1, 1, 1, 1], violated=[False, True, False, False],
             diverged=[False, False, False, True], max_ratio=[0.5, 1.2, 0.5, 0.5])
    g = outcome_grid(df, "k1", "k2")
    assert g.loc[1, 1] == CLASSES.index("left funnel") and g.loc[1, 2] == CLASSES.index("diverged")
    fig = fig_outcome_map(df, "k1", "k2", log=False)
    assert "safe (2)" in [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert np.isfinite(g.to_numpy()).all()


def test_the_safe_edge_is_bracketed_and_unknown_cells_widen_it():
    from funnel_jax.analysis.outcomes import safe_edge

    L = [0.1, 0.2, 0.3, 0.4, 0.5]
    # k1 = 1: unsafe, unsafe, safe, safe, safe → edge in [0.2, 0.3]; k1 = 2: unsafe, unverified, safe … → [0.1, 0.3]
    # k1 = 3: safe throughout; k1 = 4: unsafe throughout; k1 = 5: safe then unsafe then safe → no edge
    # k1 = 6: safe below an edge in [0.3, 0.5] with an unknown cell inside it
    pattern = {1: "UUSSS", 2: "U?SSS", 3: "SSSSS", 4: "UUUUU", 5: "SUSSS", 6: "SSS?U"}
    rows = []
    for k1, p in pattern.items():
        for lv, s in zip(L, p):
            rows.append(dict(k1=k1, L=lv, violated=s == "U", diverged=False, max_ratio=1.5 if s == "U" else 0.5,
                             verdict_changed=s == "?"))
    e = safe_edge(pd.DataFrame(rows), "L", "k1")
    assert (e.loc[1, "lo"], e.loc[1, "hi"], e.loc[1, "state"]) == (0.2, 0.3, "edge")
    assert (e.loc[2, "lo"], e.loc[2, "hi"], e.loc[2, "n_unknown"]) == (0.1, 0.3, 1)
    assert e.loc[3, "state"] == "safe throughout" and e.loc[4, "state"] == "unsafe throughout"
    assert e.loc[5, "state"] == "no edge"
    assert (e.loc[1, "safe_side"], e.loc[2, "safe_side"]) == ("above", "above")
    assert (e.loc[6, "lo"], e.loc[6, "hi"], e.loc[6, "safe_side"], e.loc[6, "n_unknown"]) == (0.3, 0.5, "below", 1)


def test_the_verified_summary_lists_outcomes_and_edges_of_a_dataset(tmp_path, monkeypatch):
    import json

    import funnel_jax.sweep
    from funnel_jax.analysis import verified

    d = tmp_path / "results" / "toy"
    d.mkdir(parents=True)
    rows = []
    for k1, p in {1.0: "UUSSS", 2.0: "SSS?U"}.items():
        for lv, s in zip([0.1, 0.2, 0.3, 0.4, 0.5], p):
            rows.append(dict(k1=k1, L=lv, violated=s == "U", diverged=False, max_ratio=1.5 if s == "U" else 0.5,
                             fine_max_ratio=1.5 if s == "U" else 0.5, verdict_changed=s == "?", chaotic=False,
                             verify_status="verdict changed" if s == "?" else "verified", verified=s != "?"))
    pd.DataFrame(rows).to_parquet(d / "chunk-000000.parquet")
    (d / "_manifest.json").write_text(json.dumps({"columns": ["L", "k1"]}))
    monkeypatch.setattr(funnel_jax.sweep, "load_dataset", lambda path: pd.read_parquet(path / "chunk-000000.parquet"))
    row = verified.outcomes(d, tmp_path / "results")
    assert (row["safe"], row["left funnel"], row["unverified"]) == (6, 3, 1)
    assert row["undecidable: max |margin| ± max error"] == "none"  # the column exists; no run is near 1
    text = verified.edges(d, tmp_path / "results")
    assert "| 1 | [0.2, 0.3] | above | 0 | edge |" in text and "| 2 | [0.3, 0.5] | below | 1 | edge |" in text


def test_the_outcome_grid_of_a_dataset_with_holes_leaves_them_empty():
    # a refined dataset has no run at most points of its value grid: those cells are NaN, not an error
    from funnel_jax.analysis.outcomes import CLASSES, outcome_grid

    df = pd.DataFrame({"a": [1.0, 2.0, 1.0], "b": [1.0, 1.0, 2.0], "violated": [False, True, False],
                       "diverged": False, "max_ratio": [0.5, 1.5, 0.5]})
    g = outcome_grid(df, "a", "b")
    assert g.loc[1.0, 1.0] == CLASSES.index("safe") and g.loc[1.0, 2.0] == CLASSES.index("left funnel")
    assert g.loc[2.0, 1.0] == CLASSES.index("safe") and np.isnan(g.loc[2.0, 2.0])
