"""The solvers of the work-precision bench (funnel_jax.bench.work_precision), each as one jitted program.

Every method maps a batch of Params to the same per-run summary (NumPy arrays, leading batch axis):
violated, diverged, converged, first_violation_time, divergence_time, conv_time, max_ratio, x, y
(final position, m) and steps (attempted steps per run). How each gets there:

  fixed     funnel_jax.sim.rollout.rollout_batch (the program driver.run runs in segments): Euler or
            RK4 at a constant dt, metrics folded at every step (event times on the step grid).
  pi        funnel_jax.sim.adaptive.run: the project's embedded pairs (bosh3, tsit5) under its PI
            controller, events located inside the step on the Hermite interpolant.
  diffrax   diffrax.diffeqsolve on ``closed_loop`` as an ODETerm (the state is the SimState pytree),
            jax.vmap over the runs, PIDController (the scenario's switch times as jump_ts), an Event
            that stops a run once max |x_j| ≥ blowup. diffrax has no per-step metric hook, so its
            dense output is sampled on a grid (SaveAt ts, :data:`GRID_DT`) and the project's own
            accumulators (funnel_jax.sim.metrics) are folded over the samples, with the first
            violation and the convergence crossing located between samples on the cubic Hermite
            interpolant of ξ, ξ̇ (the closed loop's output there) by the error-controlled loop's own
            fold of a step (funnel_jax.sim.adaptive.fold_interval). The divergence time is the first
            sample past diffrax's stop.

A program is compiled ahead of time (``lower(...).compile()``, with the project's XLA options:
funnel_jax.sim.devices.jit), so compile time and warm wall time are measured apart.
"""
from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from funnel_jax.config import RunConfig, specialise
from funnel_jax.model.controllers.base import ControlOutput
from funnel_jax.model.fastmath import sincos
from funnel_jax.model.layout import trailing_params
from funnel_jax.params import Params, as_dtype, batch_axes, funnel_width
from funnel_jax.sim import adaptive
from funnel_jax.sim import metrics as M
from funnel_jax.sim.components import components
from funnel_jax.sim.devices import gather, jit, on_each_device, param_specs, split_batch
from funnel_jax.sim.loop import closed_loop, initial_state
from funnel_jax.sim.rollout import rollout_batch

GRID_DT = 1e-3  # s: where diffrax's dense output is sampled for the metrics (the maps' step)
KEYS = ("violated", "diverged", "converged", "first_violation_time", "divergence_time", "conv_time", "max_ratio")


def _summary(metrics: dict, x, y, steps) -> dict[str, np.ndarray]:
    out = {k: np.asarray(metrics[k]) for k in KEYS}
    out.update(x=np.asarray(x, float), y=np.asarray(y, float), steps=np.asarray(steps, float))
    return out


def _fixed(cfg: RunConfig):
    def fn(p):
        r = rollout_batch(p, cfg)
        return r.metrics, r.final.plant.x, r.final.plant.y

    return fn, lambda res: _summary(res[0], res[1], res[2], np.full(np.shape(res[1]), cfg.n_steps))


def _pi(cfg: RunConfig):
    fn = None  # the project's own jitted program (adaptive.run's), lowered as it is

    def post(r):
        m, res = r.metrics, (None, r.final.plant.x, r.final.plant.y)
        return _summary(m, res[1], res[2], np.asarray(m["n_accepted"]) + np.asarray(m["n_rejected"])) | {
            "status": np.asarray(m["solver_status"])}

    return fn, post


