"""Sharding a batch over several host devices gives the same numbers as one device."""
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import funnel_jax as fj
from funnel_jax.sim.devices import pad_batch

SCRIPT = textwrap.dedent("""
    import sys, numpy as np
    from funnel_jax.sim.devices import use_cpu_devices
    n = use_cpu_devices(int(sys.argv[1]))
    import jax, funnel_jax as fj
    from funnel_jax.sim.driver import run
    k1 = np.stack([np.linspace(5, 11, 7)] * 2, -1)   # 7 runs: padded to a multiple of the devices
    res = run(fj.Params(controller=fj.ControllerParams(k1=k1)), fj.RunConfig(tf=0.5, log_interval=0.1), segments=2)
    assert res.metrics["iae_1"].shape == (7,) and res.log.plant.x.shape == (7, 6)
    np.save(sys.argv[2], np.concatenate([np.asarray(res.final.plant.x), np.asarray(res.metrics["iae_1"]),
                                          np.asarray(res.log.out.xi).ravel()]))
    print(n, len(jax.local_devices()))
""")


def _run(n, tmp_path, script=SCRIPT):
    out = tmp_path / f"r{n}.npy"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.run([sys.executable, "-c", script, str(n), str(out)], capture_output=True, text=True, env=env,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == [str(n), str(n)]
    return np.load(out)


ADAPTIVE = textwrap.dedent("""
    import sys, numpy as np
    from funnel_jax.sim.devices import use_cpu_devices
    n = use_cpu_devices(int(sys.argv[1]))
    import jax, funnel_jax as fj
    from funnel_jax.sim.driver import run
    from funnel_jax.config import PIController
    k1 = np.stack([np.linspace(5, 11, 5)] * 2, -1)   # 5 runs: padded to a multiple of the devices
    cfg = fj.RunConfig(tf=0.3, log_interval=0.1, integrator="bosh3",
                       step_control=PIController(rtol=1e-4, atol=1e-6))
    res = run(fj.Params(controller=fj.ControllerParams(k1=k1)), cfg)
    assert res.metrics["iae_1"].shape == (5,) and res.log.plant.x.shape == (5, 4)
    from funnel_jax.sim import adaptive
    assert adaptive._sharded_jit._cache_size() == (n > 1)  # the split program ran (and only with devices to split over)
    np.save(sys.argv[2], np.concatenate([np.asarray(res.final.plant.x), np.asarray(res.metrics["iae_1"]),
                                          np.asarray(res.metrics["n_accepted"], float),
                                          np.asarray(res.log.out.xi).ravel()]))
    print(n, len(jax.local_devices()))
""")


def test_error_controlled_batch_split_over_two_host_devices_equals_one_device(tmp_path):
    """The error-controlled mode splits its batch over the devices too; each run is the one-device run.

    To the tolerance, not to the bit (as the batch against its runs one by one, tests/test_adaptive.py):
    the lanes per loop (5 on one device, 3 on each of two) change the last bits of the closed loop, and
    the error estimate magnifies them into step ends ~1e-8 s apart.
    """
    one, two = _run(1, tmp_path, ADAPTIVE), _run(2, tmp_path, ADAPTIVE)
    assert one.shape == two.shape == (5 + 5 + 5 + 5 * 4 * 2,)
    steps = slice(10, 15)
    np.testing.assert_allclose(two[steps], one[steps], rtol=0.02)  # accepted steps
    rest = np.r_[0:10, 15:one.size]
    np.testing.assert_allclose(two[rest], one[rest], rtol=1e-6, atol=1e-8)
    assert not np.array_equal(one[rest], 0.0 * one[rest])


QUEUE = textwrap.dedent("""
    import sys, numpy as np
    from funnel_jax.sim.devices import use_cpu_devices
    n = use_cpu_devices(int(sys.argv[1]))
    import jax, funnel_jax as fj
    from funnel_jax.sim import adaptive
    from funnel_jax.sim.driver import run
    from funnel_jax.config import PIController
    adaptive.QUEUE_LANES = 4   # 17 runs: 9 per device on two (padded), all 17 on one; a queue of 4 lanes either way
    lanes, queued = [], adaptive._run_queued
    adaptive._run_queued = lambda p, cfg, k: lanes.append(k) or queued(p, cfg, k)
    k1 = np.stack([np.linspace(5, 11, 17)] * 2, -1)
    cfg = fj.RunConfig(tf=0.3, log_interval=0.3, integrator="bosh3",
                       step_control=PIController(rtol=1e-4, atol=1e-6))
    res = run(fj.Params(controller=fj.ControllerParams(k1=k1)), cfg)
    assert res.metrics["iae_1"].shape == (17,) and set(lanes) == {4}  # traced once, or twice under shard_map
    assert adaptive._sharded_jit._cache_size() == (n > 1)
    np.save(sys.argv[2], np.concatenate([np.asarray(res.final.plant.x), np.asarray(res.metrics["iae_1"]),
                                          np.asarray(res.metrics["n_accepted"], float)]))
    print(n, len(jax.local_devices()))
""")


def test_a_queue_split_over_two_host_devices_equals_one_device(tmp_path):
    """A sweep's error-controlled batch goes as a queue on each device (shard_map); each run is the one-device run."""
    one, two = _run(1, tmp_path, QUEUE), _run(2, tmp_path, QUEUE)
    assert one.shape == two.shape == (51,)
    np.testing.assert_allclose(two[34:], one[34:], rtol=0.02)  # accepted steps
    np.testing.assert_allclose(two[:34], one[:34], rtol=1e-6, atol=1e-8)
    assert len(set(one[34:].tolist())) > 1


ROS23 = textwrap.dedent("""
    import sys, numpy as np
    from funnel_jax.sim.devices import use_cpu_devices
    n = use_cpu_devices(int(sys.argv[1]))
    import jax, funnel_jax as fj
    from funnel_jax.sim.driver import run
    k1 = np.stack([np.linspace(5, 11, 32)] * 2, -1)   # 16 runs per device: split, this program never returned
    res = run(fj.Params(controller=fj.ControllerParams(k1=k1)),
              fj.RunConfig(tf=0.01, log_interval=0.01, integrator="ros23"))
    np.save(sys.argv[2], np.asarray(res.final.plant.x))
    print(n, len(jax.local_devices()))
""")


def test_ros23_batches_stay_on_one_device_and_return(tmp_path):
    """ros23's LU inside the loop hung when its batch was split over two host devices (its Solver.splittable)."""
    from funnel_jax.sim.components import components

    def split(name):
        return components(fj.RunConfig(integrator=name)).integrator.splittable

    assert not split("ros23") and split("rk4") and split("tsit5")
    x = _run(2, tmp_path, ROS23)
    assert x.shape == (32,) and np.all(np.isfinite(x))


@pytest.mark.slow
def test_batch_sharded_over_three_host_devices_equals_one_device(tmp_path):
    one, three = _run(1, tmp_path), _run(3, tmp_path)
    np.testing.assert_allclose(three, one, rtol=1e-13, atol=1e-13)


def test_pad_batch_repeats_the_last_member():
    k1 = np.stack([np.arange(5.0)] * 2, -1)
    p, n = pad_batch(fj.Params(controller=fj.ControllerParams(k1=k1)), 4)
    assert n == 5 and p.controller.k1.shape == (8, 2)
    np.testing.assert_array_equal(p.controller.k1[5:], np.stack([[4.0, 4.0]] * 3))


def test_jit_compiles_with_the_cpu_options_only_on_the_cpu():
    from funnel_jax.sim.devices import CPU_COMPILER_OPTIONS, compiler_options, jit

    assert compiler_options("cpu") == CPU_COMPILER_OPTIONS and compiler_options("gpu") is None
    f = jit(lambda x, n: x * n + 1.0, static_argnums=1)
    x = np.linspace(0.0, 1.0, 5)
    np.testing.assert_array_equal(np.asarray(f(x, 3)), x * 3 + 1.0)  # XLA accepted the options
    f(x + 1.0, 3)
    assert f._cache_size() == 1  # new values, same program
    assert "multiply" in f.lower(x, 3).as_text()
