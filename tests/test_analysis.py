"""Dataset maps and coverage tables on a hand-made dataset."""
import numpy as np
import pandas as pd
import pytest

from funnel_jax.analysis import fig_gain_maps, grid, safe_fraction


def _df():
    k1, k2 = np.meshgrid([1.0, 2.0, 4.0], [10.0, 20.0], indexing="ij")
    df = pd.DataFrame({"k1": np.repeat(k1.ravel(), 2), "k2": np.repeat(k2.ravel(), 2)})
    df["violated"] = (df.k1 * df.k2 > 30) & (df.index % 2 == 0)
    df["diverged"] = df.k1 == 4.0
    df["first_violation_time"] = np.where(df.violated, df.k1 * 10, np.nan)
    df["divergence_time"] = np.where(df.diverged, 5.0, np.nan)
    return df


def test_grid_pivots_and_averages_booleans_keeping_empty_cells():
    g = grid(_df(), "k1", "k2", "violated")
    assert g.columns.tolist() == [1.0, 2.0, 4.0] and g.index.tolist() == [10.0, 20.0]
    np.testing.assert_allclose(g.to_numpy(), [[0, 0, 0.5], [0, 0.5, 0.5]])
    t = grid(_df(), "k1", "k2", "first_violation_time")
    assert t.shape == (2, 3) and np.isnan(t.loc[10.0, 1.0]) and t.loc[20.0, 4.0] == 40.0


def test_safe_fraction_counts_runs_neither_violated_nor_diverged():
    s = safe_fraction(_df(), ["k1"])
    assert s.safe_fraction.tolist() == [1.0, 0.75, 0.0]


def test_gain_map_figure_has_three_maps_and_marks_the_point():
    fig = fig_gain_maps(_df(), mark=(2.0, 15.0))
    maps = [ax for ax in fig.axes if ax.get_xlabel() == "k1"]
    assert len(maps) == 3
    assert all(any(line.get_marker() == "*" for line in ax.lines) for ax in maps)


def test_funnel_start_region_is_the_set_where_initial_error_is_inside():
    import funnel_jax as fj
    from funnel_jax.analysis import funnel_start_region
    from funnel_jax.sim.validate import initial_error

    psi0, rho0 = 0.7, 10.0
    box = funnel_start_region(psi0, rho0)
    for (x0, y0) in box[:4] * 0.999:  # just inside each corner: |ξ_i(0)| just below ϱ0 on both axes
        xi = initial_error(fj.Params(scenario=fj.ScenarioParams(x0=x0, y0=y0, psi0=psi0)))
        np.testing.assert_allclose(np.abs(xi), 0.999 * rho0, rtol=1e-9)


def test_shrink_spec_subsamples_axes_and_horizon():
    from funnel_jax.analysis import shrink_spec
    from funnel_jax.sweep import parse_spec

    spec = parse_spec("[base]\ntf = 100.0\n[[axis]]\nname = 'k1'\nlinspace = [1.0, 9.0, 9]\n")
    small = shrink_spec(spec, max_per_axis=3, tf=2.0)
    assert small.axes[0].values[:, 0].tolist() == [1.0, 5.0, 9.0] and small.cfg.tf == 2.0


def test_a_shrunk_spec_keeps_only_the_chaos_probes_inside_its_horizon():
    import pathlib

    from funnel_jax.analysis import shrink_spec
    from funnel_jax.sweep import parse_spec
    from funnel_jax.sweep.spec import segmented

    text = (pathlib.Path(__file__).resolve().parent.parent / "sweeps" / "realistic_gains.toml").read_text()
    spec = parse_spec(text)
    assert spec.verify.chaos_times[0] == 0 and max(spec.verify.chaos_times) > 2.0
    small = shrink_spec(spec, tf=2.0)
    assert small.verify.chaos_times == (0.0,) and small.verify.refine == spec.verify.refine
    small.verify.check(segmented(small.cfg)[0])  # the notebook's small run: a probe at 45 s would be refused here
    with pytest.raises(ValueError, match="chaos_times: 45 s is not inside the run"):
        spec.verify.check(segmented(small.cfg)[0])


