"""The simulator's physics and the autopilot's loop in one process, in lockstep, with no sockets between them:
the golden core test's bench (tests/golden/test_golden_core.py).

The simulator side is :class:`simulator.world.World`, stepped as ``Simulator.run_lockstep`` steps it (frames of
step k, the reply to them, the log row of step k-1, the integration); its frames are built by
``protocols.hil`` as the simulator process builds them and decoded by pymavlink, so the autopilot's
:class:`~autopilot.loop.ControlLoop` takes in what it takes in from the real link. The wall-clock parts of
the process shell are left out: the 1 Hz HEARTBEAT (the phase is announced at each change, as in lockstep),
resends, the session id (fixed). The autopilot side is built as ``autopilot/app.py`` builds it (the scenario's
parameters with the run's controller and estimator as session values). A ground station, when asked for, is
the real :class:`~autopilot.links.mavlink_gcs.link.GcsLink` on a loopback socket, ticked from here (not its thread)
at fixed steps, so what reaches the core and when is the same on every run.
"""

from __future__ import annotations

import select
import socket
import struct
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w
from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink

from autopilot import config as apconfig
from autopilot.core import Autopilot
from autopilot.flightlog import COLUMNS as AP_COLUMNS
from autopilot.loop import ControlLoop
from autopilot.params import PARAMS, ParamStore
from autopilot.params.binding import bind
from autopilot.params.saved import start_values
from plumbing.scenarios import resolve_scenario
from protocols import channels as ch
from protocols import hil
from protocols.addresses import AUTOPILOT_COMPONENT_ID, SIMULATOR_COMPONENT_ID
from protocols.kinds import ControllerKind, EstimatorMode
from protocols.mavlink_link import decode_hot
from simulator import config as simconfig
from simulator.config import LOG_COLUMNS as SIM_COLUMNS
from simulator.world import StopRun, World

SYSTEM_ID = 1
SESSION = 0x1234  # the simulator's session id (a random one per process in the simulator)
GCS_SYSTEM, GCS_COMPONENT = 255, 190
GCS_TICK_STEPS = 10  # the ground-station link is ticked every this many steps (its thread: every <= 10 ms)
#: What is kept of what the ground station receives: the answers to what it asked and the texts (the streams
#: are paced by the wall clock and are left out)
GCS_KEPT = ("COMMAND_ACK", "PARAM_VALUE", "PARAM_ERROR", "STATUSTEXT")
#: One reply to the simulator: the 16 controls, the mode and the flags of HIL_ACTUATOR_CONTROLS
CONTROL_COLUMNS = [f"control{i}" for i in range(ch.N_CONTROLS)] + ["mode", "flags"]


class Rows:
    """What a log needs of the column log: a row to fill and ``write``; every row kept in memory."""

    def __init__(self, ncols: int) -> None:
        self.row = np.zeros(ncols)
        self.rows: list[np.ndarray] = []

    def write(self, row=None) -> None:
        self.rows.append((self.row if row is None else np.asarray(row, dtype=float)).copy())

    def array(self, ncols: int) -> np.ndarray:
        return np.array(self.rows, dtype=float).reshape(-1, ncols)


_HDR = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class Wire:
    """One end of the simulator link, in memory: frames made as the real link makes them (the per-step ones
    from their packed payload, the rest by pymavlink), and what is sent kept for the other end to decode."""

    signing = False
    tlog = None
    skip_ids = frozenset()  # what the receiving end does not decode (set by the loop, as on a link)

    def __init__(self, component: int) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=component)
        self.sent: list[bytes] = []

    def frame(self, msg_id: int, crc_extra: bytes, payload: bytes) -> bytes:
        payload = payload.rstrip(b"\x00") or b"\x00"  # MAVLink 2 truncates trailing zero bytes
        mav = self.mav
        body = _HDR.pack(0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF,
                         msg_id >> 16) + payload
        mav.seq = (mav.seq + 1) & 255
        return body + _CRC.pack(mcrf4xx(body[1:] + crc_extra))

    def pack(self, msg) -> bytes:
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame

    def send_bytes(self, data: bytes) -> bool:
        self.sent.append(bytes(data))
        return True

    def log_sent(self, frames) -> None:  # no tlog
        pass

    def send(self, *msgs) -> bytes:
        data = b"".join(self.pack(m) for m in msgs)
        self.send_bytes(data)
        return data


def decode(mav, data: bytes, skip: frozenset = frozenset()) -> list:
    """The messages of one datagram of whole MAVLink 2 frames, as the real link decodes them (the message ids
    in ``skip``, the receiver's ``skip_ids``, not even decoded)."""
    out, i = [], 0
    while i < len(data):
        end = i + data[i + 1] + 12
        if skip and (data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)) in skip:
            i = end
            continue
        m = decode_hot(data[i:end]) or mav.decode(bytearray(data[i:end]))
        m._type = m.get_type()
        out.append(m)
        i = end
    return out


