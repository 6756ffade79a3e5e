"""The MAVLink ground-station link against running simulator/autopilot processes, with clients written by
others: pymavlink's ``mavutil`` and MAVProxy (from PyPI, driven through its command shell on a pipe).

Heartbeat and identity, a full parameter download, sets confirmed and refused by their echo, arm/disarm
acknowledged, unknown commands refused, streams at the requested rate (counted over a window), attitude
setpoints, a flood of hostile datagrams that leaves the control loop alone, and signing."""

from __future__ import annotations

import math
import os
import random
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from autopilot.links.mavlink_gcs import streams as gs
from autopilot.params import PARAMS
from protocols.frames import euler_to_quat, quat_to_euler
from tests.sitl.mavlink_gcs import (
    KEY,
    PASSPHRASE,
    M,
    command,
    connect,
    count,
    drain,
    param_set,
    seen,
    texts,
    wait_for,
    wait_text,
)
from tests.sitl.peers import free_udp_port

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
N_PARAMS = len(PARAMS)
class Stack:
    """An autopilot (and, unless ``sim=False``, a simulator) in real time, with its GCS link."""

    def __init__(self, logdir: Path, name: str, gcs_url: str, *ap_args: str, sim: bool = True) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        sim_port = free_udp_port()
        self.procs: list[subprocess.Popen] = []
        self.ap_log_path = logdir / f"{name}-autopilot.log"
        self._files = []
        common = ["--scenario", "hover", "--mode", "realtime"]
        if sim:
            f = open(logdir / f"{name}-simulator.log", "w")
            self._files.append(f)
            self.procs.append(subprocess.Popen(
                [PY, "-m", "simulator", *common, "--duration", "0", "--listen", f"udpin:127.0.0.1:{sim_port}",
                 "--wait", "60"], stdout=f, stderr=subprocess.STDOUT, env=env, cwd=REPO))
        f = open(self.ap_log_path, "w")
        self._files.append(f)
        self.ap = subprocess.Popen(
            [PY, "-m", "autopilot", *common, "--connect", f"udpout:127.0.0.1:{sim_port}", "--zenoh", "off",
             "--gcs-link", gcs_url, *ap_args], stdout=f, stderr=subprocess.STDOUT, env=env, cwd=REPO)
        self.procs.insert(0, self.ap)

    def log(self) -> str:
        return self.ap_log_path.read_text(errors="replace")

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        for f in self._files:
            f.close()


def test_display_mapping_and_wire_floats():
    assert [gs.fan_pwm(w) for w in (-1.0, 0.0, 5.0, 5.4249, 10.0, 25.0, float("nan"))] == [
        1000, 1000, 1500, 1542, 2000, 2000, 1000]  # omega / (Omega = 10 rad/s), clamped for display
    assert (gs.tilt_pwm(0.0), gs.tilt_pwm(math.pi / 2), gs.tilt_pwm(-3.0)) == (1500, 2000, 1000)
    assert gs.from_wire_float(gs.to_float32(0.1)) == 0.1  # what the user typed, not 0.10000000149
    assert gs.from_wire_float(gs.to_float32(5.4249)) == 5.4249
    assert gs.from_wire_float(900.0) == 900.0 and math.isnan(gs.from_wire_float(float("nan")))
    parts = gs.statustext(M.MAV_SEVERITY_INFO, "x" * 120, chunk_id=7)
    assert [len(p.text) for p in parts] == [50, 50, 20] and {p.id for p in parts} == {7}
    assert [p.chunk_seq for p in parts] == [0, 1, 2]
    assert len(gs.statustext(M.MAV_SEVERITY_INFO, "x" * 100, chunk_id=8)) == 3  # an empty chunk ends it


