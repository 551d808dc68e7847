"""Error-controlled rollout (``RunConfig(step_control=PIController(...))``): every run of a batch its own step size.

The same closed loop as funnel_jax.sim.rollout (:func:`~funnel_jax.sim.loop.closed_loop`), the
same :class:`~funnel_jax.sim.loop.LogRecord` rows at t = 0, Δ, …, tf and the same metric
names, plus ``solver_status`` (metrics.STATUS_*), ``n_accepted`` and ``n_rejected``. The scheme is an
embedded pair (funnel_jax.sim.solvers: bosh3, tsit5, ros23); its error estimate drives the PI
controller of funnel_jax.sim.solvers.stepsize, set by ``cfg.step_control`` (funnel_jax.config.PIController).

Structure: an outer scan over the log intervals emits one row per interval start; inside it a
while loop makes *attempts* until every run has reached the interval's end. A batch runs in
lock-step attempts in the trailing layout (funnel_jax.model.layout), but each run keeps its own
t and dt: a run whose attempt is rejected retries with a shorter step while the others go on,
and runs that reached the interval's end, stopped or diverged idle (masked lanes). A batch is split
over the local devices, as the fixed-step driver splits it (funnel_jax.sim.devices: one host device
per core on a CPU). On a CPU a device's share of a sweep (one log interval: metrics only) goes through
as a queue (:func:`queue_lanes`, at most :data:`QUEUE_LANES` lanes; a lane whose run is done takes the
batch's next run, so no lane idles while runs are left), and a share with log rows in blocks of
:data:`BLOCK` runs, each its own loop, so that a slow run holds up 15 others, not the whole batch.

Steps end exactly on the log times, on ``cfg.norm_times`` and on the scenario's switch times
(``Scenario.switch_times``: Simulation A's T_c1, T_c2 of eqs (64)-(65)); a step landing on a
switch evaluates its last stages just before it and the next step starts afresh (no FSAL reuse
across the jump). A step is stretched by up to 1 % to land on such a time (HNW I, §II.4).
Discontinuities in the state are not located: the current of Simulation A jumps where the
vessel crosses a zone boundary (current_layout="sectors"), and the controller only shrinks the
step across it, which costs rejections and, at tight tolerances, may end at dtmin (status 1);
the fixed-step error there is O(dt) whatever the scheme's order.

Metrics: an accepted step folds the sample at its start with the weight of its length (the
fixed-step rectangle rule on the accepted grid); a rejected step touches nothing. The first
violation |ξ_i| = ν (eq 10) and the last crossing of the convergence band ε are located inside
the step on the cubic Hermite interpolant of ξ from ξ, ξ̇ at both ends (the pair's FSAL stage
gives the end's), so these times are not quantised to the step (metrics.locate_crossings).

Divergence, as in the fixed-step loop: a step whose start has a non-finite τ, or whose accepted
result is non-finite or beyond ``MetricParams.blowup``, or which would have to shrink below dtmin
with such a result, freezes its run at the last good state; the time is where the Hermite
interpolant of the state crosses blowup (the step's end when the result is not finite).
A run whose step would have to shrink below ``step_control.dtmin`` (a healthy but inaccurate step) or that
has made ``step_control.max_steps`` attempts stops there: its row carries solver_status 1 or 2, its metrics
cover [0, t_stop] and its later log rows hold the state it stopped at.

Forward mode only: JAX has no reverse-mode derivative of a while loop (jvp works). Every public entry
point runs a config with a step_control here (funnel_jax.sim.rollout's rollout, rollout_batch, simulate,
simulate_batch, and funnel_jax.sim.driver.run), and the rollout refuses reverse mode by name.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from funnel_jax.config import RunConfig, specialise
from funnel_jax.model.controllers.base import ControlOutput
from funnel_jax.model.fastmath import heading_trig
from funnel_jax.model.layout import trailing_params
from funnel_jax.params import Params, as_dtype, batch_axes, batch_size, funnel_width, leaf_axes
from funnel_jax.sim import metrics as M
from funnel_jax.sim.components import Components, components
from funnel_jax.sim.devices import gather, jit, mesh, on_each_device, param_specs, split_batch
from funnel_jax.sim.loop import (
    LogRecord,
    RolloutResult,
    SimState,
    append_row,
    closed_loop,
    in_blocks,
    initial_state,
    log_row,
)
from funnel_jax.sim.solvers.base import Solver, hermite
from funnel_jax.sim.solvers.stepsize import PIRule, error_norm, factors, pi_controller

Array = jax.Array
tree_map = jax.tree_util.tree_map


class Carry(NamedTuple):
    """State of the attempt loop; every field is per run (trailing batch axis for a batch)."""

    t: Array  # s
    x: SimState
    memory: Any  # the solver's memory at (t, x) (FSAL: f and its output there)
    dt: Array  # s, the controller's proposal for the next step
    err_prev: Array  # scaled error of the last accepted step (the PI controller's memory)
    rejected: Array  # bool: the last attempt was rejected
    jump: Array  # bool: t is a switch time just landed on; the memory is the left piece's, renew it
    acc: M.MetricsAcc
    status: Array  # int32, metrics.STATUS_*
    n_accepted: Array  # int32
    n_rejected: Array  # int32
    trace: Array | None  # (n_trace, …) end times of the first accepted steps (NaN after), or None


class _Ctx(NamedTuple):
    """What every attempt reads: the field, the scheme, the controller, the stops."""

    f: Any
    solver: Solver
    ctl: PIRule
    mp: Any  # MetricParams (trailing layout)
    bnd: int  # batch ndim: 0 (one run) or 1
    norm_times: Array  # (n_times, 1…) s
    switch: Array  # (m, …) s, the scenario's switch times (m = 0: none)
    max_steps: int


def _where(mask, a, b):
    return tree_map(lambda u, v: jnp.where(mask, u, v), a, b)


def _max_abs(tree, bnd: int) -> Array:
    """max_j |x_j| of one run's state (NaN propagates), per run."""
    leaves = [jnp.max(jnp.abs(a), axis=tuple(range(np.ndim(a) - bnd))) for a in jax.tree_util.tree_leaves(tree)]
    return jnp.max(jnp.stack(leaves), axis=0)


