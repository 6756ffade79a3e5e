"""The autopilot process against a small scripted simulator over real UDP: one reply per step and none twice,
resends answered without stepping, bad datagrams counted, the sensor-timeout failsafe, bad parameters."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from protocols.columnlog import read_log
from tests.sitl.peers import ScriptedSimulator, free_udp_port, start_autopilot

pytestmark = pytest.mark.sitl


def run_pair(tmp_path, name, sim_kw, *ap_args, scenario="nominal"):
    port = free_udp_port()
    sim = ScriptedSimulator(port, **sim_kw)
    sim.start()
    out = tmp_path / name
    ap = start_autopilot(scenario, port, out, *ap_args)
    sim.join(timeout=90)
    try:
        text, _ = ap.communicate(timeout=30)
    finally:
        if ap.poll() is None:
            ap.kill()
    assert sim.error is None, sim.error
    return sim, text, json.loads((out / "autopilot.json").read_text()), read_log(out / "autopilot")


def test_one_reply_per_step_and_a_resend_never_steps_twice(tmp_path):
    sim, text, res, log = run_pair(tmp_path, "ls", {"steps": 600, "garbage_at": (100,), "resend_at": (200, 201)},
                                   "--estimator", "truth", "--controller", "sac")
    times = [r[1] for r in sim.replies]
    assert sorted(set(times)) == [k * 1000 for k in range(1, 601)]
    # every resend (the two scripted ones, and any the peer made on its 50 ms timeout) was answered again ...
    assert res["loop"]["resends_answered"] >= 2 and len(times) == 600 + res["loop"]["resends_answered"]
    assert res["loop"]["cycles"] == 600  # ... without stepping the controller twice
    assert len(log) == 600 and log["time_usec"].is_unique
    assert res["link"]["malformed"] >= 1  # the junk was counted
    assert all(r[4] & 1 for r in sim.replies)  # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
    armed = [r for r in sim.replies if r[3] & 128]
    assert armed and all(abs(r[2][0] * 10.0 - 5.4249) < 0.5 for r in armed)  # level: near trim


def test_sensor_timeout_enters_and_leaves_failsafe_with_its_action_in_the_outputs(tmp_path):
    sim, text, res, log = run_pair(tmp_path, "rt", {"steps": 1500, "lockstep": False, "gap": (700, 0.5)},
                                   "--estimator", "truth", "--mode", "realtime", "--param", "FS_ACTION=0")
    assert "failsafe sensor_timeout entered" in text and "failsafe sensor_timeout cleared" in text, text
    assert res["failsafe_trips"] >= 1
    # the pause starts with the answer to step 700 (found by its time: a loop behind answers only the newest
    # sample; the unsolicited failsafe outputs carry the time of the last step too)
    gap_t0 = next((r[0] for r in sim.replies if r[1] >= 700 * 1000), None)
    during = [r for r in sim.replies if r[1] == 700 * 1000 - 1000 or (gap_t0 and gap_t0 + 0.15 < r[0] < gap_t0 + 0.45)]
    unsolicited = [r for r in during if r[2][0] == 0.0]
    assert unsolicited, "no zero-thrust command was sent while sensor data were missing"
    after = [r for r in sim.replies if 800 * 1000 < r[1] < 1500 * 1000]
    bad = [(r[1], r[2][0], r[3]) for r in after if r[2][0] <= 0.3]
    # flying again on fresh data (a loaded machine may stall the scripted peer itself now and then)
    assert after and len(bad) < 0.1 * len(after), (bad[:5], text)


def test_bad_parameters_are_refused_with_a_clear_message(tmp_path):
    base = [sys.executable, "-m", "autopilot", "--scenario", "nominal", "--zenoh", "off", "--gcs-link", "off"]
    for arg, needle in (("SAC_GAMMA=1e12", "out of range"), ("SAC_GAMA=3", "close matches: SAC_GAMMA"),
                        ("SAC_GAMMA=nan", "not finite")):
        p = subprocess.run(base + ["--param", arg], capture_output=True, text=True, timeout=30)
        assert p.returncode == 2 and needle in (p.stderr + p.stdout), p.stderr


def test_a_rate_the_sampled_loop_cannot_work_at_is_refused_or_warned(tmp_path):
    base = [sys.executable, "-m", "autopilot", "--scenario", "nominal", "--zenoh", "off", "--gcs-link", "off"]
    p = subprocess.run(base + ["--rate", "50"], capture_output=True, text=True, timeout=30)
    assert p.returncode == 2 and "unstable for K above" in p.stderr
    port = free_udp_port()
    ap = subprocess.Popen(base + ["--rate", "300", "--connect", f"udpout:127.0.0.1:{port}"], stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
    try:
        line = ""
        for _ in range(5):
            line += ap.stdout.readline()
            if "warning" in line:
                break
    finally:
        ap.terminate()
        ap.wait(timeout=10)
    assert "warning: at 300 Hz" in line and "at least 400 Hz" in line


def test_parameters_set_in_flight_survive_a_restart(tmp_path):
    """A gain set over zenoh is persisted atomically; a restarted autopilot flies with it."""
    from gcs.client import Client, Refused

    params_file = tmp_path / "params.json"
    zport = free_udp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"

    def start(name):
        port = free_udp_port()
        sim = ScriptedSimulator(port, steps=4000, lockstep=False)
        sim.start()
        ap = subprocess.Popen([sys.executable, "-m", "autopilot", "--scenario", "nominal", "--estimator", "truth",
                               "--mode", "realtime", "--connect", f"udpout:127.0.0.1:{port}", "--zenoh", endpoint,
                               "--vehicle-id", "vpersist", "--gcs-link", "off", "--params-file", str(params_file),
                               "--log-dir", str(tmp_path / name)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
        return sim, ap

    def wait_alive(c):
        import time

        deadline = time.monotonic() + 30
        while "vpersist" not in c.vehicles(timeout=1.0):
            assert ap.poll() is None and time.monotonic() < deadline, "the autopilot did not come up"

    sim, ap = start("first")
    try:
        with Client(endpoint, vehicle="vpersist", timeout=10.0) as c:
            wait_alive(c)
            assert c.get_param("SAC_GAMMA")["value"] == 1000
            c.set_param("SAC_GAMMA", 700.0)
            with pytest.raises(Refused):
                c.set_param("SAC_GAMMA", 1e12, check=False)  # refused by the autopilot itself
            assert c.get_param("SAC_GAMMA")["value"] == 700.0
        assert json.loads(params_file.read_text())["changes"]["SAC_GAMMA"] == 700.0
    finally:
        ap.terminate()
        ap.wait(timeout=20)
        sim.join(timeout=10)
    sim, ap = start("second")
    try:
        with Client(endpoint, vehicle="vpersist", timeout=10.0) as c:
            wait_alive(c)
            assert c.get_param("SAC_GAMMA")["value"] == 700.0
    finally:
        ap.terminate()
        ap.wait(timeout=20)
        sim.join(timeout=10)


def test_attitude_beyond_its_limit_trips_the_failsafe_and_its_action(tmp_path):
    text = (Path(__file__).resolve().parents[2] / "vtav" / "scenarios" / "nominal.toml").read_text()
    scen = tmp_path / "fs.toml"
    scen.write_text(text.replace("failsafe = { attitude = false, estimator = false }",
                                 "failsafe = { attitude = true, estimator = false }"))
    sim, text, res, log = run_pair(tmp_path, "att", {"steps": 400, "roll_rad": 1.3}, "--estimator", "truth",
                                   "--param", "FS_ATT_MAX=1.0", "--param", "FS_ACTION=0", scenario=str(scen))
    assert "failsafe attitude entered" in text and res["failsafe_trips"] == 1
    armed = log[log["armed"] == 1]
    assert len(armed) > 300 and (armed["failsafe"] == 1).all()
    assert (armed[["cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s"]] == 0.0).all().all()  # zero thrust, as configured
    # the same run without the failsafe flies on (the paper's scenarios switch it off: the PID runs tumble)
    sim, text, res, log = run_pair(tmp_path, "noatt", {"steps": 400, "roll_rad": 1.3}, "--estimator", "truth")
    armed = log[log["armed"] == 1]
    assert res["failsafe_trips"] == 0 and (armed["cmd1_rad_s"] != 0.0).any()


def test_a_lockstep_autopilot_gives_up_by_itself_when_its_simulator_is_killed(tmp_path):
    """A simulator SIGKILLed mid-run sends no FINISHED heartbeat: after --give-up seconds of silence the
    autopilot ends by itself (code 6, "simulator silent"), its log closed; before that it only reports the stall."""
    import signal
    import time

    from protocols.kinds import ExitCode, ExitReason
    from tests.sitl.peers import start_sim, write_scenario

    scenario = write_scenario(tmp_path / "long.toml", duration=600.0)
    port = free_udp_port()
    out = tmp_path / "run"
    sim = start_sim(scenario, port, out)
    ap = start_autopilot(str(scenario), port, out, "--estimator", "truth", "--give-up", "2")
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:  # until the autopilot has stepped (its log is flushed every second)
            if (out / "autopilot.parquet").is_dir() and len(read_log(out / "autopilot")) > 100:
                break
            time.sleep(0.2)
        assert sim.poll() is None and ap.poll() is None and len(read_log(out / "autopilot")) > 100
        sim.send_signal(signal.SIGKILL)
        text, _ = ap.communicate(timeout=30)
    finally:
        for p in (sim, ap):
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
    assert ap.returncode == ExitCode.SIMULATOR_LOST, text
    assert "(lockstep: reported only)" in text and "the simulator is gone (--give-up 2 s)" in text, text
    res = json.loads((out / "autopilot.json").read_text())
    assert res["reason"] == ExitReason.SIMULATOR_SILENT and res["loop"]["cycles"] > 100
    assert len(read_log(out / "autopilot")) == res["loop"]["cycles"]  # every step it made is in the log
