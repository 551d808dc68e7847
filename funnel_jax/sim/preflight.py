"""Checks every command runs before any compute: output paths, memory, value types.

Each check raises :class:`PreflightError` with a message naming the option or key and what is
allowed; the command line reports it as ``funnel-jax: error: …`` with exit status 2. None of them
writes anything: a path is judged writable by creating (and at once removing) a temporary file in
the nearest directory that exists.

Memory: :func:`available_memory` is the machine's available memory (``MemAvailable`` of
``/proc/meminfo``), or ``FUNNEL_JAX_MEMORY_MB`` megabytes when that is set (tests, shared
machines). A run whose estimate exceeds :data:`MEMORY_FRACTION` of it is refused before it
allocates anything.
"""
from __future__ import annotations

import math
import os
import pathlib
import tempfile
from typing import Any

from funnel_jax import domains

MEMORY_FRACTION = 0.8  # of the available memory a single run or chunk may plan to use
BASELINE_BYTES = 400e6  # the Python process with JAX, XLA and pandas loaded
# Per run of a sweep chunk: carry, metric accumulators, per-device copies and XLA temporaries.
# Measured: a 1048576-run chunk of a 20 s lookahead sweep grew to 24 GB → ~24 kB per run.
SWEEP_BYTES_PER_RUN = 24e3
# Per logged row of a single run: the 45 trajectory columns as float64 on the device, on the host,
# in the DataFrame, in the Arrow table and in the parquet writer's buffers (~6 copies).
SIMULATE_BYTES_PER_ROW = 45 * 8 * 6


class PreflightError(ValueError):
    """Input that a command cannot run with, found before any compute; the message names it."""


# ---- memory ------------------------------------------------------------------------------------


def available_memory() -> float:
    """Bytes this process may use: FUNNEL_JAX_MEMORY_MB if set, else MemAvailable, else physical memory."""
    env = os.environ.get("FUNNEL_JAX_MEMORY_MB")
    if env:
        try:
            mb = float(env)
        except ValueError:
            raise PreflightError(f"FUNNEL_JAX_MEMORY_MB={env!r}: expected a number of megabytes") from None
        if not (math.isfinite(mb) and mb > 0):
            raise PreflightError(f"FUNNEL_JAX_MEMORY_MB={env!r}: must be a finite number > 0")
        return mb * 1e6
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def simulate_bytes(n_logs: int) -> float:
    """Estimated peak memory of one run with ``n_logs`` log intervals (the trajectory dominates)."""
    return BASELINE_BYTES + (n_logs + 1) * SIMULATE_BYTES_PER_ROW


def sweep_chunk_bytes(runs: int) -> float:
    """Estimated peak memory of one sweep chunk of ``runs`` (padded) runs."""
    return BASELINE_BYTES + runs * SWEEP_BYTES_PER_RUN


def check_memory(need: float, what: str, hint: str) -> None:
    """Refuse ``what`` when its estimate ``need`` (bytes) exceeds the memory bound."""
    have = available_memory()
    if need > MEMORY_FRACTION * have:
        raise PreflightError(f"{what} needs an estimated {_size(need)} of memory, more than "
                             f"{MEMORY_FRACTION:.0%} of the {_size(have)} available; {hint}")


# Per host device (--cpu-devices): XLA's CPU client, its thread pool and buffers for each device.
# Measured on the 2-core CI machine: a tiny sweep peaks at 596 MB with 1 device, 663 MB with 64
# (~1 MB each); doubled for margin.
CPU_DEVICE_BYTES = 2e6


def check_cpu_devices(n: int, flag: str = "--cpu-devices") -> int:
    """Refuse a host-device count below 1, above the CPU cores, or beyond the available memory."""
    if n < 1:
        raise PreflightError(f"{flag} {n}: must be ≥ 1")
    cores = os.cpu_count() or 1
    if n > cores:
        raise PreflightError(f"{flag} {n}: this machine has {cores} CPU core{'s' if cores > 1 else ''}; more host "
                             f"devices than cores only slow a batch down (and far more abort XLA); give at most "
                             f"{cores}, or leave the option out for one per core")
    check_memory(BASELINE_BYTES + n * CPU_DEVICE_BYTES, f"{flag} {n}", "give fewer host devices")
    return n