def _next_stop(t: Array, target: Array, cx: _Ctx) -> tuple[Array, Array]:
    """The first time after t a step must end on (≤ target), and whether it is a switch time."""
    later = lambda s: jnp.min(jnp.where(s > t, s, jnp.inf), axis=0)  # noqa: E731
    other = jnp.minimum(target, later(cx.norm_times)) if cx.norm_times.shape[0] else target + 0 * t
    sw = later(cx.switch) if cx.switch.shape[0] else jnp.full_like(other, jnp.inf)
    return jnp.minimum(sw, other), sw <= other


def _blowup_time(t0, h, t1, x0, st, mp, bnd: int, where: Array) -> Array:
    """Where the Hermite interpolant of the state first reaches max_j |x_j| = blowup in the step (else t1)."""
    def locate(_):
        g = lambda th: _max_abs(tree_map(lambda a, b, da, db: hermite(th, h, a, b, da, db),  # noqa: E731
                                         x0, st.x, st.dense.f0, st.dense.f1), bnd) - mp.blowup
        th = M.bisect(g, jnp.ones(jnp.shape(t0), bool))
        return jnp.where(where & jnp.isfinite(th), t0 + th * h, t1)

    return jax.lax.cond(jnp.any(where), locate, lambda _: t1, None)


def _attempt(c: Carry, target: Array, cx: _Ctx) -> Carry:
    """One attempted step of every run still short of ``target``; the others idle."""
    active = _live(c, target)
    over = active & (c.n_accepted + c.n_rejected >= cx.max_steps)
    active = active & ~over
    memory = jax.lax.cond(jnp.any(c.jump & active), lambda m: _where(c.jump, cx.solver.init(cx.f, c.t, c.x), m),
                          lambda m: m, c.memory)
    stop, at_switch = _next_stop(c.t, target, cx)
    room = stop - c.t
    clipped = 1.01 * c.dt >= room
    h = jnp.where(clipped, room, c.dt)
    t1 = jnp.where(clipped, stop, c.t + h)
    t_end = jnp.where(clipped & at_switch, jnp.nextafter(stop, -jnp.inf), t1)
    st = cx.solver.step(cx.f, c.t, c.x, h, None, memory, t_end=t_end)
    ctl = cx.ctl
    eps = error_norm(st.error, c.x, st.x, ctl.rtol, ctl.atol, cx.bnd)
    fac_acc, fac_rej = factors(ctl, eps, c.err_prev, c.rejected)
    healthy = _max_abs(st.x, cx.bnd) < cx.mp.blowup
    tau_ok = jnp.isfinite(st.out.tau[0]) & jnp.isfinite(st.out.tau[1])
    small, floor = eps <= 1.0, h * fac_rej < ctl.dtmin
    accept = active & small & healthy & tau_ok
    diverge = active & (~tau_ok | (small & ~healthy) | (~small & floor & ~healthy))
    give_up = active & tau_ok & ~small & floor & healthy
    reject = active & tau_ok & ~small & ~floor

    # Metrics: the sample at the step's start, weighed by the step; events located inside it.
    out0 = ControlOutput(st.out.tau, st.out.xi, st.out.xi_dot)
    acc = fold_interval(c.acc, c.t, h, out0, st.dense.out1, c.x.plant, cx.mp, cx.norm_times, accept | diverge, accept)
    finite = _max_abs(st.x, cx.bnd) < jnp.inf
    t_div = _blowup_time(c.t, h, t1, c.x, st, cx.mp, cx.bnd, diverge & small & tau_ok & finite)
    acc = M.mark_divergence(acc, diverge, t_div)

    dt_acc = fac_acc * h
    dt_acc = jnp.clip(jnp.where(clipped, jnp.maximum(dt_acc, c.dt), dt_acc), ctl.dtmin, ctl.dtmax)
    trace = c.trace
    if trace is not None:
        slot = jnp.arange(trace.shape[0]).reshape((-1,) + (1,) * cx.bnd) == c.n_accepted
        trace = jnp.where(slot & accept, t1, trace)
    return Carry(
        t=jnp.where(accept, t1, c.t),
        x=_where(accept, st.x, c.x),
        memory=_where(accept, st.state, memory),
        dt=jnp.where(accept, dt_acc, jnp.where(reject, h * fac_rej, c.dt)),
        err_prev=jnp.where(accept, jnp.maximum(eps, 1e-4), c.err_prev),
        rejected=jnp.where(accept, False, reject | c.rejected),
        jump=jnp.where(accept, clipped & at_switch, c.jump & ~active),
        acc=acc,
        status=jnp.where(over, M.STATUS_MAX_STEPS, jnp.where(give_up, M.STATUS_DTMIN, c.status)),
        n_accepted=c.n_accepted + accept,
        n_rejected=c.n_rejected + reject,
        trace=trace,
    )