def _max_abs(tree) -> jax.Array:
    """max_j |x_j| per run of a state in the trailing layout (the batch axis last)."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.max(jnp.stack([jnp.max(jnp.abs(a), axis=tuple(range(a.ndim - 1))) for a in leaves]),
                   axis=0)


def _diffrax(cfg: RunConfig, solver_name: str, max_steps: int):
    """A program (params, rtol, atol, jump_ts) → summary: diffrax vmapped over runs, then the metrics of the batch."""
    import diffrax as dfx

    comps = components(cfg)
    dtype = jnp.dtype(cfg.dtype)
    tf = cfg.tf
    grid = np.linspace(0.0, tf, int(round(tf / GRID_DT)) + 1)

    def one(p: Params, rtol, atol, jump_ts):
        # The heading's trig vectorised (fastmath.sincos), as in the project's own stages: the same field on both sides.
        f = lambda t, y, args: closed_loop(t, y, p, cfg, comps, sincos(y.plant.psi))[0]  # noqa: E731
        x0 = initial_state(p, comps)
        blow = p.metrics.blowup
        leaves = lambda y: jnp.max(jnp.stack([jnp.max(jnp.abs(a)) for a in jax.tree_util.tree_leaves(y)]))  # noqa: E731
        event = dfx.Event(lambda t, y, args, **kw: ~(leaves(y) < blow))
        ctl = dfx.PIDController(rtol=rtol, atol=atol, jump_ts=jump_ts)
        solver = getattr(dfx, solver_name)()
        sol = dfx.diffeqsolve(dfx.ODETerm(f), solver, 0.0, tf, cfg.dt, x0,
                              saveat=dfx.SaveAt(ts=jnp.asarray(grid, dtype)),
                              stepsize_controller=ctl, max_steps=max_steps, event=event, throw=False,
                              adjoint=dfx.ForwardMode())
        return sol.ys, sol.stats["num_steps"], sol.result._value

    def fn(p, rtol, atol, jump_ts):
        ys, steps, result = jax.vmap(one, in_axes=(batch_axes(p), None, None, None))(p, rtol, atol, jump_ts)
        ys = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), ys)  # (n_grid, …, batch): the trailing layout
        m, xf, yf = _grid_metrics(jnp.asarray(grid, dtype), ys, trailing_params(p), cfg, comps)
        return m, xf, yf, steps, result

    def post(res):
        m, xf, yf, steps, result = res
        return _summary(m, xf, yf, steps) | {"status": np.asarray(result)}

    return fn, post


def _grid_metrics(ts, ys, p: Params, cfg: RunConfig, comps):
    """The project's metrics (funnel_jax.sim.metrics) folded over samples (ts, ys) of a batch's solutions.

    Trailing layout (params and states with the batch axis last), so that the crossing search runs
    only where a crossing is (a lax.cond on the whole batch). A sample that is not finite, beyond
    blowup or has a non-finite τ (diffrax stopped before it) marks the divergence at its time; the
    metrics then freeze, as in the project's rollouts.
    """
    mp = p.metrics
    dtype = ts.dtype

    def sample(t, y):
        _, out = closed_loop(t, y, p, cfg, comps)
        ok = (_max_abs(y) < mp.blowup) & jnp.all(jnp.isfinite(out.tau), axis=0)
        return ControlOutput(out.tau, out.xi, out.xi_dot), ok

    no_norm = jnp.zeros((0,), jnp.int32)
    k0 = jnp.zeros((), jnp.int32)
    t0 = ts[0]
    y0 = jax.tree_util.tree_map(lambda a: a[0], ys)
    bshape = np.shape(y0.plant.x)
    no_times = jnp.zeros((0,) + (1,) * len(bshape), dtype)  # no norm times (as adaptive's, batch axes last)
    out0, ok0 = sample(t0, y0)
    acc = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a.reshape(a.shape + (1,)), a.shape + bshape),
                                 M.init_metrics(dtype, 0))
    acc = M.mark_divergence(acc, ~ok0, t0)

    def body(c, k):
        acc, t_a, y_a, out_a = c
        t_b = ts[k + 1]
        y_b = jax.tree_util.tree_map(lambda a: a[k + 1], ys)
        out_b, ok_b = sample(t_b, y_b)
        # the interval [t_a, t_b] folded as the error-controlled loop folds an accepted step
        acc = adaptive.fold_interval(acc, t_a, t_b - t_a, out_a, out_b, y_a.plant, mp, no_times, True,
                                     ~acc.diverged & ok_b)
        acc = M.mark_divergence(acc, ~ok_b, t_b)
        keep = lambda new, old: jax.tree_util.tree_map(lambda u, v: jnp.where(ok_b, u, v), new, old)  # noqa: E731
        return (acc, t_b, keep(y_b, y_a), keep(out_b, out_a)), None

    (acc, t_l, y_l, out_l), _ = jax.lax.scan(body, (acc, t0, y0, out0), jnp.arange(ts.shape[0] - 1))
    acc = M.update_metrics(acc, t_l, k0, out_l, funnel_width(t_l, mp), y_l.plant, mp, jnp.zeros((), dtype), no_norm)
    metrics = jax.vmap(lambda a: M.finalize(a, ts[-1], ()), in_axes=-1)(acc)
    return metrics, y_l.plant.x, y_l.plant.y


_COMPILED: dict = {}  # the diffrax programs (its rtol and atol are arguments)


SINGLE_DEVICE_DIFFRAX = frozenset({"Kvaerno5"})  # implicit: LU inside the loop, as ros23 (its Solver.splittable)


def program(kind: str, cfg: RunConfig, params: Params, setting: Any = None, max_steps: int = 100_000):
    """(run, compile_s) for one method: ``run()`` executes the compiled program and returns the summary.

    kind: "fixed" (cfg.integrator at cfg.dt), "pi" (cfg carries a step_control: rtol, atol) or
    "diffrax" (setting = (solver name, rtol, atol)), at most max_steps steps per run (then
    diffrax's status max_steps_reached and the rest of the run counts as diverged). A diffrax
    program is compiled once per solver and batch (compile_s repeats that one compile).

    Every method runs on every local device, as the project's driver runs a batch
    (funnel_jax.sim.devices.split_batch): its own program per device on its share of the runs, no
    communication. diffrax gets the same treatment (shard_map of its vmapped solve), so that all
    methods have the same cores. The implicit schemes (ros23, Kvaerno5) run on one device, as the
    driver runs ros23 (``Solver.splittable`` False: funnel_jax.sim.solvers.rosenbrock).
    """
    key = (cfg, setting and setting[0], max_steps, id(params))
    params = as_dtype(params, jnp.dtype(cfg.dtype))
    cfg = specialise(cfg, params)
    splits = setting[0] not in SINGLE_DEVICE_DIFFRAX if kind == "diffrax" else components(cfg).integrator.splittable
    params, m, n = split_batch(params, splits)
    split = lambda fn, *rest: fn if m is None else on_each_device(fn, m, (param_specs(params),) + rest)  # noqa: E731
    trim = lambda res: res if m is None else gather(res, n)  # noqa: E731
    if kind == "diffrax":
        name, rtol, atol = setting
        if key not in _COMPILED:  # rtol, atol are traced: one program per solver and batch
            fn, post = _diffrax(cfg, name, max_steps)
            sc = components(cfg).scenario
            base_sc = jax.tree_util.tree_map(lambda a: np.asarray(a).reshape(-1)[0] if np.ndim(a) else a,
                                             params.scenario)
            sw = np.asarray(sc.switch_times(base_sc)) if sc.switch_times is not None else np.zeros(0)
            sw = sw[(sw > 0) & (sw < cfg.tf)]
            jump = jnp.asarray(sw, jnp.dtype(cfg.dtype)) if sw.size else None
            tol = jnp.zeros((), cfg.dtype)
            t0 = time.perf_counter()
            prog = split(lambda p, r, a: fn(p, r, a, jump), PartitionSpec(), PartitionSpec())
            compiled = jit(prog).lower(params, tol, tol).compile()
            _COMPILED[key] = (compiled, post, time.perf_counter() - t0, params)
        compiled, post, compile_s, _ = _COMPILED[key]
        args = (params, jnp.asarray(rtol, cfg.dtype), jnp.asarray(atol, cfg.dtype))

        def run():
            res = compiled(*args)
            jax.block_until_ready(res)
            return post(trim(res))

        return run, compile_s
    if kind == "fixed":
        fn, post = _fixed(cfg)
        args = (params,)
        lowered = lambda: jit(split(fn)).lower(*args)  # noqa: E731
    else:
        _, post = _pi(cfg)
        args = (params,)
        lowered = lambda: adaptive.lowered(params, cfg, split=m is not None)  # noqa: E731  (what adaptive.run calls)
    t0 = time.perf_counter()
    compiled = lowered().compile()
    compile_s = time.perf_counter() - t0

    def run():
        res = compiled(*args)
        jax.block_until_ready(res)
        return post(trim(res))

    return run, compile_s
