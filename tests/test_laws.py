"""analysis.laws: every law at its own tuned gains — the specs share one objective, the table, the named errors."""
import pathlib
import tomllib

import numpy as np
import pandas as pd
import pytest

from funnel_jax.analysis import laws
from funnel_jax.cli.main import main

SPECS = pathlib.Path(__file__).resolve().parents[1] / "sweeps" / "laws_asv_small"


def run_cli(argv):
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


def _doc(name):
    return tomllib.loads((SPECS / name).read_text())


def test_every_law_is_tuned_with_the_same_objective_horizon_and_robust_batch():
    docs = {law: _doc(f"{law}.toml") for law in laws.LAWS}
    ref = docs["lookahead"]
    for law, d in docs.items():
        assert d["base"]["controller"] == law
        for key in ("loss", "robust"):
            assert d[key] == ref[key], f"{law}: [{key}] differs from lookahead's"
        for key in ("plant", "integrator", "dt", "tf", "profile"):
            assert d["base"][key] == ref["base"][key], f"{law}: base.{key}"
        assert {k: v for k, v in d["tune"].items() if k not in ("params", "bounds")} == \
            {k: v for k, v in ref["tune"].items() if k not in ("params", "bounds")}, law


def test_the_grids_of_starts_are_one_grid_and_the_tuned_ones_read_the_tunings():
    from funnel_jax.sweep.spec import parse_spec

    ref = None
    specs = sorted(SPECS.glob("eval_*.toml"))
    assert {f"eval_{law}_{g}.toml" for law in laws.LAWS for g in laws.GAINS} <= {p.name for p in specs}
    for path in specs:
        law, g = path.stem.split("_")[1:]
        assert g in laws.GAINS + laws.EXTRA, path.name
        text = path.read_text()
        d = tomllib.loads(text)
        grid = (d["axis"], d["base"]["tf"], d["base"]["dt"], d["base"]["params"]["seed"], d["verify"])
        assert ref is None or grid == ref, f"{path.name}: not the same grid"
        ref = grid
        assert d["base"]["controller"] == law
        if g == "tuned":
            assert d["base"]["params_file"] == f"results/laws_asv_small/tune_{law}/best.toml"
        else:
            parse_spec(text)  # the start's spec is valid as it stands
    # the grid's noise seed is not one the tuning saw
    seeds = _doc("pid.toml")["robust"][0]["values"]
    assert ref[3] not in seeds


def _grid(law, gains, n, n_unsafe, effort):
    return pd.DataFrame({"law": law, "gains": gains, "x0": np.arange(n), "violated": np.arange(n) < n_unsafe,
                         "diverged": False, "time_saturated": 9.0, "max_abs_tau_cmd_u": 50.0, "max_abs_tau_cmd_r": 5.0,
                         "iae_1": 1.0, "iae_2": 1.0, "effort": effort, "converged": np.arange(n) % 2 == 0,
                         "err_norm_at_300": 9.0, "err_norm_at_1800": np.linspace(0.1, 0.5, n)})


def test_the_table_counts_each_law_and_gain_set_on_its_own():
    df = pd.concat([_grid("pid", "start", 49, 10, 4.0), _grid("pid", "tuned", 49, 0, np.arange(49.0))])
    t = laws.law_table(df, tf=1800.0).set_index(["law", "gains"])
    assert t.loc[("pid", "start"), "k_safe"] == 39 and t.loc[("pid", "tuned"), "k_safe"] == 49
    # Wilson with k = n: n / (n + z²)
    assert t.loc[("pid", "tuned"), "lo_safe"] == pytest.approx(49 / (49 + 1.959963984540054 ** 2))
    assert t.loc[("pid", "tuned"), "effort_median"] == 24.0 and t.loc[("pid", "start"), "effort_median"] == 4.0
    assert t.loc[("pid", "start"), "converged_frac"] == pytest.approx(25 / 49)
    assert t.loc[("pid", "start"), "err_final_median"] == pytest.approx(0.3)  # the last norm time, not 300 s
    assert t.loc[("pid", "start"), "sat_median"] == pytest.approx(9.0 / 1800.0)


def test_study_laws_names_the_command_that_makes_what_is_missing(tmp_path, capsys):
    assert run_cli(["study", "laws", "--results", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "funnel-jax tune sweeps/laws_asv_small/pid.toml --out" in err and "not written" in err
    with pytest.raises(FileNotFoundError, match="funnel-jax tune sweeps/laws_asv_small/pid.toml"):
        laws.run(tmp_path, tmp_path / "out", log=lambda s: None)
    assert not (tmp_path / "out").exists()  # nothing half-written
