"""The ground station over zenoh against running simulator/autopilot processes (real sessions on loopback):
the CLI as a subprocess changes gains and sends commands, bad input is refused from any peer, record and
plot, liveliness, and two vehicles kept apart."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocols import zenoh_keys as zk

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    """One simulator/autopilot pair with a zenoh endpoint on a free port. ``lockstep``: paced at real time (as
    `vtav sitl --lockstep`): a ground station sees the vehicle in real time, and what it changes (a gain, K
    frozen at a value) is what flies, whatever the host does to a real-time loop (``gain_bound.py``). The
    second vehicle, whose autopilot the liveliness test stops, flies in real time."""

    def __init__(self, vid: str, instance: int, logdir: Path, lockstep: bool = True) -> None:
        self.vid = vid
        udp = _free_port(socket.SOCK_DGRAM)
        self.endpoint = f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.sim_log = open(logdir / f"{vid}-simulator.log", "w")
        self.ap_log_path = logdir / f"{vid}-autopilot.log"
        self.ap_log = open(self.ap_log_path, "w")
        common = ["--scenario", "hover", "--mode", "lockstep" if lockstep else "realtime", "--instance", str(instance)]
        pace = ["--speed", "1"] if lockstep else []
        self.sim = subprocess.Popen([PY, "-m", "simulator", *common, "--duration", "0", *pace,
                                     "--listen", f"udpin:127.0.0.1:{udp}", "--wait", "60"],
                                    stdout=self.sim_log, stderr=subprocess.STDOUT, env=env, cwd=REPO)
        self.ap = subprocess.Popen([PY, "-m", "autopilot", *common, "--connect", f"udpout:127.0.0.1:{udp}",
                                    "--zenoh", self.endpoint, "--gcs-link", "off", "--vehicle-id", vid],
                                   stdout=self.ap_log, stderr=subprocess.STDOUT, env=env, cwd=REPO)

    def wait_armed(self, timeout: float = 30.0) -> None:
        from gcs.client import Client, GcsError

        deadline = time.monotonic() + timeout
        with Client(self.endpoint, vehicle=self.vid, timeout=1.0) as c:
            while time.monotonic() < deadline:
                assert self.ap.poll() is None, f"the autopilot exited:\n{self.log()}"
                try:
                    if c.status()["armed"]:
                        return
                except GcsError:
                    pass
                time.sleep(0.2)
        raise AssertionError(f"{self.vid} did not arm within {timeout:g} s:\n{self.log()}")

    def log(self) -> str:
        return self.ap_log_path.read_text(errors="replace")[-3000:]

    def stop(self) -> None:
        for p in (self.ap, self.sim):
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.send_signal(signal.SIGTERM)
        for p in (self.ap, self.sim):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        self.sim_log.close()
        self.ap_log.close()


@pytest.fixture(scope="module")
def logdir(tmp_path_factory):
    return tmp_path_factory.mktemp("gcs-zenoh")


@pytest.fixture(scope="module")
def v1(logdir):
    s = Stack("vtest1", 11, logdir)
    try:
        s.wait_armed()
        yield s
    finally:
        s.stop()


@pytest.fixture(scope="module")
def v2(logdir, v1):
    s = Stack("vtest2", 12, logdir, lockstep=False)
    try:
        s.wait_armed()
        yield s
    finally:
        s.stop()


def gcs(*args: str, stack: Stack | None = None, timeout: float = 30.0) -> subprocess.CompletedProcess:
    """`vtav gcs ...` as a subprocess (``--connect`` to ``stack`` unless given)."""
    pre = ["--connect", stack.endpoint] if stack is not None else []
    return subprocess.run([PY, "-m", "vtav.cli", "gcs", *pre, *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def gcs_json(*args: str, stack: Stack | None = None):
    r = gcs(*args, "--json", stack=stack)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def samples(stack: Stack, n: int, skip: int = 2) -> list[dict]:
    """``n`` telemetry samples through `vtav gcs watch --count --json` (the first ``skip`` dropped: they
    may have been taken before a change that was just acknowledged)."""
    r = gcs("--vehicle", stack.vid, "watch", "--count", str(n + skip), "--json", stack=stack)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(lines) == n + skip
    return lines[skip:]


def param(stack: Stack, name: str):
    return gcs_json("param", "get", name, stack=stack)["value"]


# --- one vehicle ---------------------------------------------------------------------------------------

def test_list_and_status(v1):
    rows = gcs_json("list", stack=v1)
    assert [r["vehicle"] for r in rows] == ["vtest1"]
    st = rows[0]["status"]
    assert st["schema"] == 1 and st["armed"] is True and st["controller"] == "sac"
    assert st["link_ok"] is True and st["tel_rate_hz"] == 50.0
    t = samples(v1, 3)
    assert all(s["schema"] == 1 and s["vehicle"] == "vtest1" for s in t)
    assert [s["seq"] for s in t] == sorted(s["seq"] for s in t) and t[-1]["seq"] > t[0]["seq"]
    assert set(t[0]) == set(zk.TELEMETRY_NAMES)


def test_gain_change_shows_in_telemetry_and_in_the_controller(v1):
    # adaptation off: K stops changing
    for name, value in (("SAC_GAMMA", "0"), ("SAC_SIGMA", "0")):
        r = gcs("param", "set", name, value, stack=v1)
        assert r.returncode == 0, r.stderr
        assert f"{name}" in r.stdout and "-> 0" in r.stdout
    assert gcs("reset-adaptation", stack=v1).returncode == 0
    frozen = samples(v1, 8)
    assert {s["k_roll"] for s in frozen} == {50.0} and {s["k_pitch"] for s in frozen} == {50.0}
    # a lower bound: K is clipped to it at once, and the output is computed with it
    entry = gcs_json("param", "set", "SAC_K_MAX", "20", stack=v1)
    assert entry["value"] == 20.0 and entry["old"] == 0.0
    clipped = samples(v1, 5)
    for s in clipped:
        assert s["k_roll"] == 20.0 and s["k_pitch"] == 20.0
        assert s["v_roll"] == pytest.approx(-20.0 * s["y_a_roll"], rel=1e-9, abs=1e-12)
    # adaptation back on: K moves again
    for name, value in (("SAC_K_MAX", "0"), ("SAC_GAMMA", "1000"), ("SAC_SIGMA", "0.001")):
        assert gcs("param", "set", name, value, stack=v1).returncode == 0
    moving = samples(v1, 8)
    assert len({s["k_roll"] for s in moving}) > 1
    assert param(v1, "SAC_GAMMA") == 1000.0


def test_refused_values_leave_the_old_one(v1):
    before = param(v1, "SAC_KP")
    for value, needle in (("nan", "'nan' is not finite"), ("abc", "'abc' is not a number"), ("-inf", "'-inf' is not"),
                          ("1e400", "'1e400' is not finite")):  # not a number at all: refused by the command line
        r = gcs("param", "set", "SAC_KP", value, stack=v1)
        assert r.returncode == 2 and needle in r.stderr, (value, r.stderr)
    for name, value, needle in (("SAC_KP", "1e9", "out of range"), ("SAC_KP", "-1", "out of range"),
                                ("CTL_DECOUPLE", "0.5", "not a whole number"),
                                ("SAC_KPP", "1", "unknown parameter 'SAC_KPP'; close matches: SAC_KP")):
        r = gcs("param", "set", name, value, stack=v1)
        assert r.returncode == 1, (name, value, r.stdout)
        assert needle in r.stderr
    assert param(v1, "SAC_KP") == before
    assert param(v1, "CTL_DECOUPLE") == 0
    r = gcs("setpoint", "--roll-deg", "90", stack=v1)
    assert r.returncode == 1 and "-0.8 to 0.8" in r.stderr


def test_malformed_requests_from_any_peer_are_refused_and_the_vehicle_flies_on(v1):
    """A raw zenoh peer, bypassing the GCS's checks: the autopilot checks again."""
    import zenoh

    from plumbing.zenoh_session import open_session

    before_kp = param(v1, "SAC_KP")
    refused0 = gcs_json("status", stack=v1)["requests_refused"]
    seq0 = samples(v1, 1, skip=0)[0]["seq"]
    bad = [
        (zk.param_set_key, b'{"schema":1,"op":"set","name":"SAC_KP","value":NaN}', "not finite"),
        (zk.param_set_key, b'{"schema":1,"op":"set","name":"SAC_KP","value":"3"}', "not a number"),
        (zk.param_set_key, b'{"schema":1,"op":"set","name":"SAC_KP","value":true}', "not a number"),
        (zk.param_set_key, b'{"schema":1,"op":"set","name":"SAC_KP","value":1e300}', "out of range"),
        (zk.param_set_key, b'{"schema":1,"op":"set","name":"NOPE","value":1}', "unknown parameter"),
        (zk.param_query_key, b'{"schema":1,"op":"drop"}', "op 'drop'"),
        (zk.param_query_key, b"\xff\xfe\xfd", "not UTF-8"),
        (zk.param_set_key, b'{"schema":1,"op":"set",', "not JSON"),
        (zk.param_query_key, b"[1,2,3]", "JSON list"),
        (zk.param_query_key, b'{"schema":2,"op":"list"}', "schema 2"),
        (zk.param_query_key, b'{"schema":1,"op":"set","name":"SAC_KP","value":1}',
         "send a set to vtav/<id>/param/set"),  # protocol 2: a write is never served on a read key
        (zk.command_key, b'{"schema":1,"command":"selfdestruct"}', "not known"),
        (zk.command_key, b'{"schema":1,"command":"controller","kind":"lqr"}', "kind 'lqr'"),
        (zk.setpoint_key, b'{"schema":1,"roll_rad":NaN}', "finite"),
        (zk.setpoint_key, b'{"schema":1,"pitch_rad":3}', "-0.8 to 0.8"),
    ]
    with open_session(connect=v1.endpoint) as s:
        for key_of, payload, needle in bad:
            replies = list(s.get(key_of("vtest1"), payload=payload, timeout=5.0))
            assert len(replies) == 1, payload
            assert replies[0].err is not None, payload
            body = json.loads(replies[0].err.payload.to_string())
            assert body["schema"] == 1 and body["ok"] is False and needle in body["error"], (payload, body)
        s.put(zk.setpoint_key("vtest1"), b'{"schema":1,"roll_rad":"up"}',
              encoding=zenoh.Encoding.APPLICATION_JSON)
    deadline = time.monotonic() + 5
    while gcs_json("status", stack=v1)["requests_refused"] < refused0 + len(bad) + 1:
        assert time.monotonic() < deadline, "the refused put was not counted"
        time.sleep(0.1)
    assert param(v1, "SAC_KP") == before_kp
    assert v1.ap.poll() is None
    after = samples(v1, 2, skip=0)
    assert after[-1]["seq"] > seq0
    assert after[-1]["ref_roll_rad"] == 0.0 and after[-1]["ref_pitch_rad"] == 0.0  # nothing bad applied


