"""Test setup: float64 on (funnel_jax enables it on import), the NumPy oracle importable, and one
persistent XLA compilation cache for the whole run.

Most of the quick suite's time is XLA compiling the same closed loop again: in the other pytest-xdist
worker, in every CLI subprocess, and in tests that build the same program from fresh closures. The
cache (a folder of compiled executables keyed by the program, the backend and the flags) is set
through the environment before JAX is imported, so the subprocesses inherit it. It cannot change a
result: a hit loads the executable that the same compilation would have produced. Set
FUNNEL_JAX_TEST_XLA_CACHE to choose the folder, or to an empty string to compile everything afresh.
"""
import os
import pathlib
import sys
import tempfile

_cache = os.environ.setdefault(
    "FUNNEL_JAX_TEST_XLA_CACHE", str(pathlib.Path(tempfile.gettempdir()) / f"funnel-jax-test-xla-cache-{os.getuid()}"))
if _cache:
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _cache)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

sys.path.insert(0, str(pathlib.Path(__file__).parent))

from crash_rerun import pytest_handlecrashitem, pytest_terminal_summary  # noqa: E402,F401  (a dead worker's test runs again once)

import funnel_jax  # noqa: E402,F401  (enables jax_enable_x64)
