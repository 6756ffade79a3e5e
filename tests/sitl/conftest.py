"""The SITL tests' runs (``vtav.runner.run.run`` in the test process) start cold by default; with
``VTAV_WARM_STARTS=1`` in the environment they start warm (vtav/runner/warm.py: one server per test process,
started with its first run). tests/sitl/test_warm_starts.py checks both ways give the same run.

Under pytest-xdist with more processes of the stacks than cores (``make test``: two workers on two cores), the
workers' lockstep stacks do not busy-poll, as a campaign's workers do (``vtav/sweep/engine.py``): a process
spinning there holds a core another stack's process waits for. The environment's ``VTAV_LOCKSTEP_SPIN_S`` is
kept when set, and ``VTAV_RUN_CORE=1`` pins each worker to a core of its own
(``plumbing.scheduling.pin_runs``)."""

import os

import pytest

from plumbing import scheduling


def _pin_this_worker() -> None:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    if not worker.startswith("gw") or not hasattr(os, "sched_getaffinity"):
        return
    if 2 * count <= len(os.sched_getaffinity(0)):  # a core for each process of each stack: nothing to share
        return
    os.environ.setdefault(scheduling.SPIN_ENV, "0")
    scheduling.pin_runs(int(worker[2:] or 0))


_pin_this_worker()  # before any test of this worker starts a process: they inherit it


@pytest.fixture(scope="session", autouse=True)
def _warm_starts_when_asked():
    if os.environ.get("VTAV_WARM_STARTS") != "1":
        yield
        return
    from vtav.runner import warm

    with warm.warm_starts():
        yield
