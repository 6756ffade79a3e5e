"""Both processes through a simulator link that loses, duplicates, reorders, delays and corrupts datagrams (the
faults of ``[simulator.link]``, ``--link-loss``, ``--link-delay-ms``): lockstep gives the loss-free run, real
time flies the hover, corrupted datagrams are refused by the CRC, a delay beyond the sensor timeout trips the
failsafe, which recovers; a restarted simulator is a new session because its HEARTBEAT says so."""

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from plumbing.scheduling import permitted as may_use_sched_fifo
from protocols.channels import PHASE_FLIGHT
from protocols.columnlog import RowCounter, read_log
from simulator.app import FINISH_COPIES, finish_copies
from simulator.config import LOG_COLUMNS, LinkFaultConfig
from tests.sitl.peers import free_udp_port, start_autopilot, start_sim, write_scenario
from vtav.runner.run import RunSpec, run

pytestmark = pytest.mark.sitl

NOMINAL = Path(__file__).resolve().parents[2] / "vtav" / "scenarios" / "nominal.toml"
STEPS = 2000  # 0.5 s hold and 1.5 s of flight at 1 kHz


def scenario(tmp_path: Path, name: str, link: str = "") -> Path:
    """The paper's nominal case, short; ``link``: the lines of a [simulator.link] table."""
    text = NOMINAL.read_text().replace("hold_s = 2.0", "hold_s = 0.5")
    # a short resend timeout: the run takes seconds at 30 % loss, and the 12 ms late datagrams come after newer ones
    text = text.replace("duration_s = { sac = 10.0, pid = 10.0 }",
                        "duration_s = { sac = 1.5, pid = 1.5 }\nlockstep_timeout_s = 0.003")
    if link:
        text = text.replace("[simulator.vehicle]", f"[simulator.link]\n{link}\n\n[simulator.vehicle]")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def lockstep(tmp_path: Path, name: str, link: str = ""):
    """One run on the real estimator (sensors alone: HEARTBEAT, HIL_SENSOR and HIL_GPS on the wire)."""
    out = tmp_path / name
    run(RunSpec(str(scenario(tmp_path, name, link)), "sac", "imu", None, None, 5, out, progress=False))
    return (read_log(out / "simulator"), read_log(out / "autopilot"),
            json.loads((out / "simulator.json").read_text()), json.loads((out / "autopilot.json").read_text()),
            (out / "autopilot.log").read_text())


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return lockstep(tmp_path_factory.mktemp("clean"), "clean")


def same_run(a, b) -> None:
    pd.testing.assert_frame_equal(a[0], b[0])
    cols = [c for c in a[1].columns if c != "compute_us"]
    pd.testing.assert_frame_equal(a[1][cols], b[1][cols])


def test_lockstep_through_loss_duplication_reordering_and_late_datagrams_is_the_loss_free_run(tmp_path, clean):
    lossy = lockstep(tmp_path, "lossy", "loss = 0.3\nduplicate = 0.05\nreorder = 0.05\nlate = 0.05\nlate_ms = 12")
    same_run(clean, lossy)
    _, _, sim, ap, text = lossy
    assert clean[2]["steps"] == sim["steps"] == STEPS and clean[2]["link_faults"] is None
    assert clean[3]["loop"]["cycles"] == ap["loop"]["cycles"] == STEPS  # never a step on a stale sample
    assert ap["loop"]["new_sessions"] == 0 and "new simulator session" not in text
    faults = sim["link_faults"]
    for side in ("send", "receive"):
        f = faults[side]
        assert 0.25 < f["dropped"] / f["datagrams"] < 0.35, f
        assert f["duplicated"] > 0 and f["reordered"] > 0 and f["late"] > 0, f
    # the late and duplicated copies that came after newer steps were counted and dropped
    assert ap["loop"]["stale_samples"] > 0, ap["loop"]
    assert "stale sensor sample dropped" in text
    assert ap["loop"]["stale_samples"] <= faults["send"]["late"] + faults["send"]["duplicated"] \
        + faults["send"]["reordered"]
    assert sim["resends"] > 0 and sim["late_replies"] > 0


