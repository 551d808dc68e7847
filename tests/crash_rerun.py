"""A pytest-xdist plugin: a test whose worker process dies is run once more; a second death fails it.

Now and then (one CI run of the last seven; three of four local runs on one day with a warm cache) a
pytest-xdist worker dies of a segmentation fault in libgcc_s's unwinder, in four different tests so far
(docs/reference/tests.md has the evidence). A Python failure is never run again: only a worker's death
is, once, and the summary names every test that it happened to. Loaded by conftest.py; the hook is
xdist's ``pytest_handlecrashitem``, which runs in the controlling process.
"""
from __future__ import annotations

import pytest

MAX_RERUNS = 1
_crashes: dict[str, int] = {}


@pytest.hookimpl(optionalhook=True)
def pytest_handlecrashitem(crashitem: str, report, sched) -> None:
    """Put ``crashitem`` back in the queue the first time its worker dies; the report becomes a rerun."""
    _crashes[crashitem] = _crashes.get(crashitem, 0) + 1
    if _crashes[crashitem] <= MAX_RERUNS:
        sched.mark_test_pending(crashitem)
        report.outcome = "rerun"


def pytest_terminal_summary(terminalreporter) -> None:
    """Name the tests whose worker died, and whether that was once (run again) or twice (failed)."""
    for nodeid, n in sorted(_crashes.items()):
        verdict = "run again" if n <= MAX_RERUNS else f"failed after {n} crashes"
        terminalreporter.write_line(f"worker crashed while running {nodeid}: {verdict}", yellow=True)
