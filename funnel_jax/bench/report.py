"""Write a bench result to ``results/bench/``: bench.json, bench.md (the table), throughput.json."""
from __future__ import annotations

import json
import pathlib

from funnel_jax.io import write_text_atomic


def best_peer(cases: list[dict], controller: str) -> dict | None:
    peers = [c for c in cases if c["controller"] == controller and c["impl"] != "funnel_jax"]
    return max(peers, key=lambda c: c["run_steps_per_s"]) if peers else None


def table(result: dict, command: str) -> str:
    m = result["machine"]
    lines = ["# funnel-jax bench", "", f"Command: `{command}`", "",
             f"Machine: {m['cpu']}, {m['cores']} cores at {m['ghz']} GHz, {m['memory_gb']} GiB; "
             f"JAX {m['jax']} ({len(m['jax_devices'])} device(s): {', '.join(m['jax_devices'])}), "
             f"NumPy {m['numpy']}, Numba {m['numba']}, Python {m['python']}.",
             f"Peak float64 rate assumed: {m['peak_f64_gflops']} GFLOP/s ({m['cores']} cores × {m['ghz']} GHz × "
             f"{m['simd_f64_lanes']} lanes × 2 FMA pipes × 2 flops).", "",
             "Scenario: Simulation A, vessel plant, Euler, dt = 1 ms; run b of a batch has k1 = 6 + 4b/(B-1) on both axes.", ""]
    for ctrl in sorted({c["controller"] for c in result["cases"]}):
        fl = result["flops"][ctrl]
        peer = best_peer(result["cases"], ctrl)
        lines += [f"## controller `{ctrl}`", "",
                  f"One step (one run, incl. metrics and the divergence check): {fl['flops']} flops and "
                  f"{fl['transcendentals']} transcendental calls (" +
                  ", ".join(f"{k} {v}" for k, v in sorted(fl.items()) if k not in ("flops", "transcendentals")) + ").", ""]
        if peer:
            lines.append(f"Ratios are to the best peer, {peer['impl']} at batch {peer['batch']} "
                         f"({peer['run_steps_per_s']:.3g} run-steps/s).")
            lines.append("")
        lines += ["| implementation | dtype | batch | steps timed | run-steps/s | ns/step (1 run) | × best peer | compile s | peak MB | % f64 peak | note |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        for c in [c for c in result["cases"] if c["controller"] == ctrl]:
            ratio = c["run_steps_per_s"] / peer["run_steps_per_s"] if peer else float("nan")
            ns = f"{c['ns_per_step']:.0f}" if c.get("ns_per_step") else ""
            lines.append(f"| {c['impl']} | {c['dtype']} | {c['batch']} | {c['n_steps']} | {c['run_steps_per_s']:.3g} | {ns} | "
                         f"{ratio:.2f} | {c['compile_s']:.2f} | {c['peak_mb']:.1f} | {c['pct_peak']:.2f} | {c['note']} |")
        agree = result["agreement"][ctrl]
        lines += ["", "Agreement with funnel_jax float64 before timing (16 runs, 2 s; max |a − b|/(1 + |b|)): " +
                  "; ".join(f"{k}: state {v['state']:.1e}, {v['n_metrics']} metrics {v['metrics']:.1e}" for k, v in agree.items()) + ".",
                  "float32 against float64 after 2 s (16 runs): " +
                  ", ".join(f"{k} {v:.2e}" for k, v in result["float32"][ctrl].items()) + ".", ""]
    return "\n".join(lines) + "\n"


def write(result: dict, out: str | pathlib.Path, command: str) -> pathlib.Path:
    """Write bench.json, bench.md and throughput.json (the sweep's dry-run estimate) into ``out``."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(json.dumps({**result, "command": command}, indent=1) + "\n", out / "bench.json")
    write_text_atomic(table(result, command), out / "bench.md")
    jax64 = [c for c in result["cases"] if c["impl"] == "funnel_jax" and c["dtype"] == "float64" and c["batch"] > 1]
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
