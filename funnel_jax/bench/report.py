"""Write a bench result to ``results/bench/``: bench.json, bench.md (the table), throughput.json."""
from __future__ import annotations

import json
import pathlib

from funnel_jax.sim.io import write_text_atomic
from funnel_jax.tune.loss import FORWARD_MAX_PARAMS


def best_peer(cases: list[dict], controller: str, integrator: str = "euler") -> dict | None:
    peers = [c for c in cases if c["controller"] == controller and c["impl"] != "funnel_jax"
             and c.get("integrator", "euler") == integrator]
    return max(peers, key=lambda c: c["run_steps_per_s"]) if peers else None


def step_cost(cases: list[dict], controller: str, impl: str, batch: int | None = None) -> float | None:
    """An RK4 step's cost in Euler steps of ``impl`` (float64, the same batch; the largest batch both have)."""
    rate = {}
    for c in cases:
        if c["controller"] == controller and c["impl"] == impl and c["dtype"] == "float64":
            rate[(c.get("integrator", "euler"), c["batch"])] = c["run_steps_per_s"]
    both = sorted(b for (i, b) in rate if i == "rk4" and ("euler", b) in rate)
    if not both:
        return None
    b = batch if batch in both else both[-1]
    return rate[("euler", b)] / rate[("rk4", b)], b


