"""The MAVLink ground-station link driven by MAVSDK (the native C++ library through its Python binding, in this
process) against a real `vtav sitl --lockstep` at real-time pace: discovery, identity, attitude at the default
and at a requested rate, every parameter read and compared with `vtav gcs param list --json`, a float and an
integer parameter set and read back, refusals reported with their PARAM_ERROR code (no resends, no time-out),
arming and disarming, the battery, PING answered, and the traffic recorded in gcs.tlog as MAVSDK saw it.

MAVSDK decodes integer parameters bytewise for any autopilot but ArduPilot; the vehicle sends every parameter as
REAL32 (docs/protocol.md), so integer parameters are read with ``get_param_float`` and set with
``set_param_float``. Every wait is bounded (MAVSDK's own time-outs, or a deadline here), and the MAVSDK instance
is destroyed at the end of the module."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from autopilot.links.mavlink_gcs import streams as gs
from autopilot.params import BY_NAME
from tests.sitl.stack import PY, Sitl

pytestmark = pytest.mark.sitl

INSTANCE = 27  # vtav sitl's instance for this module (its own simulator port, 4560 + 27)


@dataclass
class Vehicle:
    sitl: Sitl
    mavsdk: object
    system: object
    log: list = field(default_factory=list)  # MAVSDK's own log lines, (level, message)
    plugins: dict = field(default_factory=dict)

    def plugin(self, module: str, name: str):
        """One instance of each plugin for the module (a new one knows nothing until the next message)."""
        if name not in self.plugins:
            mod = __import__(f"mavsdk.plugins.{module}.{module}", fromlist=[name])
            self.plugins[name] = getattr(mod, name)(self.system)
        return self.plugins[name]

    def logged_since(self, mark: int, *words: str) -> list[str]:
        return [m for _, m in self.log[mark:] if any(w in m for w in words)]


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK is not installed (pip install 'mavsdk>=4,<5')")
    log: list = []
    lock = threading.Lock()

    def on_log(level, message, file, line) -> bool:  # MAVSDK's threads: keep it, print nothing
        with lock:
            log.append((level, message))
        return True

    mavsdk.log_subscribe(on_log)
    s = Sitl(tmp_path_factory.mktemp("mavsdk"), INSTANCE, lockstep=True)
    m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
    try:
        assert m.add_any_connection(f"udpin://127.0.0.1:{s.gcs_port}") == mavsdk.ConnectionResult.SUCCESS
        system = m.first_autopilot(30.0)
        assert system is not None, f"MAVSDK found no autopilot within 30 s:\n{s.output()}"
        s.wait("armed and flying", lambda st: st["armed"] and st["phase"] == "flight", 60)
        v = Vehicle(s, m, system, log)
        tel = v.plugin("telemetry", "Telemetry")
        deadline = time.monotonic() + 5.0  # MAVSDK learns it from the next HEARTBEAT (1 Hz)
        while not tel.armed() and time.monotonic() < deadline:
            time.sleep(0.1)
        yield v
    finally:
        m.destroy()
        mavsdk.log_unsubscribe()
        s.stop()


def test_discovery_and_identity(vehicle):
    info = vehicle.plugin("info", "Info")
    ident = info.get_identification()
    assert ident.legacy_uid == (0x56544156 << 32) | vehicle.sitl.system  # 'VTAV' and the system id, 1 + 27
    v = info.get_version()
    sv = gs.software_version()
    assert (v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch) == (sv >> 24, (sv >> 16) & 0xFF, (sv >> 8) & 0xFF)
    assert vehicle.system.has_autopilot()


def test_attitude_at_the_default_rate_and_at_a_requested_one(vehicle):
    tel = vehicle.plugin("telemetry", "Telemetry")
    assert tel.armed() and vehicle.sitl.status()["armed"]  # from the HEARTBEAT's base_mode

    def count(seconds: float) -> list:
        got = []
        h = tel.subscribe_attitude_euler(lambda a, ud=None: got.append(a))
        time.sleep(seconds)
        tel.unsubscribe_attitude_euler(h)
        return got

    got = count(1.0)
    assert 35 <= len(got) <= 65, len(got)  # TEL_RATE_HZ = 50 Hz
    assert all(math.isfinite(a.roll_deg) and abs(a.roll_deg) < 10 and abs(a.pitch_deg) < 10 for a in got)
    z = vehicle.sitl.telemetry(1)[0]  # the same estimate over zenoh, in the paper's frame (roll as NED roll)
    assert got[-1].roll_deg == pytest.approx(math.degrees(z["roll_rad"]), abs=2.0)
    tel.set_rate_attitude_euler(100.0)
    try:
        assert 75 <= len(count(1.0)) <= 125
    finally:
        tel.set_rate_attitude_euler(50.0)


def test_battery_telemetry(vehicle):
    """MAVSDK's battery from BATTERY_STATUS: the voltage the sum of the cells (not SYS_STATUS's 65.5 V of "not
    sent"), the current of a hover, the remaining charge in percent."""
    tel = vehicle.plugin("telemetry", "Telemetry")
    deadline = time.monotonic() + 5.0  # BATTERY_STATUS comes at TEL_STATUS_HZ (2 Hz)
    while not ((b := tel.battery()).voltage_v > 0.0) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert 40.0 < b.voltage_v <= 50.4, b  # the default pack: 12 cells, 4.2 V each when full
    assert 0.0 <= b.remaining_percent <= 100.0 and b.remaining_percent > 90.0, b  # minutes into two hours
    assert 10.0 < b.current_battery_a < 40.0 and b.capacity_consumed_ah >= 0.0, b  # hovering: about 24 A
    z = vehicle.sitl.telemetry(1)[0]  # the same pack over zenoh
    assert b.voltage_v == pytest.approx(z["battery_v"], abs=0.5) and z["battery_level"] == "ok"