def test_in_process_link_answers_even_when_the_loop_does_not_apply(monkeypatch):
    """A real core and link in this process, no control loop: commands time out (FAILED), parameter sets
    beyond the outstanding bound are refused at once, and all are answered; then a stand-in loop applies."""
    from autopilot import config as apconfig
    from autopilot.core import Autopilot
    from autopilot.links.mavlink_gcs import link as gcs_link
    from autopilot.params import ParamStore
    from plumbing.scenarios import resolve_scenario

    core = Autopilot(apconfig.load(resolve_scenario("hover")), ParamStore(PARAMS), 1000.0, lockstep=False,
                     say=lambda s: None)
    monkeypatch.setattr(gcs_link, "COMMAND_TIMEOUT_S", 0.4)
    port = free_udp_port()
    link = gcs_link.GcsLink(core, None, url=f"udpout:127.0.0.1:{port}", system_id=1, say=lambda s: None)
    c = connect(f"udpin:127.0.0.1:{port}")
    try:
        hb = wait_for(c, "HEARTBEAT")
        assert hb.system_status == M.MAV_STATE_BOOT and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        t0 = time.monotonic()
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_FAILED and time.monotonic() - t0 > 0.35
        assert wait_text(c, "not applied within") is not None
        # each set is bound as it is submitted, on the link's thread (tens of ms in real time, more on a busy
        # host): a longer wait keeps the first sets outstanding until the last ones arrive
        monkeypatch.setattr(gcs_link, "COMMAND_TIMEOUT_S", 2.0)
        for i in range(gcs_link.MAX_OUTSTANDING + 4):
            c.mav.param_set_send(1, 1, b"SAC_KP", 6.0 + i, M.MAV_PARAM_TYPE_REAL32)
        echoes = []
        deadline = time.monotonic() + 10.0
        while len(echoes) < gcs_link.MAX_OUTSTANDING + 4 and time.monotonic() < deadline:
            m = wait_for(c, "PARAM_VALUE", lambda m: m.param_id == "SAC_KP", timeout=0.5)
            if m is not None:
                echoes.append(m.param_value)
        assert echoes == [5.0] * (gcs_link.MAX_OUTSTANDING + 4)  # every one answered, none applied
        assert wait_text(c, "too many requests") is not None
        # a stand-in for the control loop applies what is queued at its step boundaries
        stop = threading.Event()

        def loop():
            while not stop.is_set():
                core.process_commands(0.0)
                time.sleep(0.001)

        t = threading.Thread(target=loop, daemon=True)
        t.start()
        try:
            # the queue still held the sets that timed out: applied now, and each change is broadcast
            last = 6.0 + gcs_link.MAX_OUTSTANDING - 1
            assert wait_for(c, "PARAM_VALUE", lambda m: m.param_value == last) is not None
            assert core.params.get("SAC_KP") == last
            c.mav.param_set_send(1, 1, b"SAC_KP", 4.5, M.MAV_PARAM_TYPE_REAL32)
            assert wait_for(c, "PARAM_VALUE", lambda m: m.param_value == 4.5) is not None
            assert core.params.get("SAC_KP") == 4.5
        finally:
            stop.set()
            t.join(timeout=2)
    finally:
        c.close()
        link.close()
    assert link.stats.extra["handler_errors"] == 0


# --- the stack: one simulator/autopilot pair for the module ---------------------------------------------
@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    logdir = tmp_path_factory.mktemp("gcs-mavlink")
    port = free_udp_port()
    s = Stack(logdir, "main", f"udpout:127.0.0.1:{port}", "--log-dir", str(logdir / "main"))
    s.gcs_port = port
    s.tlog = logdir / "main" / "gcs.tlog"
    c = connect(f"udpin:127.0.0.1:{port}", wait_s=30.0)
    try:  # released and armed (the hover scenario arms itself once the estimator has aligned)
        hb = wait_for(c, "HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
                      and (m.custom_mode >> 8) & 0xFF == 2, timeout=30.0)
        assert hb is not None, f"the vehicle did not arm and fly:\n{s.log()[-3000:]}"
    finally:
        c.close()
    yield s
    s.stop()


@pytest.fixture
def gcs(stack):
    c = connect(f"udpin:127.0.0.1:{stack.gcs_port}")
    yield c
    c.close()