@dataclass
class Episode:
    """A scenario of ``vtav/scenarios`` with changes (``changes``: dotted keys of its TOML), flown for
    ``flight_s`` after the hold, with ``script``: (t_s after release, what) where what is ``("gcs", message)``
    (a MAVLink message from the ground station), ``("core", kind, args)`` (a command submitted in process as
    zenoh and the CLI do) or a callable of the bench."""

    name: str
    scenario: str
    flight_s: float
    controller: str | None = None
    estimator: str | None = None
    changes: dict = field(default_factory=dict)
    script: tuple = ()
    seed: int = 1
    gcs: bool = False
    #: what the episode is for: each must appear in what the autopilot said (checked, so that a regeneration
    #: cannot quietly lose it)
    reaches: tuple = ()


def scenario_file(ep: Episode, directory: Path) -> Path:
    data = tomllib.loads(resolve_scenario(ep.scenario).read_text())
    data.pop("expect", None)
    for key, value in ep.changes.items():
        *parents, last = key.split(".")
        d = data
        for p in parents:
            d = d.setdefault(p, {})
        d[last] = value
    path = directory / f"{ep.name}.toml"
    path.write_text(tomli_w.dumps(data))
    return path


@dataclass
class Result:
    simulator: np.ndarray
    autopilot: np.ndarray
    controls: np.ndarray
    said: list
    gcs: list
    commands: list
    steps: int