def fold_interval(acc: M.MetricsAcc, t: Array, h: Array, out0: ControlOutput, out1, plant0, mp, norm_times: Array,
                  fold: Array, locate: Array) -> M.MetricsAcc:
    """The metrics of one interval [t, t + h] of the trajectory, from the controller output at both ends.

    The sample at its start is folded with the weight h where ``fold`` (the rectangle rule on the
    accepted grid; ‖ξ‖ recorded where t is one of ``norm_times``), and where ``locate`` the first
    violation |ξ_i| = ν (eq 10) and the last crossing of the convergence band are located inside the
    interval on the cubic Hermite interpolant of ξ from ξ, ξ̇ at both ends (metrics.locate_crossings).
    out0, out1: ControlOutput at t and t + h; plant0: the plant's state at t; mp: MetricParams. The
    error-controlled loop folds its accepted steps so, and the work-precision bench its solver's samples.
    """
    no_norm = jnp.full(norm_times.shape[:1], -1, jnp.int32)
    new = M.update_metrics(acc, t, jnp.zeros((), jnp.int32), out0, funnel_width(t, mp), plant0, mp, h, no_norm)
    acc = _where(fold, _norm_at(new, t, out0.xi, norm_times), acc)
    xi_at = lambda th: hermite(th, h, out0.xi, out1.xi, out0.xi_dot, out1.xi_dot)  # noqa: E731
    return M.locate_crossings(acc, t, h, xi_at, out1.xi, mp, locate)


def _norm_at(acc: M.MetricsAcc, t: Array, xi: Array, norm_times: Array) -> M.MetricsAcc:
    """‖ξ‖ recorded where t is one of the norm times (steps land on them exactly) and the run is live."""
    hit = (t == norm_times) & ~acc.diverged
    return acc._replace(norm_at=jnp.where(hit, jnp.sqrt(xi[0] ** 2 + xi[1] ** 2), acc.norm_at))


def _row_of(cfg: RunConfig, comps: Components, axes):
    """(t, x, params) → the logged row(s), as the fixed-step rollout's: of one run (axes None), or vmapped over a
    trailing batch."""
    row = lambda t, x, p: log_row(t, x, p, cfg, comps)  # noqa: E731
    return row if axes is None else jax.vmap(row, in_axes=(None, -1, axes))


