"""The benchmark behind ``funnel-jax bench``: check agreement, then time every implementation.

Scenario: Simulation A (Section 5.1), vessel plant, Euler and RK4 (the integration the maps
use), dt = 1 ms, float64, controllers ``paper`` and ``lookahead``; run b of a batch has k1 = 6 + 4 b/(B-1)
on both axes, so no two runs follow the same path. Each case is timed on a
horizon long enough to last about a second (steady-state cost per step does not
depend on the horizon) and reported as run-steps per second; compile time is
measured apart (ahead-of-time compilation for JAX, the first call for Numba).
"""
from __future__ import annotations

import dataclasses
import time
import tracemalloc

import jax
import numpy as np

import funnel_jax as fj
from funnel_jax.bench import pack
from funnel_jax.bench.timing import DT, LOG_STEPS, batch_params, bench_config, best_of, machine, memory_mb
from funnel_jax.config import specialise
from funnel_jax.sim.devices import (
    compiler_options,
    mesh,
    on_each_device,
    pad_batch,
    param_specs,
    shard_batch,
)
from funnel_jax.sim.rollout import rollout, rollout_batch


@dataclasses.dataclass
class Case:
    """One timed configuration."""

    impl: str
    controller: str
    dtype: str
    batch: int
    n_steps: int
    compile_s: float
    run_s: float
    peak_mb: float
    note: str = ""
    integrator: str = "euler"

    @property
    def run_steps_per_s(self) -> float:
        return self.batch * self.n_steps / self.run_s