def test_every_corrupted_datagram_is_refused_by_the_crc_and_nothing_is_stepped_on_it(tmp_path, clean):
    bad = lockstep(tmp_path, "corrupt", "corrupt = 0.1")
    same_run(clean, bad)  # not one corrupted value was used
    _, _, sim, ap, _ = bad
    assert ap["loop"]["cycles"] == sim["steps"] == STEPS
    sent, received = sim["link_faults"]["send"], sim["link_faults"]["receive"]
    assert sent["corrupted"] > 50 and received["corrupted"] > 50
    # each frame of a corrupted datagram fails its CRC: counted as such, never as anything else ...
    assert sim["link"]["bad_crc"] == received["corrupted_frames"] and sim["link"]["malformed"] == 0
    # ... on the autopilot too, but for the copies of the end's announcement it did not read after the first
    copies = finish_copies(LinkFaultConfig(corrupt=0.1))
    assert sent["corrupted_frames"] - copies <= ap["link"]["bad_crc"] <= sent["corrupted_frames"]
    assert ap["link"]["malformed"] == 0 and ap["link"]["unknown_message"] == 0
    assert copies > FINISH_COPIES


def test_realtime_hover_through_vtav_sitl_with_loss_and_delay(tmp_path):
    """30 s of hover through 10 % loss and 2 ms of delay each way: level within 0.05 rad, no failsafe, and the
    drop count within five standard deviations of the configured loss."""
    p = subprocess.run([sys.executable, "-m", "vtav.cli", "sitl", "--duration", "30", "--instance", "38",
                        "--zenoh", "off", "--link-loss", "0.1", "--link-delay-ms", "2", "--log-dir", str(tmp_path)],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout + p.stderr
    log = read_log(tmp_path / "simulator")
    fl = log[log["phase"] == PHASE_FLIGHT]
    assert fl["t_s"].iloc[-1] == pytest.approx(30.0, abs=0.01)
    assert fl["tilt_acos_r33"].max() < 0.05  # the bound: level within 0.05 rad of tilt throughout
    assert (fl["z_m"] - 10.0).abs().max() < 0.5
    assert (fl[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]] > 4.0).all().all()  # armed and flying all along
    ap = json.loads((tmp_path / "autopilot.json").read_text())
    sim = json.loads((tmp_path / "simulator.json").read_text())
    assert ap["failsafe_trips"] == 0
    assert not re.search(r"failsafe \w+ entered", (tmp_path / "autopilot.log").read_text())
    assert sim["stale_events"] == 0
    fifo = may_use_sched_fifo()  # then both loops run ahead of whatever else keeps this machine busy
    assert (sim["scheduling"] == ap["scheduling"] == "SCHED_FIFO 10") is fifo, (sim["scheduling"], ap["scheduling"])
    # sent: every step (33 s at 1 kHz, hold included); what the loss let through reached the autopilot, which
    # stepped on each sample and answered each one it was not behind on (a loop held up answers only the newest
    # of the samples waiting; how many depends on the host); the simulator read every answer, but for the last
    # few sent after its end
    assert sim["link_faults"]["send"]["datagrams"] >= sim["steps"] == 33000
    # the autopilot ends at the first copy of the end's announcement: the copies behind it may go unread
    copies = finish_copies(LinkFaultConfig(loss=0.1, delay_ms=2.0))
    assert 0 <= sim["link"]["datagrams_out"] - ap["link"]["datagrams_in"] < copies, (ap["link"], sim["link"])
    loop = ap["loop"]
    assert loop["cycles"] - loop["unanswered_samples"] <= ap["link"]["datagrams_out"]
    assert 0 <= ap["link"]["datagrams_out"] - sim["link_faults"]["receive"]["datagrams"] <= 10, (ap["link"], sim)
    # a host that held the loop up lowered the adaptive gain's bound to what the longer delay allows
    gb = ap["gain_bound"]
    assert (gb["delay_lowered"] > 0) == (gb["worst_hold_samples"] > 1) and gb["k_bound"] > 0, gb
    for side in ("send", "receive"):
        f = sim["link_faults"][side]
        n = f["datagrams"]
        assert abs(f["dropped"] - 0.1 * n) < 5 * math.sqrt(n * 0.1 * 0.9), f
        assert f["delayed"] == n - f["dropped"]  # every datagram that got through was 2 ms late
    assert "link faults: sent" in p.stdout