def _horizon(cfg: RunConfig, dtype) -> Array:
    """tf as the fixed-step grid has it (n_logs · steps_per_log · dt), s."""
    return jnp.asarray(cfg.n_logs * cfg.steps_per_log, dtype) * jnp.asarray(cfg.dt, dtype)


def _ctx(hot: Params, cfg: RunConfig, comps: Components, sv: Solver, bshape: tuple[int, ...]) -> _Ctx:
    """What every attempt of the runs ``hot`` (the trailing layout; batch shape ``bshape``) reads."""
    dtype = jnp.dtype(cfg.dtype)

    def f(tt, xx, tr=None):  # a later stage gets its heading's trig vectorised, as the fixed-step rollout's do
        return closed_loop(tt, xx, hot, cfg, comps, heading_trig(xx.plant.psi) if tr is None else tr)

    sc = comps.scenario
    switch = (jnp.zeros((0,) + bshape, dtype) if sc.switch_times is None
              else sc.switch_times(hot.scenario) + jnp.zeros(bshape, dtype))
    norm_times = jnp.asarray(cfg.norm_times, dtype).reshape((-1,) + (1,) * len(bshape))
    return _Ctx(f, sv, pi_controller(cfg.step_control, sv.error_order), hot.metrics, len(bshape), norm_times, switch,
                cfg.step_control.max_steps)


def _setup(params: Params, cfg: RunConfig, axes, n_trace: int = 0) -> tuple[Carry, _Ctx, Params, Components]:
    """The loop's carry at t = 0 and what every attempt reads; params already cast to cfg.dtype.

    Returns (carry, ctx, params in the trailing layout, components).
    """
    if cfg.step_control is None:
        raise ValueError("funnel_jax.sim.adaptive runs error-controlled steps (step_control a PIController), "
                         "not the constant step (step_control=None)")
    dtype = jnp.dtype(cfg.dtype)
    comps = components(cfg)
    sv = comps.integrator
    bnd = 0 if axes is None else 1
    hot = params if axes is None else trailing_params(params)
    if axes is None:
        x0 = initial_state(params, comps)
    else:
        x0 = jax.vmap(lambda p: initial_state(p, comps), in_axes=(axes,))(params)
        x0 = tree_map(lambda a: jnp.moveaxis(a, 0, -1), x0)
    bshape = np.shape(x0.plant.x)
    cx = _ctx(hot, cfg, comps, sv, bshape)
    f = cx.f
    zeros = jnp.zeros(bshape, dtype)
    acc0 = tree_map(lambda a: jnp.broadcast_to(a.reshape(a.shape + (1,) * bnd), a.shape + bshape),
                    M.init_metrics(dtype, len(cfg.norm_times)))
    izero = jnp.zeros(bshape, jnp.int32)
    trace = jnp.full((n_trace,) + bshape, jnp.nan, dtype) if n_trace else None
    carry = Carry(zeros, x0, sv.init(f, zeros, x0), zeros + min(cfg.dt, cfg.step_control.dtmax), zeros + 1.0,
                  jnp.zeros(bshape, bool), jnp.zeros(bshape, bool), acc0, izero, izero, izero, trace)
    return carry, cx, hot, comps


def _run(params: Params, cfg: RunConfig, axes, n_trace: int = 0):
    """The error-controlled rollout of one run (axes None) or a batch; returns (RolloutResult, trace)."""
    dtype = jnp.dtype(cfg.dtype)
    params = as_dtype(params, dtype)
    carry, cx, hot, comps = _setup(params, cfg, axes, n_trace)
    dt, spl = jnp.asarray(cfg.dt, dtype), cfg.steps_per_log
    row = _row_of(cfg, comps, axes)

    def block(c: Carry, j):
        r = row((j * spl).astype(dtype) * dt, c.x, params)
        target = ((j + 1) * spl).astype(dtype) * dt
        busy = lambda c: jnp.any(_live(c, target))  # noqa: E731
        return jax.lax.while_loop(busy, lambda c: _attempt(c, target, cx), c), r

    carry, rows = jax.lax.scan(block, carry, jnp.arange(cfg.n_logs, dtype=jnp.int32))
    return _finish(carry, rows, params, hot, cfg, comps, axes)


