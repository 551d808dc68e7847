"""Components from outside the package: the documentation's one-file controller, plant and scenario
(docs/examples/mylaws.py, myboat.py, myscen.py, shown in docs/guide/extending.md), run and swept from the CLI."""
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


EXAMPLES = os.path.join(REPO, "docs", "examples")


def _example(name: str) -> str:
    """The text of docs/examples/NAME, the file the documentation includes."""
    with open(os.path.join(EXAMPLES, name), encoding="utf-8") as f:
        return f.read()


def cli(*args, cwd):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(cwd), REPO, os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "funnel_jax.cli.main", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


SPEC = """
name = "pd"
chunk_size = 2
[base]
controller = "mylaws:pd"
tf = 0.4
norm_times = [0.4]
[[axis]]
name = "kp"
values = [0.5, 1.0, 2.0]
"""


@pytest.mark.slow  # about 1 min of subprocesses; the plug-in plant below keeps the CLI path in the quick set
def test_readme_controller_is_swept_from_the_cli_and_its_unread_or_unknown_names_are_errors(tmp_path):
    (tmp_path / "mylaws.py").write_text(_example("mylaws.py"))
    (tmp_path / "pd.toml").write_text(SPEC)
    r = cli("sweep", "pd.toml", "--out", "out", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    chunks = sorted((tmp_path / "out").glob("chunk-*.parquet"))
    df = pd.concat([pd.read_parquet(c) for c in chunks], ignore_index=True)
    assert len(df) == 3 and not df.diverged.any() and np.all(np.isfinite(df.iae_1))
    # Each swept run is the library's run of the same law and value (the sweep plumbing changes nothing).
    sys.path.insert(0, str(tmp_path))
    try:
        import funnel_jax as fj

        cfg = fj.RunConfig(controller="mylaws:pd", tf=0.4, log_interval=0.4, norm_times=(0.4,))
        for kp, iae in zip(df.kp, df.iae_1):
            p = fj.default_params(cfg)
            lib = fj.simulate(p._replace(controller=p.controller._replace(kp=np.array([kp, kp]))), cfg)
            assert iae == pytest.approx(float(lib.metrics["iae_1"]), rel=1e-12)
    finally:
        sys.path.remove(str(tmp_path))
    # The same law by the same name in a single run; its extra signal is a logged column.
    r = cli("simulate", "--controller", "mylaws:pd", "--set", "kp=2", "--tf", "0.4", "--log-interval", "0.2",
            "--out", "one.parquet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    one = pd.read_parquet(tmp_path / "one.parquet")
    assert {"ratio_1", "ratio_2"} <= set(one.columns)
    np.testing.assert_allclose(one.ratio_1, np.abs(one.xi_1) / one.nu, rtol=1e-12)
    # τ is the example's law on every logged row: D̂ (-k_p ξ - k_d Rᵀė), Rᵀė = ξ̇ + r S ξ, D̂ = (m̂_u, m̂_r / L).
    rde1, rde2 = one.xi_dot_1 - one.r * one.xi_2, one.xi_dot_2 + one.r * one.xi_1
    np.testing.assert_allclose(one.tau_u, 47.5 * (-2.0 * one.xi_1 - 2.0 * rde1), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(one.tau_r, 13.4 * (-2.0 * one.xi_2 - 2.0 * rde2), rtol=1e-9, atol=1e-9)
    # Names the selected law does not have, or never reads: exit 2, nothing written.
    r = cli("simulate", "--controller", "mylaws:pd", "--set", "k1=3", "--tf", "0.4", "--out", "x.parquet", cwd=tmp_path)
    assert r.returncode == 2 and "unknown parameter 'k1'" in r.stderr
    r = cli("simulate", "--controller", "paper", "--set", "lookahead=2", "--tf", "0.4", "--out", "x.parquet",
            cwd=tmp_path)
    assert r.returncode == 2 and "never read" in r.stderr
    (tmp_path / "bad.toml").write_text(SPEC.replace('controller = "mylaws:pd"', 'controller = "no-funnel"')
                                       .replace('name = "kp"', 'name = "lookahead"'))
    r = cli("sweep", "bad.toml", "--out", "bad", cwd=tmp_path)
    assert r.returncode == 2 and "never read" in r.stderr and not (tmp_path / "bad").exists()
    r = cli("simulate", "--controller", "lookahed", "--tf", "0.4", cwd=tmp_path)
    assert r.returncode == 2 and "did you mean 'lookahead'" in r.stderr
    assert not (tmp_path / "x.parquet").exists()


def test_a_plant_from_outside_the_package_is_simulated_and_swept(tmp_path):
    """One file, no registration: `--plant myboat:factory`; with c_u = 0 it is the vessel, bit for bit."""
    (tmp_path / "myboat.py").write_text(_example("myboat.py"))
    sys.path.insert(0, str(tmp_path))
    try:
        import funnel_jax as fj

        cfg = fj.RunConfig(plant="myboat:factory", controller="lookahead", tf=0.5, log_interval=0.5)
        p = fj.default_params(cfg)
        vessel_cfg = cfg.replace(plant="vessel")
        ref = fj.simulate(fj.default_params(vessel_cfg), vessel_cfg).metrics
        same = fj.simulate(p._replace(vessel=p.vessel._replace(c_u=0.0)), cfg).metrics
        for k in ("iae_1", "iae_2", "ise_1", "effort", "max_abs_r"):
            assert float(same[k]) == float(ref[k]), k  # the plug-in adds nothing when c_u = 0
        drag = fj.simulate(p, cfg).metrics
        assert float(drag["iae_1"]) != float(ref["iae_1"])  # … and its extra term is read
    finally:
        sys.path.remove(str(tmp_path))
    spec = ('name = "boat"\nchunk_size = 2\n[base]\nplant = "myboat:factory"\ncontroller = "lookahead"\ntf = 0.4\n'
            'norm_times = [0.4]\n[[axis]]\nname = "c_u"\nvalues = [0.0, 5.0, 50.0]\n')
    (tmp_path / "boat.toml").write_text(spec)
    r = cli("sweep", "boat.toml", "--out", "out", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    df = pd.concat([pd.read_parquet(c) for c in sorted((tmp_path / "out").glob("chunk-*.parquet"))], ignore_index=True)
    assert list(df.c_u) == [0.0, 5.0, 50.0] and df.iae_1.nunique() == 3
    bad = cli("simulate", "--plant", "myboat:factory", "--set", "c_v=1", "--tf", "0.2", "--out", "x.parquet",
              cwd=tmp_path)
    assert bad.returncode == 2 and "c_v" in bad.stderr and not (tmp_path / "x.parquet").exists()


@pytest.mark.slow  # about 1 min of subprocesses, as the controller above
def test_a_scenario_from_outside_the_package_is_simulated_and_swept(tmp_path):
    """The documentation's one file: `--scenario myscen:circle` (or an entry point).

    The logged reference is the analytic circle.
    """
    (tmp_path / "myscen.py").write_text(_example("myscen.py"))
    # An installed distribution's entry point, as `pip install` of a package declaring
    # [project.entry-points."funnel_jax.scenarios"] round = "myscen:circle" would leave it.
    dist = tmp_path / "myscen-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: myscen\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[funnel_jax.scenarios]\nround = myscen:circle\n")
    sys.path.insert(0, str(tmp_path))
    try:
        import funnel_jax as fj
        from funnel_jax import registry

        assert "round" in registry.scenarios.names()
        cfg = fj.RunConfig(scenario="myscen:circle", controller="lookahead", tf=2.0, log_interval=0.5,
                           norm_times=(2.0,))
        p = fj.default_params(cfg)
        res = fj.simulate(p._replace(scenario=p.scenario._replace(radius=12.0)), cfg)
        t = np.asarray(res.log.t)
        want = np.stack([12.0 * np.cos(0.05 * t), 12.0 * np.sin(0.05 * t)], axis=-1)
        np.testing.assert_allclose(np.asarray(res.log.p_d), want, rtol=0, atol=1e-12)
        assert not bool(res.metrics["diverged"]) and float(res.metrics["max_ratio"]) < 1.0
        # The entry point is the same scenario; the drift is read (with a current) and changes the run.
        same = fj.simulate(p, cfg.replace(scenario="round")).metrics
        base = fj.simulate(p, cfg).metrics
        assert float(same["iae_1"]) == float(base["iae_1"])
        drift = fj.simulate(p._replace(scenario=p.scenario._replace(drift=0.3)), cfg).metrics
        assert float(drift["iae_1"]) != float(base["iae_1"])
    finally:
        sys.path.remove(str(tmp_path))
    spec = ('name = "circle"\nchunk_size = 2\n[base]\nscenario = "myscen:circle"\ncontroller = "lookahead"\n'
            'tf = 0.4\nnorm_times = [0.4]\n[[axis]]\nname = "radius"\nvalues = [8.0, 10.0, 12.0]\n')
    (tmp_path / "circle.toml").write_text(spec)
    r = cli("sweep", "circle.toml", "--out", "out", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    df = pd.concat([pd.read_parquet(c) for c in sorted((tmp_path / "out").glob("chunk-*.parquet"))], ignore_index=True)
    assert list(df.radius) == [8.0, 10.0, 12.0] and df.iae_1.nunique() == 3 and not df.diverged.any()
    # The CLI run by the entry point's name logs the analytic reference.
    r = cli("simulate", "--scenario", "round", "--controller", "lookahead", "--set", "omega=0.1", "--tf", "0.4",
            "--log-interval", "0.1", "--out", "one.parquet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    one = pd.read_parquet(tmp_path / "one.parquet")
    np.testing.assert_allclose(one.x_d, 10.0 * np.cos(0.1 * one.t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(one.y_d, 10.0 * np.sin(0.1 * one.t), rtol=0, atol=1e-12)
    # Simulation A's names do not exist here; the drift is never read without a current: exit 2, nothing written.
    r = cli("simulate", "--scenario", "myscen:circle", "--set", "current_scale=0", "--tf", "0.4", "--out", "x.parquet",
            cwd=tmp_path)
    assert r.returncode == 2 and "current_scale" in r.stderr
    (tmp_path / "bad.toml").write_text(spec.replace('tf = 0.4', 'tf = 0.4\ncurrent_layout = "none"')
                                       .replace('name = "radius"', 'name = "drift"'))
    r = cli("sweep", "bad.toml", "--out", "bad", cwd=tmp_path)
    assert r.returncode == 2 and "never read" in r.stderr and "drift" in r.stderr and not (tmp_path / "bad").exists()
    assert not (tmp_path / "x.parquet").exists()