def test_a_delay_longer_than_the_sensor_timeout_trips_the_failsafe_and_it_recovers(tmp_path):
    """From 0.5 s to 1 s after release every datagram is 250 ms late (the sensor timeout FS_SENS_TO is 0.1 s):
    the autopilot's failsafe trips in the gap and clears when the data come again; once the delay ends, the
    datagrams still under way arrive after newer ones and are dropped as stale."""
    path = write_scenario(tmp_path / "delay.toml", duration=2.0)
    path.write_text(path.read_text() + "[simulator.link]\ndelay_ms = 250\nstart_s = 0.5\nend_s = 1.0\n")
    port = free_udp_port()
    sim = start_sim(path, port, tmp_path / "run", "--mode", "realtime")
    ap = start_autopilot(str(path), port, tmp_path / "run", "--mode", "realtime", "--estimator", "truth")
    try:
        sim_text, _ = sim.communicate(timeout=60)
        ap_text, _ = ap.communicate(timeout=30)
    finally:
        for proc in (sim, ap):
            if proc.poll() is None:
                proc.kill()
    assert sim.returncode == 0 and ap.returncode == 0, sim_text + ap_text
    assert "failsafe sensor_timeout entered" in ap_text and "failsafe sensor_timeout cleared" in ap_text, ap_text
    res = json.loads((tmp_path / "run" / "autopilot.json").read_text())
    assert res["failsafe_trips"] >= 1
    assert res["loop"]["stale_samples"] > 100 and res["loop"]["new_sessions"] == 0
    faults = json.loads((tmp_path / "run" / "simulator.json").read_text())["link_faults"]["send"]
    assert 400 < faults["delayed"] < 600  # the half second of the window at 1 kHz
    log = read_log(tmp_path / "run" / "simulator")
    after = log[log["t_s"] > 1.5]
    assert (after[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]] > 4.0).all().all()  # flying on fresh data again


def test_a_restarted_simulator_is_a_new_session_and_its_run_is_stepped_whole(tmp_path):
    """The simulator is killed mid-run and another starts on its port: its HEARTBEAT's new session id, not
    its time going back, makes the autopilot (still running) start a new time base; every step of the new
    run is answered at once, none taken for stale."""
    long_run = write_scenario(tmp_path / "long.toml", duration=60.0)
    short_run = write_scenario(tmp_path / "short.toml", duration=0.5)
    port = free_udp_port()
    ap = start_autopilot(str(long_run), port, tmp_path / "ap", "--estimator", "truth")
    first = start_sim(long_run, port, tmp_path / "first")
    second = None
    try:
        rows = RowCounter(tmp_path / "first" / "simulator", len(LOG_COLUMNS))
        deadline = time.monotonic() + 30
        while (rows.rows() or 0) < 300 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert (rows.rows() or 0) >= 300, "the first simulator did not run"
        first.kill()
        first.wait(timeout=10)
        second = start_sim(short_run, port, tmp_path / "second")
        sim_text, _ = second.communicate(timeout=60)
        ap_text, _ = ap.communicate(timeout=30)
    finally:
        for proc in (first, second, ap):
            if proc is not None and proc.poll() is None:
                proc.kill()
    assert second.returncode == 0 and ap.returncode == 0, sim_text + ap_text
    assert "a new simulator session" in ap_text, ap_text
    res = json.loads((tmp_path / "ap" / "autopilot.json").read_text())
    assert res["loop"]["new_sessions"] == 1 and res["loop"]["stale_samples"] == 0, res["loop"]
    sim = json.loads((tmp_path / "second" / "simulator.json").read_text())
    assert sim["steps"] == 500 and sim["resends"] == 0 and sim["session"] > 0
    log = read_log(tmp_path / "ap" / "autopilot")
    assert list(log["time_usec"].iloc[-500:]) == [k * 1000 for k in range(1, 501)]  # the new run, whole
    assert len(log) >= 800  # after the first run's steps (at least 300: the autopilot answers each before its row)