class Bench:
    """One episode: the world, the core, its loop and (``ep.gcs``) a ground station."""

    def __init__(self, ep: Episode, directory: Path) -> None:
        path = scenario_file(ep, directory)
        sim_cfg = simconfig.load(path)
        cfg = apconfig.load(path)
        controller = ControllerKind(ep.controller or cfg.controller)
        estimator = EstimatorMode(ep.estimator or cfg.estimator)
        sim_cfg.truth = estimator == EstimatorMode.TRUTH  # run.py: --no-truth unless the truth is flown
        run = sim_cfg.run_settings
        self.said: list[str] = []
        say = self.said.append
        # as autopilot/app.py: the run's controller and estimator are session values over the scenario's
        cfg.controller, cfg.estimator = controller, estimator
        session = {"CTL_TYPE": controller.code, "EST_MODE": estimator.code}
        start = start_values(cfg.params, None, session,
                             lambda v: bind(v, rate_hz=run.rate_hz, delay_samples=0, kinematics=run.kinematics))
        params = ParamStore(PARAMS)
        params.apply_overrides(start.values, source="start")
        self.core = Autopilot(cfg, params, run.rate_hz, lockstep=True, kinematics=run.kinematics, home=run.home,
                              ground=run.ground, say=say)
        self.sim_log = Rows(len(SIM_COLUMNS))
        self.world = World(sim_cfg, duration_s=ep.flight_s, seed=ep.seed, log=self.sim_log,
                           say=lambda s: say(f"[sim] {s}"))
        self.ap_log = Rows(len(AP_COLUMNS))
        self.to_ap, self.to_sim = Wire(SIMULATOR_COMPONENT_ID), Wire(AUTOPILOT_COMPONENT_ID)
        self.loop = ControlLoop(self.core, self.to_sim, log=self.ap_log, say=say)
        self.ap_mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=AUTOPILOT_COMPONENT_ID)
        self.sim_mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=SIMULATOR_COMPONENT_ID)
        self.clamp = hil.ClampCounter()
        self.controls: list[list[float]] = []
        self.script = sorted(ep.script, key=lambda s: s[0])
        self.gcs = self.gcs_sock = None
        self.gcs_got: list[dict] = []
        self.gcs_said: list[str] = []  # the link's own words (its port, its counters): not compared
        if ep.gcs:
            from autopilot.links.mavlink_gcs.link import GcsLink

            self.gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.gcs_sock.bind(("127.0.0.1", 0))
            self.gcs_sock.setblocking(False)
            self.gcs = GcsLink(self.core, self.loop, url=f"udpout:127.0.0.1:{self.gcs_sock.getsockname()[1]}",
                               system_id=SYSTEM_ID, say=self.gcs_said.append, start=False)
            self.gcs_mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
            self.gcs_rx = mavlink.MAVLink(None)
            self.gcs_rx.robust_parsing = True

    # --- the ground station ----------------------------------------------------------------------------
    def gcs_send(self, msg) -> None:
        self.gcs_sock.sendto(msg.pack(self.gcs_mav), self.gcs.link.local_address)
        ready, _, _ = select.select([self.gcs.link.sock], [], [], 2.0)  # loopback: there at once, but be sure
        assert ready, "the ground station's datagram did not arrive"
        self.gcs_tick()

    def gcs_tick(self) -> None:
        self.gcs.tick(wait=False)
        while True:
            try:
                data = self.gcs_sock.recv(65535)
            except BlockingIOError:
                return
            for m in self.gcs_rx.parse_buffer(bytearray(data)) or []:
                t = m.get_type()
                if t in GCS_KEPT:
                    d = m.to_dict()
                    if t == "STATUSTEXT":  # its chunk id counts the link's texts: kept, it is deterministic too
                        d["text"] = d["text"].rstrip("\x00")
                    self.gcs_got.append(d)

    # --- the script --------------------------------------------------------------------------------------
    def _due(self) -> None:
        w = self.world
        if w.phase != ch.PHASE_FLIGHT:
            return
        t = w.run_time_s()
        while self.script and self.script[0][0] <= t + 1e-9:
            _, what, *rest = self.script.pop(0)
            if callable(what):
                what(self)
            elif what == "gcs":
                self.gcs_send(rest[0](self) if callable(rest[0]) else rest[0])
            elif what == "core":
                kind, args = rest
                self.core.submit(kind, source="golden", **args)
            else:
                raise ValueError(f"unknown script entry {what!r}")

    # --- stepping, as Simulator.run_lockstep ---------------------------------------------------------------
    def frames(self) -> bytes:
        w, link = self.world, self.to_ap
        w.fault_boundary()
        t_us, acc, gyro, mag, pressure, pressure_alt, temperature, gps, truth, battery, fields = w.readings()
        out = []
        if w.phase_epoch != self._announced:
            self._announced = w.phase_epoch
            out.append(link.pack(hil.simulator_heartbeat(ch.sim_mode(w.phase, SESSION))))
        out.append(hil.hil_sensor_frame(link, t_us, acc, gyro, mag, pressure, pressure_alt, temperature, fields))
        if gps is not None:
            lat, lon, alt, vel = gps
            out.append(link.pack(hil.hil_gps(t_us, lat, lon, alt, vel, self.clamp)))
        if truth is not None:
            quat, rates, lat, lon, alt, vel, euler = truth
            out.append(hil.hil_state_quaternion_frame(link, t_us, quat, rates, lat, lon, alt, vel, acc, self.clamp))
            if euler is not None:
                out.append(hil.hil_state_frame(link, t_us, euler, rates, lat, lon, alt, vel, acc, self.clamp))
        if battery is not None:
            out.append(link.pack(hil.battery_status(battery.voltage_v, battery.current_a, battery.consumed_ah,
                                                    battery.energy_j, battery.charge, self.clamp,
                                                    empty=battery.empty)))
        return b"".join(out)

    def run(self) -> Result:
        w = self.world
        w.timeline.lockstep = True
        w.start()
        self._announced = 0
        pending = None
        step = 0
        try:
            while True:
                self._due()
                datagram = self.frames()
                t_us = w.k * w.dt_us
                if pending is not None:
                    w.log_row(pending)
                    pending = None
                self.to_sim.sent.clear()
                self.loop.handle(decode(self.ap_mav, datagram, self.to_sim.skip_ids))
                replies = [m for data in self.to_sim.sent for m in decode(self.sim_mav, data)
                           if m._type == "HIL_ACTUATOR_CONTROLS"]
                assert len(replies) == 1 and replies[0].time_usec == t_us, f"step {w.k}: replies {replies}"
                m = replies[0]
                self.controls.append([*m.controls, m.mode, m.flags])
                if hil.controls_finite(m.controls[0:5]):
                    w.command(m.controls)
                step += 1
                if self.gcs is not None and step % GCS_TICK_STEPS == 0:
                    self.gcs_tick()
                pending = w.snapshot()
                w.integrate()
                if not w.advance_phase():
                    break
                w.k += 1
        except StopRun as e:
            self.said.append(f"[sim] run stopped: {e.reason}")
        if pending is not None:
            w.log_row(pending)
        w.finish()
        if self.gcs is not None:
            self.gcs_tick()
            self.gcs.close()
            self.gcs_sock.close()
        return Result(self.sim_log.array(len(SIM_COLUMNS)), self.ap_log.array(len(AP_COLUMNS)),
                      np.array(self.controls, dtype=float).reshape(-1, len(CONTROL_COLUMNS)), list(self.said),
                      self.gcs_got, [list(c) for c in self.core.command_log], step)
