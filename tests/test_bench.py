"""Bench: the peers agree with funnel_jax (and so with each other), the flop count, the CLI pipeline."""
import json

import numpy as np
import pytest

import funnel_jax as fj
from funnel_jax.bench import pack, peer_numpy
from funnel_jax.bench.flops import count_step
from funnel_jax.cli.main import main
from funnel_jax.sim.rollout import simulate_batch


def _batch(n=6):
    k1 = np.stack([np.linspace(4.0, 12.0, n)] * 2, -1)
    k2 = np.full((n, 2), 39.5)
    k2[2] = 1e6  # Euler-unstable: diverges within the horizon
    psi0 = np.linspace(-1.0, 2.0, n)
    return fj.Params(controller=fj.ControllerParams(k1=k1, k2=k2), scenario=fj.ScenarioParams(psi0=psi0))


def _check(X, A, params, cfg):
    res = simulate_batch(params, cfg)
    f = res.final
    want = np.concatenate([np.stack([np.asarray(a) for a in f.plant], -1), np.asarray(f.ctrl.integral),
                           np.asarray(f.ctrl.theta).reshape(-1, 18), np.asarray(f.ctrl.rho)], -1)
    np.testing.assert_allclose(X, want, rtol=1e-9, atol=1e-10)
    got = pack.finalize(A, cfg.tf, cfg.norm_times)
    assert set(got) <= set(res.metrics) and len(got) >= 25
    for k, v in got.items():
        np.testing.assert_allclose(v, np.asarray(res.metrics[k]), rtol=1e-9, atol=1e-12, err_msg=k)
    assert got["diverged"][2] and not got["diverged"].all()  # agreement covers diverged and live runs


@pytest.mark.parametrize("controller", ["paper", "lookahead"])
def test_numpy_peer_agrees_with_funnel_jax_including_a_diverging_run(controller):
    cfg = fj.RunConfig(controller=controller, tf=0.3, log_interval=0.1, norm_times=(0.1, 0.3, 5.0))
    params = _batch()
    ns = pack.norm_steps(cfg.norm_times, cfg.dt, cfg.n_steps)
    _check(*peer_numpy.rollout(pack.pack(params, 6), cfg.n_steps, cfg.dt, controller, ns), params, cfg)


def test_numba_peer_agrees_with_funnel_jax_serial_and_prange():
    peer_numba = pytest.importorskip("funnel_jax.bench.peer_numba")
    cfg = fj.RunConfig(controller="paper", tf=0.3, log_interval=0.1, norm_times=(0.1, 0.3))
    params = _batch()
    ns = pack.norm_steps(cfg.norm_times, cfg.dt, cfg.n_steps)
    for parallel in (False, True):
        _check(*peer_numba.rollout(pack.pack(params, 6), cfg.n_steps, cfg.dt, "paper", ns, parallel=parallel),
               params, cfg)


@pytest.mark.parametrize("controller", ["paper", pytest.param("lookahead", marks=pytest.mark.slow)])
def test_numba_rk4_peer_agrees_with_funnel_jax_rk4(controller):
    """The peer's RK4 (controller re-evaluated at every stage) is funnel_jax's, including a diverging run."""
    peer_numba = pytest.importorskip("funnel_jax.bench.peer_numba")
    cfg = fj.RunConfig(controller=controller, integrator="rk4", tf=0.3, log_interval=0.1, norm_times=(0.1, 0.3))
    params = _batch()
    ns = pack.norm_steps(cfg.norm_times, cfg.dt, cfg.n_steps)
    _check(*peer_numba.rollout(pack.pack(params, 6), cfg.n_steps, cfg.dt, controller, ns, integrator="rk4"),
           params, cfg)


def test_pack_puts_every_field_in_its_column():
    params = _batch(3)
    P = pack.pack(params, 3)
    assert P.shape == (3, pack.N_PARAMS)
    np.testing.assert_array_equal(P[:, pack.col("controller.k1") + 1], np.linspace(4.0, 12.0, 3))
    np.testing.assert_array_equal(P[:, pack.col("scenario.psi0")], np.linspace(-1.0, 2.0, 3))
    assert np.all(P[:, pack.col("vessel.m_v")] == 104.05)


