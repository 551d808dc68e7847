"""Grids refined at the boundary: the plan of each level, log axes, resume, shards, bad input, the map."""
import itertools
import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from funnel_jax.sweep import SpecError, load_dataset, parse_spec, plan_table, run_sweep
from funnel_jax.sweep.refine import Geometry, fine_classes, geometry, level_plan

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# 2 headings × a 5 × 5 start grid, refined twice: an effective 17 × 17 per heading (no simulation needed to plan).
GRID = """
name = "grid"
[base]
tf = 1.0
[[axis]]
name = "psi0"
values = [0.0, 1.0]
[[axis]]
name = "x0"
linspace = [-4.0, 4.0, 5]
[[axis]]
name = "y0"
linspace = [-4.0, 4.0, 5]
[refine]
levels = 2
axes = ["x0", "y0"]
"""


def results(plan: pd.DataFrame, violated) -> pd.DataFrame:
    """Hand-made results: the outcome class of each run from ``violated(row)`` (left funnel or safe)."""
    v = np.array([bool(violated(r)) for r in plan.itertuples()])
    return plan.assign(violated=v, diverged=False, max_ratio=np.where(v, 1.5, 0.5))


def expected_new(done: pd.DataFrame, violated_at, s: int, shape) -> set:
    """The points a level must add, by the rule read literally: every cell of size s whose 4 corners were run
    and differ in class gives its 3 × 3 points at spacing s / 2 that were not run."""
    ran = set(zip(done.i_x0, done.i_y0))
    new = set()
    for a in range(0, shape[0] - 1, s):
        for b in range(0, shape[1] - 1, s):
            corners = [(a + i * s, b + j * s) for i in (0, 1) for j in (0, 1)]
            if all(c in ran for c in corners) and len({violated_at(c) for c in corners}) > 1:
                new |= {(a + i * s // 2, b + j * s // 2) for i in range(3) for j in range(3)} - ran
    return new


def test_a_straight_boundary_splits_only_the_cells_along_it():
    spec = parse_spec(GRID)
    fine = spec.refine.fine[0]
    assert len(fine) == 17 and np.allclose(fine, np.linspace(-4, 4, 17))

    def unsafe(r):
        return r.x0 > 0.5  # the boundary: the line x0 = 0.5, between fine indices 9 and 10

    def at(c):
        return fine[c[0]] > 0.5

    done = results(plan_table(spec), unsafe)
    assert len(done) == 50 and set(done.level) == {0} and done.i_x0.max() == 16
    for level, s in ((1, 4), (2, 2)):
        plan = level_plan(spec, done, level)
        for psi in (0.0, 1.0):
            got = set(zip(plan[plan.psi0 == psi].i_x0, plan[plan.psi0 == psi].i_y0))
            assert got == expected_new(done[done.psi0 == psi], at, s, (17, 17))
        # only the column of cells across x0 = 0.5 splits: [0, 2] at level 1, [0, 1] at level 2
        assert set(plan.x0) == ({0.0, 1.0, 2.0} if level == 1 else {0.0, 0.5, 1.0})
        assert (plan.level == level).all() and plan._run_id.tolist() == list(range(len(done), len(done) + len(plan)))
        assert np.array_equal(plan.x0.to_numpy(), fine[plan.i_x0]) and np.array_equal(plan.y0, fine[plan.i_y0])
        done = pd.concat([done, results(plan, unsafe)], ignore_index=True)
    # filled on the finest grid, every point has the class of the boundary it was refined at
    for lattice in fine_classes(done, geometry(spec), ["psi0"]).values():
        assert np.array_equal(lattice, np.broadcast_to((fine > 0.5)[:, None], (17, 17)).astype(float))


def test_a_uniform_class_splits_nothing():
    spec = parse_spec(GRID)
    done = results(plan_table(spec), lambda r: True)
    assert len(level_plan(spec, done, 1)) == 0


def test_slices_are_refined_apart_and_a_level_plan_is_a_pure_function():
    spec = parse_spec(GRID)
    done = results(plan_table(spec), lambda r: r.psi0 == 1.0 and r.y0 < -1.0)  # heading 0: safe throughout
    plan = level_plan(spec, done, 1)
    assert set(plan.psi0) == {1.0} and set(plan.y0) == {-2.0, -1.0, 0.0}
    again = level_plan(spec, done.sample(frac=1.0, random_state=3), 1)  # row order does not matter
    pd.testing.assert_frame_equal(plan, again)
    keys = list(zip(plan.psi0, plan.i_x0, plan.i_y0))
    assert keys == sorted(keys)  # C order of the axes, the refined ones by their finest index


def test_logspace_axes_refine_in_log_space():
    spec = parse_spec("""
[base]
tf = 1.0
[[axis]]
name = "k1"
logspace = [0.0, 2.0, 3]
[[axis]]
name = "k2"
linspace = [10.0, 30.0, 3]
[refine]
levels = 1
axes = ["k1", "k2"]
""")
    assert spec.refine.log == (True, False)
    assert np.allclose(spec.axes[0].values[:, 0], [1.0, 10.0, 100.0])
    done = results(plan_table(spec), lambda r: r.k1 > 5.0)  # between 1 and 10
    plan = level_plan(spec, done, 1)
    assert np.allclose(sorted(set(plan.k1)), [1.0, np.sqrt(10.0), 10.0])  # the geometric midpoint, √(1·10)
    assert set(plan.k2) == {10.0, 15.0, 20.0, 25.0, 30.0} and len(plan) == 3 * 5 - 2 * 3  # both cells across it


def test_event_times_split_cells_of_one_class_beyond_their_tolerance():
    text = GRID.replace('axes = ["x0", "y0"]', 'axes = ["x0", "y0"]\ntimes = ["divergence_time"]\ntime_rtol = 0.1')
    spec = parse_spec(text)
    plan = plan_table(spec)
    # every run diverges inside the funnel, at 10 s + x0: neighbours 2 m apart differ by 2 s (> 10 % of ≤ 14 s)
    done = plan.assign(violated=False, diverged=True, max_ratio=0.5, divergence_time=10.0 + plan.x0)
    assert len(level_plan(spec, done, 1)) == 2 * (9 * 9 - 5 * 5)  # every cell splits: all of the 9 × 9 lattice
    slow = done.assign(divergence_time=100.0 + 0.1 * done.x0)  # 0.2 s apart on ≈ 100 s: within 10 %
    assert len(level_plan(spec, slow, 1)) == 0
    never = done.assign(divergence_time=np.where(done.x0 > 0, np.nan, 50.0))  # one diverged, one did not
    assert set(level_plan(spec, never, 1).x0) == {0.0, 1.0, 2.0}


def test_three_refined_axes_split_cubes():
    spec = parse_spec("""
[base]
tf = 1.0
[[axis]]
name = "x0"
linspace = [-4.0, 4.0, 3]
[[axis]]
name = "y0"
linspace = [-4.0, 4.0, 3]
[[axis]]
name = "psi0"
linspace = [0.0, 1.0, 3]
[refine]
levels = 1
axes = ["x0", "y0", "psi0"]
""")
    done = results(plan_table(spec), lambda r: r.x0 > 1.0)  # a plane between the middle and the last x0
    plan = level_plan(spec, done, 1)
    # 4 cubes split, 5 × 5 × 3 points between x0 = 0 and 4 (x0 ∈ {0, 2, 4}) less the 3 × 3 × 2 corners run
    assert len(plan) == 3 * 5 * 5 - 2 * 3 * 3 and set(plan.x0) == {0.0, 2.0, 4.0}
    want = {(i, j, k) for i, j, k in itertools.product((2, 3, 4), range(5), range(5))} - \
        {(i, j, k) for i, j, k in itertools.product((2, 4), (0, 2, 4), (0, 2, 4))}
    assert set(zip(plan.i_x0, plan.i_y0, plan.i_psi0)) == want


@pytest.mark.parametrize("edit, message", [
    (('axes = ["x0", "y0"]', 'axes = ["psi0", "x0"]'), "refine.axes: 'psi0' is a values axis"),
    (('axes = ["x0", "y0"]', 'axes = ["k1", "x0"]'), "refine.axes: 'k1' is not an axis of this sweep"),
    (('axes = ["x0", "y0"]', 'axes = ["x0", "x0"]'), "names an axis twice"),
    (('axes = ["x0", "y0"]', 'axes = "x0"'), "refine.axes: 'x0' must be a list of 1 to 3 axis names"),
    (("levels = 2", "levels = 0"), r"refine.levels: 0 must be an integer in \[1, 12\]"),
    (("levels = 2", "levels = 2.5"), r"refine.levels: 2.5 must be an integer"),
    (("levels = 2", ""), "refine: missing 'levels'"),
    (("levels = 2", "levels = 2\ntime_rtol = 0.0"), r"refine.time_rtol: 0.0 must be a finite number > 0"),
    (("levels = 2", "levels = 2\ntime_rtol = -0.1"), r"refine.time_rtol: -0.1 must be a finite number > 0"),
    (("levels = 2", 'levels = 2\ntimes = ["max_ratio"]'), "refine.times: .* must be a list of distinct event times"),
    (("levels = 2", "levels = 2\nlevel = 1"), "refine: unknown key 'level'; did you mean 'levels'?"),
    (("levels = 2", "levels = 11"), "more than 16777216 points"),
])
def test_bad_refine_tables_are_named_errors_before_any_compute(edit, message):
    with pytest.raises(SpecError, match=message):
        parse_spec(GRID.replace(*edit))


def test_a_one_value_axis_cannot_be_refined():
    with pytest.raises(SpecError, match="refine.axes: 'y0' has 1 value"):
        parse_spec(GRID.replace("linspace = [-4.0, 4.0, 5]\n[refine]", "linspace = [-4.0, 4.0, 1]\n[refine]"))


def test_every_verify_option_is_accepted_with_refine():
    spec = parse_spec(GRID + "\n[verify]\nrefine = 2\nintegrator = \"rk4\"\n")
    assert spec.verify is not None and spec.refine.levels == 2


@pytest.mark.parametrize("edit", [('axes = ["x0", "y0"]', 'axes = ["psi0", "x0"]'), ("levels = 2", "levels = 0"),
                                  ("levels = 2", "levels = 2\ntime_rtol = 0"),
                                  ("levels = 2", 'levels = 2\ntimes = ["effort"]')])
def test_the_cli_exits_2_on_a_bad_refine_table(edit, tmp_path, capsys, monkeypatch):
    from funnel_jax.cli.main import main

    monkeypatch.chdir(tmp_path)
    path = tmp_path / "bad.toml"
    path.write_text(GRID.replace(*edit))
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "refine." in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# ---- with simulation: a tiny refined sweep (3 × 3 starts far outside and inside the funnel, 0.4 s) -------------

SMALL = """
name = "refined_small"
chunk_size = 8
[base]
controller = "lookahead"
tf = 0.4
[[axis]]
name = "psi0"
values = [0.0, 1.0]
[[axis]]
name = "x0"
linspace = [-40.0, 40.0, 3]
[[axis]]
name = "y0"
linspace = [-40.0, 40.0, 3]
[refine]
levels = 2
axes = ["x0", "y0"]
"""


@pytest.fixture(scope="module")
def refined(tmp_path_factory):
    out = tmp_path_factory.mktemp("refined") / "small"
    res = run_sweep(parse_spec(SMALL), out)
    return out, res


def test_a_refined_sweep_runs_its_levels_as_chunks(refined):
    out, res = refined
    df = load_dataset(out)
    man = json.loads((out / "_manifest.json").read_text())
    assert res.complete and man["refine"]["complete"] and res.n_runs == len(df) == man["n_runs"]
    assert df._run_id.tolist() == list(range(len(df))) and df._pset_hash.nunique() == len(df)
    levels = man["refine"]["planned"]
    assert [lv["runs"] for lv in levels] == df.level.value_counts().sort_index().tolist()
    assert levels[0]["runs"] == 18 and len(levels) >= 2  # the boundary of the funnel's start region splits
    for lv in levels:  # each level starts a chunk; a chunk holds one level's runs
        rows = df[df.level == lv["level"]]
        assert set(rows._chunk) == set(range(lv["first_chunk"], lv["first_chunk"] + lv["chunks"]))
    spec = parse_spec(SMALL)
    for lv in range(1, len(levels)):  # every level is the plan of the rows before it
        want = level_plan(spec, df[df.level < lv], lv)
        got = df[df.level == lv][list(want.columns)].reset_index(drop=True)
        pd.testing.assert_frame_equal(got, want)
    if len(levels) <= spec.refine.levels:  # it stopped early: the next level splits nothing
        assert len(level_plan(spec, df, len(levels))) == 0


class StopAfter:
    """An executor that computes chunks locally and is interrupted (Ctrl-C) once ``n`` of them are done."""

    def __init__(self, n):
        from funnel_jax.sweep.execute import LocalExecutor

        self.inner, self.left = LocalExecutor(), n

    def session(self):
        return self.inner.session()

    def run(self, spec, jobs, progress):
        for item in self.inner.run(spec, jobs, progress):
            if self.left == 0:
                raise KeyboardInterrupt
            self.left -= 1
            yield item


def test_resume_after_an_interrupt_gives_the_same_rows(refined, tmp_path):
    out, _ = refined
    spec = parse_spec(SMALL)
    part = tmp_path / "part"
    with pytest.raises(KeyboardInterrupt):  # the coarse grid's 3 chunks (8 + 8 + 2 runs) and one of level 1
        run_sweep(spec, part, executor=StopAfter(4))
    assert sorted(p.name for p in part.glob("chunk-*.parquet")) == [f"chunk-{j:06d}.parquet" for j in range(4)]
    with pytest.raises(SpecError, match="pass --resume"):
        run_sweep(spec, part)
    res = run_sweep(spec, part, resume=True)
    assert res.complete and res.chunks_skipped == [0, 1, 2, 3]
    a, b = load_dataset(part), load_dataset(out)
    pd.testing.assert_frame_equal(a, b)
    plans = [json.loads((d / "_manifest.json").read_text())["refine"]["planned"] for d in (part, out)]
    assert plans[0] == plans[1]  # the same plan of every level, to the byte (its sha256)
    assert run_sweep(spec, part).chunks_run == []  # complete: left as it is


def test_shards_merge_to_the_unsharded_refined_sweep(refined, tmp_path):
    out, _ = refined
    spec = parse_spec(SMALL)
    merged = tmp_path / "merged"
    first = run_sweep(spec, merged, shard=(0, 2))
    assert not first.complete  # the coarse grid waits for shard 1's chunk
    for _ in range(6):
        done = [run_sweep(spec, merged, shard=(i, 2), resume=True).complete for i in range(2)]
        if all(done):
            break
    assert all(done)
    pd.testing.assert_frame_equal(load_dataset(merged), load_dataset(out))


def test_a_changed_refinement_is_refused_on_resume(refined, tmp_path):
    out, _ = refined
    for old, new in (("levels = 2", "levels = 1"), ('axes = ["x0", "y0"]', 'axes = ["x0", "y0"]\ntime_rtol = 0.2')):
        with pytest.raises(SpecError, match="holds another sweep"):
            run_sweep(parse_spec(SMALL.replace(old, new)), out, resume=True)


def test_the_map_of_a_refined_dataset_draws_it_on_its_finest_grid(refined, tmp_path):
    out, _ = refined
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    png = tmp_path / "map.png"
    r = subprocess.run([sys.executable, "-m", "funnel_jax.cli.main", "map", str(out), "--x", "x0", "--y", "y0",
                        "--linear", "--out", str(png)], capture_output=True, text=True, cwd=tmp_path, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 10_000
    r = subprocess.run([sys.executable, "-m", "funnel_jax.cli.main", "map", str(out), "--x", "x0", "--y", "psi0",
                        "--linear", "--out", str(png)], capture_output=True, text=True, cwd=tmp_path, env=env,
                       timeout=300)
    assert r.returncode == 2 and "refined over x0, y0" in r.stderr


# ---- the map of a synthetic refined dataset (no simulation) ----------------------------------------------------


def synthetic():
    """A refined dataset made by hand: a disc of 'left funnel' in a safe square, two headings, 3 levels."""
    spec = parse_spec(GRID.replace("levels = 2", "levels = 3"))

    def unsafe(r):
        return (r.x0 - 0.3) ** 2 + (r.y0 + 0.2) ** 2 < 4.0 + r.psi0

    done = results(plan_table(spec), unsafe)
    for level in (1, 2, 3):
        done = pd.concat([done, results(level_plan(spec, done, level), unsafe)], ignore_index=True)
    return spec, done.assign(first_violation_time=np.where(done.violated, 1.0 + done.level, np.nan),
                             divergence_time=np.nan)


def test_a_refined_outcome_grid_fills_unsplit_cells_with_their_corners_class():
    from funnel_jax.analysis.maps import refined_outcome_grid, run_cells

    spec, df = synthetic()
    geom = Geometry.from_json(json.loads(json.dumps(geometry(spec).to_json())))  # as the manifest keeps it
    assert all(np.array_equal(a, b) for a, b in zip(geom.fine, spec.refine.fine))
    g = refined_outcome_grid(df, "x0", "y0", geom, ["psi0"])
    x, y = np.meshgrid(g.columns.to_numpy(), g.index.to_numpy())
    truth = np.zeros_like(x)  # worst over the two headings: the larger disc (ψ0 = 1)
    truth[(x - 0.3) ** 2 + (y + 0.2) ** 2 < 5.0] = 1.0
    assert g.shape == (33, 33) and np.isfinite(g.to_numpy()).all()
    assert (g.to_numpy() == truth).mean() > 0.99  # a disc resolved at its boundary: a point or two at most differ
    assert len(df) < 0.5 * 2 * 33 * 33
    one = refined_outcome_grid(df[df.psi0 == 0.0], "x0", "y0", geom, ["psi0"])
    assert (one.to_numpy() == ((x - 0.3) ** 2 + (y + 0.2) ** 2 < 4.0)).mean() > 0.99
    cells = run_cells(df, "x0", "y0", geom, "first_violation_time")
    coarse = cells[cells.level == 0]
    assert np.allclose(coarse.x1 - coarse.x0, 2.0) and np.allclose((cells[cells.level == 3].x1 -
                                                                     cells[cells.level == 3].x0), 0.25)
    assert cells.level.is_monotonic_increasing


def test_the_refined_figure_draws_three_panels():
    from funnel_jax.analysis.maps import fig_refined_maps

    spec, df = synthetic()
    fig = fig_refined_maps(df, "x0", "y0", geometry(spec), ["psi0"], title="synthetic", log=False)
    assert len(fig.axes) >= 3 and "refined:" in fig._suptitle.get_text()
    assert "effective 33 × 33" in fig._suptitle.get_text()


@pytest.mark.slow  # Ray starts workers, which compile again
def test_the_ray_executor_gives_the_local_refined_dataset(refined, tmp_path):
    pytest.importorskip("ray")
    out, _ = refined
    spec_path = tmp_path / "small.toml"
    spec_path.write_text(SMALL)
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""), RAY_ADDRESS="local")
    r = subprocess.run([sys.executable, "-m", "funnel_jax.cli.main", "sweep", str(spec_path), "--out",
                        str(tmp_path / "ray"), "--executor", "ray", "--no-progress"], capture_output=True, text=True,
                       cwd=tmp_path, env=env, timeout=1200)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["complete"] and summary["n_runs"] == len(load_dataset(out))
    pd.testing.assert_frame_equal(load_dataset(tmp_path / "ray"), load_dataset(out))


def test_the_comparison_counts_the_finest_grid_points_in_the_uniform_class(refined, tmp_path):
    from funnel_jax.analysis.maps import write_refine_comparison
    from funnel_jax.sweep.classes import CLASSES, classify

    out, _ = refined
    uniform = SMALL.replace("[refine]\nlevels = 2\naxes = [\"x0\", \"y0\"]\n", "").replace(
        "linspace = [-40.0, 40.0, 3]", "linspace = [-40.0, 40.0, 9]")
    run_sweep(parse_spec(uniform), tmp_path / "uniform")
    md, js = write_refine_comparison(str(out), str(tmp_path / "uniform"), str(tmp_path / "cmp"))
    c = json.loads(open(js).read())
    u, r = load_dataset(tmp_path / "uniform"), load_dataset(out)
    assert c["points"] == len(u) == 2 * 9 * 9 and c["runs_refined"] == len(r) and c["runs_uniform"] == len(u)
    # independently: a uniform run's class against the refined dataset's run there, or the corners of its cell
    lattices = fine_classes(r, geometry(parse_spec(SMALL)), ["psi0"])
    ux = ((u.x0 + 40.0) / 10.0).round().astype(int)
    uy = ((u.y0 + 40.0) / 10.0).round().astype(int)
    got = np.array([lattices[(p,)][i, j] for p, i, j in zip(u.psi0, ux, uy)])
    same = got == classify(u).cat.codes.to_numpy()
    assert c["agree"] == int(same.sum()) and len(c["differ"]) == int((~same).sum())
    assert c["shared_runs"] == len(r) and c["shared_runs_same_class"] == len(r)
    assert {d["uniform"] for d in c["differ"]} <= set(CLASSES) and "Agreement" in open(md).read()
