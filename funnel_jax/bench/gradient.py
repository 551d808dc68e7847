"""The gradient section of ``funnel-jax bench``: autodiff through the rollout against finite differences.

Problem (the tuning hot path, as ``funnel-jax tune`` runs it): the tuning loss of
:mod:`funnel_jax.tune.loss` (default weights) of the ``lookahead`` law on the vessel,
Simulation A with the water current scaled to 0 (see FD_STEP: with the sector currents the
loss is only piecewise smooth, and finite differences of it are ill-posed; the current is still
computed, so a step costs the same), Euler at dt = 1 ms, over a robust batch of B runs whose initial
headings ψ0 are spread over [0, π/2] (all with ξ1(0) < L, see sweeps/tune_lookahead.toml),
differentiated with respect to n = 3, 6 or 12 parameters in tune's unconstrained
coordinates, checkpointed as tune does (one block of ≈ √N steps per log interval).

- funnel_jax: ``jax.value_and_grad`` of :func:`funnel_jax.tune.loss.make_loss` (the batch
  path: lock-step, trailing layout, split over the host devices), compiled ahead of
  time; timed as a whole (forward, recomputation and backward).
- the peer a user would otherwise write: central finite differences with the Numba
  ``prange`` peer, 2n + 1 forward batches of the same B runs (the loss in NumPy from the
  peer's metrics), step h = FD_STEP in the unconstrained coordinates.

Before timing, the two gradients must agree (relative FD_TOLERANCE; see FD_STEP for h). Memory: XLA's own
accounting of the compiled gradient (arguments + outputs + temporaries) for horizons of
10⁴, 10⁵, 10⁶ steps, with and without checkpointing (the latter only compiled).
"""
from __future__ import annotations

import math
import time

import jax
import numpy as np

from funnel_jax.bench import pack
from funnel_jax.bench.timing import memory_mb
from funnel_jax.sim.devices import compiler_options
from funnel_jax.tune.loss import auto_mode, loss_terms, make_loss, robust_params, total, value_and_grad
from funnel_jax.tune.spec import apply_values, initial_u, parse_tune_spec, values

DT = 1e-3
# Central-difference step in tune's unconstrained coordinates, and why the current is off.
# With the sector currents the loss is only piecewise smooth: the current jumps where the vessel
# crosses a zone border (v_c by sector, eq 1), so a crossing that moves by one Euler step makes the
# loss jump, and a quotient straddling a jump is off by O(jump / h) (8 runs × 2 s: k1's quotient
# 20 % off autodiff at h = 1e-4; 64 runs × 10 s: 5 % off at 1e-6). Autodiff gives the derivative of
# the smooth part. With the current off the loss still has kinks (|z| in eqs 19 and 21 at each
# step where z changes sign), which bite at large h: on 64 runs × 10 s, k1's quotient is
# 3.8 % / 1.3 % / 1.3e-4 / 1.5e-6 off autodiff at h = 1e-4 / 1e-5 / 1e-6 / 1e-7, converging to it;
# at 1e-7 rounding (≈ ε L / h) is still below 1e-5 of these gradients.
FD_STEP = 1e-7
FD_TOLERANCE = 1e-3  # max relative difference of the two gradients accepted before timing
CURRENT_SCALE = 0.0

# The parameter sets of the section: (name, bounds). Scalar names set both axes of a
# per-axis gain (as in tune); name[i] sets one axis.
PARAMS = {
    3: ("k1[0]", "k2[0]", "beta"),
    6: ("k1[0]", "k1[1]", "k2[0]", "k2[1]", "beta", "rho_inf"),
    12: ("k1[0]", "k1[1]", "k2[0]", "k2[1]", "zeta[0]", "zeta[1]", "beta_theta[0]", "beta_theta[1]",
         "beta", "rho_inf", "rho_0", "lookahead"),
}
BOUNDS = {"k1": (0.5, 64.0), "k2": (1.0, 400.0), "beta": (0.005, 1.0), "zeta": (0.05, 5.0),
          "beta_theta": (0.5, 100.0), "rho_inf": (0.02, 2.0), "rho_0": (5.0, 50.0), "lookahead": (0.1, 5.0)}