def test_commands_are_acknowledged_and_take_effect(v1):
    r = gcs("disarm", stack=v1)  # hovering: refused, and it keeps flying
    assert r.returncode == 1 and "refused: in flight; land first (vtav gcs land) or --force" in r.stderr
    assert gcs_json("status", stack=v1)["armed"] is True
    r = gcs("disarm", "--force", stack=v1)
    assert r.returncode == 0 and "vtest1: disarmed (forced)" in r.stdout
    # An operator's disarm sticks: the hover scenario's automatic arming does not undo it.
    assert "zenoh: disarm {'force': True} -> ok" in v1.log() and "forced disarm in the air" in v1.log()
    time.sleep(0.5)
    assert gcs_json("status", stack=v1)["armed"] is False
    assert all(s["armed"] is False for s in samples(v1, 3))
    r = gcs("arm", stack=v1)
    assert r.returncode == 0, r.stderr
    assert gcs_json("status", stack=v1)["armed"] is True
    assert gcs_json("controller", "pid", stack=v1)["result"] == "pid"
    t = samples(v1, 2)
    assert all(s["controller"] == "pid" and s["k_roll"] is None for s in t)
    assert gcs_json("controller", "sac", stack=v1)["result"] == "sac"
    res = gcs_json("setpoint", "--roll-deg", "2", "--pitch-deg", "-1", stack=v1)
    assert res["result"]["roll_rad"] == pytest.approx(math.radians(2))
    t = samples(v1, 2)
    assert all(s["ref_roll_rad"] == pytest.approx(math.radians(2)) for s in t)
    assert all(s["ref_pitch_rad"] == pytest.approx(math.radians(-1)) for s in t)
    assert gcs("setpoint", "--roll-deg", "0", "--pitch-deg", "0", stack=v1).returncode == 0
    assert "zenoh: controller {'kind': 'pid'} -> ok" in v1.log()  # applied at a step boundary, logged