def test_flop_count_sees_the_papers_transcendentals():
    c = count_step(fj.RunConfig(controller="paper"))
    # 12 Gaussian memberships + 2 robust-term decays + 2 softplus = 16 exp; 2 tanh (eq 9) …
    assert c["exp"] == 16 and c["tanh"] == 2 and c["logistic"] == 2
    # … while cos ψ, sin ψ and the softplus's log1p are fastmath polynomials: flops, not calls
    assert "log1p" not in c and c.get("cos", 0) <= 1
    assert 300 < c["flops"] < 2000
    assert "pow" not in c  # l = 1 is specialised away
    general = count_step(fj.RunConfig(controller="paper"), fj.Params(controller=fj.ControllerParams(l=0.75)))
    assert general["pow"] == 6  # x1^(2l-1), |x1|^(2l-2), z^(2l-1) on both axes


@pytest.mark.slow
def test_bench_cli_quick_writes_table_json_and_throughput(tmp_path, capsys):
    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "bench.md").read_text()
    assert "| funnel_jax | euler | float64 | 64 |" in table and "numpy-loop" in table and "Agreement" in table
    # RK4, the maps' integration, beside the Numba prange peer's RK4, and its cost in Euler steps
    assert "| funnel_jax | rk4 | float64 | 64 |" in table and "| numba-prange | rk4 |" in table
    assert "One RK4 step of funnel_jax costs" in table and "One RK4 step of numba-prange costs" in table
    data = json.loads((tmp_path / "bench.json").read_text())
    impls = {c["impl"] for c in data["cases"]}
    assert {"numpy-loop", "numpy-batch", "funnel_jax"} <= impls
    assert all(c["run_steps_per_s"] > 0 for c in data["cases"])
    assert all(a["state"] < 1e-8 for a in data["agreement"]["lookahead"].values())
    assert json.loads((tmp_path / "throughput.json").read_text())["run_steps_per_s"] > 0
    grad = data["gradient"]["cases"][0]  # the gradient section ran, its agreement check included
    assert grad["n_params"] == 3 and grad["reverse_grad_rel_diff"] < 1e-3 and grad["reverse_speedup"] > 0
    assert "## gradient of the tuning loss" in table


@pytest.mark.slow  # the bench's gradient peer: 2n + 1 Numba batches and three compiled gradients
def test_tuning_gradient_agrees_with_numba_central_differences():
    """Autodiff through the batch path (checkpointed, as tune) against an independent peer's differences.

    Six parameters, per-axis gains and ϱ∞ among them; the Numba peer is written from the paper
    and shares no code with the rollout. With the water current off (the section's problem; see
    gradient.FD_STEP) the two must agree to the difference quotient's own error (~1e-6 here).
    """
    pytest.importorskip("numba")
    from funnel_jax.bench.gradient import compiled_gradient, finite_differences

    compiled, u0, spec, _ = compiled_gradient(6, 4, 400, current_scale=0.0)
    (loss, _), g = compiled(u0)
    loss_fd, g_fd = finite_differences(spec, u0, 4)
    assert loss_fd == pytest.approx(float(loss), rel=1e-12)
    for name in spec.names:
        assert float(g[name]) == pytest.approx(g_fd[name], rel=1e-4, abs=1e-9), name
    assert max(abs(float(g[n])) for n in spec.names) > 1e-3  # a gradient that is not trivially zero