def table(result: dict, command: str) -> str:
    m = result["machine"]
    lines = ["# funnel-jax bench", "", f"Command: `{command}`", "",
             f"Machine: {m['cpu']}, {m['cores']} cores at {m['ghz']} GHz, {m['memory_gb']} GiB; "
             f"JAX {m['jax']} ({len(m['jax_devices'])} device(s): {', '.join(m['jax_devices'])}), "
             f"NumPy {m['numpy']}, Numba {m['numba']}, Python {m['python']}.",
             f"Peak float64 rate assumed: {m['peak_f64_gflops']} GFLOP/s ({m['cores']} cores × {m['ghz']} GHz × "
             f"{m['simd_f64_lanes']} lanes × 2 FMA pipes × 2 flops).", "",
             "Scenario: Simulation A, vessel plant, Euler and RK4 (the integration the maps use), dt = 1 ms; run b "
             "of a batch has k1 = 6 + 4b/(B-1) on both axes. Each row is compared with the best peer of the same "
             "integrator.", ""]
    for ctrl in sorted({c["controller"] for c in result["cases"]}):
        fl = result["flops"][ctrl]
        peer = best_peer(result["cases"], ctrl)
        lines += [f"## controller `{ctrl}`", "",
                  f"One step (one run, incl. metrics and the divergence check): {fl['flops']} flops and "
                  f"{fl['transcendentals']} transcendental calls (" +
                  ", ".join(f"{k} {v}" for k, v in sorted(fl.items()) if k not in ("flops", "transcendentals"))
                  + ").", ""]
        if peer:
            lines.append(f"Euler ratios are to the best Euler peer, {peer['impl']} at batch {peer['batch']} "
                         f"({peer['run_steps_per_s']:.3g} run-steps/s).")
        peer_rk4 = best_peer(result["cases"], ctrl, "rk4")
        if peer_rk4:
            lines.append(f"RK4 ratios are to the best RK4 peer, {peer_rk4['impl']} at batch {peer_rk4['batch']} "
                         f"({peer_rk4['run_steps_per_s']:.3g} run-steps/s).")
        for impl in ("funnel_jax", "numba-prange"):
            cost = step_cost(result["cases"], ctrl, impl, 1024)
            if cost:
                lines.append(f"One RK4 step of {impl} costs {cost[0]:.2f} Euler steps (batch {cost[1]}).")
        lines.append("")
        lines += ["| implementation | integrator | dtype | batch | steps timed | run-steps/s | ns/step (1 run) | "
                  "× best peer | compile s | peak MB | % f64 peak | note |",
                  "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        for c in [c for c in result["cases"] if c["controller"] == ctrl]:
            integ = c.get("integrator", "euler")
            ref = peer_rk4 if integ == "rk4" else peer
            ratio = c["run_steps_per_s"] / ref["run_steps_per_s"] if ref else float("nan")
            ns = f"{c['ns_per_step']:.0f}" if c.get("ns_per_step") else ""
            lines.append(f"| {c['impl']} | {integ} | {c['dtype']} | {c['batch']} | {c['n_steps']} | "
                         f"{c['run_steps_per_s']:.3g} | {ns} | {ratio:.2f} | {c['compile_s']:.2f} | "
                         f"{c['peak_mb']:.1f} | {c['pct_peak']:.2f} | {c['note']} |")
        agree = result["agreement"][ctrl]
        lines += ["", "Agreement with funnel_jax float64 before timing (16 runs, 2 s; max |a − b|/(1 + |b|)): " +
                  "; ".join(f"{k}: state {v['state']:.1e}, {v['n_metrics']} metrics {v['metrics']:.1e}"
                            for k, v in agree.items()) + ".",
                  "float32 against float64 after 2 s (16 runs): " +
                  ", ".join(f"{k} {v:.2e}" for k, v in result["float32"][ctrl].items()) + ".", ""]
    if result.get("gradient"):
        lines += gradient_table(result["gradient"])
    return "\n".join(lines) + "\n"


def gradient_table(g: dict) -> list[str]:
    """The gradient section: autodiff through the rollout against Numba finite differences."""
    p = g["problem"]
    lines = ["## gradient of the tuning loss", "",
             f"`jax.value_and_grad` of funnel_jax.tune's loss (default weights) of `{p['controller']}` on the "
             f"{p['plant']}, Simulation A (water current scaled by {p.get('current_scale', 1.0):g}: with the sector "
             "currents the loss jumps at zone crossings and finite differences of it are ill-posed; a step costs "
             "the same), "
             f"{p['integrator']} dt = {p['dt'] * 1e3:g} ms, {p['batch']} runs "
             f"({p['robust_axis']}) × {p['n_steps']} steps, checkpointed as `tune` does (blocks of "
             f"{p.get('checkpoint_block_steps')} steps), on {p['devices']} device(s). Peer: central finite "
             f"differences with the Numba prange peer, 2n + 1 forward batches of the same runs, h = {p['fd_step']:g} "
             "in tune's unconstrained coordinates. The two gradients are checked against each other before timing.", "",
             "Reverse mode is one backward pass whatever n; forward mode pushes n tangents through one forward "
             "pass. `tune`'s default, `gradient = \"auto\"`, takes forward mode up to "
             f"{FORWARD_MAX_PARAMS} parameters and reverse mode above (columns *auto*: the mode it picks, its "
             "time).", "",
             "| n | parameters | auto: mode | auto s | auto × FD | reverse s | forward s | "
             "Numba FD s (2n + 1 batches) | reverse × FD | forward × FD | "
             "gradient run-steps/s (reverse / forward) | max rel. diff. to FD (rev / fwd) | compile s (rev / fwd) | "
             "XLA memory MB (rev / fwd) |",
             "|---:|---|---|" + "---:|" * 11]

    def f(c, k, fmt):
        return format(c[k], fmt) if k in c else ""

    for c in g["cases"]:
        lines.append(f"| {c['n_params']} | {', '.join(c['params'])} | {c.get('auto_mode', '')} | "
                     f"{f(c, 'auto_s', '.3f')} | "
                     f"{f(c, 'auto_speedup', '.2f')} | {f(c, 'reverse_s', '.3f')} | {f(c, 'forward_s', '.3f')} | "
                     f"{f(c, 'fd_s', '.3f')} | {f(c, 'reverse_speedup', '.2f')} | {f(c, 'forward_speedup', '.2f')} | "
                     f"{f(c, 'reverse_run_steps_per_s', '.3g')} / {f(c, 'forward_run_steps_per_s', '.3g')} | "
                     f"{f(c, 'reverse_grad_rel_diff', '.1e')} / {f(c, 'forward_grad_rel_diff', '.1e')} | "
                     f"{f(c, 'reverse_compile_s', '.1f')} / {f(c, 'forward_compile_s', '.1f')} | "
                     f"{f(c, 'reverse_memory_mb', '.1f')} / {f(c, 'forward_memory_mb', '.1f')} |")
    if g.get("memory"):
        lines += ["", "Memory of the compiled gradient (n = 3, XLA's arguments + outputs + temporaries) against the "
                  "horizon; checkpointed blocks of ≈ √N steps, so memory grows as √N; without checkpointing "
                  "(compiled only up to 10⁵ steps) it grows as N:", "",
                  "| steps N | block steps | checkpointed MB | not checkpointed MB |", "|---:|---:|---:|---:|"]
        for r in g["memory"]:
            plain = "" if r.get("plain_mb") is None else f"{r['plain_mb']:.1f}"
            lines.append(f"| {r['n_steps']} | {r['block_steps']} | {r['checkpoint_mb']:.1f} | {plain} |")
    return lines + [""]


def write(result: dict, out: str | pathlib.Path, command: str) -> pathlib.Path:
    """Write bench.json, bench.md and throughput.json (the sweep's dry-run estimate) into ``out``."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(json.dumps({**result, "command": command}, indent=1) + "\n", out / "bench.json")
    write_text_atomic(table(result, command), out / "bench.md")
    jax64 = [c for c in result["cases"] if c["impl"] == "funnel_jax" and c["dtype"] == "float64" and c["batch"] > 1
             and c.get("integrator", "euler") == "euler"]
    if jax64:
        ref = min(jax64, key=lambda c: abs(c["batch"] - 1024))
        by_batch = {}
        for c in jax64:  # the slower controller at each batch: estimates stay upper bounds on time
            by_batch[str(c["batch"])] = min(by_batch.get(str(c["batch"]), float("inf")), c["run_steps_per_s"])
        write_text_atomic(json.dumps({"run_steps_per_s": ref["run_steps_per_s"], "batch": ref["batch"],
                                      "controller": ref["controller"], "by_batch": by_batch, "command": command},
                                     indent=1) + "\n",
                          out / "throughput.json")
    return out / "bench.md"