def _live(c: Carry, target: Array) -> Array:
    """The runs still short of ``target`` (not stopped, not diverged)."""
    return (c.status == M.STATUS_OK) & ~c.acc.diverged & (c.t < target)


def _finish(carry: Carry, rows: LogRecord, params: Params, hot: Params, cfg: RunConfig, comps: Components, axes):
    """(RolloutResult, trace) from the loop's last carry and the rows at the log intervals' starts."""
    dtype = jnp.dtype(cfg.dtype)
    to_first = (lambda tree: tree) if axes is None else (lambda tree: tree_map(lambda a: jnp.moveaxis(a, -1, 0), tree))
    norm_times = jnp.asarray(cfg.norm_times, dtype).reshape((-1,) + (1,) * (0 if axes is None else 1))

    # The final sample counts for maxima, crossings and convergence (weight 0), at the run's own end.
    tf = _horizon(cfg, dtype)
    t_fin = jnp.where(carry.status == M.STATUS_OK, tf, carry.t)
    _, out = closed_loop(t_fin, carry.x, hot, cfg, comps)
    out = ControlOutput(out.tau, out.xi, out.xi_dot)
    no_norm = jnp.full((len(cfg.norm_times),), -1, jnp.int32)
    acc = M.update_metrics(carry.acc, t_fin, jnp.zeros((), jnp.int32), out, funnel_width(t_fin, hot.metrics),
                           carry.x.plant, hot.metrics, jnp.zeros((), dtype), no_norm)
    acc = _norm_at(acc, t_fin, out.xi, norm_times)

    def named(acc, t, status, n_acc, n_rej):
        return {**M.finalize(acc, t, cfg.norm_times), **M.solver_metrics(status, n_acc, n_rej)}

    fin = (acc, t_fin, carry.status, carry.n_accepted, carry.n_rejected)
    metrics = named(*fin) if axes is None else jax.vmap(named)(*to_first(fin))
    last = _row_of(cfg, comps, axes)(tf, carry.x, params)
    log = append_row(rows, last, axes is not None)
    trace = None if carry.trace is None else to_first(carry.trace)
    return RolloutResult(log, metrics, to_first(carry.x)), trace


def _set_last(b: jax.Array, j: jax.Array, v: jax.Array) -> jax.Array:
    """``b`` with ``b[..., j[l]] = v[..., l]`` for every lane l, an index outside [0, n) dropped.

    What ``b.at[..., j].set(v, mode="drop")`` does, written as the scatter itself: inside shard_map (a
    batch split over the devices) JAX 0.10.2's NumPy indexing rejects it (its sharding check compares the
    manual mesh of the body with the automatic mesh of the operand).
    """
    nd = b.ndim
    dn = jax.lax.ScatterDimensionNumbers(update_window_dims=tuple(range(nd - 1)), inserted_window_dims=(nd - 1,),
                                         scatter_dims_to_operand_dims=(nd - 1,))
    return jax.lax.scatter(b, j[:, None], v, dn, mode=jax.lax.GatherScatterMode.FILL_OR_DROP)


