"""What each change to the batched rollout bought (results/bench/NOTES.md).

    funnel-jax bench --ablation [--batch BATCH] [--steps STEPS]

Times, on the same batch (paper controller, float64, Euler, dt = 1 ms):
  vmap            jax.vmap of the one-run rollout: every run carries its own clock
  lock-step       rollout_batch: one shared clock, time-only terms once per step
  + l = 1         RunConfig.l_is_one: no pow calls
  + devices GSPMD the batch split over every local device by jit's automatic partitioning
                  (one program; the divergence branch then needs an all-reduce every step)
  + devices SPMD  the same split with shard_map: each device its own scan (what driver.run does)
  + 512-bit       the same, compiled with devices.CPU_COMPILER_OPTIONS (what funnel_jax does)
The rows before the last compile without funnel_jax's CPU options. The trailing layout and the
fastmath functions are not switchable: they are in every row (NOTES.md has their A/B figures).
"""
from __future__ import annotations

import time
from collections.abc import Callable

import jax

from funnel_jax.bench.timing import batch_params, bench_config
from funnel_jax.params import batch_axes
from funnel_jax.sim.devices import (
    compiler_options,
    mesh,
    on_each_device,
    pad_batch,
    param_specs,
    shard_batch,
)
from funnel_jax.sim.rollout import rollout, rollout_batch


def _rate(fn, params, batch, n_steps, options=None) -> tuple[float, float]:
    t0 = time.perf_counter()
    c = jax.jit(fn).lower(params).compile(options)
    t_compile = time.perf_counter() - t0
    jax.block_until_ready(c(params))
    best = min(_timed(c, params) for _ in range(2))
    return batch * n_steps / best, t_compile


def _timed(c, params) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(c(params))
    return time.perf_counter() - t0


def ablation(batch: int = 1024, n_steps: int = 2000, controller: str = "paper") -> list[tuple[str, float, float]]:
    params = batch_params(batch)
    base = bench_config(controller, n_steps)
    one_dev = shard_batch(params, mesh(jax.local_devices()[:1]))
    rows = []
    general, lin = base.replace(l_is_one=False), base.replace(l_is_one=True)
    rows.append(("vmap of the one-run rollout",
                 *_rate(lambda p: jax.vmap(lambda q: rollout(q, general), in_axes=(batch_axes(p),))(p),
                        one_dev, batch, n_steps)))
    rows.append(("lock-step batch (shared clock)",
                 *_rate(lambda p: rollout_batch(p, general), one_dev, batch, n_steps)))
    rows.append(("+ l = 1 specialised (no pow)", *_rate(lambda p: rollout_batch(p, lin), one_dev, batch, n_steps)))
    if jax.local_device_count() > 1:
        m = mesh()
        sharded = shard_batch(pad_batch(params, jax.local_device_count())[0], m)
        d = jax.local_device_count()
        rows.append((f"+ batch over {d} host devices, jit partitioning",
                     *_rate(lambda p: rollout_batch(p, lin), sharded, batch, n_steps)))
        spmd = on_each_device(lambda p: rollout_batch(p, lin), m, (param_specs(sharded),))
        rows.append((f"+ batch over {d} host devices, shard_map (driver.run)", *_rate(spmd, sharded, batch, n_steps)))
        rows.append(("+ 512-bit vectors (devices.CPU_COMPILER_OPTIONS)",
                     *_rate(spmd, sharded, batch, n_steps, compiler_options())))
    return rows


def run(batch: int = 1024, n_steps: int = 2000, log: Callable[[str], None] = print) -> str:
    """The ablation table (markdown), each row logged as it is measured; returns the table."""
    lines = [f"| change (batch {batch}, {n_steps} steps, paper, float64) | run-steps/s | × previous | compile s |",
             "|---|---:|---:|---:|"]
    for line in lines:
        log(line)
    prev = None
    for name, rate, comp in ablation(batch, n_steps):
        lines.append(f"| {name} | {rate:.3g} | {rate / prev if prev else float('nan'):.2f} | {comp:.1f} |")
        log(lines[-1])
        prev = rate
    return "\n".join(lines) + "\n"
