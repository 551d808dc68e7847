"""How stiff is the closed loop? Eigenvalues of its Jacobian along a logged run, and the steps they allow.

The closed loop is the ODE ẋ = f(t, x) of :func:`funnel_jax.sim.rollout.closed_loop`: the vessel (eqs 1-2)
and the controller's states (the integral of eq 11, θ̂ of eq 20, ρ̂ of eq 21), 28 states in all.
Linearised at a state on the trajectory, small errors grow or decay like e^{λ t} for the eigenvalues λ
of ∂f/∂x. An explicit method with step dt is stable on that linearisation only if dt λ lies in its
stability region for every λ: for Euler |1 + dt λ| ≤ 1, for RK4 |1 + z + z²/2 + z³/6 + z⁴/24| ≤ 1 with
z = dt λ. :func:`max_stable_dt` finds, for each logged state, the largest dt that keeps every
eigenvalue inside (by bisection on the region's boundary along the ray of each λ).

This is the physical reason behind the step a sweep needs: a step beyond it turns integration error
into growth, and a run "diverges" because of the integrator, not the controller. Linearisation ignores
the current's jumps at zone borders (they are not in ∂f/∂x) and says nothing about the region far from
the trajectory; it is a local time scale, not a proof.

``funnel-jax study stiffness [OUT]`` writes the eigenvalue summary and its table for the representative
runs of :data:`CASES` into OUT (:func:`outputs`; default results/convergence).
"""
from __future__ import annotations

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from funnel_jax.config import RunConfig
from funnel_jax.model.controllers.funnel import ControllerParams, ControllerState
from funnel_jax.params import Params
from funnel_jax.sim.components import components
from funnel_jax.sim.rollout import SimState, closed_loop, simulate

RESULT, TABLE = "stiffness.json", "stiffness.md"  # the files written into OUT