def test_every_parameter_reads_as_the_zenoh_ground_station_lists_it(vehicle):
    p = vehicle.sitl.gcs("--json", "param", "list")
    assert p.returncode == 0, p.stdout + p.stderr
    listed = {e["name"]: e for e in json.loads(p.stdout)}
    assert set(listed) == set(BY_NAME)
    param = vehicle.plugin("param", "Param")
    every = param.get_all_params()
    assert every.int_params == []  # all of them travel as REAL32: none is misread bytewise
    got = {x.name: x.value for x in every.float_params}
    assert set(got) == set(listed)
    for name, entry in listed.items():
        assert got[name] == gs.to_float32(float(entry["value"])), name
    for name in ("FS_ATT_EN", "FS_EST_EN", "HGT_HOLD_EN"):  # int ones at 1, as MAVSDK users read them
        assert param.get_param_float(name) == 1.0 == listed[name]["value"]


def test_a_float_and_an_integer_parameter_set_and_read_back(vehicle):
    from mavsdk.plugins.param.param import ParamError, ParamResult

    param = vehicle.plugin("param", "Param")
    mark = len(vehicle.log)
    gamma, action = param.get_param_float("SAC_GAMMA"), param.get_param_float("FS_ACTION")
    assert gamma != 900.0 and action != 1.0  # so that both sets below change something
    try:
        assert param.set_param_float("SAC_GAMMA", 900.0) == ParamResult.SUCCESS
        assert param.set_param_float("FS_ACTION", 1.0) == ParamResult.SUCCESS  # an int parameter, as a float
        assert param.get_param_float("SAC_GAMMA") == 900.0 and param.get_param_float("FS_ACTION") == 1.0
        assert _entry(vehicle, "SAC_GAMMA")["value"] == 900.0  # and so the zenoh ground station reads them
        fs = _entry(vehicle, "FS_ACTION")
        assert fs["value"] == 1 and fs["type"] == "int"
        with pytest.raises(ParamError) as e:  # MAVSDK itself refuses: the vehicle says the type is REAL32
            param.set_param_int("FS_ACTION", 2)
        assert e.value.result == ParamResult.WRONG_TYPE
    finally:
        param.set_param_float("SAC_GAMMA", gamma)
        param.set_param_float("FS_ACTION", action)
    assert (param.get_param_float("SAC_GAMMA"), param.get_param_float("FS_ACTION")) == (gamma, action)
    assert not vehicle.logged_since(mark, "sending again", "Retrying"), vehicle.log[mark:]