def test_heartbeat_and_autopilot_version(gcs):
    hb = wait_for(gcs, "HEARTBEAT")
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_TRICOPTER, M.MAV_AUTOPILOT_GENERIC)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status in (M.MAV_STATE_ACTIVE, M.MAV_STATE_CRITICAL)
    assert (hb.custom_mode >> 8) & 0xFF == 2  # simulator phase: flight
    ack = command(gcs, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (255, 190)
    av = wait_for(gcs, "AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.uid & 0xFF == 1 and av.uid >> 32 == 0x56544156  # 'VTAV' and the system id
    # the deprecated request is still answered (GCSs send it)
    assert command(gcs, 520, 1).result == M.MAV_RESULT_ACCEPTED
    assert wait_for(gcs, "AUTOPILOT_VERSION") is not None


def test_full_parameter_download_and_reads(gcs):
    gcs.mav.param_request_list_send(1, 1)
    got = {}
    deadline = time.monotonic() + 10.0
    while len(got) < N_PARAMS and time.monotonic() < deadline:
        m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
        if m is None:
            break
        assert m.param_count == N_PARAMS
        got[m.param_index] = m
    assert sorted(got) == list(range(N_PARAMS))
    for i, d in enumerate(PARAMS):
        m = got[i]
        assert m.param_id == d.name
        assert m.param_type == M.MAV_PARAM_TYPE_REAL32  # every one, the int ones as whole values
        if d.type == "int":
            assert m.param_value == math.floor(m.param_value) and d.min <= m.param_value <= d.max
    by_name = {m.param_id: m for m in got.values()}
    assert by_name["SAC_GAMMA"].param_value == 1000.0
    assert by_name["HGT_HOLD_EN"].param_value == 1.0  # the hover scenario's override
    assert by_name["FS_ATT_EN"].param_value == 1.0  # not 1.4e-45, nor 1065353216
    # read one by name and one by index
    gcs.mav.param_request_read_send(1, 1, b"SAC_KP", -1)
    m = wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == "SAC_KP")
    assert m is not None and m.param_index == 0 and m.param_value == 5.0
    idx = [d.name for d in PARAMS].index("FS_ACTION")
    gcs.mav.param_request_read_send(1, 1, b"", idx)
    m = wait_for(gcs, "PARAM_VALUE", lambda m: m.param_index == idx)
    assert m is not None and m.param_id == "FS_ACTION" and m.param_type == M.MAV_PARAM_TYPE_REAL32
    # an unknown name, and an index beyond the table: PARAM_ERROR DOES_NOT_EXIST, to the one who asked
    gcs.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    e = wait_for(gcs, "PARAM_ERROR", lambda m: m.param_id == "NO_SUCH_PARAM")
    assert e is not None and (e.error, e.param_index) == (M.MAV_PARAM_ERROR_DOES_NOT_EXIST, -1)
    assert (e.target_system, e.target_component) == (255, 190)
    gcs.mav.param_request_read_send(1, 1, b"", N_PARAMS)
    e = wait_for(gcs, "PARAM_ERROR", lambda m: m.param_index == N_PARAMS)
    assert e is not None and e.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST and e.param_id == ""


def set_answers(c, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32, timeout: float = 3.0) -> list:
    """Send a PARAM_SET; the PARAM_ERRORs and the PARAM_VALUE echo of ``name``, in the order they came."""
    drain(c)
    c.mav.param_set_send(1, 1, name.encode(), value, ptype)
    out = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.recv_match(type=["PARAM_ERROR", "PARAM_VALUE", "STATUSTEXT"], blocking=True, timeout=0.2)
        seen(c, m)
        if m is not None and m.get_type() != "STATUSTEXT" and m.param_id == name:
            out.append(m)
            if m.get_type() == "PARAM_VALUE":
                return out
    return out


def bytewise(n: int) -> float:
    """An int32 as a bytewise client puts it in the float field."""
    return struct.unpack("<f", struct.pack("<i", n))[0]


def test_param_set_is_confirmed_by_its_echo_and_a_refusal_is_a_param_error_then_the_old_value(gcs):
    real32 = M.MAV_PARAM_TYPE_REAL32
    try:
        m = param_set(gcs, "SAC_GAMMA", 900.0)
        assert m is not None and m.param_value == 900.0 and m.param_type == real32
        m = param_set(gcs, "SAC_SIGMA", 0.002)  # comes back as the very same float32
        assert m is not None and m.param_value == pytest.approx(0.002, rel=1e-7)
        # refused: PARAM_ERROR with the code first, then the echo of the value in force, and the reason
        for value in (1e6, float("nan")):
            got = set_answers(gcs, "SAC_GAMMA", value)
            assert [a.get_type() for a in got] == ["PARAM_ERROR", "PARAM_VALUE"], got
            assert got[0].error == M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
            assert (got[0].target_system, got[0].target_component) == (255, 190)
            assert got[1].param_value == 900.0
        t = wait_text(gcs, "SAC_GAMMA")
        assert t is not None and "out of range" in t
        # a value that does not bind with the rest: out of range too (docs/protocol.md says why)
        got = set_answers(gcs, "SAC_KP", 0.0)
        assert [(a.get_type(), getattr(a, "error", None)) for a in got] == [
            ("PARAM_ERROR", M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE), ("PARAM_VALUE", None)]
        assert got[1].param_value == 5.0 and wait_text(gcs, "bound of the adaptive gain") is not None
        # an estimator parameter in flight: the state forbids it
        got = set_answers(gcs, "EST_GPS_VEL_STD", 0.2)
        assert got[0].error == M.MAV_PARAM_ERROR_PERMISSION_DENIED and got[1].param_value == pytest.approx(0.1)
        # an int parameter in every encoding: REAL32, C-cast INT32, bytewise INT32; echoed as REAL32
        for value, ptype, want in ((1.0, real32, 1.0), (0.0, M.MAV_PARAM_TYPE_INT32, 0.0),
                                   (bytewise(1), M.MAV_PARAM_TYPE_INT32, 1.0),
                                   (bytewise(2), M.MAV_PARAM_TYPE_UINT8, 2.0)):
            got = set_answers(gcs, "FS_ACTION", value, ptype)
            assert [a.get_type() for a in got] == ["PARAM_VALUE"], (value, ptype, got)
            assert got[0].param_value == want and got[0].param_type == real32
        for value, ptype in ((0.5, real32), (bytewise(7), M.MAV_PARAM_TYPE_INT32)):  # a fraction; out of range
            got = set_answers(gcs, "FS_ACTION", value, ptype)
            assert got[0].error == M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE and got[1].param_value == 2.0, got
        got = set_answers(gcs, "FS_ACTION", 1.0, M.MAV_PARAM_TYPE_INT64)  # a 64-bit type is not read
        assert got[0].error == 6 and got[1].param_value == 2.0  # MAV_PARAM_ERROR_TYPE_UNSUPPORTED
        gcs.mav.param_request_read_send(1, 1, b"SAC_GAMMA", -1)
        assert wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == "SAC_GAMMA").param_value == 900.0
        # an unknown name: nothing to echo; PARAM_ERROR, and a STATUSTEXT says why
        got = set_answers(gcs, "NO_SUCH_PARAM", 1.0, timeout=1.0)
        assert [(a.get_type(), a.error) for a in got] == [("PARAM_ERROR", M.MAV_PARAM_ERROR_DOES_NOT_EXIST)]
        assert wait_text(gcs, "unknown parameter") is not None
    finally:
        param_set(gcs, "SAC_GAMMA", 1000.0)
        param_set(gcs, "SAC_SIGMA", 0.001)
        param_set(gcs, "FS_ACTION", 0.0)