def spec_text(n_params: int, batch: int, n_steps: int, checkpoint: bool = True,
              current_scale: float = CURRENT_SCALE) -> str:
    """The tuning spec (TOML) of the section's problem."""
    names = PARAMS[n_params]
    bounds = ", ".join(f'"{n}" = {list(BOUNDS[n.split("[")[0]])}' for n in names)
    psi0 = np.linspace(0.0, math.pi / 2, batch).tolist()
    return (f'name = "bench-grad"\n[base]\nplant = "vessel"\ncontroller = "lookahead"\ndt = {DT}\n'
            f"tf = {n_steps * DT!r}\n[base.params]\ncurrent_scale = {float(current_scale)!r}\n"
            f"[tune]\nparams = {list(names)!r}\nbounds = {{ {bounds} }}\ncheckpoint = {str(checkpoint).lower()}\n"
            f'[[robust]]\nname = "psi0"\nvalues = {psi0!r}\n').replace("'", '"')


def compiled_gradient(n_params: int, batch: int, n_steps: int, checkpoint: bool = True,
                      current_scale: float = CURRENT_SCALE, mode: str = "reverse"):
    """(compiled value_and_grad, u0, spec, compile seconds) for the section's problem.

    mode: "reverse" (cost flat in n) or "forward" (cheaper for a few parameters); tune's default
    "auto" picks one of them by n (tune.auto_mode), so the section times those two.
    """
    spec = parse_tune_spec(spec_text(n_params, batch, n_steps, checkpoint, current_scale))
    vg = jax.jit(value_and_grad(make_loss(spec), mode))
    u0 = initial_u(spec)
    t0 = time.perf_counter()
    compiled = vg.lower(u0).compile(compiler_options())
    return compiled, u0, spec, time.perf_counter() - t0


# --- the finite-difference peer -----------------------------------------------------------------

def _numba_loss(spec, base_b, u: dict, batch: int) -> float:
    """The tuning loss of u from the Numba prange peer (same runs, same metrics, same loss)."""
    from funnel_jax.bench import peer_numba

    params = apply_values(base_b, values(spec, u))
    params = jax.tree_util.tree_map(np.asarray, params)
    cfg = spec.cfg
    ns = pack.norm_steps(cfg.norm_times, cfg.dt, cfg.n_steps)
    _, acc = peer_numba.rollout(pack.pack(params, batch), cfg.n_steps, cfg.dt, cfg.controller, ns, parallel=True)
    m = pack.finalize(acc, cfg.tf, cfg.norm_times)
    per_run = np.asarray(total(loss_terms(m, cfg), spec.weights))
    return float(np.mean(per_run))


def finite_differences(spec, u0: dict, batch: int, h: float = FD_STEP) -> tuple[float, dict]:
    """(loss, central-difference gradient) with the Numba peer: 2n + 1 forward batches."""
    base_b = robust_params(spec)
    f0 = _numba_loss(spec, base_b, u0, batch)
    grad = {}
    for name in spec.names:
        u = {k: np.asarray(v, np.float64) for k, v in u0.items()}
        plus, minus = dict(u), dict(u)
        plus[name], minus[name] = u[name] + h, u[name] - h
        grad[name] = (_numba_loss(spec, base_b, plus, batch) - _numba_loss(spec, base_b, minus, batch)) / (2 * h)
    return f0, grad


def _flat(g: dict, names) -> np.ndarray:
    return np.array([float(np.asarray(g[n])) for n in names])


# --- the section ---------------------------------------------------------------------------------