@pytest.mark.parametrize("name, value, result", [
    ("SAC_GAMMA", 1e6, "VALUE_OUT_OF_RANGE"),  # beyond its declared range
    ("FS_ACTION", 0.5, "VALUE_OUT_OF_RANGE"),  # an int parameter takes whole numbers
    ("SAC_KP", 0.0, "VALUE_OUT_OF_RANGE"),  # in range, but it does not bind with the rest
    ("EST_GPS_VEL_STD", 0.2, "PERMISSION_DENIED"),  # an estimator parameter while armed
    ("NO_SUCH_PARAM", 1.0, "DOES_NOT_EXIST"),
])
def test_a_refused_set_is_reported_with_its_code_at_once(vehicle, name, value, result):
    from mavsdk.plugins.param.param import ParamError, ParamResult

    param = vehicle.plugin("param", "Param")
    mark = len(vehicle.log)
    t0 = time.monotonic()
    with pytest.raises(ParamError) as e:
        param.set_param_float(name, value)
    assert e.value.result == ParamResult[result], e.value
    assert time.monotonic() - t0 < 1.0  # answered, not timed out after MAVSDK's resends
    assert not vehicle.logged_since(mark, "sending again", "Retrying"), vehicle.log[mark:]
    if name in BY_NAME:  # unchanged, as both ground stations read it
        assert param.get_param_float(name) == gs.to_float32(float(_entry(vehicle, name)["value"]))


def _entry(vehicle, name: str) -> dict:
    """The parameter as `vtav gcs param get --json` prints it."""
    p = vehicle.sitl.gcs("--json", "param", "get", name)
    assert p.returncode == 0, p.stdout + p.stderr
    return json.loads(p.stdout)


def test_an_unknown_name_read_is_reported_as_such(vehicle):
    from mavsdk.plugins.param.param import ParamError, ParamResult

    t0 = time.monotonic()
    with pytest.raises(ParamError) as e:
        vehicle.plugin("param", "Param").get_param_float("NO_SUCH_PARAM")
    assert e.value.result == ParamResult.DOES_NOT_EXIST and time.monotonic() - t0 < 1.0


def _rate(subscribe, unsubscribe, seconds: float = 1.0) -> list:
    got: list = []
    h = subscribe(lambda x, ud=None: got.append(x))
    time.sleep(seconds)
    unsubscribe(h)
    return got


def _until(cond, timeout: float, step: float = 0.1):
    """Poll ``cond()`` until truthy or ``timeout``; its last value."""
    deadline = time.monotonic() + timeout
    while not (v := cond()) and time.monotonic() < deadline:
        time.sleep(step)
    return v


def test_position_home_landed_state_and_health_while_hovering(vehicle):
    from mavsdk.plugins.telemetry.telemetry import FlightMode, LandedState

    tel = vehicle.plugin("telemetry", "Telemetry")
    got = _rate(tel.subscribe_position, tel.unsubscribe_position)
    assert 7 <= len(got) <= 13, len(got)  # GLOBAL_POSITION_INT at 10 Hz
    z = vehicle.sitl.telemetry(1)[0]
    assert got[-1].relative_altitude_m == pytest.approx(z["height_m"], abs=0.5) and got[-1].latitude_deg != 0.0
    assert 7 <= len(_rate(tel.subscribe_position_velocity_ned, tel.unsubscribe_position_velocity_ned)) <= 13
    assert _until(lambda: tel.health().is_home_position_ok, 5.0)  # HOME_POSITION answered to its request
    home = tel.home()
    assert home.latitude_deg == pytest.approx(got[-1].latitude_deg, abs=1e-3)
    assert home.absolute_altitude_m == pytest.approx(got[-1].absolute_altitude_m - got[-1].relative_altitude_m,
                                                     abs=0.05)
    assert _until(tel.health_all_ok, 5.0) and tel.armed()
    assert _until(lambda: tel.landed_state() == LandedState.IN_AIR, 3.0) and tel.in_air()
    assert 1 <= len(_rate(tel.subscribe_landed_state, tel.unsubscribe_landed_state, 1.5)) <= 5  # 2 Hz
    mode = _until(lambda: tel.flight_mode() if tel.flight_mode() != FlightMode.UNKNOWN else None, 3.0)
    assert mode in (FlightMode.ALTCTL, FlightMode.POSCTL), mode  # the operator's attitude, the height held
    tel.set_rate_position(20.0)
    try:
        assert 15 <= len(_rate(tel.subscribe_position, tel.unsubscribe_position)) <= 25
    finally:
        tel.set_rate_position(10.0)


