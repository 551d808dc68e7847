"""The README's first map (sweeps/quick.toml): a checked sweep whose map shows a boundary, labelled honestly."""
import math
import pathlib

import numpy as np
import pytest

from funnel_jax.sweep import parse_spec, plan_table

REPO = pathlib.Path(__file__).resolve().parent.parent
QUICK = REPO / "sweeps" / "quick.toml"
README = (REPO / "README.md").read_text(encoding="utf-8")


def quick():
    return parse_spec(QUICK.read_text(encoding="utf-8"), default_name="quick")


def test_the_quick_sweep_is_checked_and_spans_both_sides_of_the_look_ahead_rule():
    spec = quick()
    assert spec.verify is not None and spec.n_runs == 64 and spec.cfg.controller == "lookahead"
    plan = plan_table(spec)
    assert list(spec.columns) == ["x0", "y0"]
    psi0, lookahead, rho0 = math.pi / 6, 1.0, 25.0  # the spec's heading; Table 2's L and ϱ0
    c, s = math.cos(psi0), math.sin(psi0)
    ahead = plan.x0 * c + plan.y0 * s  # ξ1(0) − L with p_d(0) = 0 (eq 8 at the look-ahead point)
    across = -plan.x0 * s + plan.y0 * c  # ξ2(0)
    assert (ahead < 0).sum() == 32 and (ahead > 0).sum() == 32  # both sides, no start on the line
    assert np.all(np.abs(ahead + lookahead) < rho0) and np.all(np.abs(across) < rho0)  # all start in the funnel


def test_the_readme_runs_the_quick_sweep_and_draws_its_map_with_the_swept_columns():
    assert "funnel-jax sweep sweeps/quick.toml --out results/quick-run" in README
    assert "funnel-jax map results/quick-run --x x0 --y y0 --linear --out quick.png" in README


@pytest.mark.slow  # about a minute on 2 shared cores, nearly all of it compiling the run and its check
def test_the_quick_map_shows_safe_and_unsafe_starts_and_labels_its_check(tmp_path):
    from funnel_jax.analysis import fig_gain_maps, load_dataset
    from funnel_jax.sweep import run_sweep

    run_sweep(quick(), tmp_path / "q")
    df = load_dataset(tmp_path / "q")
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    ahead = df.x0 * c + df.y0 * s  # ξ1(0) − L
    # every start behind the point stays in
    assert not df.violated[ahead < 0].any() and not df.diverged[ahead < 0].any()
    assert df.violated[ahead > 10].all() and (df.first_violation_time[df.violated] < 0.2).all()  # far ahead: leaves
    assert (df.violated == df.fine_violated).mean() > 0.9  # the boundary is the loop's, not the step's
    fig = fig_gain_maps(df, "x0", "y0", log=False)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert not [t for t in labels if "not checked" in t] and "verified" in fig._suptitle.get_text()