def gradient_section(n_list=(3, 6, 12), batch: int = 64, n_steps: int = 10_000,
                     memory_horizons=(10_000, 100_000, 1_000_000), repeats: int = 3, log=print,
                     modes=("reverse", "forward")) -> dict:
    """Agreement, then timings for each n and AD mode, then memory against the horizon; a JSON-able dict.

    Raises AssertionError when autodiff and finite differences disagree (before timing).
    """
    try:
        import numba  # noqa: F401  (imported only to learn whether Numba is installed)
        have_numba = True
    except ImportError:
        have_numba = False
        log("numba not installed (pip install 'funnel-jax[bench]'): finite-difference peer skipped")
    out = {"problem": {"controller": "lookahead", "plant": "vessel", "integrator": "euler", "dt": DT,
                       "batch": batch, "n_steps": n_steps, "robust_axis": "psi0 in [0, pi/2]",
                       "current_scale": CURRENT_SCALE,
                       "fd_step": FD_STEP, "devices": len(jax.local_devices())},
           "cases": [], "memory": []}
    for n in n_list:
        case, fd_args = {"n_params": n}, None
        for mode in modes:
            compiled, u0, spec, t_compile = compiled_gradient(n, batch, n_steps, mode=mode)
            out["problem"]["checkpoint_block_steps"] = spec.cfg.steps_per_log
            (L, _), g = jax.block_until_ready(compiled(u0))
            case.update({"params": list(spec.names), "loss": float(L), f"{mode}_compile_s": t_compile,
                         f"{mode}_memory_mb": memory_mb(compiled)})
            if have_numba:  # agreement first (the first call also compiles the Numba kernel)
                if fd_args is None:
                    fd_args = finite_differences(spec, u0, batch)
                L_fd, g_fd = fd_args
                a, b = _flat(g, spec.names), _flat(g_fd, spec.names)
                rel = float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12 * np.max(np.abs(b)))))
                if not (rel < FD_TOLERANCE and abs(L_fd - float(L)) <= 1e-9 * abs(L_fd)):
                    raise AssertionError(f"n={n} ({mode}): autodiff and finite differences disagree: loss "
                                         f"{float(L)} vs {L_fd}, gradient relative {rel:.2e} (autodiff {a.tolist()}, "
                                         f"differences {b.tolist()})")
                case.update({"loss_fd": L_fd, f"{mode}_grad_rel_diff": rel})
            best = math.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(compiled(u0))
                best = min(best, time.perf_counter() - t0)
            case.update({f"{mode}_s": best, f"{mode}_run_steps_per_s": batch * n_steps / best})
            del compiled
        if have_numba:
            fd_best = math.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                finite_differences(spec, u0, batch)
                fd_best = min(fd_best, time.perf_counter() - t0)
            case.update({"fd_s": fd_best, "fd_forward_batches": 2 * n + 1,
                         "fd_run_steps_per_s": batch * n_steps / fd_best,
                         **{f"{m}_speedup": fd_best / case[f"{m}_s"] for m in modes}})
        auto = auto_mode(initial_u(parse_tune_spec(spec_text(n, 1, 1))))
        if auto in modes:  # what tune's default gives: the same program as the mode it picks
            case.update({"auto_mode": auto, "auto_s": case[f"{auto}_s"],
                         **({"auto_speedup": case[f"{auto}_speedup"]} if have_numba else {})})
        log(f"  gradient n={n:2d}: " + ", ".join(f"{m} {case[f'{m}_s']:.3f} s" for m in modes) +
            (f"; Numba FD {case['fd_s']:.3f} s ({2 * n + 1} batches): " +
             ", ".join(f"{m} {case[f'{m}_speedup']:.2f}x" for m in modes) if have_numba else ""))
        out["cases"].append(case)
    for T in memory_horizons:  # compile only: XLA's memory accounting needs no execution
        row = {"n_steps": T, "plain_mb": None}
        for ckpt in (True, False):
            if not ckpt and T > 100_000:  # without checkpointing the residuals grow with T: compile the small ones
                continue
            compiled, _, spec, t_compile = compiled_gradient(3, batch, T, ckpt)
            row["checkpoint_mb" if ckpt else "plain_mb"] = memory_mb(compiled)
            if ckpt:
                row["block_steps"], row["compile_s"] = spec.cfg.steps_per_log, t_compile
            del compiled
        plain = "-" if row["plain_mb"] is None else f"{row['plain_mb']:.1f} MB"
        log(f"  gradient memory T={T:8d}: checkpointed {row['checkpoint_mb']:.1f} MB, plain {plain}")
        out["memory"].append(row)
    return out