ROLL_DEG = 5.0
FOLLOW_DEG = 1.5  # the bound on |roll - setpoint| once settled (the attitude laws on the hover vehicle)


def test_offboard_attitude_is_followed_then_level_after_stop_and_after_the_stream_is_lost(vehicle):
    from mavsdk.plugins.offboard.offboard import Attitude
    from mavsdk.plugins.telemetry.telemetry import FlightMode

    tel = vehicle.plugin("telemetry", "Telemetry")

    def settled_roll(target: float, timeout: float = 10.0, hold_s: float = 1.0) -> float:
        """The roll once it has stayed within FOLLOW_DEG of ``target`` for ``hold_s`` (a roll that passes
        through the band on its way, as when the velocity hold brakes the drift of a tilted flight, has
        not settled); the last one read when it does not settle within ``timeout``."""
        deadline = time.monotonic() + timeout
        since = None
        while time.monotonic() < deadline:
            r = tel.attitude_euler().roll_deg
            if abs(r - target) >= FOLLOW_DEG:
                since = None
            elif since is None:
                since = time.monotonic()
            elif time.monotonic() - since >= hold_s:
                return r
            time.sleep(0.05)
        return r

    off = vehicle.plugin("offboard", "Offboard")
    off.set_attitude(Attitude(ROLL_DEG, 0.0, 0.0, 0.5))
    off.start()  # MAV_CMD_DO_SET_MODE, PX4's main mode OFFBOARD (6)
    try:
        assert abs(settled_roll(ROLL_DEG) - ROLL_DEG) < FOLLOW_DEG
        time.sleep(3.0)  # past MAVSDK's 3 s grace: it keeps streaming only while the HEARTBEAT says OFFBOARD
        assert off.is_active() and tel.flight_mode() == FlightMode.OFFBOARD
        assert abs(tel.attitude_euler().roll_deg - ROLL_DEG) < FOLLOW_DEG
    finally:
        off.stop()  # DO_SET_MODE AUTO/LOITER: offboard ends, the vehicle flies level
    assert abs(settled_roll(0.0)) < FOLLOW_DEG
    assert _until(lambda: tel.flight_mode() != FlightMode.OFFBOARD, 3.0)
    # the stream lost: the plugin destroyed while in offboard sends nothing more
    off.set_attitude(Attitude(ROLL_DEG, 0.0, 0.0, 0.5))
    off.start()
    assert abs(settled_roll(ROLL_DEG) - ROLL_DEG) < FOLLOW_DEG
    off.destroy()
    vehicle.plugins.pop("Offboard")
    assert abs(settled_roll(0.0)) < FOLLOW_DEG  # after COM_OF_LOSS_T (1 s)
    assert _until(lambda: tel.flight_mode() != FlightMode.OFFBOARD, 3.0)


