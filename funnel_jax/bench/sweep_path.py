"""The sweep path beside the kernel: ``funnel-jax sweep``'s marginal run-steps/s against ``driver.run``.

    funnel-jax bench --sweep-path [OUT]     # → OUT/sweep_path.{md,json} (default results/bench)

The batch is the setting of the ``paper_gains`` map: the 256 k1 × k2 pairs of ``sweeps/paper_gains.toml``
(paper law, vessel of eqs (1)-(2), Simulation A, RK4 at 1 ms, float64, one chunk of 256), without its
``[verify]`` table, at two horizons (:data:`HORIZONS`; no run diverges before 400 s, so the cost per
step is steady). Three ways of running it are timed:

- the kernel: :func:`funnel_jax.sim.driver.run` on the chunk's parameters, in this process, warm (best
  of :data:`REPEATS`);
- the chunk: :func:`funnel_jax.sweep.chunk.run_chunk`, the same batch as a sweep cuts it (log segments,
  early stop, the metrics table), in this process, warm;
- the command: a fresh ``funnel-jax sweep SPEC --out DIR --no-progress`` process, as a new user runs it,
  by the clock from start to exit (start-up, parsing, compiling, computing, writing the parquet), the best of
  :data:`COMMAND_REPEATS` processes.

A command's *marginal* rate is runs × (n_long − n_short) / (wall_long − wall_short) and its *fixed cost*
is wall_short − runs × n_short / marginal. The command runs once more at the short horizon with a warm
persistent XLA cache (``JAX_COMPILATION_CACHE_DIR``, filled by a first run) to show what the cache takes
off the fixed cost of a later process (a resumed sweep, another shard, a Ray worker).
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import jax

from funnel_jax.bench.timing import best_of, machine
from funnel_jax.sim import driver
from funnel_jax.sim.io import write_text_atomic

SPEC = pathlib.Path(__file__).resolve().parents[2] / "sweeps" / "paper_gains.toml"
HORIZONS = (10.0, 40.0)  # s of Simulation A: the short and the long horizon
REPEATS = 3  # warm in-process calls (kernel, chunk); the command is the best of COMMAND_REPEATS processes
COMMAND_REPEATS = 2
RATIO_FLOOR = 1.2  # the kernel's rate over the command's marginal rate is kept at most this


def plain_spec(text: str, tf: float) -> str:
    """The spec ``text`` at horizon ``tf`` (s), without its ``[verify]`` table and its norm times beyond ``tf``."""
    body, n = re.subn(r"(?m)^tf = .*$", f"tf = {tf!r}", text)
    if n != 1:
        raise ValueError(f"the spec has {n} 'tf = …' lines, not one")
    body = re.sub(r"(?m)^norm_times = .*$", "", body)
    cut = re.search(r"(?m)^\[verify\]", body)
    return body if cut is None else body[:cut.start()]


def marginal(runs: int, steps: tuple[int, int], walls: tuple[float, float]) -> tuple[float, float]:
    """(marginal run-steps/s, fixed cost s) from the walls (s) of the same runs at two step counts."""
    (n0, n1), (w0, w1) = steps, walls
    if not (n1 > n0 and w1 > w0):
        raise ValueError(f"walls {walls} at steps {steps}: the longer horizon must take longer")
    rate = runs * (n1 - n0) / (w1 - w0)
    return rate, w0 - runs * n0 / rate


def _command(spec_path: pathlib.Path, out: pathlib.Path, env: dict | None = None) -> float:
    """Wall time (s) of a fresh ``funnel-jax sweep`` process on ``spec_path``."""
    cmd = [sys.executable, "-m", "funnel_jax.cli.main", "sweep", str(spec_path), "--out", str(out), "--no-progress"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, **(env or {})})
    return time.perf_counter() - t0


def measure(log: Callable[[str], None] = print, spec_file: pathlib.Path = SPEC,
            horizons: tuple[float, float] = HORIZONS, repeats: int = REPEATS,
            command_repeats: int = COMMAND_REPEATS) -> dict:
    """Every figure of the bench (a JSON-ready dict); see the module docstring."""
    from funnel_jax.sweep.chunk import run_chunk
    from funnel_jax.sweep.plan import batch_params, plan_table
    from funnel_jax.sweep.spec import parse_spec

    text = spec_file.read_text()
    result = {"machine": machine(), "spec": spec_file.name, "horizons_s": list(horizons),
              "command_repeats": command_repeats, "cases": {}}
    with tempfile.TemporaryDirectory(prefix="funnel-jax-sweep-path-") as tmp:
        tmp = pathlib.Path(tmp)
        walls, steps = [], []
        for tf in horizons:
            spec_path = tmp / f"tf{tf:g}.toml"
            spec_path.write_text(plain_spec(text, tf))
            spec = parse_spec(spec_path.read_text(), default_name="sweep_path")
            rows = plan_table(spec)
            params, cfg = batch_params(spec, rows), spec.cfg
            runs = len(rows)
            log(f"tf = {tf:g} s, {runs} runs: driver.run (compiling, then best of {repeats}) …")
            jax.block_until_ready(driver.run(params, cfg).metrics)
            kernel = best_of(lambda: jax.block_until_ready(driver.run(params, cfg).metrics), repeats)
            log(f"tf = {tf:g} s: run_chunk …")
            run_chunk(spec, rows)
            chunk = best_of(lambda: run_chunk(spec, rows), repeats)
            log(f"tf = {tf:g} s: funnel-jax sweep in a fresh process, best of {command_repeats} …")
            command = min(_command(spec_path, tmp / f"out{tf:g}-{i}") for i in range(command_repeats))
            walls.append(command)
            steps.append(cfg.n_steps)
            result["cases"][f"{tf:g}"] = {
                "tf_s": tf, "runs": runs, "n_steps": cfg.n_steps, "kernel_s": kernel, "chunk_s": chunk,
                "command_s": command, "kernel_run_steps_per_s": runs * cfg.n_steps / kernel,
                "chunk_run_steps_per_s": runs * cfg.n_steps / chunk}
            log(f"tf = {tf:g} s: kernel {kernel:.2f} s, chunk {chunk:.2f} s, command {command:.1f} s")
        try:
            rate, fixed = marginal(runs, tuple(steps), tuple(walls))
        except ValueError as e:  # a loaded machine, or horizons too short to rise above the start-up's noise
            log(f"marginal rate not measurable: {e}")
            rate = fixed = float("nan")
        log("the short horizon again, twice with a persistent XLA cache (the first fills it) …")
        cache = {"JAX_COMPILATION_CACHE_DIR": str(tmp / "xla-cache"),
                 "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
        short = tmp / f"tf{horizons[0]:g}.toml"
        filling = _command(short, tmp / "cache-fill", cache)
        cached = _command(short, tmp / "cache-warm", cache)
    long_ = result["cases"][f"{horizons[1]:g}"]
    result["command"] = {"marginal_run_steps_per_s": rate, "fixed_s": fixed,
                         "kernel_over_marginal": long_["kernel_run_steps_per_s"] / rate,
                         "short_cache_filling_s": filling, "short_cache_warm_s": cached,
                         "fixed_cache_warm_s": cached - runs * steps[0] / rate}
    return result


def table(result: dict) -> str:
    """The Markdown report of :func:`measure`'s result."""
    m, c = result["machine"], result["command"]
    short, long_ = (result["cases"][f"{h:g}"] for h in result["horizons_s"])
    lines = ["# The sweep path beside the kernel", "",
             f"Made by `funnel-jax bench --sweep-path` (funnel_jax/bench/sweep_path.py) on {m.get('cpu', '?')}, "
             f"{m.get('cores', '?')} cores, JAX {m.get('jax', '?')}, {jax.default_backend()}. The batch: the "
             f"{long_['runs']} k1 × k2 pairs of `sweeps/{result['spec']}` (paper law, vessel, Simulation A, RK4 at "
             "1 ms, float64, one chunk), without its `[verify]` table. *kernel*: `driver.run` on the chunk's "
             "parameters, warm; *chunk*: `sweep.chunk.run_chunk` (log segments, early stop, the metrics table), "
             "warm; *command*: a fresh `funnel-jax sweep SPEC --out DIR --no-progress` process, start to exit, the "
             f"best of {result.get('command_repeats', 1)}.", "",
             "| horizon | steps | kernel s | kernel run-steps/s | chunk s | chunk run-steps/s | command s |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for k in (short, long_):
        lines.append(f"| {k['tf_s']:g} s | {k['n_steps']} | {k['kernel_s']:.2f} | {k['kernel_run_steps_per_s']:.3g} | "
                     f"{k['chunk_s']:.2f} | {k['chunk_run_steps_per_s']:.3g} | {k['command_s']:.1f} |")
    if c["marginal_run_steps_per_s"] != c["marginal_run_steps_per_s"]:  # NaN
        lines += ["", "The command's marginal rate is not measurable here: the longer horizon did not take longer "
                      "than the shorter (the start-up's noise, or a loaded machine)."]
        return "\n".join(lines) + "\n"
    lines += ["", f"The command's marginal rate: **{c['marginal_run_steps_per_s']:.3g} run-steps/s**, "
                  f"{c['kernel_over_marginal']:.2f}× slower than the kernel at {long_['tf_s']:g} s (kept ≤ "
                  f"{RATIO_FLOOR:g}×); its fixed cost (start-up, parsing, compiling, writing) "
                  f"{c['fixed_s']:.1f} s. With a warm persistent XLA cache (`JAX_COMPILATION_CACHE_DIR`, filled by "
                  f"a first process in {c['short_cache_filling_s']:.1f} s) the command at {short['tf_s']:g} s takes "
                  f"{c['short_cache_warm_s']:.1f} s: a fixed cost of {c['fixed_cache_warm_s']:.1f} s for every later "
                  "process (a resumed sweep, another shard, a Ray worker). The levels of a refined grid share one "
                  "process and one compiled program already (every chunk is padded to one size)."]
    return "\n".join(lines) + "\n"


def run(out: str | pathlib.Path = "results/bench", log: Callable[[str], None] = print) -> pathlib.Path:
    """Measure; write OUT/sweep_path.json and OUT/sweep_path.md; the .md path."""
    out = pathlib.Path(out)
    result = measure(log)
    write_text_atomic(json.dumps(result, indent=1) + "\n", out / "sweep_path.json")
    return write_text_atomic(table(result), out / "sweep_path.md")