def test_gain_map_leads_with_the_outcome_and_never_paints_a_diverged_run_safe():
    # Every run diverges without leaving the funnel: the old "violated" panel was all green here.
    k1, k2 = np.meshgrid([1.0, 2.0], [3.0, 4.0])
    df = pd.DataFrame({"k1": k1.ravel(), "k2": k2.ravel(), "violated": False, "first_violation_time": np.nan,
                       "diverged": True, "divergence_time": 500.0, "max_ratio": 0.5})
    fig = fig_gain_maps(df, "k1", "k2")
    from funnel_jax.analysis.outcomes import CLASSES

    mesh = fig.axes[0].collections[0]
    assert set(np.asarray(mesh.get_array()).ravel().tolist()) == {float(CLASSES.index("diverged"))}
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "safe (0)" in labels and "diverged (4)" in labels


def test_a_map_of_a_dataset_without_a_check_says_not_checked_not_zero_unverified():
    df = _df()
    left, diverged = int(df.violated.sum()), int((df.diverged & ~df.violated).sum())
    fig = fig_gain_maps(df, "k1", "k2")
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert not [t for t in labels if t.startswith(("unverified", "undecidable"))], labels
    assert labels[:3] == [f"safe ({len(df) - left - diverged})", f"left funnel ({left})", f"diverged ({diverged})"]
    assert labels[3].startswith(f"not checked ({len(df)})")
    assert "not checked" in fig._suptitle.get_text() and "verified" not in fig._suptitle.get_text()


def test_a_map_of_a_checked_dataset_keeps_every_class_and_its_verified_share():
    df = _df().assign(max_ratio=0.5, fine_max_ratio=0.5, verdict_changed=False, chaotic=False)
    df["verified"] = df.index % 3 != 0
    df.loc[0, "verdict_changed"] = True
    fig = fig_gain_maps(df, "k1", "k2")
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "unverified (1)" in labels and "undecidable (0)" in labels and not [t for t in labels if "not checked" in t]
    assert "verified 66.7 % of runs" in fig._suptitle.get_text()


def test_a_chattering_column_adds_a_log_scaled_panel_over_the_runs_values():
    df = _df().assign(tau_u_tv_rate=lambda d: 10.0 ** np.arange(len(d), dtype=float))
    fig = fig_gain_maps(df, "k1", "k2")
    maps = [ax for ax in fig.axes if ax.get_xlabel() == "k1"]
    assert len(maps) == 4 and "chattering" in fig.axes[-1].get_ylabel()
    mesh = maps[3].collections[0]
    from matplotlib.colors import LogNorm

    assert isinstance(mesh.norm, LogNorm)
    g = grid(df, "k1", "k2", "tau_u_tv_rate")  # the mean of each cell's runs, as drawn
    assert mesh.norm.vmin == np.nanmin(g.to_numpy()) and mesh.norm.vmax == np.nanmax(g.to_numpy())


def test_cells_whose_runs_are_time_not_settled_are_crossed_apart_from_the_unverified_ones():
    from funnel_jax.analysis import hatch_unverified
    from funnel_jax.analysis.plots import plt

    df = _df().assign(verify_status="verified")
    # _df has two runs per (k1, k2) cell: one run of the first cell is not settled, one of the last changed verdict
    df.loc[0, "verify_status"] = "time not settled"
    df.loc[len(df) - 1, "verify_status"] = "verdict changed"
    df["verified"] = df["verify_status"] == "verified"
    fig, ax = plt.subplots()
    grey = hatch_unverified(ax, df, "k1", "k2")
    crossed = [c for c in ax.collections if c.get_label() == "time not settled"]
    cell = lambda i: (df.k1[i], df.k2[i])  # noqa: E731
    assert len(grey.get_paths()) == 1 and len(crossed) == 1 and len(crossed[0].get_paths()) == 1
    assert cell(0) != cell(len(df) - 1)
    fig = fig_gain_maps(df, "k1", "k2")
    assert "crossed: time not settled, 1 runs" in fig._suptitle.get_text()
