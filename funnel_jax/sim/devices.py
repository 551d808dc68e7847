"""Spread a batch of runs over all local devices: a 1-D mesh over the batch axis.

On a CPU, JAX exposes one device unless told otherwise; :func:`use_cpu_devices`
asks for one host device per core (it must run before JAX first touches its
backend), so that a batch is split over the cores. The ``funnel-jax`` commands
do this at start-up (``--devices``). Each device then runs the same compiled
step on its slice of the batch; the runs never interact, so no communication is
needed until the results are gathered.
"""
from __future__ import annotations

import functools
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from funnel_jax.params import Params, batch_axes, batch_size

AXIS = "batch"

# XLA:CPU options for every funnel_jax program compiled for the CPU. 512-bit vectors: the batch
# steps in rows of B values (funnel_jax.model.layout), which AVX-512 cores then process 8 at a time
# (1.24x on the CI machine; results/bench/NOTES.md). LLVM uses narrower vectors where the CPU has
# no AVX-512.
CPU_COMPILER_OPTIONS = {"xla_cpu_prefer_vector_width": 512}


def compiler_options(backend: str | None = None) -> dict | None:
    """The compiler options funnel_jax uses on ``backend`` (default: JAX's default backend)."""
    return dict(CPU_COMPILER_OPTIONS) if (backend or jax.default_backend()) == "cpu" else None


def jit(fn, **jit_kwargs):
    """``jax.jit(fn, **jit_kwargs)`` with :func:`compiler_options` of the backend it first runs on.

    The backend is looked up at the first call, not here, so that importing funnel_jax
    does not start JAX's backend (use_cpu_devices must come first).
    """
    jitted = {}

    def for_backend():
        backend = jax.default_backend()
        if backend not in jitted:
            jitted[backend] = jax.jit(fn, compiler_options=compiler_options(backend), **jit_kwargs)
        return jitted[backend]

    @functools.wraps(fn)
    def call(*args, **kwargs):
        return for_backend()(*args, **kwargs)

    call.lower = lambda *args, **kwargs: for_backend().lower(*args, **kwargs)
    call._cache_size = lambda: sum(j._cache_size() for j in jitted.values())
    return call


def use_cpu_devices(n: int | None = None) -> int:
    """Expose ``n`` host (CPU) devices (default: one per core); call before any JAX computation.

    Once JAX's backend is running the count cannot change: the call then leaves it
    as it is. Returns the number of local devices JAX uses.
    """
    n = n or os.cpu_count() or 1
    if n < 1:
        raise ValueError(f"devices={n} must be ≥ 1")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # backend already initialised: keep its devices
        pass
    return jax.local_device_count()


def mesh(devices=None) -> Mesh:
    """1-D mesh named ``batch`` over ``devices`` (default: all local devices)."""
    return Mesh(np.asarray(devices if devices is not None else jax.local_devices()), (AXIS,))


def pad_batch(params: Params, multiple: int) -> tuple[Params, int]:
    """Pad the batch to a multiple of ``multiple`` by repeating its last member; returns (params, n_real)."""
    n = batch_size(params)
    if n is None:
        raise ValueError("pad_batch needs batched params")
    pad = -n % multiple
    if pad == 0:
        return params, n
    axes = batch_axes(params)
    padded = jax.tree_util.tree_map(
        lambda a, ax: a if ax is None else np.concatenate([np.asarray(a), np.repeat(np.asarray(a)[-1:], pad, 0)]),
        params, axes)
    return padded, n


def split_batch(params: Params, allowed: bool = True) -> tuple[Params, Mesh | None, int | None]:
    """(params padded and placed over the local devices, their mesh, the number of real runs).

    The mesh is None, and params come back as they are, for an unbatched run, a single device, or
    ``allowed`` False (a scheme that must stay on one device: ``Solver.splittable``, funnel_jax.sim.solvers).
    Undo with :func:`gather`.
    """
    n = batch_size(params)
    if n is None or not allowed or len(jax.local_devices()) < 2:
        return params, None, n
    padded, n = pad_batch(params, len(jax.local_devices()))
    m = mesh()
    return shard_batch(padded, m), m, n


def gather(tree, n: int):
    """The first n runs of every batched leaf of a split batch's result, on the first device (the padding dropped)."""
    first = jax.local_devices()[0]
    return jax.tree_util.tree_map(lambda a: jax.device_put(a[:n], first) if np.ndim(a) else a, tree)


def shard_batch(params: Params, m: Mesh | None = None) -> Params:
    """Place batched leaves split over the mesh's batch axis and shared leaves replicated.

    The batch size must be a multiple of the number of devices (see :func:`pad_batch`).
    """
    m = m or mesh()
    n, d = batch_size(params), m.devices.size
    if n is None or n % d:
        raise ValueError(f"batch of {n} runs does not split evenly over {d} devices; pad it first")
    split, shared = NamedSharding(m, PartitionSpec(AXIS)), NamedSharding(m, PartitionSpec())
    return jax.tree_util.tree_map(lambda a, ax: jax.device_put(np.asarray(a), split if ax == 0 else shared),
                                  params, batch_axes(params))


def _local(shape, spec, n):
    return (shape[0] // n,) + tuple(shape[1:]) if spec == PartitionSpec(AXIS) else tuple(shape)


def leading_specs(tree) -> object:
    """PartitionSpec per leaf: split the leading axis over ``batch``, replicate scalars."""
    return jax.tree_util.tree_map(lambda a: PartitionSpec() if np.ndim(a) == 0 else PartitionSpec(AXIS), tree)


def param_specs(params: Params) -> Params:
    """PartitionSpec per parameter leaf: batched leaves split, shared leaves replicated."""
    return jax.tree_util.tree_map(lambda ax: PartitionSpec(AXIS) if ax == 0 else PartitionSpec(), batch_axes(params))


def on_each_device(fn, m: Mesh, in_specs: tuple):
    """``fn`` run by every device of ``m`` on its own slice of the batch, with no communication.

    The runs of a batch never interact, so each device advances its shard with its
    own scan (its own divergence branch, no per-step all-reduce). Outputs with a
    leading axis come back split over ``batch``; scalars (the shared clock) must be
    equal on every device and come back replicated. Use inside ``jax.jit``.
    """
    n = m.devices.size

    def wrapped(*args):
        local = [jax.tree_util.tree_map(lambda a, s: jax.ShapeDtypeStruct(_local(np.shape(a), s, n), a.dtype),
                                        arg, spec)
                 for arg, spec in zip(args, in_specs)]
        out_specs = leading_specs(jax.eval_shape(fn, *local))
        return jax.shard_map(fn, mesh=m, in_specs=in_specs, out_specs=out_specs, check_vma=False)(*args)

    return wrapped
