"""Unit tests of the per-thread CPU report (plumbing/thread_cpu.py) and the gap histogram's mean."""

from __future__ import annotations

import sys
import threading
import time

import pytest

from plumbing import thread_cpu
from plumbing.loop_gaps import LoopGaps, gaps_text

pytestmark = pytest.mark.unit


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_busy_thread_is_named_with_its_cpu_and_share():
    stop = threading.Event()

    def burn() -> None:
        t_end = time.monotonic() + 5.0  # bounded, whatever happens to the test
        while not stop.is_set() and time.monotonic() < t_end:
            sum(range(1000))

    before = thread_cpu.snapshot()
    t = threading.Thread(target=burn, name="bench-burner", daemon=True)
    t.start()
    time.sleep(0.3)
    after = thread_cpu.snapshot()
    stop.set()
    t.join(5)
    use = thread_cpu.usage(before, after, cycles=100)
    assert "bench-burner" in use and "MainThread" in set(before[1])
    row = use["bench-burner"]
    assert row["cpu_s"] > 0.01
    assert row["share"] > 0.0 and row["us_per_cycle"] == pytest.approx(row["cpu_s"] / 100 * 1e6, rel=1e-3)
    shares = [r["cpu_s"] for r in use.values()]
    assert shares == sorted(shares, reverse=True)


def test_usage_leaves_out_idle_threads_and_needs_no_proc():
    assert thread_cpu.usage((0.0, {"a": 1.0, "b": 2.0}), (2.0, {"a": 1.0, "b": 3.0, "c": 0.5})) == {
        "b": {"cpu_s": 1.0, "share": 0.5}, "c": {"cpu_s": 0.5, "share": 0.25}}
    assert thread_cpu.usage((0.0, {}), (1.0, {})) == {}


def test_the_gaps_have_their_mean_in_the_snapshot_and_the_exit_line():
    g = LoopGaps()
    for i, t in enumerate((0.0, 0.001, 0.002, 0.005)):
        g.answered(t + 0.0001, t, i * 0.001)
    snap = g.snapshot()
    assert snap["period"]["n"] == 3 and snap["period"]["mean_ms"] == pytest.approx(5 / 3, abs=1e-3)
    assert snap["reply"]["mean_ms"] == pytest.approx(0.1, abs=1e-3)
    text = gaps_text(snap)
    assert text.startswith("period mean 1.67 p50 ") and "; reply mean 0.1 p50 " in text
    assert gaps_text(LoopGaps().snapshot()) == "period -; reply -"