def _run_queued(params: Params, cfg: RunConfig, lanes: int):
    """The error-controlled rollout of a batch of n > ``lanes`` runs as a queue; returns (RolloutResult, None).

    ``lanes`` runs attempt their steps in lock-step; a lane whose run is done (reached tf, stopped or
    diverged) writes that run's carry to the batch's and takes the next run of the batch, so that no lane
    idles while runs are left. One log interval only (a sweep's metrics): a row at t = 0 and at tf. Lanes
    never mix: on the test clock law every run equals its block's bit for bit; on the closed loop XLA may
    round a few operations differently in the two programs, which a chaotic run then amplifies (2 of the
    bench's 32 look-ahead runs end elsewhere over 5 s, as they may in another batch layout).
    """
    dtype = jnp.dtype(cfg.dtype)
    params = as_dtype(params, dtype)
    axes = batch_axes(params)
    carry0, cx0, hot, comps = _setup(params, cfg, axes)
    n = batch_size(params)
    tf = _horizon(cfg, dtype)
    h_leaves, h_def = jax.tree_util.tree_flatten(hot)
    cut = [ax == 0 for ax in leaf_axes(params)]  # batched leaves (batch axis last in ``hot``); the rest are shared

    def lane_params(idx, take=None, lp=None):
        """The batched leaves of runs ``idx`` (where ``take``, else ``lp``'s); the shared leaves as they are."""
        old = h_leaves if lp is None else jax.tree_util.tree_leaves(lp)
        return jax.tree_util.tree_unflatten(h_def, [
            (jnp.take(a, idx, axis=-1) if take is None else jnp.where(take, jnp.take(a, idx, axis=-1), b)) if c else a
            for a, b, c in zip(h_leaves, old, cut)])

    def lanes_of(tree, idx):
        return tree_map(lambda a: jnp.take(a, idx, axis=-1), tree)

    def attempts(q):
        """Attempts until a run is done; the lanes' params are constants of this loop (hoisted by XLA)."""
        c, lp, idx, nxt, buf = q
        cx = _ctx(lp, cfg, comps, cx0.solver, (lanes,))
        valid = idx < n
        going = lambda c: jnp.any(valid & _live(c, tf)) & ~jnp.any(valid & ~_live(c, tf))  # noqa: E731
        c = jax.lax.while_loop(going, lambda c: _attempt(c, tf, cx), c)
        return refill((c, lp, idx, nxt, buf), valid & ~_live(c, tf))

    def refill(q, done):
        """The done lanes' runs written to the batch's carry; the next runs of the batch in their place."""
        c, lp, idx, nxt, buf = q
        buf = tree_map(lambda b, v: _set_last(b, jnp.where(done, idx, n), v), buf, c)
        free = done | (idx >= n)
        new = (nxt + jnp.cumsum(free) - 1).astype(jnp.int32)
        take = free & (new < n)
        src = jnp.clip(new, 0, n - 1)
        c = _where(take, lanes_of(carry0, src), c)
        lp = lane_params(src, take, lp)
        idx = jnp.where(take, new, jnp.where(done, n, idx)).astype(jnp.int32)
        return c, lp, idx, (nxt + jnp.sum(take)).astype(jnp.int32), buf

    idx0 = jnp.arange(lanes, dtype=jnp.int32)
    q0 = (lanes_of(carry0, idx0), lane_params(idx0), idx0, jnp.asarray(lanes, jnp.int32), carry0)
    busy = lambda q: jnp.any((q[2] < n) & _live(q[0], tf))  # noqa: E731
    carry = jax.lax.while_loop(busy, attempts, q0)[4]
    rows = _row_of(cfg, comps, axes)(jnp.zeros((), dtype), carry0.x, params)
    return _finish(carry, tree_map(lambda a: a[None], rows), params, hot, cfg, comps, axes)


# Runs that attempt their steps in lock-step. A while loop runs until the slowest run of its batch is done,
# and the runs of a map need from a few hundred to tens of thousands of attempts (the work-precision
# bench's look-ahead runs: mean 2357, max 10377 over 5 s), so one loop over a whole batch idles most of
# its lanes. Blocks of 16 bound that waste and still fill the SIMD lanes (4 or 8 float64) several times:
# 32 runs of 5 s with tsit5 took 2.1 s as one block and 1.3 s in blocks of 16 (1.6 s in 8s, 1.9 s in 4s;
# AMD EPYC, AVX2). A batch is padded with copies of its last run to a multiple of the block.
BLOCK = 16
# A batch of one log interval (a sweep's) goes as a queue over this many lanes instead (0: blocks): a lane takes
# the next run when its run is done, so the loop idles only in the last runs' tail. Attempts the loop makes for
# the bench's look-ahead runs over 5 s (tsit5, rtol 3e-4; counted from each run's n_accepted + n_rejected): 32 runs
# 13 231 in blocks of 16 against 11 280 queued; 128 runs 46 715 against 24 721. Warm wall time on one device,
# AMD EPYC (AVX2), beside another job: 1.76 → 1.51 s and 6.87 → 3.95 s (32 lanes 3.83 s, 64 lanes 4.81 s); 192 runs
# over 30 s, quiet: 658 018 → 374 857 iterations, 73.4 → 46.9 s.
QUEUE_LANES = 16


