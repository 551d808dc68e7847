"""Test setup: float64 on (funnel_jax enables it on import) and the NumPy oracle importable."""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))

import funnel_jax  # noqa: E402,F401  (enables jax_enable_x64)