def outputs(out: str | pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """The files the study writes into ``out``: (the per-case result, the table)."""
    out = pathlib.Path(out)
    return out / RESULT, out / TABLE


def logged_states(res, params: Params) -> SimState:
    """The closed-loop states of a logged one-run trajectory of a funnel law, (T,) leaves.

    The integral state of eq (11) is not logged; it is recovered from S = ξ + ζ ∫ tanh(χ²) ξ dτ.
    """
    log, sig = res.log, res.log.out.signals
    zeta = jnp.asarray(params.controller.zeta)
    integral = (sig["s"] - log.out.xi) / zeta
    return SimState(log.plant, ControllerState(integral, sig["theta"], sig["rho"]))


def jacobian_eigenvalues(params: Params, cfg: RunConfig, t: jax.Array, states: SimState) -> jax.Array:
    """Eigenvalues of ∂f/∂x at each (t_k, x_k), complex (T, 28), 1/s."""
    x0 = jax.tree_util.tree_map(lambda a: a[0], states)
    _, unravel = ravel_pytree(x0)
    comps = components(cfg)

    def f(tk, flat):
        d, _ = closed_loop(tk, unravel(flat), params, cfg, comps)
        return ravel_pytree(d)[0]

    flats = ravel_rows(states)
    jac = jax.jit(jax.vmap(jax.jacfwd(f, argnums=1)))(t, flats)
    return np.linalg.eigvals(np.asarray(jac))


def _amplification(z: np.ndarray, method: str) -> np.ndarray:
    if method == "euler":
        return np.abs(1 + z)
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def max_stable_dt(eigs: np.ndarray, method: str, dt_hi: float = 1.0) -> np.ndarray:
    """Largest dt ≤ dt_hi with every dt λ inside the method's stability region, per row of ``eigs``, s.

    Eigenvalues with Re λ ≥ 0 (growth of the ODE itself, or neutral modes) are left out: no step is
    stable for them in the sense above, and they are not the integrator's doing. Bisection in log dt
    along each ray from the origin (the region is star-shaped about 0 for Euler and RK4 on the left
    half-plane rays that matter here).
    """
    out = np.empty(eigs.shape[0])
    for k, lam in enumerate(eigs):
        lam = lam[lam.real < 0]
        if lam.size == 0:
            out[k] = np.inf
            continue
        lo, hi = 0.0, dt_hi
        if np.all(_amplification(hi * lam, method) <= 1.0):
            out[k] = hi
            continue
        for _ in range(60):
            mid = 0.5 * (lo + hi) if lo > 0 else hi / 2
            if np.all(_amplification(mid * lam, method) <= 1.0):
                lo = mid
            else:
                hi = mid
            if lo > 0 and hi / lo < 1 + 1e-6:
                break
        out[k] = lo
    return out


# Representative runs (Simulation A, Euler 1 ms as the paper; logged once a second).
CASES = {
    "vessel/paper, Table 2 gains": (Params(), RunConfig(plant="vessel", controller="paper", tf=270.0,
                                                        log_interval=1.0)),
    "vessel/lookahead, Table 2 gains": (Params(), RunConfig(plant="vessel", controller="lookahead", tf=300.0,
                                                            log_interval=1.0)),
    "vessel/paper, k1 = 64, k2 = 400": (Params(controller=ControllerParams(k1=np.full(2, 64.0), k2=np.full(2, 400.0))),
                                        RunConfig(plant="vessel", controller="paper", tf=2.0, log_interval=0.01)),
}


def study(cases=None) -> dict:
    """For each case: the stiffest |λ| and the largest stable Euler and RK4 steps along the run."""
    out = {}
    for name, (params, cfg) in (cases or CASES).items():
        res = simulate(params, cfg)
        t = np.asarray(res.log.t)
        states = logged_states(res, params)
        finite = np.all(np.isfinite(np.asarray(ravel_rows(states))), axis=1)
        t, states = t[finite], jax.tree_util.tree_map(lambda a: a[finite], states)
        eigs = jacobian_eigenvalues(params, cfg, jnp.asarray(t), states)
        stiff = np.max(np.abs(np.where(eigs.real < 0, eigs, 0)), axis=1)
        dt_euler, dt_rk4 = max_stable_dt(eigs, "euler"), max_stable_dt(eigs, "rk4")
        k = int(np.argmax(stiff))
        stable_part = np.where(eigs[k].real < 0, eigs[k], 0)
        lam_k = eigs[k][int(np.argmax(np.abs(stable_part)))]
        out[name] = {"t_s": t.tolist(), "stiffest_abs_lambda": stiff.tolist(), "euler_max_dt": dt_euler.tolist(),
                     "rk4_max_dt": dt_rk4.tolist(), "max_re_lambda": np.max(eigs.real, axis=1).tolist(),
                     "worst": {"t_s": float(t[k]), "abs_lambda": float(stiff[k]),
                               "lambda": [float(lam_k.real), float(lam_k.imag)],
                               "euler_max_dt": float(np.min(dt_euler)), "rk4_max_dt": float(np.min(dt_rk4))},
                     "median": {"abs_lambda": float(np.median(stiff)), "euler_max_dt": float(np.median(dt_euler)),
                                "rk4_max_dt": float(np.median(dt_rk4))},
                     "diverged": bool(res.metrics["diverged"]), "dt": cfg.dt}
    return out


def ravel_rows(states: SimState) -> jax.Array:
    """(T, 28) rows of a stacked state."""
    return jax.vmap(lambda s: ravel_pytree(s)[0])(states)


def table(result: dict) -> str:
    lines = ["# Stiffness of the closed loop along representative runs", "",
             "Made by `funnel-jax study stiffness` (funnel_jax/study/stiffness.py: eigenvalues of ∂f/∂x of the "
             "28-state closed loop at every logged state; the largest step that keeps every dt λ with Re λ < 0 inside "
             "the Euler / RK4 stability region).", "",
             "| run | stiffest \\|λ\\| (median / worst, 1/s) | worst λ (1/s) at t | "
             "Euler: max stable dt (median / worst) | RK4: max stable dt (median / worst) | the paper's dt |",
             "|---|---|---|---|---|---|"]
    for name, r in result.items():
        w, m = r["worst"], r["median"]
        lines.append(f"| {name} | {m['abs_lambda']:.3g} / {w['abs_lambda']:.3g} | {w['lambda'][0]:.3g} "
                     f"{'+' if w['lambda'][1] >= 0 else '−'} {abs(w['lambda'][1]):.3g}i at {w['t_s']:g} s | "
                     f"{m['euler_max_dt'] * 1e3:.3g} / {w['euler_max_dt'] * 1e3:.3g} ms | "
                     f"{m['rk4_max_dt'] * 1e3:.3g} / {w['rk4_max_dt'] * 1e3:.3g} ms | {r['dt'] * 1e3:g} ms |")
    return "\n".join(lines) + "\n"


def run(out: str | pathlib.Path = "results/convergence", log=print) -> pathlib.Path:
    """The study of :data:`CASES` → OUT (:func:`outputs`); the table's path."""
    from funnel_jax.sim.io import write_text_atomic

    json_path, md_path = outputs(out)
    result = study()
    write_text_atomic(json.dumps(result) + "\n", json_path)
    path = write_text_atomic(table(result), md_path)
    log(table(result))
    return path
