"""Small scripted MAVLink peers over real UDP sockets, for testing one process against a known partner."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from protocols import channels as ch
from protocols.addresses import AUTOPILOT_COMPONENT_ID, SIMULATOR_COMPONENT_ID
from vtav.runner.run import free_udp_port  # noqa: F401  (the tests take it from here)

TRIM = math.sqrt(4.5 * 9.81 / 1.5)


class ScriptedAutopilot(threading.Thread):
    """Answers every HIL_SENSOR with a fixed command; ``script`` maps a step index to misbehaviour:
    'drop' (ignore the first copy), 'stall' (sleep 200 ms before answering), 'garbage' (send junk first),
    'nan' (send a NaN command first), 'silent' (stop answering from this step on), 'late' (after the reply,
    send a zero-thrust reply to the step 5 before, as a reordering network would)."""

    def __init__(self, port: int, script: dict | None = None, omega=(TRIM, TRIM, TRIM), system_id: int = 1,
                 timeout_s: float = 60.0) -> None:
        super().__init__(daemon=True)
        self.port, self.script, self.omega, self.timeout_s = port, dict(script or {}), omega, timeout_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=AUTOPILOT_COMPONENT_ID)
        self.bad = mavlink.MAVLink(None, srcSystem=system_id + 40, srcComponent=AUTOPILOT_COMPONENT_ID)
        self.steps: list[int] = []  # time_usec of every distinct sensor step answered
        self.copies: dict[int, int] = {}
        self.index: dict[int, int] = {}
        self._answered: set[int] = set()
        self.phases: list[int] = []
        self.session: int | None = None  # the simulator's session id, from its HEARTBEAT
        self.finished = False
        self.stop = False

    def _send(self, data: bytes) -> None:
        self.sock.sendto(data, ("127.0.0.1", self.port))

    def run(self) -> None:
        t0 = time.monotonic()
        controls = [w / ch.OMEGA_SCALE_RAD_S for w in self.omega] + [0.0] * 13
        hb = mavlink.MAVLink_heartbeat_message(15, 0, 0, 0, 3, 3).pack(self.mav)
        seen_any = False
        silent = False
        while not self.stop and not self.finished and time.monotonic() - t0 < self.timeout_s:
            if not seen_any:
                self._send(hb)
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            seen_any = True
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == SIMULATOR_COMPONENT_ID:
                    phase, self.session = ch.split_sim_mode(m.custom_mode)
                    self.phases.append(phase)
                    if phase == ch.PHASE_FINISHED:
                        self.finished = True
                if m.get_type() != "HIL_SENSOR":
                    continue
                t = m.time_usec
                n = self.copies.get(t, 0)
                self.copies[t] = n + 1
                if n == 0:
                    self.index[t] = len(self.index)
                k = self.index[t]
                what = self.script.get(k)
                if what == "silent" or silent:
                    silent = True
                    continue
                if what == "drop" and n == 0:
                    continue
                if what == "stall" and n == 0:
                    time.sleep(0.2)
                if what == "garbage" and n == 0:
                    self._send(b"\x00\xfd\x07garbage-that-is-not-mavlink")
                    frame = bytearray(mavlink.MAVLink_hil_actuator_controls_message(t, controls, 0, 1).pack(self.mav))
                    frame[-1] ^= 0xFF  # bad CRC
                    self._send(bytes(frame))
                    self._send(mavlink.MAVLink_hil_actuator_controls_message(t, [0.0] * 16, 0, 1).pack(self.bad))
                if what == "nan" and n == 0:
                    self._send(mavlink.MAVLink_hil_actuator_controls_message(t, [math.nan] * 16, 0, 1).pack(self.mav))
                if t not in self._answered:
                    self._answered.add(t)
                    self.steps.append(t)
                self._send(mavlink.MAVLink_hil_actuator_controls_message(t, controls, 128, 1).pack(self.mav))
                if what == "late" and n == 0 and t >= 5000:
                    self._send(mavlink.MAVLink_hil_actuator_controls_message(t - 5000, [0.0] * 16, 128, 1)
                               .pack(self.mav))


def write_scenario(path: Path, **over) -> Path:
    """A small, noise-free scenario for link tests."""
    sim = {"kinematics": "quaternion", "start_altitude_m": 100.0, "ground": False, "hold_s": 0.0,
           "duration": 1.0, "noise": False, "truth": True}
    sim.update(over)
    path.write_text(f"""
