"""The SITL tests' runs (``vtav.runner.run.run`` in the test process) start cold by default; with
``VTAV_WARM_STARTS=1`` in the environment they start warm (vtav/runner/warm.py: one server per test process,
started with its first run). tests/sitl/test_warm_starts.py checks both ways give the same run.

Tests stop what they start as a user's Ctrl-C does (SIGINT). A suite started with SIGINT ignored (a background
job of a shell without job control, as some CI runners start it) would hand that on to every process it starts,
and none of them could be interrupted: the test process puts the default back first, as a foreground run has it."""

import os
import signal

import pytest

if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session", autouse=True)
def _warm_starts_when_asked():
    if os.environ.get("VTAV_WARM_STARTS") != "1":
        yield
        return
    from vtav.runner import warm

    with warm.warm_starts():
        yield