def test_bench_gpu_without_a_gpu_is_a_clear_error_and_dry_run_needs_gpu(tmp_path, capsys):
    assert main(["bench", "--dry-run", "--out", str(tmp_path)]) == 2
    assert "--dry-run goes with --device gpu" in capsys.readouterr().err
    import jax
    if not any(d.platform == "gpu" for d in jax.devices()):
        assert main(["bench", "--device", "gpu", "--out", str(tmp_path)]) == 2
        assert "no GPU" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_verification_bench_table_reports_measured_and_predicted_factors_and_the_rk4_step_cost():
    import funnel_jax as fj
    from funnel_jax.bench import verification as vb

    for fields, _ in vb.CASES.values():  # every case is a valid run configuration
        fj.RunConfig(controller="lookahead", tf=vb.TF, **fields)

    def case(plain, verified, rate):
        return {"n_steps": 20000, "plain_s": plain, "verified_s": verified, "factor": verified / plain,
                "predicted_factor": 4.0, "plain_cold_s": 9.0, "verified_cold_s": 12.0, "run_steps_per_s": rate}

    result = {"machine": {"cpu": "test cpu", "cores": 2, "jax": "0"},
              "cases": {"lookahead, euler 1 ms": case(0.5, 2.25, 4.0e6), "lookahead, rk4 1 ms": case(4.0, 17.0, 5.0e5)}}
    text = vb.table(result)
    assert "| lookahead, euler 1 ms | 20000 | 0.500 | 2.250 | 4.50 | 4.00 | 4e+06 | 9.0 / 12.0 |" in text
    assert ("One RK4 step costs 8.0× an Euler step" in text and "reads this measured factor" in text
            and "test cpu, 2 cores" in text)


@pytest.mark.slow  # four programs to compile, as the bench CLI's checks
def test_verification_bench_runs_end_to_end_on_a_tiny_case(tmp_path, monkeypatch):
    from funnel_jax.bench import verification as vb

    monkeypatch.setattr(vb, "CASES", {"lookahead, euler 1 ms": (dict(integrator="euler", dt=1e-3), {})})
    monkeypatch.setattr(vb, "REPEATS", 1)
    real = vb.time_case
    monkeypatch.setattr(vb, "time_case", lambda f, o: real(f, o, batch=2, tf=0.01))
    md = vb.run(tmp_path, log=lambda s: None)
    c = json.loads((tmp_path / "verification.json").read_text())["cases"]["lookahead, euler 1 ms"]
    assert (c["n_steps"] == 10 and c["batch"] == 2 and c["verified_s"] > 0
            and "| lookahead, euler 1 ms | 10 |" in md.read_text())


def test_sweep_path_marginal_rate_and_fixed_cost_recover_a_known_line():
    from funnel_jax.bench.sweep_path import marginal

    runs, rate, fixed = 256, 3.0e6, 11.0
    steps = (10_000, 40_000)
    walls = tuple(fixed + runs * n / rate for n in steps)
    got_rate, got_fixed = marginal(runs, steps, walls)
    np.testing.assert_allclose([got_rate, got_fixed], [rate, fixed], rtol=1e-12)
    with pytest.raises(ValueError, match="longer horizon must take longer"):
        marginal(runs, steps, (walls[1], walls[0]))


def test_sweep_path_spec_is_paper_gains_without_its_check_at_the_bench_horizon():
    from funnel_jax.bench.sweep_path import SPEC, plain_spec
    from funnel_jax.sweep.spec import parse_spec

    full = parse_spec(SPEC.read_text())
    short = parse_spec(plain_spec(SPEC.read_text(), 10.0))
    assert full.verify is not None and short.verify is None
    assert short.cfg.tf == 10.0 and short.n_runs == full.n_runs == 256 and short.chunk_size == 256
    assert (short.cfg.integrator, short.cfg.dt, short.cfg.dtype, short.cfg.controller) == ("rk4", 1e-3, "float64",
                                                                                          "paper")
    for a, b in zip(short.axes, full.axes):
        assert a.names == b.names and np.array_equal(a.values, b.values)