def horizon(target_run_steps: float, batch: int, lo: int = 200, hi: int = 400_000) -> int:
    """Steps (a multiple of LOG_STEPS) so that batch × steps ≈ target."""
    n = int(np.clip(target_run_steps / batch, lo, hi))
    return max(LOG_STEPS, n // LOG_STEPS * LOG_STEPS)


# --- funnel_jax ---------------------------------------------------------------------------------

def jax_compiled(controller: str, batch: int, n_steps: int, dtype: str = "float64", devices=None,
                 integrator: str = "euler"):
    """(compiled function, its argument, compile seconds) for funnel_jax on this batch."""
    params = batch_params(batch)
    cfg = specialise(bench_config(controller, n_steps, dtype, integrator), params)
    if batch == 1:
        params = jax.tree_util.tree_map(lambda a: np.asarray(a)[0] if np.ndim(a) == 2 and a.shape[0] == 1 else a,
                                        params)
        fn = jax.jit(lambda p: rollout(p, cfg))
    else:
        devs = devices if devices is not None else jax.local_devices()
        if len(devs) > 1:  # each device runs its slice of the batch (as driver.run does)
            params, _ = pad_batch(params, len(devs))
            m = mesh(devs)
            params = shard_batch(params, m)
            fn = jax.jit(on_each_device(lambda p: rollout_batch(p, cfg), m, (param_specs(params),)))
        else:
            fn = jax.jit(lambda p: rollout_batch(p, cfg))
    t0 = time.perf_counter()
    compiled = fn.lower(params).compile(compiler_options())
    return compiled, params, time.perf_counter() - t0


def time_jax(controller: str, batch: int, n_steps: int, dtype: str = "float64", repeats: int = 2, devices=None,
             integrator: str = "euler") -> Case:
    compiled, params, t_compile = jax_compiled(controller, batch, n_steps, dtype, devices, integrator)
    jax.block_until_ready(compiled(params))  # first execution: allocation, thread start-up
    run_s = best_of(lambda: jax.block_until_ready(compiled(params)), repeats)
    n_dev = 1 if batch == 1 else len(devices if devices is not None else jax.local_devices())
    return Case("funnel_jax", controller, dtype, batch, n_steps, t_compile, run_s, memory_mb(compiled),
                f"{n_dev} device(s)", integrator)


def jax_final(controller: str, batch: int, n_steps: int, dtype: str = "float64", integrator: str = "euler"):
    """(final state (B, 28), metrics dict of (B,) arrays) from funnel_jax; batch ≥ 2."""
    compiled, params, _ = jax_compiled(controller, batch, n_steps, dtype, integrator=integrator)
    res = compiled(params)
    f = res.final
    parts = [np.asarray(a)[:, None] for a in f.plant]
    parts += [np.asarray(f.ctrl.integral), np.asarray(f.ctrl.theta).reshape(-1, 18), np.asarray(f.ctrl.rho)]
    return (np.concatenate(parts, -1)[:batch].astype(np.float64),
            {k: np.asarray(v)[:batch] for k, v in res.metrics.items()})


# --- peers --------------------------------------------------------------------------------------

def _peer(impl: str, integrator: str = "euler"):
    if impl == "numpy":
        if integrator != "euler":
            raise ValueError("the NumPy peer integrates with Euler only")
        from funnel_jax.bench import peer_numpy

        return lambda P, n, ctrl, ns: peer_numpy.rollout(P, n, DT, ctrl, ns)
    from funnel_jax.bench import peer_numba

    parallel = impl == "numba-prange"
    return lambda P, n, ctrl, ns: peer_numba.rollout(P, n, DT, ctrl, ns, parallel=parallel, integrator=integrator)


def time_peer(impl: str, controller: str, batch: int, n_steps: int, repeats: int = 1,
              integrator: str = "euler") -> Case:
    run = _peer(impl, integrator)
    cfg = bench_config(controller, n_steps)
    P = pack.pack(batch_params(batch), batch)
    ns = pack.norm_steps(cfg.norm_times, DT, n_steps)
    t0 = time.perf_counter()
    run(P, LOG_STEPS, controller, ns)  # Numba compiles here (cached afterwards)
    t_first = time.perf_counter() - t0
    tracemalloc.start()
    run(P, LOG_STEPS, controller, ns)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    run_s = best_of(lambda: run(P, n_steps, controller, ns), repeats)
    per_step = run_s / n_steps
    compile_s = max(0.0, t_first - per_step * LOG_STEPS) if impl.startswith("numba") else 0.0
    threads = ""
    if impl == "numba-prange":
        from funnel_jax.bench import peer_numba

        threads = f"{peer_numba.n_threads()} threads"
    return Case(impl, controller, "float64", batch, n_steps, compile_s, run_s, peak / 1e6, threads, integrator)


def peer_final(impl: str, controller: str, batch: int, n_steps: int, integrator: str = "euler"):
    cfg = bench_config(controller, n_steps)
    X, A = _peer(impl, integrator)(pack.pack(batch_params(batch), batch), n_steps, controller,
                                   pack.norm_steps(cfg.norm_times, DT, n_steps))
    return X, pack.finalize(A, cfg.tf, cfg.norm_times)


# --- agreement ----------------------------------------------------------------------------------

def _rel_err(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    both_nan = np.isnan(a) & np.isnan(b)
    d = np.where(both_nan, 0.0, np.abs(a - b) / (1.0 + np.abs(b)))
    return float(np.nanmax(np.where(np.isnan(d), np.inf, d))) if d.size else 0.0


def agreement(impls, controller: str, batch: int = 16, n_steps: int = 2000,
              integrator: str = "euler") -> dict[str, dict[str, float]]:
    """Max relative deviation (|a - b| / (1 + |b|)) of each peer from funnel_jax float64: state and metrics."""
    X0, M0 = jax_final(controller, batch, n_steps, integrator=integrator)
    out = {}
    for impl in impls:
        t0 = time.perf_counter()
        X, M = peer_final(impl, controller, batch, n_steps, integrator)
        first_call_s = time.perf_counter() - t0
        keys = [k for k in M if k in M0]
        out[impl] = {"state": _rel_err(X, X0), "metrics": max(_rel_err(M[k], M0[k]) for k in keys),
                     "n_metrics": len(keys), "first_call_s": first_call_s}
    return out


def float32_agreement(controller: str, batch: int = 16, n_steps: int = 2000) -> dict[str, float]:
    """float32 against float64 after n_steps: max |Δ| of position (m), heading (rad) and ξ metrics."""
    X64, M64 = jax_final(controller, batch, n_steps, "float64")
    X32, M32 = jax_final(controller, batch, n_steps, "float32")
    return {"position_m": float(np.max(np.abs(X32[:, :2] - X64[:, :2]))),
            "heading_rad": float(np.max(np.abs(X32[:, 2] - X64[:, 2]))),
            "max_ratio": float(np.max(np.abs(M32["max_ratio"] - M64["max_ratio"]))),
            "iae_rel": float(np.max(np.abs(M32["iae_1"] - M64["iae_1"]) / np.abs(M64["iae_1"])))}


# --- the whole bench ----------------------------------------------------------------------------

@dataclasses.dataclass
class Plan:
    """What to time. ``quick`` shrinks everything to seconds (tests, CI)."""

    controllers: tuple[str, ...] = ("paper", "lookahead")
    batches: tuple[int, ...] = (1, 64, 1024, 4096, 16384, 65536)
    peers: tuple[str, ...] = ("numpy-loop", "numpy-batch", "numba", "numba-prange")
    peer_batch: int = 1024
    float32_batches: tuple[int, ...] = (1024, 16384)
    target_run_steps: float = 2e7
    peer_target_run_steps: float = 2e6
    # RK4 (the maps' integration) at these batches, beside the Numba prange peer's RK4 at peer_batch.
    rk4_batches: tuple[int, ...] = (64, 1024)
    repeats: int = 3  # best of, for every implementation (Numba prange varies by ±15 % between calls)
    # The gradient section (funnel_jax.bench.gradient): n tuned parameters, B runs × N steps.
    grad_n: tuple[int, ...] = (3, 6, 12)
    grad_batch: int = 64
    grad_steps: int = 10_000
    grad_memory_steps: tuple[int, ...] = (10_000, 100_000, 1_000_000)
    grad_modes: tuple[str, ...] = ("reverse", "forward")

    @classmethod
    def quick(cls) -> Plan:
        return cls(controllers=("lookahead",), batches=(1, 64), peer_batch=64, float32_batches=(64,),
                   target_run_steps=2e5, peer_target_run_steps=2e4, repeats=1, rk4_batches=(64,),
                   grad_n=(3,), grad_batch=4, grad_steps=400, grad_memory_steps=(), grad_modes=("reverse",))


def _peer_case(name: str, controller: str, plan: Plan, log) -> Case:
    impl, batch, target = {
        "numpy-loop": ("numpy", 1, plan.peer_target_run_steps / 200),
        "numpy-batch": ("numpy", plan.peer_batch, plan.peer_target_run_steps),
        "numba": ("numba", 1, plan.peer_target_run_steps),
        "numba-prange": ("numba-prange", plan.peer_batch, plan.peer_target_run_steps * 5),
    }[name]
    # best of, as funnel_jax
    case = time_peer(impl, controller, batch, horizon(target, batch, lo=LOG_STEPS), plan.repeats)
    case.impl = name
    log(f"  {name:13s} B={batch:6d}: {case.run_steps_per_s:10.3g} run-steps/s")
    return case


def run_bench(plan: Plan, log=print) -> dict:
    """Agreement first (raises AssertionError on disagreement), then every timing; a JSON-able dict."""
    try:
        import numba  # noqa: F401  (imported only to learn whether Numba is installed)
        peers = plan.peers
    except ImportError:
        log("numba not installed (pip install 'funnel-jax[bench]'): Numba peers skipped")
        peers = tuple(p for p in plan.peers if not p.startswith("numba"))
    peer_impls = sorted({("numpy" if p.startswith("numpy") else p) for p in peers})
    result = {"machine": machine(), "cases": [], "agreement": {}, "float32": {}, "flops": {}}
    for ctrl in plan.controllers:
        agree = agreement(peer_impls, ctrl)
        result["agreement"][ctrl] = agree
        for impl, a in agree.items():
            log(f"agreement {ctrl} {impl}: state {a['state']:.1e}, metrics {a['metrics']:.1e}")
            if not (a["state"] < 1e-8 and a["metrics"] < 1e-8):
                raise AssertionError(f"{impl} disagrees with funnel_jax on {ctrl}: {a}")
        if plan.rk4_batches and "numba-prange" in peers:
            a = agreement(["numba-prange"], ctrl, integrator="rk4")["numba-prange"]
            result["agreement"][ctrl]["numba-prange rk4"] = a
            log(f"agreement {ctrl} numba-prange rk4: state {a['state']:.1e}, metrics {a['metrics']:.1e}")
            if not (a["state"] < 1e-8 and a["metrics"] < 1e-8):
                raise AssertionError(f"numba-prange rk4 disagrees with funnel_jax on {ctrl}: {a}")
        result["float32"][ctrl] = float32_agreement(ctrl)
        from funnel_jax.bench.flops import count_step

        result["flops"][ctrl] = count_step(fj.RunConfig(controller=ctrl))
        if plan.rk4_batches:
            result.setdefault("flops_rk4", {})[ctrl] = count_step(fj.RunConfig(controller=ctrl, integrator="rk4"))
    first = result["agreement"][plan.controllers[0]]
    for ctrl in plan.controllers:
        log(f"timing {ctrl}")
        for name in peers:
            case = _peer_case(name, ctrl, plan, log)
            if name.startswith("numba") and ctrl == plan.controllers[0]:  # Numba compiled on its first call, above
                case.compile_s = first[name]["first_call_s"]
            result["cases"].append(dataclasses.asdict(case))
        for dtype, batches in (("float64", plan.batches), ("float32", plan.float32_batches)):
            for b in batches:
                case = time_jax(ctrl, b, horizon(plan.target_run_steps, b, lo=LOG_STEPS * 10), dtype, plan.repeats)
                log(f"  funnel_jax {dtype} B={b:6d}: {case.run_steps_per_s:10.3g} run-steps/s, "
                    f"compile {case.compile_s:.1f} s")
                result["cases"].append(dataclasses.asdict(case))
        if plan.rk4_batches:  # the maps' integration: RK4 at dt = 1 ms, an RK4 step ÷ an Euler step
            if "numba-prange" in peers:
                case = time_peer("numba-prange", ctrl, plan.peer_batch, horizon(plan.peer_target_run_steps * 5 / 4,
                                 plan.peer_batch, lo=LOG_STEPS), plan.repeats, "rk4")
                log(f"  numba-prange rk4 B={plan.peer_batch:6d}: {case.run_steps_per_s:10.3g} run-steps/s")
                result["cases"].append(dataclasses.asdict(case))
            for b in plan.rk4_batches:
                case = time_jax(ctrl, b, horizon(plan.target_run_steps / 4, b, lo=LOG_STEPS * 10), "float64",
                                plan.repeats, integrator="rk4")
                log(f"  funnel_jax rk4 B={b:6d}: {case.run_steps_per_s:10.3g} run-steps/s, "
                    f"compile {case.compile_s:.1f} s")
                result["cases"].append(dataclasses.asdict(case))
    if plan.grad_n:
        from funnel_jax.bench.gradient import gradient_section

        log("gradient")
        result["gradient"] = gradient_section(plan.grad_n, plan.grad_batch, plan.grad_steps, plan.grad_memory_steps,
                                              plan.repeats, log, plan.grad_modes)
    for c in result["cases"]:
        c["run_steps_per_s"] = c["batch"] * c["n_steps"] / c["run_s"]
        c["ns_per_step"] = 1e9 * c["run_s"] / c["n_steps"] if c["batch"] == 1 else None
        rk4 = c.get("integrator", "euler") == "rk4"
        fl = (result["flops_rk4"] if rk4 else result["flops"])[c["controller"]]["flops"]
        c["pct_peak"] = 100 * fl * c["run_steps_per_s"] / (result["machine"]["peak_f64_gflops"] * 1e9 or np.nan)
    return result


def device_sweep(batches, controllers=("lookahead", "paper"), dtypes=("float32", "float64"), n_steps: int = 1000,
                 budget_s: float = 240.0, log=print) -> list[dict]:
    """funnel_jax alone over growing batches (the accelerator bench): stops at the time budget or out of memory."""
    cases, t_start = [], time.perf_counter()
    for dtype in dtypes:
        for ctrl in controllers:
            for b in batches:
                if time.perf_counter() - t_start > budget_s:
                    log(f"time budget {budget_s:.0f} s spent; stopping")
                    return cases
                try:
                    case = time_jax(ctrl, b, n_steps, dtype, repeats=2)
                except Exception as e:  # out of device memory ends the sweep for this dtype
                    log(f"  {dtype} {ctrl} B={b}: {type(e).__name__}: {str(e)[:120]}")
                    break
                d = dataclasses.asdict(case)
                d["run_steps_per_s"] = case.run_steps_per_s
                log(f"  {dtype} {ctrl} B={b:8d}: {case.run_steps_per_s:10.3g} run-steps/s "
                    f"(compile {case.compile_s:.1f} s)")
                cases.append(d)
    return cases
