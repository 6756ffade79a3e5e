"""A real-time flight that holds: nothing the processes do for themselves stalls the loop (the column logs
sealed as they fill, ten times a process in a minute; a ground station at work), and the adaptive gain K
after a stall of the autopilot (SIGSTOP, SIGCONT) is an outage for the failsafes, not a delay for its bound."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest

from autopilot.control.gain_bound import DELAY_GRID
from protocols.channels import PHASE_FLIGHT
from protocols.columnlog import read_log
from tests.sitl.stack import Sitl
from vtav.runner import soak

pytestmark = [pytest.mark.sitl, pytest.mark.serial]  # judged by the loops' tail: alone on the machine


def test_a_minute_of_real_time_hover_crossing_ten_seals_a_process_holds(tmp_path):
    summary = soak.run(60.0, tmp_path, instance=43, segment_mb=1.0, max_mb=40.0, every_s=5.0,
                       say=lambda s: None)
    print(soak.text(summary))
    sealed = summary["log"]["segments_sealed"]
    assert sealed["autopilot"] + summary["log"]["removed_segments"] >= 10 and sealed["simulator"] >= 10
    sim, ap = summary["simulator"], summary["autopilot"]
    assert sim["stale_command_actions"] == 0 and ap["sensor_timeouts"] == 0 and ap["failsafe_trips"] == 0
    assert sim["longest_slip_s"] <= 0.2  # the simulator's stale timeout
    assert summary["log"]["largest_mb"] <= 40.0
    assert ap["log_rows_dropped"] == 0 and sim["log_rows_dropped"] == 0
    # the tail is reported: the longest gap of both loops, with when it came
    for gaps in (sim["loop_gaps"], ap["loop_gaps"]):
        assert gaps["period"]["n"] > 50_000 and gaps["period"]["max_ms"] is not None
        assert gaps["period"]["p50_ms"] <= gaps["period"]["p99_ms"] <= gaps["period"]["max_ms"]
    gs = summary["ground_station"]
    assert gs["done"]["param_set"] >= 8 and gs["done"]["fault"] >= 8 and not gs["failed"]
    assert summary["ok"], summary["problems"]
    assert len(read_log(tmp_path / "autopilot")) > 0  # sealed, pending and open parts read as one


def test_k_after_the_autopilot_is_stopped_and_continued_comes_back_and_the_outage_is_said(tmp_path):
    st = Sitl(tmp_path, 44, "--duration", "25")
    try:
        st.wait("flying", lambda s: s.get("phase") == "flight" and s.get("armed"), 60)
        time.sleep(4.0)  # K adapted in the hover
        before = st.status()["gain_bound"]
        pid = next(iter(p for n, p in soak.children(st.proc.pid).items() if n == "autopilot"))
        for _ in range(3):  # three stalls of 0.6 s, each longer than the grid of delays: outages
            os.kill(pid, signal.SIGSTOP)
            time.sleep(0.6)
            os.kill(pid, signal.SIGCONT)
            time.sleep(2.0)
        after = st.wait("the outages counted", lambda s: s["gain_bound"]["outages"] >= 3, 20)
    finally:
        st.stop()
    gb = after["gain_bound"]
    assert "an outage" in (gb["last_notice"] or "")
    res = json.loads((tmp_path / "autopilot.json").read_text())
    assert res["gain_bound"]["outages"] >= 3
    # the stalls (600 samples each) are not a delay the bound lives with: the worst hold leaves them out
    assert res["gain_bound"]["worst_hold_samples"] < DELAY_GRID[-1], res["gain_bound"]
    assert res["loop_gaps"]["period"]["max_ms"] >= 500  # the stall is in the tail
    ap = read_log(tmp_path / "autopilot")
    fl = ap[ap["phase"] == PHASE_FLIGHT]
    k_end = fl["k_roll"].iloc[-200:]
    assert k_end.min() > 0.5 * fl["k_roll"].iloc[:2000].max()  # K flies on near where it had adapted to
    if res["gain_bound"]["delay_lowered"] == 0:  # a host that held the loop up on its own moves the bound too
        assert gb["k_bound"] == before["k_bound"]  # the bound did not follow an outage
        assert fl["k_bound"].min() >= 0.99 * before["k_bound"]


def test_a_stalled_simulator_is_an_outage_for_the_failsafes_and_leaves_the_bound_of_k_alone(tmp_path):
    st = Sitl(tmp_path, 45, "--duration", "20")
    try:
        st.wait("flying", lambda s: s.get("phase") == "flight" and s.get("armed"), 60)
        time.sleep(3.0)
        before = st.status()
        with st.client() as c:
            c.inject_fault("pause", {"ms": 300})
        after = st.wait("the sensor timeout tripped and cleared",
                        lambda s: s["sensor_timeouts"] >= 1 and not s["failsafe"], 20)
    finally:
        st.stop()
    assert after["gain_bound"]["k_bound"] == before["gain_bound"]["k_bound"]  # a pause is not a delay
    assert after["armed"] and after["phase"] == "flight"
    sim = json.loads((tmp_path / "simulator.json").read_text())
    assert sim["realtime_slips"] >= 1 and sim["longest_slip_s"] == pytest.approx(0.3, abs=0.1)
    assert sim["loop_gaps"]["period"]["max_ms"] >= 250  # the stall is in the simulator's tail
