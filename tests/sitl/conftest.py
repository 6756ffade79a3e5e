"""The SITL tests' runs (``vtav.runner.run.run`` in the test process) start cold by default; with
``VTAV_WARM_STARTS=1`` in the environment they start warm (vtav/runner/warm.py: one server per test process,
started with its first run). tests/sitl/test_warm_starts.py checks both ways give the same run."""

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _warm_starts_when_asked():
    if os.environ.get("VTAV_WARM_STARTS") != "1":
        yield
        return
    from vtav.runner import warm

    with warm.warm_starts():
        yield
