"""Conversions between funnel_jax pytrees and the NumPy oracle's dicts."""
from __future__ import annotations

import functools
import pathlib
import re

import numpy as np

import funnel_jax as fj


def as_dicts(params: fj.Params):
    """(vessel, controller, scenario) dicts for tests/reference_numpy.py.

    The oracle keeps the paper's Table 2 grouping: the funnel ϱ0, ϱ∞, β (the task's,
    params.metrics) are in its controller dict.
    """

    def to(nt):
        return {k: np.asarray(v, dtype=np.float64) for k, v in nt._asdict().items()}

    funnel = {k: np.asarray(getattr(params.metrics, k), dtype=np.float64) for k in ("rho_0", "rho_inf", "beta")}
    return to(params.vessel), {**to(params.controller), **funnel}, to(params.scenario)


def random_params(rng: np.random.Generator) -> fj.Params:
    """Parameters perturbed around the paper's (model mismatch, other gains, other scenario)."""
    d = fj.Params()
    vs = d.vessel._replace(**{k: v * rng.uniform(0.7, 1.3) for k, v in d.vessel._asdict().items()})
    cp = d.controller._replace(
        k1=rng.uniform(1, 10, 2), k2=rng.uniform(1, 40, 2), zeta=rng.uniform(0.1, 1.5, 2),
        beta_theta=rng.uniform(0, 20, 2), m_hat=rng.uniform(10, 60, 2), lookahead=rng.uniform(0.5, 3),
        l=rng.choice([1.0, 0.75, 2.0]),
    )
    mp = d.metrics._replace(rho_0=rng.uniform(10, 30), beta=rng.uniform(0.01, 0.2))
    sc = d.scenario._replace(current_scale=rng.uniform(0, 2), kin_scale=rng.uniform(0, 2), dyn_scale=rng.uniform(0, 2))
    return fj.Params(vs, cp, sc, mp)


# A small sweep spec: 9 runs in 3 chunks, the last padded (test_sweep.py, test_sweep_ray.py).
SMALL_SWEEP = """
name = "small"
chunk_size = 4
[base]
controller = "lookahead"
tf = 0.4
norm_times = [0.2]
[base.params]
k2 = 30.0
[[axis]]
name = "k1"
values = [4.0, 8.0, 12.0]
[[axis]]
names = ["x0", "psi0"]
values = [[-1.2, 0.5], [2.0, 0.0], [-40.0, 1.0]]
"""


def interrupt_sweep(cmd, out, *, cwd, env, after_chunks: int = 2):
    """Start a sweep command, Ctrl-C it once ``after_chunks`` chunk files exist; (returncode, stderr, chunk files)."""
    import signal
    import subprocess
    import time

    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and len(list(out.glob("chunk-*.parquet"))) < after_chunks:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err, sorted(out.glob("chunk-*.parquet"))


def environment(t, s, sc, layout="sectors"):
    """Simulation A's environment (current, disturbances) at (t, s.x, s.y): what the loop hands a plant."""
    from funnel_jax.model.scenarios.simulation_a import simulation_a

    return simulation_a().environment(t, s.x, s.y, sc, layout)


def in_simulation_a(derivative):
    """``derivative(t, s, tau, params, env, p_dot)`` called as ``(t, s, tau, params, scenario_params, layout)``."""
    def f(t, s, tau, p, sc, layout, p_dot=None):
        return derivative(t, s, tau, p, environment(t, s, sc, layout), p_dot)

    return f


def central_difference(loss, u, name, i, h=1e-5):
    """Central difference of loss(u)[0] in the i-th entry of u[name] (a tuning loss over unconstrained u)."""
    import numpy as np

    def at(d):
        v = dict(u)
        e = np.zeros(np.shape(u[name]))
        e[i] = d
        v[name] = u[name] + e
        return float(loss(v)[0])

    return (at(h) - at(-h)) / (2 * h)


# ---- verification columns by hand --------------------------------------------------------------------------


def verify_metrics(**cols):
    """Metrics of n runs for verify.compare / compare_ladder: verdicts False and times NaN unless given."""
    n = len(next(iter(cols.values())))
    m = {v: np.zeros(n, bool) for v in ("violated", "diverged", "converged")}
    m.update({t: np.full(n, np.nan) for t in ("first_violation_time", "divergence_time", "conv_time")})
    m.update({k: np.asarray(v) for k, v in cols.items()})
    return m


# ---- reading the docs (tests/test_docs_*.py) ---------------------------------------------------------------

ROOT = pathlib.Path(__file__).resolve().parent.parent


@functools.cache
def text(name: str) -> str:
    """The file's text with every run of white space (line breaks, indents) as one space."""
    return re.sub(r"\s+", " ", (ROOT / name).read_text(encoding="utf-8"))


def passage(name: str, anchor: str, length: int = 400) -> str:
    """``anchor`` and the ``length`` characters after it; the anchor must occur exactly once in the file."""
    t = text(name)
    i = t.find(anchor)
    assert i >= 0, f"{name}: the anchor {anchor!r} is not there (the sentence was rewritten: restate this test)"
    assert t.find(anchor, i + 1) < 0, f"{name}: the anchor {anchor!r} is not unique"
    return t[i:i + len(anchor) + length]


def written(name: str, anchor: str, pattern: str, length: int = 400) -> tuple[str, ...]:
    """The groups of ``pattern``'s first match in the passage after ``anchor``."""
    p = passage(name, anchor, length)
    m = re.search(pattern, p)
    assert m, f"{name}: after {anchor!r} no match of {pattern!r} in {p!r}"
    return m.groups()