def test_a_ping_request_is_answered_with_its_time_and_sequence(gcs):
    gcs.mav.ping_send(123456789, 42, 0, 0)  # target 0: a request
    r = wait_for(gcs, "PING", lambda m: m.seq == 42)
    assert r is not None and r.time_usec == 123456789 and (r.target_system, r.target_component) == (255, 190)
    assert r.get_srcSystem() == 1 and r.get_srcComponent() == 1
    gcs.mav.ping_send(5, 43, 1, 1)  # addressed to the vehicle: the answer to a ping of its own (it sends none)
    assert wait_for(gcs, "PING", lambda m: m.seq == 43, timeout=1.0) is None


def test_disarm_and_arm_are_acknowledged(gcs):
    # hovering: a plain disarm is refused with the reason, a forced one (param2 = 21196) disarms at once
    ack = command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack is not None and ack.result == M.MAV_RESULT_DENIED
    assert wait_text(gcs, "disarm refused: in flight; land first") is not None
    assert wait_for(gcs, "HEARTBEAT", timeout=2.5).base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    ack = command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    ack = command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # at once, in the air: it holds its height again
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    hb = wait_for(gcs, "HEARTBEAT", timeout=2.5)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    # a bad param1 is refused; an unknown command is unsupported; both are answered
    assert command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 2).result == M.MAV_RESULT_DENIED
    assert command(gcs, 31999, 1).result == M.MAV_RESULT_UNSUPPORTED
    assert command(gcs, M.MAV_CMD_REQUEST_MESSAGE, 12345).result == M.MAV_RESULT_DENIED