def test_record_then_plot(v1, tmp_path):
    csv_path, jsonl_path, png = tmp_path / "tel.csv", tmp_path / "tel.jsonl", tmp_path / "tel.png"
    r = gcs("record", str(csv_path), "--duration", "1", stack=v1)
    assert r.returncode == 0, r.stderr
    lines = csv_path.read_text().splitlines()
    assert lines[0].split(",") == list(zk.TELEMETRY_NAMES)
    assert 20 <= len(lines) - 1 <= 80  # 50 Hz for 1 s
    r = gcs("record", str(jsonl_path), "--count", "5", stack=v1)
    assert r.returncode == 0, r.stderr
    assert [json.loads(x)["schema"] for x in jsonl_path.read_text().splitlines()] == [1] * 5
    r = gcs("plot", str(csv_path), "-o", str(png))
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_no_vehicle_is_a_clear_failure():
    nobody = f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"
    r = gcs("--connect", nobody, "arm")
    assert r.returncode == 3 and "no vehicle alive" in r.stderr
    r = gcs("--connect", nobody, "--vehicle", "vtest1", "param", "get", "SAC_KP", "--json")
    assert r.returncode == 3 and json.loads(r.stdout)["ok"] is False


# --- two vehicles ---------------------------------------------------------------------------------------

