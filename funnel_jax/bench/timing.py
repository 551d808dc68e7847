"""What every benchmark shares: the bench batch and RunConfig, best-of timing, XLA memory, the machine.

Imported by each module of :mod:`funnel_jax.bench`; imports none of them.
"""
from __future__ import annotations

import os
import platform
import time

import jax
import numpy as np

import funnel_jax as fj

DT = 1e-3
LOG_STEPS = 100  # horizons are whole multiples of this many steps


def batch_params(n: int) -> fj.Params:
    """The bench's batch: k1 spread over [6, 10] on both axes (k1 = 8 for a single run)."""
    k1 = np.linspace(6.0, 10.0, n) if n > 1 else np.array([8.0])
    return fj.Params(controller=fj.ControllerParams(k1=np.stack([k1, k1], -1)))


def bench_config(controller: str, n_steps: int, dtype: str = "float64", integrator: str = "euler") -> fj.RunConfig:
    """The bench's RunConfig: Simulation A, ``controller``, ``integrator`` at :data:`DT`, ``n_steps`` steps.

    A row is logged every LOG_STEPS steps.
    """
    tf = n_steps * DT
    return fj.RunConfig(controller=controller, dt=DT, tf=tf,
                        log_interval=tf / max(1, n_steps // LOG_STEPS) if n_steps >= LOG_STEPS else tf,
                        dtype=dtype, integrator=integrator)


def best_of(fn, repeats: int) -> float:
    """The shortest of ``repeats`` wall times of ``fn()``, s."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def memory_mb(compiled) -> float:
    """XLA's accounting of a compiled program: arguments + outputs + temporaries, MB."""
    mem = compiled.memory_analysis()
    if mem is None:
        return float("nan")
    return sum(getattr(mem, f, 0) or 0 for f in ("argument_size_in_bytes", "output_size_in_bytes",
                                                 "temp_size_in_bytes")) / 1e6


def machine() -> dict:
    """What ran the bench: CPU model, cores, memory, library versions."""
    cpu, flags, mhz = platform.processor() or "unknown", "", None
    try:
        with open("/proc/cpuinfo") as f:
            lines = f.readlines()
    except OSError:
        lines = []
    for line in lines:
        if line.startswith("model name") and cpu in ("unknown", "", "x86_64"):
            cpu = line.split(":", 1)[1].strip()
        elif line.startswith("flags") and not flags:
            flags = line
        elif line.startswith("cpu MHz") and mhz is None:
            mhz = float(line.split(":", 1)[1])
    try:
        mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        mem_gb = float("nan")
    simd = 8 if "avx512f" in flags else 4 if "avx2" in flags else 2
    versions = {"python": platform.python_version(), "jax": jax.__version__, "numpy": np.__version__}
    try:
        import numba

        versions["numba"] = numba.__version__
    except ImportError:
        versions["numba"] = None
    cores = os.cpu_count() or 1
    ghz = (mhz or 0) / 1000
    return {"cpu": cpu, "cores": cores, "memory_gb": round(mem_gb, 1), "ghz": round(ghz, 3),
            "simd_f64_lanes": simd,
            # 2 FMA pipes × lanes × 2 flops: an assumption for current x86 server cores.
            "peak_f64_gflops": round(cores * ghz * simd * 2 * 2, 1),
            "jax_devices": [str(d) for d in jax.local_devices()], **versions}