def queue_lanes(n: int) -> int:
    """Lanes of the queue for a share of ``n`` runs: QUEUE_LANES, fewer for a small share, 0 for none.

    A queue still idles in its last runs' tail, and the tail is short only when the lanes are at most half
    the share: half of it, in whole SIMD vectors of 4 (16 look-ahead runs per device, tsit5 at rtol 3e-4:
    8 lanes 0.81 s, 4 lanes 0.87 s, one block of 16 1.40 s; the paper law's 16 at rtol 1e-3: 0.48 against
    0.74 s; 32 per device: 16 lanes 1.19 s, 8 lanes 1.46 s; 64: 2.00 against 2.72 s; AMD EPYC, 2 devices).
    """
    return min(QUEUE_LANES, n // 2 // 4 * 4)  # at most n / 2, so a queue always has runs beyond its lanes


def _padded(params: Params, n: int, m: int) -> Params:
    """The batch of n runs padded to m with copies of its last run (batched leaves only)."""
    leaves, treedef = jax.tree_util.tree_flatten(params)
    pad = [a if ax is None else jnp.concatenate([a, jnp.repeat(a[-1:], m - n, axis=0)])
           for a, ax in zip(leaves, leaf_axes(params))]
    return jax.tree_util.tree_unflatten(treedef, pad)


def _batched(params: Params, cfg: RunConfig, n_trace: int = 0):
    n = batch_size(params)
    if n is None:
        return _run(params, cfg, None, n_trace)
    block = BLOCK if jax.default_backend() == "cpu" else None  # accelerators: the whole batch, as the fixed step
    lanes = queue_lanes(n)
    if block is not None and lanes and cfg.n_logs == 1 and not n_trace:
        return _run_queued(params, cfg, lanes)
    m = n if block is None or n <= block else -(-n // block) * block  # in_blocks runs a batch ≤ block whole
    out = in_blocks(lambda p: _run(p, cfg, batch_axes(p), n_trace), _padded(params, n, m) if m > n else params,
                    block=block)
    return out if m == n else tree_map(lambda a: a[:n] if jnp.ndim(a) else a, out)


_run_jit = jit(lambda params, cfg: _batched(params, cfg)[0], static_argnums=1)
_trace_jit = jit(lambda params, cfg, n: _batched(params, cfg, n)[1], static_argnums=(1, 2))
# The batch split over the local devices (funnel_jax.sim.devices): each device runs its half in blocks, with no
# communication. The params come padded to a multiple of the device count and placed (shard_batch).
def _sharded(params: Params, cfg: RunConfig):
    return on_each_device(lambda p: _batched(p, cfg)[0], mesh(), (param_specs(params),))(params)


_sharded_jit = jit(_sharded, static_argnums=1)


def _concrete(params: Params) -> bool:
    """Whether every leaf is a value (not a tracer of an enclosing jit, vmap or jvp)."""
    return not any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves(params))


def _on_devices(params: Params, cfg: RunConfig) -> RolloutResult:
    """The batch over every local device (as driver.run's fixed-step batches); on one inside a trace."""
    placed, m, n = split_batch(params, components(cfg).integrator.splittable and _concrete(params))
    return _run_jit(params, cfg) if m is None else gather(_sharded_jit(placed, cfg), n)


def run(params: Params, cfg: RunConfig) -> RolloutResult:
    """Simulate one run or a batch (any leaf with a leading batch axis) with error-controlled steps (jitted).

    Args:
      params: parameters; batched leaves make a batch run (every result leaf then has a leading batch axis).
      cfg: static settings with a ``step_control`` (PIController) and an embedded pair as ``integrator``.
    Returns:
      RolloutResult: log rows at t = 0, Δ, …, tf, the fixed-step rollout's metrics plus
      ``solver_status``, ``n_accepted``, ``n_rejected``, the final state.
    """
    return _on_devices(params, specialise(cfg, params))


def lowered(params: Params, cfg: RunConfig, split: bool):
    """The jitted program of :func:`run` lowered for ``params`` and ``cfg`` as given: to compile and time it apart.

    split: the program over every local device, for params padded and placed by devices.split_batch (what
    :func:`run` takes for a concrete batch on several devices); else the one-device program. The
    work-precision bench (funnel_jax.bench.work_precision_methods) times its compile and its runs apart.
    """
    return (_sharded_jit if split else _run_jit).lower(params, cfg)


def rollout(params: Params, cfg: RunConfig) -> RolloutResult:
    """:func:`run` as a traceable function, with no jit of its own: for inside a jit, vmap or jvp (one device).

    The same program as :func:`run` (that is this one jitted, split over the devices for concrete values).
    """
    return _batched(params, specialise(cfg, params))[0]


def step_times(params: Params, cfg: RunConfig, n: int) -> Array:
    """End times of the first ``n`` accepted steps of every run (NaN beyond the last), s: a diagnostic."""
    return _trace_jit(params, specialise(cfg, params), n)