def test_two_vehicles_are_kept_apart(v1, v2):
    both = ["--connect", v1.endpoint, "--connect", v2.endpoint]
    rows = gcs_json(*both, "list")
    assert sorted(r["vehicle"] for r in rows) == ["vtest1", "vtest2"]
    assert all(r["status"]["vehicle"] == r["vehicle"] for r in rows)
    r = gcs(*both, "disarm")
    assert r.returncode == 3 and "choose one with --vehicle" in r.stderr
    kp1 = gcs_json(*both, "--vehicle", "vtest1", "param", "get", "SAC_KP")["value"]
    entry = gcs_json(*both, "--vehicle", "vtest2", "param", "set", "SAC_KP", "7.25")
    assert entry["value"] == 7.25
    assert gcs_json(*both, "--vehicle", "vtest2", "param", "get", "SAC_KP")["value"] == 7.25
    assert gcs_json(*both, "--vehicle", "vtest1", "param", "get", "SAC_KP")["value"] == kp1 != 7.25
    assert gcs(*both, "--vehicle", "vtest2", "controller", "pid").returncode == 0
    assert gcs_json(*both, "--vehicle", "vtest1", "status")["controller"] == "sac"
    assert {s["vehicle"] for s in samples(v2, 3)} == {"vtest2"}
    assert {s["controller"] for s in samples(v1, 3)} == {"sac"}


def test_a_stopped_vehicle_times_out_and_a_closed_one_vanishes(v1, v2):
    from gcs.client import Client, Timeout

    both = ["--connect", v1.endpoint, "--connect", v2.endpoint]
    with Client([v1.endpoint, v2.endpoint], vehicle="vtest2", timeout=1.0) as c:
        assert c.get_param("SAC_KP")["name"] == "SAC_KP"
        v2.ap.send_signal(signal.SIGSTOP)  # alive (its token stays) but answering nothing
        try:
            t0 = time.monotonic()
            with pytest.raises(Timeout, match="no reply within 1 s"):
                c.get_param("SAC_KP")
            assert time.monotonic() - t0 < 5
            r = gcs(*both, "--vehicle", "vtest2", "--timeout", "1", "arm")
        finally:
            v2.ap.send_signal(signal.SIGCONT)
    # a fresh session may not even finish its handshake with the stopped peer: timeout or not alive
    assert r.returncode in (3, 4) and ("no reply within 1 s" in r.stderr or "not alive" in r.stderr), r.stderr
    events: list[tuple[str, bool]] = []
    with Client([v1.endpoint, v2.endpoint]) as c:
        sub = c.watch_vehicles(lambda vid, alive: events.append((vid, alive)))
        deadline = time.monotonic() + 10
        while not {("vtest1", True), ("vtest2", True)} <= set(events):
            assert time.monotonic() < deadline, events
            time.sleep(0.05)
        v2.ap.send_signal(signal.SIGTERM)
        while ("vtest2", False) not in events:
            assert time.monotonic() < deadline, events
            time.sleep(0.05)
        sub.undeclare()
        assert v2.ap.wait(timeout=10) == 0
        assert c.vehicles() == ["vtest1"]
    assert ("vtest1", False) not in events
    assert [r["vehicle"] for r in gcs_json(*both, "list")] == ["vtest1"]