def test_streams_run_at_the_requested_rate(gcs):
    att, quat = M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    try:
        assert command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 40000).result == M.MAV_RESULT_ACCEPTED
        assert command(gcs, M.MAV_CMD_GET_MESSAGE_INTERVAL, att).result == M.MAV_RESULT_ACCEPTED
        assert wait_for(gcs, "MESSAGE_INTERVAL", lambda m: m.message_id == att).interval_us == 40000
        drain(gcs)
        n = count(gcs, 3.0)
        assert 0.7 < n.get("ATTITUDE", 0) / 75.0 < 1.3, n  # 25 Hz
        assert 0.7 < n.get("ATTITUDE_QUATERNION", 0) / 150.0 < 1.3, n  # default: TEL_RATE_HZ = 50 Hz
        assert 2 <= n.get("HEARTBEAT", 0) <= 4, n  # 1 Hz
        assert n.get("SYS_STATUS", 0) >= 3 and n.get("SERVO_OUTPUT_RAW", 0) >= 15, n
        assert command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 10000).result == M.MAV_RESULT_ACCEPTED
        assert command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, quat, -1).result == M.MAV_RESULT_ACCEPTED
        drain(gcs)
        n = count(gcs, 2.0)
        assert 0.7 < n.get("ATTITUDE", 0) / 200.0 < 1.3, n  # 100 Hz
        assert n.get("ATTITUDE_QUATERNION", 0) <= 1, n  # off
        # a message the link does not stream is refused
        assert command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SCALED_PRESSURE,
                       1e5).result == M.MAV_RESULT_DENIED
    finally:
        command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0)
        command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, quat, 0)
    # ATTITUDE and ATTITUDE_QUATERNION (both NED, built in the same tick) tell the same attitude
    pair = None
    deadline = time.monotonic() + 3.0
    last_att = None
    while pair is None and time.monotonic() < deadline:
        m = gcs.recv_match(type=["ATTITUDE", "ATTITUDE_QUATERNION"], blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "ATTITUDE":
            last_att = m
        elif last_att is not None and abs(m.time_boot_ms - last_att.time_boot_ms) <= 2:
            pair = (last_att, m)
    assert pair is not None, "no ATTITUDE / ATTITUDE_QUATERNION pair of one instant"
    a, q = pair
    assert math.sqrt(q.q1 ** 2 + q.q2 ** 2 + q.q3 ** 2 + q.q4 ** 2) == pytest.approx(1.0, abs=1e-4)
    roll, pitch, _ = quat_to_euler(q.q1, q.q2, q.q3, q.q4)
    assert roll == pytest.approx(a.roll, abs=0.02) and pitch == pytest.approx(a.pitch, abs=0.02)
    assert q.rollspeed == pytest.approx(a.rollspeed, abs=0.2)
    s = wait_for(gcs, "SERVO_OUTPUT_RAW")
    assert all(1000 <= v <= 2000 for v in (s.servo1_raw, s.servo2_raw, s.servo3_raw))
    assert (s.servo4_raw, s.servo5_raw, s.servo6_raw) == (1500, 1500, 0)  # tilts at 0 rad; unused


def test_set_attitude_target_moves_the_reference(gcs):
    tgt = M.MAVLINK_MSG_ID_ATTITUDE_TARGET

    def send(roll, pitch_ned):
        q = euler_to_quat(roll, pitch_ned, 0.3)  # yaw is not controlled and ignored
        gcs.mav.set_attitude_target_send(0, 1, 1, M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE, q, 0, 0, 0, 0)

    def reference(cond):
        m = wait_for(gcs, "ATTITUDE_TARGET", lambda m: cond(quat_to_euler(*m.q)), timeout=3.0)
        return None if m is None else quat_to_euler(*m.q)

    assert command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, tgt, 50000).result == M.MAV_RESULT_ACCEPTED
    try:
        send(0.05, -0.03)
        r = reference(lambda e: abs(e[0] - 0.05) < 1e-3)
        assert r is not None and r[1] == pytest.approx(-0.03, abs=1e-3)
        send(1.2, 0.0)  # beyond the accepted +-0.8 rad: refused, the reference stays
        assert wait_text(gcs, "roll_rad") is not None
        assert reference(lambda e: True)[0] == pytest.approx(0.05, abs=1e-3)
    finally:
        send(0.0, 0.0)
        assert reference(lambda e: abs(e[0]) < 1e-4 and abs(e[1]) < 1e-4) is not None
        command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, tgt, -1)


def test_a_set_mode_the_vehicle_has_not_is_denied_with_the_accepted_ones(gcs):
    """MAV_CMD_DO_SET_MODE takes PX4's main/sub modes (as MAVSDK sends them; the offboard path is in
    tests/sitl/test_mavsdk.py); MAVProxy's ArduCopter numbers and a base mode without the custom flag are
    denied, saying why."""
    drain(gcs)
    ack = command(gcs, M.MAV_CMD_DO_SET_MODE, 1, 9, 0)  # MAVProxy's LAND of ArduCopter: not a mode here
    assert ack.result == M.MAV_RESULT_DENIED
    assert wait_text(gcs, "set mode refused: main mode 9 ") is not None, texts(gcs)
    ack = command(gcs, M.MAV_CMD_DO_SET_MODE, 0, 6, 0)
    assert ack.result == M.MAV_RESULT_DENIED
    assert wait_text(gcs, "set mode refused: param1 0.0 must") is not None, texts(gcs)
    hb = wait_for(gcs, "HEARTBEAT")
    assert (hb.custom_mode >> 16) & 0xFF != 6  # not in offboard


