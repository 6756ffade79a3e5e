"""The real-time loops' scheduling: the --rt-priority value, SCHED_FIFO where permitted, and the normal
scheduler with the reason where it is not."""

import argparse
import os
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plumbing import scheduling

pytestmark = pytest.mark.unit
EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))


@settings(max_examples=EXAMPLES)
@given(st.integers(0, scheduling.MAX_PRIORITY))
def test_every_priority_0_to_99_is_accepted(p):
    assert scheduling.priority_arg(str(p)) == p


@settings(max_examples=EXAMPLES)
@given(st.one_of(st.integers(max_value=-1), st.integers(min_value=scheduling.MAX_PRIORITY + 1),
                 st.text().filter(lambda t: not t.strip().lstrip("+-").isdigit())))
def test_anything_else_is_refused_with_what_is_accepted(value):
    with pytest.raises(argparse.ArgumentTypeError, match=r"accepted: a whole number 1\.\.99 \(SCHED_FIFO\), 0 for"):
        scheduling.priority_arg(str(value))


def test_priority_zero_leaves_the_normal_scheduler():
    assert scheduling.request_fifo(0) == "normal (--rt-priority 0)"


def test_lockstep_asks_for_nothing(monkeypatch):
    monkeypatch.setattr(scheduling, "prepare_realtime", lambda: pytest.fail("lockstep prepared for real time"))
    monkeypatch.setattr(scheduling, "request_fifo", lambda p: pytest.fail("lockstep asked for SCHED_FIFO"))
    assert scheduling.for_mode("lockstep", 10) == "lockstep: normal"


def test_real_time_prepares_the_process_then_asks_for_the_policy(monkeypatch):
    done = []
    monkeypatch.setattr(scheduling, "prepare_realtime", lambda: done.append("prepared"))
    monkeypatch.setattr(scheduling, "request_fifo", lambda p: done.append(p) or f"SCHED_FIFO {p}")
    assert scheduling.for_mode("realtime", 12) == "SCHED_FIFO 12" and done == ["prepared", 12]


def test_not_permitted_runs_normal_and_says_why(monkeypatch):
    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    assert scheduling.request_fifo(10).startswith("normal (SCHED_FIFO not permitted: it needs CAP_SYS_NICE or an")


def test_where_permitted_only_the_calling_thread_gets_sched_fifo():
    """Run on a thread of its own, so the test process itself stays normal; another thread is untouched."""
    permitted = scheduling.permitted()
    seen = {}

    def loop():
        seen["text"] = scheduling.request_fifo(7)
        seen["policy"] = os.sched_getscheduler(0)
        seen["priority"] = os.sched_getparam(0).sched_priority
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

    t = threading.Thread(target=loop)
    t.start()
    t.join(10)
    if permitted:
        assert seen == {"text": "SCHED_FIFO 7", "policy": os.SCHED_FIFO, "priority": 7}
    else:
        assert seen["text"].startswith("normal (SCHED_FIFO not permitted") and seen["policy"] == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # this thread (the process's main one) never changed


@settings(max_examples=EXAMPLES)
@given(st.floats(0.0, 1e6, allow_nan=False))
def test_a_lockstep_speed_from_0_to_1e6_is_accepted(f):
    assert scheduling.speed_arg(repr(f)) == f


@settings(max_examples=EXAMPLES)
@given(st.one_of(st.floats(max_value=-1e-9), st.floats(min_value=1.0000001e6), st.just(float("nan")),
                 st.text().filter(lambda t: not _is_number(t))))
def test_any_other_speed_is_refused_with_what_is_accepted(value):
    with pytest.raises(argparse.ArgumentTypeError, match=r"accepted: a speed factor from 0 to 1e6 \(1: real time"):
        scheduling.speed_arg(str(value))


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def test_the_lockstep_busy_poll_is_1_ms_unless_the_environment_sets_another_in_range(monkeypatch):
    monkeypatch.delenv(scheduling.SPIN_ENV, raising=False)
    assert scheduling.lockstep_spin_s() == 0.001
    for text, spin in (("0", 0.0), ("0.0005", 0.0005), ("-1", 0.001), ("nan", 0.001), ("1", 0.001), ("x", 0.001)):
        monkeypatch.setenv(scheduling.SPIN_ENV, text)
        assert scheduling.lockstep_spin_s() == spin, text


def test_a_campaign_whose_runs_outnumber_the_cores_does_not_busy_poll(monkeypatch):
    from vtav.sweep.engine import worker_env

    monkeypatch.delenv(scheduling.SPIN_ENV, raising=False)
    assert scheduling.SPIN_ENV not in worker_env(1, cores=2)  # one run, two processes, two cores
    assert worker_env(2, cores=2)[scheduling.SPIN_ENV] == "0"
    assert scheduling.SPIN_ENV not in worker_env(2, cores=4)
    monkeypatch.setenv(scheduling.SPIN_ENV, "0.001")  # asked for: kept
    assert worker_env(2, cores=2)[scheduling.SPIN_ENV] == "0.001"


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is Linux's")
def test_pinned_runs_keep_to_the_core_of_their_worker_and_their_children_inherit_it(monkeypatch):
    """pin_runs pins the calling thread only (the worker's task thread), and the processes it starts inherit
    the core; without VTAV_RUN_CORE = 1 nothing is pinned."""
    import subprocess
    import sys
    import threading

    allowed = sorted(os.sched_getaffinity(0))
    out = {}

    def worker(index):
        out["core"] = scheduling.pin_runs(index)
        out["thread"] = sorted(os.sched_getaffinity(0))
        out["child"] = subprocess.run([sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
                                      capture_output=True, text=True, check=True).stdout.strip()

    monkeypatch.delenv(scheduling.PIN_ENV, raising=False)
    t = threading.Thread(target=worker, args=(1,))
    t.start()
    t.join()
    assert out["core"] is None and out["thread"] == allowed
    monkeypatch.setenv(scheduling.PIN_ENV, "1")
    t = threading.Thread(target=worker, args=(len(allowed) + 1,))  # the index wraps around the cores
    t.start()
    t.join()
    want = allowed[(len(allowed) + 1) % len(allowed)]
    assert out["core"] == want and out["thread"] == [want] and out["child"] == str([want])
    assert sorted(os.sched_getaffinity(0)) == allowed  # this thread untouched
