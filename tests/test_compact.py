"""driver.run(compact=True): a fixed-step batch's diverged runs leave it, and every number stays the same.

The paper's law (Table 2) with gains k1 from 2 to 12 under Euler at dt = 10 ms: from k1 ≈ 3.9 on the run
diverges, the higher the gain the sooner (0.08 … 0.27 s), so over 1 s logged every 50 ms the batch loses
its runs at different segments and shrinks. Each result is compared, leaf by leaf and run by run with
np.array_equal, with the lock-step batch (compact=False) and with a batch of that run and one other: a
lock-step batch's numbers for a run do not depend on the batch's other runs.
"""
import jax
import numpy as np
import pytest

import funnel_jax as fj
from funnel_jax.sim import driver

GAINS = np.array([3.0, 4.0, 3.2, 8.0, 5.0, 3.4, 4.5, 3.6, 6.0, 3.9, 2.0, 12.0])
DIVERGES = GAINS >= 3.9
DIVERGERS = np.array([4.0, 8.0, 5.0, 4.5, 6.0, 12.0])


def _cfg(control: str) -> fj.RunConfig:
    return fj.RunConfig(controller="paper", integrator="euler", dt=0.01, tf=1.0, log_interval=0.05,
                        norm_times=(0.5, 1.0), control=control)


def _params(cfg, gains):
    p = fj.default_params(cfg)
    g = np.asarray(gains, float)
    return p._replace(controller=p.controller._replace(k1=np.stack([g, g], 1)))


def _leaves(res):
    return [(jax.tree_util.keystr(k), np.asarray(v)) for k, v in jax.tree_util.tree_leaves_with_path(res)]


def _differ(a, b, rows_a=None, rows_b=None) -> list[str]:
    """Names of the leaves where results a and b differ (at runs rows_a of a and rows_b of b)."""
    out = []
    for (name, u), (_, v) in zip(_leaves(a), _leaves(b), strict=True):
        u = u if rows_a is None else u[rows_a]
        v = v if rows_b is None else v[rows_b]
        if u.shape != v.shape or not np.array_equal(u, v, equal_nan=True):
            out.append(name)
    return out


def _sizes_stepped(monkeypatch):
    """The batch sizes driver._advance is called with, recorded."""
    seen, real = [], driver._advance

    def spy(carry, params, cfg, n_blocks, batched, m):
        seen.append(int(np.shape(carry.acc.diverged)[0]))
        return real(carry, params, cfg, n_blocks, batched, m)

    monkeypatch.setattr(driver, "_advance", spy)
    return seen


@pytest.mark.parametrize("control", ["continuous", pytest.param("sampled", marks=pytest.mark.slow)])  # one quick
def test_compacted_batch_is_the_lock_step_batch_bit_for_bit(control, monkeypatch):
    cfg = _cfg(control)
    params = _params(cfg, GAINS)
    lock = driver.run(params, cfg, segments=20)
    np.testing.assert_array_equal(np.asarray(lock.metrics["diverged"]), DIVERGES)  # mixed, at several times
    assert len(np.unique(np.asarray(lock.metrics["divergence_time"])[DIVERGES])) >= 5
    seen = _sizes_stepped(monkeypatch)
    comp = driver.run(params, cfg, segments=20, compact=True)
    assert _differ(lock, comp) == []
    assert np.shape(comp.log.t) == (len(GAINS), cfg.n_logs + 1)
    # it did shrink: 7 of 12 diverge, so the 5 left went on as a batch of 6, and fewer steps were taken
    assert seen[0] == 12 and seen[-1] == 6 and len(seen) == 20
    # a run that never diverges (k1 = 3) and one that does (k1 = 4), as a batch of two: the same numbers
    pair = driver.run(_params(cfg, GAINS[:2]), cfg, segments=20)
    assert _differ(comp, pair, slice(0, 2)) == []


def test_batch_smaller_than_its_halves_runs_as_it_is(monkeypatch):
    cfg = _cfg("continuous")
    params = _params(cfg, GAINS[:2])  # two runs: a half would be one run per batch, which is never made
    assert driver.compact_sizes(2) == [2]
    seen = _sizes_stepped(monkeypatch)
    comp = driver.run(params, cfg, segments=20, compact=True)
    assert set(seen) == {2}
    assert _differ(driver.run(params, cfg, segments=20), comp) == []


def test_all_diverged_batch_stops_stepping_and_keeps_its_log(monkeypatch):
    cfg = _cfg("continuous")
    params = _params(cfg, DIVERGERS)
    full = driver.run(params, cfg, segments=20)
    stopped = driver.run(params, cfg, segments=20, stop_when_all_diverged=True)
    assert bool(np.all(np.asarray(full.metrics["diverged"])))
    seen = _sizes_stepped(monkeypatch)
    comp = driver.run(params, cfg, segments=20, compact=True)
    assert len(seen) < 20  # nothing stepped once every run had diverged
    assert _differ(full, comp) == []  # the rows from then on are the frozen states', the end at tf
    comp_stopped = driver.run(params, cfg, segments=20, compact=True, stop_when_all_diverged=True)
    assert _differ(stopped, comp_stopped) == []  # the log ends where the lock-step batch's ends


def test_compact_sizes_halve_at_most_twice():
    assert driver.compact_sizes(128) == [128, 64, 32]
    assert driver.compact_sizes(5) == [5, 3, 2]
    assert driver.compact_sizes(3) == [3, 2]
    assert driver.compact_sizes(1) == [1]


SWEEP = """
name = "compact_small"
chunk_size = 12
{compact}
[base]
controller = "paper"
integrator = "euler"
dt = 0.01
tf = 1.0
norm_times = [0.5, 1.0]
[[axis]]
names = ["k1[0]", "k1[1]"]
values = {gains}
"""


def test_a_sweep_with_compact_writes_the_lock_step_sweeps_rows(tmp_path, monkeypatch):
    from funnel_jax.sweep import load_dataset, parse_spec, run_sweep

    calls = []
    real = driver._run_compacted
    monkeypatch.setattr(driver, "_run_compacted", lambda *a, **k: calls.append(1) or real(*a, **k))
    gains = [[g, g] for g in GAINS.tolist()]
    out = {}
    for flag in ("compact = false", "compact = true"):
        assert not calls  # the lock-step sweep (first) never reaches the compacted driver
        spec = parse_spec(SWEEP.format(compact=flag, gains=gains))
        assert spec.compact is (flag == "compact = true")
        run_sweep(spec, tmp_path / flag[-5:].strip(), progress=False)
        out[flag] = load_dataset(tmp_path / flag[-5:].strip())
    assert len(calls) == 1  # the compact sweep's one chunk did
    a, b = out["compact = false"], out["compact = true"]
    assert a.diverged.to_numpy().tolist() == DIVERGES.tolist()
    assert list(a.columns) == list(b.columns)
    for c in a.columns:
        assert np.array_equal(a[c].to_numpy(), b[c].to_numpy()) or np.array_equal(
            a[c].to_numpy(float), b[c].to_numpy(float), equal_nan=True), c


@pytest.mark.parametrize("line, message", [
    ('compact = "yes"', "compact: 'yes' must be true or false"),
    ('compact = true\n[base]\nstepsize = "pi"\nintegrator = "bosh3"',
     "compact = true: the error-controlled mode runs its batch as a queue of lanes already"),
])
def test_a_bad_compact_is_refused_by_name(line, message):
    from funnel_jax.sweep import SpecError, parse_spec

    with pytest.raises(SpecError, match=message):
        parse_spec(f"{line}\n[[axis]]\nname = 'k1'\nvalues = [4.0, 8.0]\n")