def mavlogdump(tlog: Path, types: str) -> list[str]:
    """What pymavlink's mavlogdump.py prints of ``types`` in ``tlog``, each line without its time stamp."""
    script = shutil.which("mavlogdump.py") or str(Path(PY).parent / "mavlogdump.py")
    out = subprocess.run([PY, script, "--types", types, str(tlog)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    return [line.split(": ", 1)[1] for line in out.stdout.splitlines() if ": " in line]


def test_the_ground_station_traffic_is_recorded_both_ways_in_gcs_tlog(gcs, stack):
    sent = [wait_for(gcs, "ATTITUDE") for _ in range(5)]
    assert all(m is not None for m in sent)
    assert set_answers(gcs, "SAC_GAMMA", 1e6)[0].get_type() == "PARAM_ERROR"  # in, and its answers out
    time.sleep(1.5)  # the tlog is flushed at least every second
    lines = mavlogdump(stack.tlog, "ATTITUDE,PARAM_SET,PARAM_ERROR,PARAM_VALUE")
    assert all(str(m) in lines for m in sent), "the attitude the client received is not in gcs.tlog"
    assert any(line.startswith("PARAM_SET {target_system : 1, target_component : 1, param_id : SAC_GAMMA, "
                               "param_value : 1000000.0") for line in lines)
    assert any(line.startswith("PARAM_ERROR {target_system : 255, target_component : 190, param_id : SAC_GAMMA, "
                               "param_index : -1, error : 2}") for line in lines)
    assert any(line.startswith("PARAM_VALUE {param_id : SAC_GAMMA, param_value : 1000.0, param_type : 9")
               for line in lines)


def _hostile(rng: random.Random, i: int) -> bytes:
    """Junk, broken frames, and well-formed frames with hostile contents."""
    mav = mavutil.mavlink.MAVLink(None, srcSystem=rng.randint(1, 255), srcComponent=rng.randint(0, 255))
    k = i % 8
    if k == 0:
        return os.urandom(rng.randint(1, 280))
    if k == 1:
        return b"\xfd" + os.urandom(rng.randint(0, 280))
    if k == 2:
        f = bytearray(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))
        f[-1] ^= 0x5A  # bad CRC
        return bytes(f)
    if k == 3:
        return M.MAVLink_param_request_list_message(1, 1).pack(mav)[: rng.randint(1, 10)]  # truncated
    if k == 4:
        return M.MAVLink_param_set_message(1, 1, os.urandom(16), float("nan"), 9).pack(mav)
    if k == 5:
        return M.MAVLink_command_long_message(1, 1, rng.choice([400, 511, 512, 510]), 0, float("nan"),
                                              float("inf"), 0, 0, 0, 0, 0).pack(mav)
    if k == 6:
        return M.MAVLink_set_attitude_target_message(0, 1, 1, 0, [float("nan")] * 4, 0, 0, 0, 0).pack(mav)
    return M.MAVLink_param_request_read_message(7, 1, b"SAC_KP", 3).pack(mav)  # for another system


def _flood(target, n: int, rng: random.Random, c) -> dict:
    """Send ``n`` hostile datagrams (paced a little, about 5000/s); count what the client gets meanwhile."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    seen: dict[str, int] = {}
    texts = []
    try:
        for i in range(n):
            s.sendto(_hostile(rng, i), target)
            if i % 100 == 99:
                time.sleep(0.02)
                while (m := c.recv_match(blocking=False)) is not None:
                    seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
                    if m.get_type() == "STATUSTEXT":
                        texts.append(m.text)
    finally:
        s.close()
    seen["texts"] = texts
    return seen


def _status(c):
    drain(c)
    return wait_for(c, "SYS_STATUS", timeout=3.0)


def test_a_flood_of_hostile_datagrams_leaves_the_control_loop_alone(gcs):
    autopilot = next(iter(gcs.clients))  # the autopilot's GCS socket (it sends from there)
    rng = random.Random(11)
    n = 2500
    # the same flood at a port nobody listens on: what the flood itself costs this 2-core machine
    a = _status(gcs)
    t0 = time.monotonic()
    _flood(("127.0.0.1", free_udp_port()), n, rng, gcs)
    control_s = time.monotonic() - t0
    b = _status(gcs)
    t0 = time.monotonic()
    seen = _flood(autopilot, n, rng, gcs)
    flood_s = time.monotonic() - t0
    c = _status(gcs)
    assert a is not None and b is not None and c is not None
    # every broken datagram was counted (robust parsing may count one several times); the well-formed
    # hostile ones are refused one level up and counted there (see the shutdown test)
    assert c.errors_comm - b.errors_comm >= n // 2 or c.errors_comm == 65535, (b.errors_comm, c.errors_comm)
    assert c.drop_rate_comm > 0
    # the link kept streaming while flooded (its thread's CPU per tick is bounded: see the shutdown test)
    assert seen.get("HEARTBEAT", 0) >= int(flood_s) - 1 and seen.get("ATTITUDE", 0) >= 10 * flood_s, seen
    # and the control loop kept stepping on sensor data (late samples here are this busy machine's, the
    # same flood at a dead port costs as much: printed for the record, not judged)
    assert c.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    print(f"late samples: {b.errors_count1 - a.errors_count1} in {control_s:.2f} s of flood at a dead port, "
          f"{c.errors_count1 - b.errors_count1} in {flood_s:.2f} s of flood at the autopilot")
    # and it still answers (a ground station resends a request that got no answer, as here: up to 3 times)
    for _ in range(3):
        gcs.mav.param_request_read_send(1, 1, b"SAC_GAMMA", -1)
        if wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == "SAC_GAMMA", timeout=2.0) is not None:
            break
    else:
        raise AssertionError("no answer to 3 PARAM_REQUEST_READ after the flood")


# --- MAVProxy ------------------------------------------------------------------------------------------
class Shell:
    """MAVProxy's command shell on a pipe: send a line, wait for a pattern in what it prints."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("MAVLINK20", None)  # MAVProxy as a user starts it (it detects MAVLink 2 by itself)
        self.p = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, bufsize=1, env=env, cwd=cwd)
        self.lines: list[str] = []
        self.cv = threading.Condition()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            with self.cv:
                self.lines.append(line.rstrip("\n"))
                self.cv.notify_all()

    def send(self, line: str) -> int:
        with self.cv:
            mark = len(self.lines)
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()
        return mark

    def expect(self, pattern: str, since: int = 0, timeout: float = 10.0) -> re.Match:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self.cv:
            while True:
                for line in self.lines[since:]:
                    if m := rx.search(line):
                        return m
                left = deadline - time.monotonic()
                if left <= 0 or self.p.poll() is not None:
                    raise AssertionError(f"MAVProxy did not print {pattern!r}; it printed:\n"
                                         + "\n".join(self.lines[-60:]))
                self.cv.wait(min(left, 0.2))

    def close(self) -> None:
        if self.p.poll() is None:
            try:
                self.p.stdin.close()
            except OSError:
                pass
            try:
                self.p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.p.terminate()
                try:
                    self.p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.p.kill()
                    self.p.wait(timeout=5)


