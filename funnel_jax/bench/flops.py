"""Count the floating-point work of one closed-loop step from its jaxpr (one run, no batching).

Arithmetic primitives count one flop per output element; transcendental
functions (exp, sin, cos, tanh, atan2, log1p, pow, ...) are counted apart, since
each is a polynomial of tens of flops in any math library. Comparisons, selects
and data movement are not flops. The count is of the algorithm as written, not
of what the compiler executes: XLA merges repeated terms (sin ψ is written twice) and may
recompute fused values.
"""
from __future__ import annotations

import jax
import jax.extend
import numpy as np

ARITH = {"add", "sub", "mul", "div", "neg", "max", "min", "abs", "sign", "integer_pow", "square", "sqrt",
         "rsqrt", "add_any", "reduce_sum", "reduce_max", "reduce_min", "dot_general", "clamp", "rem", "nextafter"}
TRANSCENDENTAL = {"exp", "exp2", "log", "log1p", "expm1", "sin", "cos", "tan", "tanh", "atan2", "pow", "logistic",
                  "erf", "asin", "acos", "atan", "sinh", "cosh"}


def _count(jaxpr, counts):
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "cond":  # one branch runs: count the costlier
            branches = [_count(b.jaxpr, {"flops": 0, "transcendentals": 0}) for b in eqn.params["branches"]]
            for k, v in max(branches, key=lambda c: (c["flops"], c["transcendentals"])).items():
                counts[k] = counts.get(k, 0) + v
            continue
        for sub in _subjaxprs(eqn):
            _count(sub, counts)
        size = sum(int(np.prod(v.aval.shape)) for v in eqn.outvars if hasattr(v.aval, "shape"))
        if name == "dot_general":
            a = eqn.invars[0].aval.shape
            (ca, _), _ = eqn.params["dimension_numbers"]
            k = int(np.prod([a[i] for i in ca])) if ca else 1
            counts["flops"] += 2 * size * k
        elif name in ("reduce_sum", "reduce_max", "reduce_min"):
            counts["flops"] += int(np.prod(eqn.invars[0].aval.shape))
        elif name in TRANSCENDENTAL:
            counts["transcendentals"] += size
            counts[name] = counts.get(name, 0) + size
        elif name in ARITH:
            counts["flops"] += size
    return counts


def _subjaxprs(eqn):
    """Jaxprs nested in an equation (scan, pjit, cond branches, custom_jvp, ...)."""
    for v in eqn.params.values():
        for w in (v if isinstance(v, (tuple, list)) else (v,)):
            if isinstance(w, jax.extend.core.ClosedJaxpr):
                yield w.jaxpr
            elif isinstance(w, jax.extend.core.Jaxpr):
                yield w


def count_step(cfg, params=None) -> dict[str, int]:
    """Flops and transcendental calls of one integration step of one run (incl. metrics and checks)."""
    import jax.numpy as jnp

    from funnel_jax.config import specialise
    from funnel_jax.params import Params, as_dtype
    from funnel_jax.sim.components import components
    from funnel_jax.sim.rollout import advance, init_carry

    params = params if params is not None else Params()
    cfg = specialise(cfg.replace(log_interval=cfg.dt, tf=cfg.dt), params)
    p = as_dtype(params, jnp.dtype(cfg.dtype))
    comps = components(cfg)
    carry = init_carry(p, cfg, comps)
    jaxpr = jax.make_jaxpr(lambda c, q: advance(c, q, cfg, comps, 1))(carry, p).jaxpr
    # advance(…, 1) = one logged row + one step: count both, then take away one log row.
    total = _count(jaxpr, {"flops": 0, "transcendentals": 0})
    from funnel_jax.sim.loop import log_row

    row_jaxpr = jax.make_jaxpr(lambda q, x: log_row(jnp.zeros((), p.scenario.x0.dtype), x, q, cfg, comps))
    row = _count(row_jaxpr(p, carry.x).jaxpr,
                 {"flops": 0, "transcendentals": 0})
    return {k: total.get(k, 0) - row.get(k, 0) for k in set(total) | set(row)}