def test_sweep_path_table_states_the_ratio_the_fixed_cost_and_the_cache():
    from funnel_jax.bench.sweep_path import table

    def case(tf, n, kernel, command):
        return {"tf_s": tf, "runs": 256, "n_steps": n, "kernel_s": kernel, "chunk_s": kernel * 1.05,
                "command_s": command, "kernel_run_steps_per_s": 256 * n / kernel,
                "chunk_run_steps_per_s": 256 * n / kernel / 1.05}

    result = {"machine": {"cpu": "test cpu", "cores": 2, "jax": "0"}, "spec": "paper_gains.toml",
              "horizons_s": [10.0, 40.0], "cases": {"10": case(10.0, 10_000, 0.8, 12.0), "40": case(40.0, 40_000, 3.2,
                                                                                                 15.0)},
              "command": {"marginal_run_steps_per_s": 2.56e6, "fixed_s": 11.0, "kernel_over_marginal": 1.25,
                          "short_cache_filling_s": 12.5, "short_cache_warm_s": 4.0, "fixed_cache_warm_s": 3.0}}
    text = table(result)
    assert "| 40 s | 40000 | 3.20 | 3.2e+06 | 3.36 |" in text and "test cpu, 2 cores" in text
    assert "**2.56e+06 run-steps/s**, 1.25× slower than the kernel at 40 s" in text
    assert "fixed cost (start-up, parsing, compiling, writing) 11.0 s" in text and "a fixed cost of 3.0 s" in text


def test_sweep_path_bench_runs_on_its_own(tmp_path, capsys):
    assert main(["bench", "--sweep-path", str(tmp_path), "--quick"]) == 2
    assert "--sweep-path runs on its own; drop --quick" in capsys.readouterr().err
    assert main(["bench", "--sweep-path", str(tmp_path), "--ablation"]) == 2
    assert "give one bench at a time" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.slow  # five processes and six programs to compile
def test_sweep_path_bench_runs_end_to_end_on_a_tiny_spec(tmp_path):
    from funnel_jax.bench import sweep_path as sp

    spec = tmp_path / "tiny.toml"
    spec.write_text('name = "tiny"\nchunk_size = 2\n[base]\nintegrator = "rk4"\ndt = 0.001\ntf = 1.0\n'
                    '[[axis]]\nname = "k1"\nvalues = [6.0, 8.0]\n[verify]\nrefine = 2\n')
    result = sp.measure(lambda s: None, spec_file=spec, horizons=(0.05, 0.2), repeats=1, command_repeats=1)
    short, long_ = result["cases"]["0.05"], result["cases"]["0.2"]
    assert (short["n_steps"], long_["n_steps"], long_["runs"]) == (50, 200, 2)
    assert long_["command_s"] > long_["kernel_s"] > 0
    rate = result["command"]["marginal_run_steps_per_s"]  # a tiny horizon's walls are mostly noise: NaN is allowed
    assert rate > 0 or (np.isnan(rate) and "not measurable" in sp.table(result))
    assert "The command's marginal rate" in sp.table(result)


def test_the_performance_page_states_the_sweep_path_bench():
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parent.parent
    d = json.loads((root / "results" / "bench" / "sweep_path.json").read_text())
    text = re.sub(r"\s+", " ", (root / "docs" / "results" / "performance.md").read_text(encoding="utf-8"))
    text = text[text.index("## The sweep path beside the kernel"):][:1500]
    long_ = d["cases"][f"{d['horizons_s'][1]:g}"]
    c = d["command"]

    def sci(v):  # 3.35 × 10⁶ as written
        e = int(np.floor(np.log10(v)))
        return f"{v / 10 ** e:.2f} × 10{'⁰¹²³⁴⁵⁶⁷⁸⁹'[e]}"

    assert f"the kernel {sci(long_['kernel_run_steps_per_s'])} run-steps/s at 40 s" in text
    assert f"the chunk {sci(long_['chunk_run_steps_per_s'])}, the command's marginal rate " \
           f"{sci(c['marginal_run_steps_per_s'])} ({c['kernel_over_marginal']:.2f}× slower" in text
    assert f"with a fixed cost of {c['fixed_s']:.1f} s" in text and f"to {c['fixed_cache_warm_s']:.1f} s" in text
    assert c["kernel_over_marginal"] <= 1.2 and d["machine"]["cpu"] == "AMD EPYC" and d["machine"]["cores"] == 2