def mavproxy_command() -> list[str]:
    script = shutil.which("mavproxy.py") or str(Path(PY).parent / "mavproxy.py")
    if not Path(script).exists():
        pytest.skip("MAVProxy is not installed (pip install mavproxy)")
    return [PY, script]


def test_mavproxy_downloads_sets_and_arms(stack, tmp_path):
    cmd = mavproxy_command() + [f"--master=udpin:127.0.0.1:{stack.gcs_port}", "--no-state"]
    sh = Shell(cmd, tmp_path)
    try:
        sh.expect(r"Detected vehicle 1:1", timeout=30)
        sh.expect(r"^ARMED$", timeout=10)
        n = int(sh.expect(r"Received (\d+) parameters", timeout=30).group(1))
        assert n == N_PARAMS
        mark = sh.send("param watch SAC_GAMMA")
        sh.send("param set SAC_GAMMA 900")
        sh.expect(r"> SAC_GAMMA=900\.0+$", since=mark)  # the echo MAVProxy waited for
        mark = sh.send("param show SAC_GAMMA")
        sh.expect(r"SAC_GAMMA\s+900(\.0*)?\b", since=mark)
        mark = sh.send("param set SAC_GAMMA 1000000")
        sh.expect(r"AP: SAC_GAMMA: 1e6 is out of range", since=mark)
        sh.expect(r"Failed to set SAC_GAMMA to 1000000 \(invalid returned value 900\.0\)", since=mark, timeout=15)
        # integer parameters: whole values, shown and set as such
        mark = sh.send("param show FS_ATT_EN")
        sh.expect(r"FS_ATT_EN\s+1(\.0*)?$", since=mark)
        mark = sh.send("param show CTL_TYPE")
        sh.expect(r"CTL_TYPE\s+0(\.0*)?$", since=mark)
        sh.send("param watch FS_ACTION")
        mark = sh.send("param set FS_ACTION 1")
        sh.expect(r"> FS_ACTION=1\.0+$", since=mark)
        mark = sh.send("param show FS_ACTION")
        sh.expect(r"FS_ACTION\s+1(\.0*)?$", since=mark)
        mark = sh.send("param set FS_ACTION 0.5")
        sh.expect(r"AP: FS_ACTION: 0\.5 is not a whole number", since=mark)
        sh.expect(r"Failed to set FS_ACTION to 0\.5 \(invalid returned value 1\.0\)", since=mark, timeout=15)
        mark = sh.send("param set FS_ACTION 0")
        sh.expect(r"> FS_ACTION=0\.0+$", since=mark)
        mark = sh.send("disarm")  # hovering: refused; MAVProxy's forced disarm sends param2 = 21196
        sh.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: DENIED", since=mark)
        mark = sh.send("disarm force")
        sh.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", since=mark)
        mark = sh.send("arm throttle")
        sh.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", since=mark)
        mark = sh.send("param set SAC_GAMMA 1000")
        sh.expect(r"> SAC_GAMMA=1000\.0+$", since=mark)
        # the position and the mode: a plain number (PX4's layout), never an ArduCopter mode's name
        mark = sh.send("status GLOBAL_POSITION_INT")
        m = sh.expect(r"GLOBAL_POSITION_INT \{.*lat : (-?\d+), lon : (-?\d+), alt : (-?\d+), relative_alt : (-?\d+)",
                      since=mark)
        assert int(m.group(1)) != 0 and int(m.group(4)) > 500  # hovering, metres above home (in mm)
        mark = sh.send("status HEARTBEAT")
        mode = int(sh.expect(r"HEARTBEAT \{.*custom_mode : (\d+)", since=mark).group(1))
        assert (mode >> 16) & 0xFF in (2, 3, 4)  # ALTCTL/POSCTL (the operator's attitude), AUTO (a landing)
        mark = sh.send("mode")
        sh.expect(r"Available modes:", since=mark)
        assert not [line for line in sh.lines if re.search(r"^Mode [A-Z]", line)], sh.lines[-40:]
        assert not [line for line in sh.lines if "fence breach" in line or "Traceback" in line
                    or "rror" in line]
    finally:
        sh.close()