def _size(b: float) -> str:
    for unit, f in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{b / 1e6:.2g} MB"


# ---- output paths ------------------------------------------------------------------------------


def _nearest_existing(p: pathlib.Path) -> pathlib.Path:
    p = p.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _writable_dir(d: pathlib.Path) -> bool:
    """Whether a file can be created in directory ``d`` (tried, then removed: works as root too)."""
    try:
        with tempfile.TemporaryFile(dir=d):
            return True
    except OSError:
        return False


def _check_creatable(p: pathlib.Path, flag: str) -> None:
    """``p`` does not exist yet: every missing parent can be created and the first existing one is writable."""
    anc = _nearest_existing(p.parent if p.parent != p else p)
    if not anc.is_dir():
        raise PreflightError(f"{flag} {p}: {anc} is a file, not a directory")
    if not _writable_dir(anc):
        raise PreflightError(f"{flag} {p}: cannot write in {anc} (permission denied or read-only)")


def check_output_file(path: str | os.PathLike, flag: str, suffixes: tuple[str, ...] = ()) -> pathlib.Path:
    """An output file path: not a directory, its directory creatable and writable, the suffix allowed."""
    p = pathlib.Path(path)
    if str(path) == "" or str(path).endswith(os.sep):
        raise PreflightError(f"{flag} {str(path)!r}: expected a file path")
    if suffixes and p.suffix.lower() not in suffixes:
        raise PreflightError(f"{flag} {p}: expected a file name ending in {' or '.join(suffixes)}")
    if p.is_dir():
        raise PreflightError(f"{flag} {p}: is a directory; give a file path")
    if p.exists():
        if not _writable_dir(p.parent) or not os.access(p, os.W_OK):
            raise PreflightError(f"{flag} {p}: exists and cannot be replaced (permission denied)")
        return p
    _check_creatable(p, flag)
    return p


def check_output_dir(path: str | os.PathLike, flag: str) -> pathlib.Path:
    """An output directory: a directory or not yet existing, and writable (or creatable)."""
    p = pathlib.Path(path)
    if str(path) == "":
        raise PreflightError(f"{flag}: expected a directory path")
    if p.exists():
        if not p.is_dir():
            raise PreflightError(f"{flag} {p}: is a file, not a directory")
        if not _writable_dir(p):
            raise PreflightError(f"{flag} {p}: cannot write in it (permission denied or read-only)")
        return p
    _check_creatable(p / "x", flag)
    return p


def check_input_dir(path: str | os.PathLike, what: str) -> pathlib.Path:
    p = pathlib.Path(path)
    if not p.exists():
        raise PreflightError(f"{what} {p}: no such directory")
    if not p.is_dir():
        raise PreflightError(f"{what} {p}: is a file, not a dataset directory")
    return p


# ---- values ------------------------------------------------------------------------------------


def number(x: Any, where: str, *, positive: bool = False, nonneg: bool = False, integer: bool = False) -> float | int:
    """``x`` checked as a number (funnel_jax.domains.check) > 0, ≥ 0 or any finite; PreflightError naming ``where``."""
    dom = domains.POS if positive else domains.NONNEG if nonneg else domains.ANY
    try:
        return domains.check(x, where, dom, integer=integer)
    except domains.DomainError as e:
        raise PreflightError(str(e)) from None


def check_norm_times(norm_times: Any, tf: float, where: str = "norm_times") -> tuple[float, ...]:
    """A list of distinct times in [0, tf] (s) at which ‖ξ‖ is recorded."""
    if not isinstance(norm_times, (list, tuple)):
        raise PreflightError(f"{where} = {norm_times!r}: expected a list of times in [0, tf = {tf:g}] s, "
                             "e.g. [10.0, 100.0]")
    for t in norm_times:
        if not domains.is_number(t) or not math.isfinite(t):
            raise PreflightError(f"{where}: {t!r} is not a time; expected numbers in [0, tf = {tf:g}] s")
        if not 0 <= t <= tf:
            raise PreflightError(f"{where}: {t:g} is outside [0, tf = {tf:g}] s")
    if len(set(map(float, norm_times))) != len(norm_times):
        raise PreflightError(f"{where} = {list(norm_times)}: the times must be distinct")
    return tuple(float(t) for t in norm_times)