[simulator]
kinematics = "{sim['kinematics']}"
start_altitude_m = {sim['start_altitude_m']}
ground = {str(sim['ground']).lower()}
hold_s = {sim['hold_s']}
truth = {str(sim['truth']).lower()}
duration_s = {{ sac = {sim['duration']}, pid = {sim['duration']} }}
[simulator.initial]
roll_rad = 0.05
[simulator.sensors]
noise = {str(sim['noise']).lower()}
[simulator.realtime]
stale_timeout_s = 0.2
stale_action = "zero"
[autopilot]
estimator = "truth"
""")
    return path


def start_sim(scenario: Path, port: int, log_dir: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "simulator", "--scenario", str(scenario), "--listen",
                             f"udpin:127.0.0.1:{port}", "--log-dir", str(log_dir), "--wait", "20", "--give-up", "5",
                             *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


class ScriptedSimulator(threading.Thread):
    """Plays the simulator for one autopilot: waits for its heartbeat, then sends ``steps`` sensor steps of a
    level, still vehicle (with ground truth, so the truth estimator can run), collecting the replies.
    ``lockstep``: wait for each reply (resending after 50 ms); else pace at ``rate_hz`` and pause ``gap``
    = (step, seconds) once. ``garbage_at``: steps before which junk datagrams are sent."""

    def __init__(self, port: int, steps: int, lockstep: bool = True, rate_hz: float = 1000.0,
                 gap: tuple | None = None, garbage_at: tuple = (), resend_at: tuple = (), system_id: int = 1,
                 roll_rad: float = 0.0) -> None:
        super().__init__(daemon=True)
        self.port, self.n, self.lockstep, self.rate_hz = port, steps, lockstep, rate_hz
        self.gap, self.garbage_at, self.resend_at = gap, set(garbage_at), set(resend_at)
        self.roll_rad = roll_rad  # the attitude the ground truth reports
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=SIMULATOR_COMPONENT_ID)
        self.replies: list = []  # (wall time, time_usec, controls, mode, flags)
        self.peer = None
        self.error: str | None = None

    def _frames(self, k: int, phase: int) -> bytes:
        t = k * 1000
        frames = []
        if k in (1, 2) or k % 1000 == 0:
            frames.append(mavlink.MAVLink_heartbeat_message(0, 8, 0, phase, 4, 3).pack(self.mav))
        frames.append(mavlink.MAVLink_hil_sensor_message(t, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.21, 0.0, 0.42,
                                                         950.0, 0.0, 500.0, 15.0, 0x1FFF, 0).pack(self.mav))
        frames.append(mavlink.MAVLink_hil_state_message(t, self.roll_rad, 0.0, 0.0, 0.0, 0.0, 0.0, 473977420, 85455940,
                                                        500000, 0, 0, 0, 0, 0, -1000).pack(self.mav))
        frames.append(mavlink.MAVLink_hil_state_quaternion_message(
            t, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 473977420, 85455940, 500000, 0, 0, 0, 0, 0, 0, 0, -1000
        ).pack(self.mav))
        return b"".join(frames)

    def _collect(self, until: float, want_t: int | None) -> bool:
        while time.monotonic() < until:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            self.peer = self.peer or addr
            got = False
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                    self.replies.append((time.monotonic(), m.time_usec, list(m.controls), m.mode, m.flags))
                    got = got or m.time_usec == want_t
            if got:
                return True
        return False

    def run(self) -> None:
        t_end = time.monotonic() + 20.0
        while self.peer is None and time.monotonic() < t_end:
            try:
                _, self.peer = self.sock.recvfrom(65535)
            except TimeoutError:
                pass
        if self.peer is None:
            self.error = "no autopilot heartbeat"
            return
        t0 = time.monotonic()
        for k in range(1, self.n + 1):
            if k in self.garbage_at:
                self.sock.sendto(b"\xfd\x09\x00\x00\x00garbage!", self.peer)
                self.sock.sendto(bytes(range(256)), self.peer)
            data = self._frames(k, ch.PHASE_FLIGHT)
            self.sock.sendto(data, self.peer)
            if k in self.resend_at:
                self.sock.sendto(data, self.peer)  # a resend of the same step
            if self.lockstep:
                while not self._collect(time.monotonic() + 0.05, k * 1000):
                    if time.monotonic() > t_end + 40:
                        self.error = f"no reply to step {k}"
                        return
                    self.sock.sendto(data, self.peer)
            else:
                if self.gap and k == self.gap[0]:
                    self._collect(time.monotonic() + self.gap[1], None)
                    t0 += self.gap[1]
                self._collect(t0 + k / self.rate_hz, None)
        self._collect(time.monotonic() + 0.2, None)
        fin = mavlink.MAVLink_heartbeat_message(0, 8, 0, ch.PHASE_FINISHED, 4, 3).pack(self.mav)
        for _ in range(3):
            self.sock.sendto(fin, self.peer)


def start_autopilot(scenario: str, port: int, log_dir: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "autopilot", "--scenario", scenario, "--connect",
                             f"udpout:127.0.0.1:{port}", "--log-dir", str(log_dir), "--zenoh", "off",
                             "--gcs-link", "off", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