def test_shutdown_reports_the_link_counters(stack):
    stack.stop()
    log = stack.log()
    m = re.search(r"MAVLink GCS link closed: (\d+) messages in.*refused (\d+) \(.*\); (.*)$", log, re.M)
    assert m is not None, log[-2000:]
    extra = {k: int(v) for k, v in (item.rsplit(" ", 1) for item in m.group(3).split(", "))}
    # the flood, every datagram counted: broken frames as refused, well-formed hostile ones one level up
    # (refused commands, unknown parameters, bad setpoints, not for us), or dropped unread as rate-limited
    kinds = ("rate_limited", "not_for_us", "commands_refused", "param_unknown", "setpoints_refused")
    assert int(m.group(2)) + sum(extra[k] for k in kinds) >= 2500
    assert all(extra[k] > 0 for k in kinds[1:]), extra
    assert extra["handler_errors"] == 0 and extra["stream_errors"] == 0  # nothing ever raised
    # a tick of the link thread does not run long: under 5 ms of CPU (CPython's GIL switch interval), so
    # the control loop never waits on it longer than on any other thread (a rare garbage collection that
    # lands in a tick may take longer: allowed in 0.2 % of them, or twice); a tick that binds a parameter set
    # (the stability limits of K, tens of ms, most of it in LAPACK without the GIL) may too
    assert extra["ticks"] > 1000 and 0 < extra["tick_cpu_max_us"], extra
    assert extra["ticks_over_5ms"] <= max(2, extra["ticks"] // 500) + extra["param_sets"], extra


# --- signing -------------------------------------------------------------------------------------------
def test_signing_serves_the_signed_client_and_refuses_the_rest(tmp_path):
    keyfile = tmp_path / "key.bin"
    keyfile.write_bytes(KEY)
    port = free_udp_port()
    st = Stack(tmp_path, "signed", f"udpin:127.0.0.1:{port}", "--signing-key", str(keyfile), sim=False)
    clients = []
    try:
        url = f"udpout:127.0.0.1:{port}"
        deadline = time.monotonic() + 20
        while "MAVLink GCS link" not in st.log() and time.monotonic() < deadline:
            time.sleep(0.1)
        # an unsigned client and one with the wrong key: refused, so never become the peer, get nothing
        for key, comp in ((None, 191), (bytes(range(1, 33)), 192)):
            c = connect(url, key=key, component=comp)
            clients.append(c)
            for _ in range(5):
                c.mav.heartbeat_send(6, 8, 0, 0, 0)
                c.mav.param_request_read_send(1, 1, b"SAC_KP", -1)
        time.sleep(1.5)
        for c in clients:
            assert count(c, 0.3) == {}, "a refused client was answered"
        signed = connect(url, key=KEY, component=193)
        clients.append(signed)
        signed.mav.heartbeat_send(6, 8, 0, 0, 0)
        hb = wait_for(signed, "HEARTBEAT", timeout=3.0)
        assert hb is not None and hb._signed  # signed, and the signature checked with our key
        signed.mav.param_request_read_send(1, 1, b"SAC_KP", -1)
        p = wait_for(signed, "PARAM_VALUE", lambda m: m.param_id == "SAC_KP")
        assert p is not None and p._signed and p.param_value == 5.0
        # no simulator: arming is refused until sensor data arrives, and says why
        ack = command(signed, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        t = wait_text(signed, "arming refused")
        assert t is not None and "sensors" in t
        s = wait_for(signed, "SYS_STATUS", timeout=3.0)
        assert s.errors_comm >= 20  # the refused frames, counted
        for c in clients[:2]:
            assert count(c, 0.2) == {}
        # MAVProxy with the same key (its `signing key` command) is served too
        if shutil.which("mavproxy.py") or (Path(PY).parent / "mavproxy.py").exists():
            sh = Shell(mavproxy_command() + [f"--master={url}", "--no-state", "--mav20"], tmp_path)
            try:
                mark = sh.send(f"signing key {PASSPHRASE}")
                sh.expect(r"Setup signing key", since=mark)
                sh.expect(r"Detected vehicle 1:1", timeout=20)
                assert int(sh.expect(r"Received (\d+) parameters", timeout=30).group(1)) == N_PARAMS
            finally:
                sh.close()
    finally:
        for c in clients:
            c.close()
        st.stop()
    m = re.search(r"MAVLink GCS link closed: .*unsigned (\d+)\)", st.log())
    assert m is not None and int(m.group(1)) >= 20, st.log()[-2000:]
