"""Tests for funnel_jax.analysis.plots on synthetic logged trajectories (no simulator needed)."""
from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from funnel_jax.analysis import plots

THETA_COLS = [f"theta_{i}_{j}" for i in (1, 2) for j in range(1, 10)]
ALL_COLS = (["t", "x", "y", "psi", "u", "v", "r", "x_d", "y_d", "xi_1", "xi_2", "nu",
             "tau_u", "tau_r", "s_1", "s_2", "rho_1", "rho_2"]
            + THETA_COLS + ["zone", "err_norm"])


def make_log(n: int = 500, dt: float = 0.1, n_bad: int = 5, seed: int = 0) -> pd.DataFrame:
    """Synthetic log: line then arc (as in eqs 64-65, compressed), shrinking funnel,
    zones cycling 1..4, and ``n_bad`` NaN/inf rows at the end (t stays finite)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    T = t[-1] if n > 1 else 1.0
    tc = 0.3 * T
    lin = t < tc
    ang = np.pi * (t - tc) / (0.5 * T)
    R = 0.5 * tc
    x_d = np.where(lin, 0.5 * t, 0.5 * tc + R * np.sin(ang))
    y_d = np.where(lin, 0.0, R * (1 - np.cos(ang)))
    nu = (25.0 - 0.25) * np.exp(-0.06 * 1800 / T * t) + 0.25
    xi_1 = 0.6 * nu * np.cos(0.3 * t) + 0.02 * rng.standard_normal(n) * nu
    xi_2 = -0.5 * nu * np.sin(0.2 * t)
    x = x_d + xi_1
    y = y_d + xi_2
    psi = np.unwrap(np.arctan2(np.gradient(y_d), np.gradient(x_d))) + 0.1 * np.sin(t)
    df = pd.DataFrame({
        "t": t, "x": x, "y": y, "psi": psi,
        "u": 0.5 + 0.05 * np.sin(t), "v": 0.01 * np.cos(t), "r": 0.02 * np.sin(0.5 * t),
        "x_d": x_d, "y_d": y_d, "xi_1": xi_1, "xi_2": xi_2, "nu": nu,
        "tau_u": 10 + 5 * np.sin(0.1 * t), "tau_r": np.cos(0.3 * t),
        "s_1": xi_1 / nu, "s_2": xi_2 / nu,
        "rho_1": 1 - np.exp(-t / 10), "rho_2": 0.5 * (1 - np.exp(-t / 5)),
    })
    for i in (1, 2):
        for j in range(1, 10):
            df[f"theta_{i}_{j}"] = (j / 10.0) * np.tanh(t / (5.0 * i)) * (-1) ** j
    df["zone"] = (1 + (np.arange(n) * 4 // max(n, 1)) % 4).astype(int)
    df["err_norm"] = np.hypot(xi_1, xi_2)
    if n_bad:
        bad = df.index[-n_bad:]
        cols = [c for c in df.columns if c not in ("t", "zone")]
        df.loc[bad, cols] = np.nan
        df.loc[bad[0], ["x", "tau_u", "xi_1", "err_norm"]] = np.inf
        df.loc[bad[-1], "y"] = -np.inf
    return df


def clean(a) -> np.ndarray:
    a = np.asarray(a, dtype=float).copy()
    a[~np.isfinite(a)] = np.nan
    return a


def by_gid(ax, gid):
    found = [ln for ln in ax.get_lines() if ln.get_gid() == gid]
    assert len(found) == 1, f"expected one line with gid {gid!r}, found {len(found)}"
    return found[0]


def legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    assert leg is not None
    return [tx.get_text() for tx in leg.get_texts()]


def render(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=50)
    return buf.getvalue()


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture
def df() -> pd.DataFrame:
    return make_log()


# --------------------------------------------------------------------------- Fig 3
def test_trajectory(df):
    fig = plots.fig_trajectory(df, title="run A")
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 1
    ax = fig.axes[0]
    assert fig._suptitle is not None and fig._suptitle.get_text() == "run A"

    desired = by_gid(ax, "desired")
    assert desired.get_linestyle() == "--"
    np.testing.assert_array_equal(desired.get_xdata(), clean(df.x_d))
    np.testing.assert_array_equal(desired.get_ydata(), clean(df.y_d))

    # One line per zone; where finite each equals the actual path, together they cover it.
    zone_lines = [ln for ln in ax.get_lines() if str(ln.get_gid()).startswith("actual_Z")]
    assert sorted(ln.get_gid() for ln in zone_lines) == [f"actual_Z{z}" for z in (1, 2, 3, 4)]
    x, y = clean(df.x), clean(df.y)
    covered = np.zeros(len(df), bool)
    for ln in zone_lines:
        xs, ys = np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
        m = np.isfinite(xs)
        np.testing.assert_array_equal(xs[m], x[m])
        np.testing.assert_array_equal(ys[np.isfinite(ys)], y[np.isfinite(ys)])
        covered |= m
    assert covered[np.isfinite(x)].all()
    colours = {tuple(matplotlib.colors.to_rgba(ln.get_color())) for ln in zone_lines}
    assert len(colours) == 4

    labels = legend_texts(ax)
    for lab in ("desired", "Z1", "Z2", "Z3", "Z4", "start"):
        assert lab in labels
    start = by_gid(ax, "start")
    assert start.get_xdata()[0] == df.x.iloc[0] and start.get_ydata()[0] == df.y.iloc[0]

    hulls = [c for c in ax.collections if isinstance(c, PolyCollection) and c.get_gid() == "hulls"]
    assert len(hulls) == 1
    assert 14 <= len(hulls[0].get_paths()) <= 16
    assert ax.get_aspect() == 1.0
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    assert np.isfinite(ax.get_xlim()).all() and np.isfinite(ax.get_ylim()).all()
    render(fig)


def test_trajectory_without_currents(df):
    df = df.assign(zone=0)
    ax = plots.fig_trajectory(df).axes[0]
    zone_lines = [ln for ln in ax.get_lines() if str(ln.get_gid()).startswith("actual_Z")]
    assert [ln.get_gid() for ln in zone_lines] == ["actual_Z0"]
    assert "actual" in legend_texts(ax)
    plots.fig_trajectory(df.drop(columns="zone"))  # missing zone column is tolerated


# --------------------------------------------------------------------------- Fig 4
def test_heading(df):
    fig = plots.fig_heading(df)
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    ax = fig.axes[0]
    assert "deg" in ax.get_ylabel() and "s" in ax.get_xlabel()
    deg = np.degrees(clean(df.psi))
    lines = [ln for ln in ax.get_lines() if str(ln.get_gid()).startswith("psi_Z")]
    assert len(lines) == 4
    for ln in lines:
        ys = np.asarray(ln.get_ydata(), float)
        m = np.isfinite(ys)
        np.testing.assert_allclose(ys[m], deg[m])
        np.testing.assert_array_equal(np.asarray(ln.get_xdata(), float)[m], df.t.to_numpy()[m])
    assert {"Z1", "Z2", "Z3", "Z4"} <= set(legend_texts(ax))


def test_heading_unwrap(df):
    wrapped = df.assign(psi=np.angle(np.exp(1j * df.psi)))
    ax = plots.fig_heading(wrapped, unwrap=True).axes[0]
    ys = np.concatenate([np.asarray(ln.get_ydata(), float) for ln in ax.get_lines()])
    ys = ys[np.isfinite(ys)]
    ref = np.degrees(clean(df.psi))
    assert ys.max() - ys.min() == pytest.approx(np.nanmax(ref) - np.nanmin(ref), rel=1e-6)


# --------------------------------------------------------------------------- Fig 5
def test_errors(df):
    fig = plots.fig_errors(df, title="errors")
    assert isinstance(fig, Figure) and len(fig.axes) == 4
    nu = clean(df.nu)
    t = df.t.to_numpy()
    (a11, a12), (a21, a22) = np.array(fig.axes).reshape(2, 2)
    for ax, name in ((a11, "xi_1"), (a12, "xi_1"), (a21, "xi_2"), (a22, "xi_2")):
        np.testing.assert_array_equal(by_gid(ax, "funnel_upper").get_ydata(), nu)
        np.testing.assert_array_equal(by_gid(ax, "funnel_lower").get_ydata(), -nu)
        np.testing.assert_array_equal(by_gid(ax, name).get_ydata(), clean(df[name]))
        np.testing.assert_array_equal(by_gid(ax, name).get_xdata(), t)
        assert len(ax.collections) >= 1  # shaded funnel
    assert a11.get_ylabel() == r"$\xi_1$ [m]" and a21.get_ylabel() == r"$\xi_2$ [m]"
    assert a21.get_xlabel() == "t [s]"
    # Left column: full run, the initial 25 m funnel is in range.
    assert a11.get_ylim()[1] >= 25.0
    # Right column: last 80 % of the run, y-range tight around the late funnel/error.
    t0, t1 = t[0], t[-1]
    assert a12.get_xlim()[0] == pytest.approx(t0 + 0.2 * (t1 - t0))
    late = t >= t0 + 0.2 * (t1 - t0)
    bound = np.nanmax(np.abs(np.r_[nu[late], clean(df.xi_1)[late]]))
    lo, hi = a12.get_ylim()
    assert bound <= hi < 1.5 * bound and lo == pytest.approx(-hi)
    assert hi < 0.5 * a11.get_ylim()[1]
    assert "funnel" in " ".join(legend_texts(a11))
    render(fig)


# --------------------------------------------------------------------------- Figs 6, 7
@pytest.mark.parametrize("fn, cols, units", [
    (plots.fig_controls, ("tau_u", "tau_r"), ("[N]", "[N m]")),
    (plots.fig_internal, ("u", "r"), ("[m/s]", "[rad/s]")),
])
def test_two_panel_time_series(df, fn, cols, units):
    fig = fn(df)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    for ax, col, unit in zip(fig.axes, cols, units):
        ln = by_gid(ax, col)
        np.testing.assert_array_equal(ln.get_ydata(), clean(df[col]))
        np.testing.assert_array_equal(ln.get_xdata(), df.t.to_numpy())
        assert unit in ax.get_ylabel()
    assert fig.axes[-1].get_xlabel() == "t [s]"
    render(fig)


# --------------------------------------------------------------------------- Fig 8
def test_theta(df):
    fig = plots.fig_theta(df)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    for i, ax in enumerate(fig.axes, start=1):
        lines = ax.get_lines()
        assert len(lines) == 9
        for j in range(1, 10):
            col = f"theta_{i}_{j}"
            np.testing.assert_array_equal(by_gid(ax, col).get_ydata(), clean(df[col]))
        assert len(legend_texts(ax)) == 9
    render(fig)


def test_theta_sorts_numerically(df):
    # Column order in the frame must not matter (theta_1_10 would sort after theta_1_9).
    shuffled = df[list(reversed(df.columns))]
    ax = plots.fig_theta(shuffled).axes[0]
    assert [ln.get_gid() for ln in ax.get_lines()] == [f"theta_1_{j}" for j in range(1, 10)]


# --------------------------------------------------------------------------- Fig 9
def test_rho(df):
    fig = plots.fig_rho(df)
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    ax = fig.axes[0]
    assert len(ax.get_lines()) == 2
    for i in (1, 2):
        np.testing.assert_array_equal(by_gid(ax, f"rho_{i}").get_ydata(), clean(df[f"rho_{i}"]))
    assert len(legend_texts(ax)) == 2
    render(fig)


# --------------------------------------------------------------------------- Fig 13
def test_error_norms(df):
    other = df.copy()
    other["err_norm"] = 2.0 * df.err_norm
    other.loc[10:20, "err_norm"] = 0.0  # exact zeros must be clipped to the floor
    runs = {"proposed": df, "gradient descent": other, "no err_norm col": df.drop(columns="err_norm")}
    fig = plots.fig_error_norms(runs, title="cmp", floor=1e-3)
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    assert len(ax.get_lines()) == 3
    assert legend_texts(ax) == list(runs)
    e = np.asarray(by_gid(ax, "err_norm:gradient descent").get_ydata(), float)
    assert np.all(e[10:21] == 1e-3)
    m = np.isfinite(e)
    assert np.nanmin(e) >= 1e-3
    ref = clean(other.err_norm)
    keep = m & (ref > 1e-3)
    np.testing.assert_array_equal(e[keep], ref[keep])
    derived = np.asarray(by_gid(ax, "err_norm:no err_norm col").get_ydata(), float)
    np.testing.assert_allclose(derived[np.isfinite(derived)],
                               np.maximum(clean(df.err_norm), 1e-3)[np.isfinite(derived)])
    lo, hi = ax.get_ylim()
    assert 0 < lo <= 1e-3 and np.isfinite(hi)
    render(fig)


# --------------------------------------------------------------------------- writer
def test_paper_figures(df, tmp_path):
    out = tmp_path / "figs"
    paths = plots.paper_figures(df, out, prefix="A_", title="Simulation A")
    names = ["fig3_trajectory", "fig4_heading", "fig5_errors", "fig6_controls",
             "fig7_internal", "fig8_theta", "fig9_adaptive_bound"]
    assert [p.name for p in paths] == [f"A_{n}.png" for n in names]
    for p in paths:
        assert p.parent == out and p.is_file() and p.stat().st_size > 1000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(out.iterdir()) == sorted(paths)
    assert plt.get_fignums() == []  # all figures closed


# --------------------------------------------------------------------------- divergence
def _all_figures(df):
    figs = [plots.fig_trajectory(df), plots.fig_heading(df), plots.fig_errors(df),
            plots.fig_controls(df), plots.fig_internal(df), plots.fig_theta(df),
            plots.fig_rho(df), plots.fig_error_norms({"a": df, "b": df})]
    for fig in figs:
        assert isinstance(fig, Figure)
        render(fig)
        for ax in fig.axes:
            assert np.isfinite(ax.get_xlim()).all() and np.isfinite(ax.get_ylim()).all()
    return figs


def test_long_nan_inf_tail_does_not_raise(tmp_path):
    df = make_log(n=500, n_bad=200)  # 40 % of the run non-finite, incl. +-inf
    _all_figures(df)
    assert len(plots.paper_figures(df, tmp_path)) == 7


def test_frozen_and_nan_time_tail():
    df = make_log(n=400, n_bad=0)
    df.loc[300:, [c for c in df.columns if c not in ("t", "zone")]] = df.loc[299].drop(["t", "zone"]).values
    df.loc[380:, :] = np.nan  # even t and zone NaN
    _all_figures(df)


def test_all_nan_columns_do_not_raise(tmp_path):
    df = make_log(n=100, n_bad=0)
    for c in df.columns:
        if c != "t":
            df[c] = np.nan
    _all_figures(df)
    assert all(p.stat().st_size > 0 for p in plots.paper_figures(df, tmp_path))


def test_single_row_and_zoom_edge():
    df = make_log(n=10, n_bad=0).iloc[:1]
    _all_figures(df)
    _all_figures(make_log(n=10, n_bad=0).iloc[:2])


# --------------------------------------------------------------------------- size
def test_a_long_run_draws_no_more_artists_than_a_short_one(tmp_path):
    """What makes a figure slow is one artist per sample (a span or marker per step); lines of more points are not.

    The same log at 10x the samples (1800 s at 0.1 s against 180 s) must give the same artists per axes, and still
    render."""
    def artists(fig):
        return [len(ax.get_children()) for ax in fig.axes]

    for fn in (plots.fig_trajectory, plots.fig_heading, plots.fig_errors,
               plots.fig_controls, plots.fig_internal, plots.fig_theta, plots.fig_rho):
        short = fn(make_log(n=1_800, n_bad=50))
        long = fn(make_log(n=18_000, n_bad=50))
        assert artists(long) == artists(short), fn.__name__
        long.savefig(tmp_path / "f.png", dpi=120)
        plt.close(short)
        plt.close(long)
