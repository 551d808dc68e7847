"""What verification costs: a verified batch against the plain batch, and RK4 against Euler per step.

    funnel-jax bench --verification [OUT]     # → OUT/verification.{md,json} (default results/bench)

Each case is one batch of ``BATCH`` runs (k1 spread as in the bench, lookahead law on the vessel,
float64), simulated through :func:`funnel_jax.sim.driver.run` as a sweep chunk is: plain, then with the
default :class:`~funnel_jax.sim.verify.Verification` (the run again at dt / 2 with the same scheme, and a
chaos probe). Times are the best of ``REPEATS`` warm calls (compiled programs reused, as within a
sweep); the compile time of the first call is reported apart. The predicted factor is
:meth:`Verification.cost` (2 + refine × stages ratio), what ``sweep --dry-run`` prints.
"""
from __future__ import annotations

import json
import pathlib
import time
from collections.abc import Callable

import jax

import funnel_jax as fj
from funnel_jax.bench.timing import batch_params, best_of, machine
from funnel_jax.model.profiles import get as get_profile
from funnel_jax.sim import driver
from funnel_jax.sim.io import write_text_atomic
from funnel_jax.sim.validate import apply_overrides
from funnel_jax.sim.verify import Verification, run_verified

BATCH = 64
TF = 20.0  # s of Simulation A per run
REPEATS = 2

CASES = {  # name → (RunConfig fields, parameter overrides)
    "lookahead, euler 1 ms": (dict(integrator="euler", dt=1e-3), {}),
    "lookahead, rk4 1 ms": (dict(integrator="rk4", dt=1e-3), {}),
    "lookahead, rk4 0.5 ms": (dict(integrator="rk4", dt=5e-4), {}),
    "lookahead, asv-small (sampled 50 Hz), euler 1 ms": (
        dict(integrator="euler", dt=1e-3, **get_profile("asv-small").run), get_profile("asv-small").params),
}


def _block(res):
    """Wait for a RolloutResult, or for run_verified's (primary, columns) pair."""
    jax.block_until_ready(res.metrics if hasattr(res, "metrics") else res[0].metrics)


def time_case(run_fields: dict, overrides: dict, batch: int = BATCH, tf: float = TF) -> dict:
    """Plain and verified wall times (s) of one batch, the measured and the predicted factor."""
    cfg = fj.RunConfig(controller="lookahead", tf=tf, log_interval=tf, dtype="float64", **run_fields)
    params = apply_overrides(batch_params(batch), overrides)
    v = Verification()
    t0 = time.perf_counter()
    _block(driver.run(params, cfg))
    plain_cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    _block(run_verified(params, cfg, v))
    verified_cold = time.perf_counter() - t0
    plain = best_of(lambda: _block(driver.run(params, cfg)), REPEATS)
    verified = best_of(lambda: _block(run_verified(params, cfg, v)), REPEATS)
    return {"integrator": cfg.integrator, "control": cfg.control, "dt": cfg.dt, "batch": batch, "n_steps": cfg.n_steps,
            "plain_s": plain, "verified_s": verified,
            "factor": verified / plain, "predicted_factor": v.cost(cfg), "plain_cold_s": plain_cold,
            "verified_cold_s": verified_cold, "run_steps_per_s": batch * cfg.n_steps / plain}


def table(result: dict) -> str:
    m = result["machine"]
    lines = ["# Cost of verification", "",
             f"Made by `funnel-jax bench --verification` (funnel_jax/bench/verification.py) on {m.get('cpu', '?')}, "
             f"{m.get('cores', '?')} cores, JAX {m.get('jax', '?')}, {jax.default_backend()}. Each case: {BATCH} "
             f"runs × {TF:g} s of Simulation A, float64, through `driver.run` as a sweep chunk; best of {REPEATS} "
             "warm calls. *verified*: the run again at dt / 2 (same scheme) and a chaos probe, the default "
             "`[verify]`.", "",
             "| case | steps | plain s | verified s | × plain (measured) | × plain (predicted) | run-steps/s (plain) | "
             "first call s (plain / verified, with compile) |",
             "|---|---:|---:|---:|---:|---:|---:|---|"]
    for name, c in result["cases"].items():
        lines.append(f"| {name} | {c['n_steps']} | {c['plain_s']:.3f} | {c['verified_s']:.3f} | {c['factor']:.2f} | "
                     f"{c['predicted_factor']:.2f} | {c['run_steps_per_s']:.3g} | {c['plain_cold_s']:.1f} / "
                     f"{c['verified_cold_s']:.1f} |")
    cases = result["cases"]
    e, r = cases.get("lookahead, euler 1 ms"), cases.get("lookahead, rk4 1 ms")
    if e and r:
        lines += ["", f"One RK4 step costs {e['run_steps_per_s'] / r['run_steps_per_s']:.1f}× an Euler step here "
                      "(4 evaluations of the closed loop would be 4×; `sweep --dry-run` reads this measured factor)."]
    return "\n".join(lines) + "\n"


def run(out: str | pathlib.Path = "results/bench", log: Callable[[str], None] = print) -> pathlib.Path:
    """Time every case of :data:`CASES`; write OUT/verification.json and OUT/verification.md; the .md path."""
    out = pathlib.Path(out)
    cases = {}
    for name, (fields, overrides) in CASES.items():
        log(f"{name}: compiling and timing …")
        cases[name] = time_case(fields, overrides)
        c = cases[name]
        log(f"{name}: plain {c['plain_s']:.3f} s, verified {c['verified_s']:.3f} s ({c['factor']:.2f}×, "
            f"predicted {c['predicted_factor']:.2f}×)")
    result = {"machine": machine(), "batch": BATCH, "tf": TF, "cases": cases}
    write_text_atomic(json.dumps(result, indent=1) + "\n", out / "verification.json")
    return write_text_atomic(table(result), out / "verification.md")
