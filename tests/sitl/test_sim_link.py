"""The simulator process against a small scripted autopilot over real UDP: lockstep, resends, stalls,
bad datagrams, and the real-time stale-command action."""

import json
import os
import signal
import time

import numpy as np
import pandas as pd
import pytest

from protocols.columnlog import read_log
from tests.sitl.peers import ScriptedAutopilot, free_udp_port, start_sim, write_scenario

pytestmark = pytest.mark.sitl


def run_sim(tmp_path, name, script=None, mode="lockstep", duration=1.0, **scen):
    scenario = write_scenario(tmp_path / f"{name}.toml", duration=duration, **scen)
    port = free_udp_port()
    out = tmp_path / name
    sim = start_sim(scenario, port, out, "--mode", mode)
    peer = ScriptedAutopilot(port, script)
    peer.start()
    try:
        text, _ = sim.communicate(timeout=60)
    finally:
        peer.stop = True
        if sim.poll() is None:
            sim.kill()
    peer.join(timeout=5)
    assert sim.returncode == 0, text
    return peer, read_log(out / "simulator"), json.loads((out / "simulator.json").read_text()), text


def test_lockstep_answers_each_step_once_and_steps_once(tmp_path):
    peer, log, res, _ = run_sim(tmp_path, "plain")
    assert len(peer.steps) == 1000  # one second at 1 kHz
    assert np.all(np.diff(peer.steps) == 1000)  # consecutive sensor steps, 1000 us apart
    assert all(n == 1 for n in peer.copies.values())
    assert res["resends"] == 0 and res["steps"] == 1000
    assert len(log) == 1001 and log["t_s"].iloc[-1] == pytest.approx(1.0)
    assert peer.finished  # the simulator announced the end


def test_a_dropped_reply_is_resent_without_a_double_step(tmp_path):
    _, ref, _, _ = run_sim(tmp_path, "ref")
    peer, log, res, text = run_sim(tmp_path, "drop", script={300: "drop"})
    assert res["resends"] == 1 and "resending" in text
    assert peer.copies[peer.steps[300]] == 2
    assert len(log) == len(ref)
    pd.testing.assert_frame_equal(log, ref)


def test_a_stalled_autopilot_gives_exactly_the_same_trajectory(tmp_path):
    _, ref, _, _ = run_sim(tmp_path, "ref")
    _, log, res, _ = run_sim(tmp_path, "stall", script={500: "stall"})
    assert res["resends"] >= 1
    pd.testing.assert_frame_equal(log, ref)


def test_garbage_and_nan_datagrams_are_survived_and_counted(tmp_path):
    _, ref, _, _ = run_sim(tmp_path, "ref")
    _, log, res, _ = run_sim(tmp_path, "bad", script={100: "garbage", 200: "nan"})
    link = res["link"]
    assert link["malformed"] >= 1 and link["bad_crc"] >= 1 and link["wrong_system"] >= 1
    assert res["nonfinite_controls"] == 1
    pd.testing.assert_frame_equal(log, ref)  # nothing bad was ever used
    assert np.isfinite(log.drop(columns=[]).to_numpy()).all()


def test_realtime_stale_commands_cut_the_thrust(tmp_path):
    peer, log, res, text = run_sim(tmp_path, "stale", script={500: "silent"}, mode="realtime", duration=1.5)
    assert res["stale_events"] == 1 and "stale action 'zero'" in text, text
    late = log[log["t_s"] > 1.2]
    early = log[(log["t_s"] > 0.1) & (log["t_s"] < 0.45)]
    assert (late[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]].to_numpy() == 0.0).all()
    assert early["cmd0_rad_s"].iloc[0] > 5.0
    # with no thrust the vehicle falls freely: vertical speed grows at about g
    assert late["vz_m_s"].iloc[-1] < early["vz_m_s"].iloc[-1] - 2.0


def test_realtime_late_replies_to_older_steps_are_dropped(tmp_path):
    """A reply to an older step delivered after a newer one (a reordering link) is counted, never used."""
    script = {k: "late" for k in range(100, 1000, 50)}
    _, log, res, text = run_sim(tmp_path, "late", script=script, mode="realtime", duration=1.0)
    assert res["late_replies"] >= len(script) - 2, res  # the last one or two may come after the end
    flight = log[log["t_s"] > 0.05]
    assert (flight[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]].to_numpy() > 5.0).all(), text
    assert res["stale_events"] == 0


def test_realtime_simulator_held_up_slips_its_clock_instead_of_bursting(tmp_path):
    """SIGSTOP the simulator three times for 0.3 s (longer than its 0.2 s stale timeout): it slips its
    simulated clock by each pause, reads the autopilot's replies throughout, and never takes its own pause
    for a silent autopilot (no stale action, the thrust is never cut)."""
    scenario = write_scenario(tmp_path / "held.toml", duration=3.0)
    port = free_udp_port()
    out = tmp_path / "held"
    sim = start_sim(scenario, port, out, "--mode", "realtime")
    peer = ScriptedAutopilot(port)
    peer.start()
    try:
        deadline = time.monotonic() + 30
        while len(peer.steps) < 300 and time.monotonic() < deadline:
            time.sleep(0.05)
        for _ in range(3):
            os.kill(sim.pid, signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(sim.pid, signal.SIGCONT)
            time.sleep(0.4)
        text, _ = sim.communicate(timeout=60)
    finally:
        peer.stop = True
        if sim.poll() is None:
            os.kill(sim.pid, signal.SIGCONT)
            sim.kill()
    peer.join(timeout=5)
    assert sim.returncode == 0, text
    res = json.loads((out / "simulator.json").read_text())
    log = read_log(out / "simulator")
    assert res["realtime_slips"] >= 3 and res["slipped_s"] >= 0.8, res
    assert "the simulated clock slips" in text
    assert res["stale_events"] == 0, text
    flight = log[log["t_s"] > 0.05]
    assert (flight[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]].to_numpy() > 5.0).all()
    assert res["steps"] == 3000  # the whole flight was simulated, none skipped