def test_disarm_in_flight_is_denied_and_arming_works(vehicle):
    from mavsdk.plugins.action.action import ActionError, ActionResult

    action = vehicle.plugin("action", "Action")
    with pytest.raises(ActionError) as e:
        action.disarm()  # hovering: a plain disarm is refused (land first)
    assert e.value.result == ActionResult.COMMAND_DENIED
    assert vehicle.sitl.status()["armed"]
    assert action.kill() == ActionResult.SUCCESS  # MAVSDK's forced disarm (param2 = 21196)
    assert action.arm() == ActionResult.SUCCESS  # at once, in the air: it holds its height again
    st = vehicle.sitl.wait("armed again", lambda st: st["armed"], 5)
    assert st["flight_mode"] == "hold"
    want = [("disarm", "{}", "in flight"), ("disarm", "{'force': True}", "ok"), ("arm", "{}", "ok")]
    deadline = time.monotonic() + 5.0
    while (got := _arming_log(vehicle)[-3:]) != want and time.monotonic() < deadline:
        time.sleep(0.1)
    assert got == want


def _arming_log(vehicle) -> list[tuple[str, str, str]]:
    """The arm and disarm commands from this link in the autopilot's command log (its console): kind, arguments
    and the start of the outcome."""
    out = []
    for line in (vehicle.sitl.log_dir / "autopilot.log").read_text(errors="replace").splitlines():
        m = re.search(r" mavlink: (arm|disarm) (\{.*\}) -> (.*)$", line)
        if m:
            out.append((m.group(1), m.group(2), m.group(3)[:len("in flight")]))
    return out


def test_the_traffic_is_recorded_in_gcs_tlog_as_mavsdk_saw_it(vehicle):
    tel = vehicle.plugin("telemetry", "Telemetry")
    seen = []
    h = tel.subscribe_attitude_euler(lambda a, ud=None: seen.append(a))
    time.sleep(0.5)
    tel.unsubscribe_attitude_euler(h)
    assert len(seen) >= 10
    time.sleep(1.5)  # the tlog is flushed at least every second
    script = shutil.which("mavlogdump.py") or str(Path(PY).parent / "mavlogdump.py")
    tlog = vehicle.sitl.log_dir / "gcs.tlog"
    out = subprocess.run([PY, script, "--types", "ATTITUDE,PING", str(tlog)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    logged = {}
    pings = []
    for line in out.stdout.splitlines():
        if " ATTITUDE {" in line:
            fields = dict(kv.split(" : ") for kv in line.split("{", 1)[1].rstrip("}").split(", "))
            logged[int(fields["time_boot_ms"])] = float(fields["roll"])
        elif " PING {" in line:
            pings.append(line.split(": ", 1)[1])
    for a in seen:  # what MAVSDK received is what the vehicle recorded as sent
        roll = logged.get(a.timestamp_us // 1000)
        assert roll is not None and math.degrees(roll) == pytest.approx(a.roll_deg, rel=1e-5, abs=1e-6)
    # MAVSDK pings every 5 s; each request (to all) is answered with its time and sequence, to MAVSDK
    requests = [p for p in pings if "target_system : 0, target_component : 0" in p]
    answers = [p for p in pings if "target_system : 245, target_component : 190" in p]
    assert requests, "MAVSDK sent no PING"
    for r in requests:
        assert r.replace("target_system : 0, target_component : 0", "target_system : 245, target_component : 190") \
            in answers


def test_land_lands_and_disarms(vehicle):
    """Last: action.land() (MAV_CMD_NAV_LAND) brings the hover vehicle down; on the ground it disarms by itself."""
    from mavsdk.plugins.telemetry.telemetry import FlightMode, LandedState

    tel = vehicle.plugin("telemetry", "Telemetry")
    action = vehicle.plugin("action", "Action")
    height = vehicle.sitl.telemetry(1)[0]["height_m"]
    action.land()
    assert _until(lambda: tel.flight_mode() == FlightMode.LAND, 3.0)
    assert _until(lambda: tel.landed_state() == LandedState.LANDING, 3.0)
    assert _until(lambda: not tel.armed(), height / 0.7 + 15.0, 0.25), vehicle.sitl.status()
    assert tel.landed_state() == LandedState.ON_GROUND and not tel.in_air()
