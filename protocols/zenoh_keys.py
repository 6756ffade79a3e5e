"""Zenoh key expressions and JSON payload schemas (schema 1), declared once for the autopilot and the GCS.

Every key is under ``vtav/<vehicle id>/``. Payloads are UTF-8 JSON objects with ``"schema": 1``; the
encoders write non-finite floats as ``null`` and the decoders refuse, with a message that says why,
anything that is not such an object or carries fields that are not accepted. docs/protocol.md describes
every key and field.
"""

from __future__ import annotations

import json
import math
import numbers
import re
from collections.abc import Mapping
from typing import Any

import orjson

from protocols.channels import SETPOINT_MAX_TILT_RAD  # the autopilot refuses setpoints beyond this
from protocols.kinds import CONTROLLER_KINDS  # the kinds of the controller command
from protocols.param_values import ParamValueError, check_param

SCHEMA_VERSION = 1
#: The key layout (docs/protocol.md, "Versions"). 2: every write has a key of its own (``param/set``), so that
#: zenoh's access control, which cannot see payloads, can allow the reads and deny the writes.
PROTOCOL_VERSION = 2
PREFIX = "vtav"
MAX_PAYLOAD_BYTES = 65536
VEHICLE_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")

#: Every command a ground station can give the vehicle, with its arguments and what each takes, declared once:
#: those of the command key (``vtav/<id>/command``), and the two whose writes have keys of their own
#: (``setpoint``, ``param/set``). The autopilot's command queue takes the same names, from every source
#: (``autopilot/commander/commands.py``), and checks them in full there.
COMMAND_ARGS: dict[str, dict[str, str]] = {
    "arm": {},
    "disarm": {"force": "optional: true disarms even in the air"},
    "controller": {"kind": "sac or pid"},
    "reset_adaptation": {},
    "land": {},
    "takeoff": {"height_m": "optional, above home: 0 < h <= NAV_HGT_MAX; default NAV_TKO_HGT"},
    "setpoint": {"roll_rad": "within +-SETPOINT_MAX_TILT_RAD, and below FS_ATT_MAX while FS_ATT_EN = 1",
                 "pitch_rad": "as roll_rad",
                 "height_m": "needs HGT_HOLD_EN = 1; above home: 0 < h <= NAV_HGT_MAX"},
    "param_set": {"name": "a declared parameter", "value": "a finite number in its range"},
}
#: The commands of the command key, and their arguments.
COMMANDS: dict[str, tuple[str, ...]] = {
    k: tuple(args) for k, args in COMMAND_ARGS.items() if k not in ("setpoint", "param_set")}
PARAM_OPS = ("list", "get", "set")
PARAM_READ_OPS = ("list", "get")  # served on vtav/<id>/param; a set has its own key, vtav/<id>/param/set

# The leaves of a vehicle's keys, vtav/<id>/<leaf>: what each is is in docs/protocol.md.
ALIVE, TELEMETRY, STATUS, PARAM, PARAM_SET, COMMAND, SETPOINT, EVENTS = (
    "alive", "telemetry", "status", "param", "param/set", "command", "setpoint", "events")
WRITE_LEAVES = (PARAM_SET, COMMAND, SETPOINT)  # every key that changes the vehicle: an operator's only
READ_LEAVES = (ALIVE, TELEMETRY, STATUS, PARAM, EVENTS)
# The simulator's keys, vtav/<id>/sim/...: served by the simulator's own zenoh session (simulator/faults/service.py),
# never by the autopilot. ``sim/faults`` lists the fault catalogue and the active faults (a read),
# ``sim/fault`` injects or clears one (a write), ``sim/events`` streams each fault's start and end.
SIM_FAULTS, SIM_FAULT, SIM_EVENTS = "sim/faults", "sim/fault", "sim/events"
SIM_WRITE_LEAVES = (SIM_FAULT,)
SIM_READ_LEAVES = (SIM_FAULTS, SIM_EVENTS)
FAULT_OPS = ("inject", "clear")

#: Telemetry fields in payload (and CSV column) order: name, unit, meaning. Angles in the paper's frame.
TELEMETRY_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("schema", "", "payload schema version"),
    ("vehicle", "", "vehicle id"),
    ("seq", "", "sample counter since the autopilot started"),
    ("wall_time_s", "s", "autopilot's wall clock (Unix time) when the sample was taken"),
    ("time_usec", "us", "time of the sensor sample of the step (simulation clock)"),
    ("t_s", "s", "time since release (-1 before release)"),
    ("armed", "", "true when the outputs are live"),
    ("controller", "", "attitude law: sac or pid"),
    ("roll_rad", "rad", "estimated roll, paper frame (= NED roll)"),
    ("pitch_rad", "rad", "estimated pitch, paper frame (= -NED pitch)"),
    ("yaw_rad", "rad", "estimated yaw, paper frame (= -NED yaw)"),
    ("p_rad_s", "rad/s", "estimated roll rate, paper frame (= FRD p)"),
    ("q_rad_s", "rad/s", "estimated pitch rate, paper frame (= -FRD q)"),
    ("r_rad_s", "rad/s", "estimated yaw rate, paper frame (= -FRD r)"),
    ("height_m", "m", "estimated height above home (up): the ground under the start point, else the first fix"),
    ("north_m", "m", "estimated position north of home"),
    ("east_m", "m", "estimated position east of home"),
    ("landed_state", "", "land detector: undefined, on_ground, in_air, takeoff or landing (MAV_LANDED_STATE)"),
    ("flight_mode", "", "hold (the operator's setpoints), takeoff, land, or idle (armed on the ground)"),
    ("ref_roll_rad", "rad", "operator roll setpoint, paper frame"),
    ("ref_pitch_rad", "rad", "operator pitch setpoint, paper frame"),
    ("ctl_ref_roll_rad", "rad",
     "roll reference the controller used (the setpoint, or the velocity hold's), paper frame"),
    ("ctl_ref_pitch_rad", "rad",
     "pitch reference the controller used (the setpoint, or the velocity hold's), paper frame"),
    ("ref_height_m", "m", "height setpoint (null until height hold has one)"),
    ("k_roll", "", "adaptive gain K used in the last step, roll axis (null for PID)"),
    ("k_pitch", "", "adaptive gain K used in the last step, pitch axis (null for PID)"),
    ("k_bound_active", "", "true when K sits at its bound on either axis"),
    ("k_bound", "", "the bound of K in force: the binding's, lowered by a limit cycle or by the loop's measured "
                    "delay (docs/parameters.md, \"The bound of K in flight\"; null for PID)"),
    ("y_a_roll", "", "augmented output y_a, roll axis (null for PID)"),
    ("y_a_pitch", "", "augmented output y_a, pitch axis (null for PID)"),
    ("v_roll", "rad/s^2", "controller output v, roll axis"),
    ("v_pitch", "rad/s^2", "controller output v, pitch axis"),
    ("v_z", "", "height-hold output to the mixer"),
    ("cmd0_rad_s", "rad/s", "rotor speed command, fan 0 (front)"),
    ("cmd1_rad_s", "rad/s", "rotor speed command, fan 1"),
    ("cmd2_rad_s", "rad/s", "rotor speed command, fan 2"),
    ("tilt1_cmd_rad", "rad", "tilt commanded of fan 1 (HIL_ACTUATOR_CONTROLS channel 3; the laws hold it at 0)"),
    ("tilt2_cmd_rad", "rad", "tilt commanded of fan 2 (HIL_ACTUATOR_CONTROLS channel 4; the laws hold it at 0)"),
    ("est_err_rad", "rad", "hypot of the roll and pitch estimation errors against the simulator's truth "
                           "(null when the simulator sends no truth)"),
    ("tilt_std_rad", "rad", "estimator's 1-sigma tilt uncertainty"),
    ("loop_cycles", "", "control steps so far"),
    ("loop_period_s", "s", "mean wall-clock period of the control loop"),
    ("loop_jitter_s", "s", "standard deviation of the loop period"),
    ("loop_compute_us", "us", "mean compute time of a step"),
    ("loop_compute_max_us", "us", "longest compute time of a step"),
    ("loop_late", "", "steps that came more than 1.5 periods after the previous one"),
    ("battery_v", "V", "battery voltage under load, as the pack last reported it (null before its first report)"),
    ("battery_a", "A", "battery current (null when not reported)"),
    ("battery_used_ah", "Ah", "charge drawn from the battery since the simulator started (null when not reported)"),
    ("battery_used_wh", "Wh", "energy drawn from the battery since the simulator started (null when not reported)"),
    ("battery_remaining", "", "charge remaining, a fraction of the capacity, 0 .. 1 (null when not reported)"),
    ("battery_level", "", "unknown, ok, low (BAT_LOW_THR), critical (BAT_CRIT_THR) or empty (the pack cut off)"),
)
TELEMETRY_NAMES: tuple[str, ...] = tuple(f[0] for f in TELEMETRY_FIELDS)
#: A telemetry message is the newest sample; when samples come faster than the publisher puts (at most
#: ``TEL_PUT_MAX_HZ`` puts a second: lockstep faster than real time, or TEL_RATE_HZ above it), the samples since
#: its last put travel in the same message, oldest first, under this key: each a telemetry sample of its own
#: (its ``vehicle``, ``seq`` and fields; no ``schema``), none dropped. A reader that wants every sample reads
#: them before the message (:func:`telemetry_samples`); one that wants the newest reads the message as it is.
TELEMETRY_EARLIER = "earlier"
TEL_PUT_MAX_HZ = 100.0
#: The most samples one telemetry message carries (the newest and those before it): far below MAX_PAYLOAD_BYTES
TEL_BATCH_MAX = 32

#: Status fields: name, unit, meaning.
STATUS_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("schema", "", "payload schema version"),
    ("vehicle", "", "vehicle id"),
    ("seq", "", "status counter since the autopilot started"),
    ("wall_time_s", "s", "autopilot's wall clock (Unix time)"),
    ("armed", "", "true when the outputs are live"),
    ("phase", "", "simulator phase: waiting, hold, flight or finished"),
    ("controller", "", "attitude law: sac or pid"),
    ("estimator", "", "imu (the EKF) or truth"),
    ("aligned", "", "true when the estimator has aligned"),
    ("arm_refusal", "", "why the last automatic arming was refused (null when none)"),
    ("failsafe", "", "names of the tripped failsafe monitors (empty list when none)"),
    ("failsafe_trips", "", "failsafe trips so far"),
    ("height_hold", "", "true when height hold (HGT_HOLD_EN) is on"),
    ("lockstep", "", "true in lockstep, false in real time"),
    ("rate_hz", "Hz", "control rate"),
    ("tel_rate_hz", "Hz", "telemetry rate in use (TEL_RATE_HZ, at most the control rate)"),
    ("sensor_age_s", "s", "wall time since the last sensor sample (null before the first)"),
    ("link_ok", "", "true while sensor samples arrive within FS_SENS_TO"),
    ("link", "", "simulator link counters (datagrams_in, datagrams_out, dropped, ...)"),
    ("commands_applied", "", "commands applied at step boundaries so far (from every source)"),
    ("requests_refused", "", "zenoh requests refused so far"),
    ("last_refusal", "", "message of the last refused zenoh request (null when none)"),
    ("commands_refused", "", "commands refused at step boundaries so far (from every source)"),
    ("dt_bounded", "", "steps whose time step was bounded (after lost samples)"),
    ("param_notices", "", "start-up warnings: saved parameters set aside, with the reason (empty list when none)"),
    ("landed_state", "", "land detector: undefined, on_ground, in_air, takeoff or landing (MAV_LANDED_STATE)"),
    ("flight_mode", "", "hold (the operator's setpoints), takeoff, land, or idle (armed on the ground)"),
    ("home", "", "[lat_deg, lon_deg, alt_m] of home, the origin of the local frame (null before the first fix)"),
    ("mavlink", "", "the MAVLink GCS link: url, signed (MAVLink 2 signing), unsigned_asked (unsigned because "
                    "--mavlink-unsigned asked), unsigned_refused (frames refused unsigned or badly signed), "
                    "messages_in, dropped, commands_refused, param_sets_refused (null when the link is off)"),
    ("log_size_mb", "MB", "size of the log directory the cap covers (null when the autopilot logs nothing)"),
    ("log_max_mb", "MB", "the cap on it, --log-max-mb (null: none); the oldest sealed segments go first"),
    ("log_stopped", "", "why logging stopped (the disk nearly full, a write failed); null while it logs"),
    ("log_removed_segments", "", "sealed log segments the cap has removed so far"),
    ("log_rows_dropped", "", "real time: flight-log rows dropped because the log's writer fell behind (never the "
                             "loop); 0 in lockstep, which waits for it"),
    ("loop_gaps", "", "the control loop's wall-clock gaps: period (reply to reply) and reply (sample to its "
                      "reply), each {n, mean_ms, p50_ms, p99_ms, p999_ms, max_ms, max_at_s} (plumbing/loop_gaps.py)"),
    ("sensor_timeouts", "", "sensor-timeout failsafe trips so far (an outage of the simulator's samples)"),
    ("gain_bound", "", "the bound of the adaptive gain K: k_bound in force, the measured delay, how often the "
                       "delay lowered it and the lowest bound (null fields for the PID)"),
)
STATUS_NAMES: tuple[str, ...] = tuple(f[0] for f in STATUS_FIELDS)

#: MAVLink's severities (MAV_SEVERITY, 0 .. 7), by name: a text event's ``severity``
SEVERITIES = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug")
#: The fields every event carries (``vtav/<id>/events``): name, type, unit, meaning. A type is ``int``, ``num``
#: (a finite number), ``bool``, ``str``, or one of them followed by ``?`` (null too).
EVENT_COMMON: tuple[tuple[str, str, str, str], ...] = (
    ("schema", "int", "", "payload schema version"),
    ("vehicle", "str", "", "vehicle id"),
    ("seq", "int", "", "event counter since the autopilot started; a gap is events dropped (the publisher's queue "
                       "was full: the loop is never held up for one)"),
    ("wall_time_s", "num", "s", "autopilot's wall clock (Unix time) when the event happened"),
    ("time_usec", "int?", "us", "time of the sensor sample of the step it happened in (simulation clock; null "
                               "before the first sample)"),
    ("t_s", "num", "s", "time since release (-1 before release)"),
    ("kind", "str", "", "what happened: one of the kinds below"),
)
#: Each kind of event with its own fields: name, type, unit, meaning.
EVENT_KINDS: dict[str, tuple[tuple[str, str, str, str], ...]] = {
    "text": (("severity", "str", "", "one of " + ", ".join(SEVERITIES) + " (MAVLink's): the console's lines are "
                                     "info, its warnings and refusals warning"),
             ("text", "str", "", "a line of the autopilot's output, as it prints it")),
    "param": (("name", "str", "", "the parameter"), ("old", "num?", "", "its value before"),
              ("new", "num", "", "its value now"),
              ("source", "str", "", "who changed it: the command's source (zenoh, mavlink, battery, ...), or "
                                    "store for a change outside the command path")),
    "arming": (("armed", "bool", "", "armed now"),
               ("why", "str", "", "release, auto, a source's command, or the reason of an automatic disarm")),
    "mode": (("old", "str", "", "the flight mode before: hold, takeoff, land or idle"),
             ("new", "str", "", "the flight mode now")),
    "failsafe": (("monitor", "str", "", "sensor_timeout, attitude, estimator or saturation"),
                 ("entered", "bool", "", "true: the monitor tripped; false: it cleared"),
                 ("action", "str", "", "what a tripped monitor does (FS_ACTION): zero, trim, hold or land"),
                 ("detail", "str", "", "the autopilot's message of the change")),
    "k_bound": (("old", "num?", "", "the bound of K before"), ("new", "num?", "", "the bound of K now"),
                ("lowered", "bool", "", "true: lowered; false: restored (raised again)"),
                ("why", "str", "", "a limit cycle, the loop's measured delay, or the expiry of a limit cycle's "
                                   "ceiling")),
    "phase": (("old", "str", "", "the simulator's phase before: waiting, hold, flight or finished"),
              ("new", "str", "", "its phase now")),
    "battery": (("old", "str", "", "the battery level before: unknown, ok, low, critical or empty"),
                ("new", "str", "", "the level now"), ("text", "str", "", "the pack's report that changed it")),
}
EVENT_MAX_TEXT = 4096  # characters of a string field of an event (longer ones are cut by the encoder)


class PayloadError(ValueError):
    """A zenoh payload or request that is not accepted; the message says why and what is accepted."""


# --- key expressions ----------------------------------------------------------------------------------

def check_vehicle_id(vehicle_id: object) -> str:
    """``vehicle_id`` if it can be one key chunk (letters, digits, ``_``, ``-``; 1..32), else PayloadError."""
    if not isinstance(vehicle_id, str) or not VEHICLE_ID_RE.match(vehicle_id):
        raise PayloadError(f"vehicle id {vehicle_id!r} is not accepted; accepted: 1 to 32 letters, digits, "
                           "'_' or '-'")
    return vehicle_id


def _key(vehicle_id: str, leaf: str) -> str:
    return f"{PREFIX}/{check_vehicle_id(vehicle_id)}/{leaf}"


def alive_key(vehicle_id: str) -> str:
    """Liveliness token of a vehicle."""
    return _key(vehicle_id, ALIVE)


def telemetry_key(vehicle_id: str) -> str:
    """Telemetry stream (put) of a vehicle."""
    return _key(vehicle_id, TELEMETRY)


def status_key(vehicle_id: str) -> str:
    """Status stream (put) of a vehicle; also a queryable answering with the current status."""
    return _key(vehicle_id, STATUS)


def param_query_key(vehicle_id: str) -> str:
    """Parameter queryable of a vehicle for the reads: list and get."""
    return _key(vehicle_id, PARAM)


def param_set_key(vehicle_id: str) -> str:
    """Parameter queryable of a vehicle for the writes: set."""
    return _key(vehicle_id, PARAM_SET)


def command_key(vehicle_id: str) -> str:
    """Command queryable (arm, disarm, controller, reset_adaptation, land, takeoff) of a vehicle."""
    return _key(vehicle_id, COMMAND)


def setpoint_key(vehicle_id: str) -> str:
    """Setpoint queryable (acknowledged) and subscriber (put, unacknowledged) of a vehicle."""
    return _key(vehicle_id, SETPOINT)


def events_key(vehicle_id: str) -> str:
    """The autopilot's event stream (put): what it said and what changed (``decode_event``)."""
    return _key(vehicle_id, EVENTS)


def sim_faults_key(vehicle_id: str) -> str:
    """The simulator's fault list queryable (the catalogue and the active faults) of a vehicle."""
    return _key(vehicle_id, SIM_FAULTS)


def sim_fault_key(vehicle_id: str) -> str:
    """The simulator's fault queryable (inject, clear) of a vehicle."""
    return _key(vehicle_id, SIM_FAULT)


def sim_events_key(vehicle_id: str) -> str:
    """The simulator's stream (put) of faults starting and ending."""
    return _key(vehicle_id, SIM_EVENTS)


def any_vehicle_key(leaf: str) -> str:
    """``vtav/*/<leaf>``: that key of every vehicle (queries to all, and the access-control rules)."""
    return f"{PREFIX}/*/{leaf}"


ALIVE_ANY = any_vehicle_key(ALIVE)
STATUS_ANY = any_vehicle_key(STATUS)


def vehicle_of(key: object) -> str | None:
    """The vehicle id in a ``vtav/<id>/...`` key, or None if the key is not one of ours."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != PREFIX or not VEHICLE_ID_RE.match(parts[1]):
        return None
    return parts[1]


# --- encoding -----------------------------------------------------------------------------------------

def _finite(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def encode(message: Mapping[str, Any]) -> bytes:
    """UTF-8 JSON of ``message`` with ``"schema": 1`` first; non-finite floats become ``null``.

    orjson writes it (about 20 times faster than the standard library: this is what a telemetry sample costs the
    publisher's thread, with the interpreter's lock held); what orjson does not take (a key that is not a string,
    an integer beyond 64 bits, a float subclass such as numpy's) goes through the standard library, as before.
    """
    body = {"schema": SCHEMA_VERSION, **message}
    body["schema"] = SCHEMA_VERSION  # first, whatever the message said
    try:
        return orjson.dumps(body)  # NaN and the infinities as null
    except TypeError:  # orjson.JSONEncodeError
        pass
    try:
        text = json.dumps(body, separators=(",", ":"), allow_nan=False)
    except ValueError:  # a NaN or infinity somewhere: write it as null
        text = json.dumps(_finite(body), separators=(",", ":"), allow_nan=False)
    return text.encode("utf-8")


def decode(data: bytes | bytearray | memoryview | str | None, what: str = "payload") -> dict[str, Any]:
    """The JSON object in ``data``, checked: UTF-8, JSON, an object, ``schema`` 1, at most 64 KiB.

    ``NaN``/``Infinity`` literals are read as floats, so that the field checks can name them.
    """
    if data is None:
        raise PayloadError(f"{what}: empty; accepted: a UTF-8 JSON object with \"schema\": {SCHEMA_VERSION}")
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    if len(raw) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"{what}: {len(raw)} bytes is too large; accepted: at most {MAX_PAYLOAD_BYTES}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise PayloadError(f"{what}: not UTF-8 ({e.reason} at byte {e.start})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise PayloadError(f"{what}: not JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    except RecursionError:
        raise PayloadError(f"{what}: nested too deeply") from None
    except ValueError as e:  # an integer of more digits than the interpreter converts
        raise PayloadError(f"{what}: not accepted JSON ({e})") from None
    if not isinstance(obj, dict):
        raise PayloadError(f"{what}: a JSON {type(obj).__name__} is not accepted; accepted: a JSON object")
    schema = obj.get("schema")
    if isinstance(schema, bool) or schema != SCHEMA_VERSION:
        raise PayloadError(f"{what}: schema {schema!r} is not accepted; accepted: "
                           f"\"schema\": {SCHEMA_VERSION}")
    return obj


def _fields(msg: Mapping[str, Any], accepted: tuple[str, ...], what: str) -> None:
    extra = sorted(set(msg) - set(accepted) - {"schema"})
    if extra:
        raise PayloadError(f"{what}: field(s) {', '.join(map(repr, extra))} are not accepted; accepted: "
                           f"{', '.join(accepted) or 'none besides schema'}")


def _number(v: object, name: str, lo: float = -math.inf, hi: float = math.inf, unit: str = "") -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise PayloadError(f"{name} = {v!r} is not a number; accepted: a number from {lo:g} to {hi:g} {unit}")
    x = float(v)
    if not math.isfinite(x) or not lo <= x <= hi:
        raise PayloadError(f"{name} = {x!r} is not accepted; accepted: a finite number from {lo:g} to "
                           f"{hi:g} {unit}".rstrip())
    return x


# --- requests (built by the GCS, parsed by the autopilot) ---------------------------------------------

def param_request(op: str, name: str | None = None, value: object = None) -> bytes:
    """A parameter request: ``list``, ``get`` NAME (both to :func:`param_query_key`) or ``set`` NAME VALUE (to
    :func:`param_set_key`)."""
    msg: dict[str, Any] = {"op": op}
    if name is not None:
        msg["name"] = name
    if op == "set":
        msg["value"] = value
    return encode(msg)


def parse_param_request(msg: Mapping[str, Any], leaf: str = PARAM) -> tuple[str, str | None, object]:
    """``(op, name, value)`` of a decoded parameter request that came on the key ``leaf``, or PayloadError.

    On ``param`` no payload (or no ``op``) means ``list`` and a ``set`` is refused, naming the key it has
    (protocol 2); on ``param/set`` the op is ``set``, written or not.
    """
    accepted = ("set",) if leaf == PARAM_SET else PARAM_READ_OPS
    op = msg.get("op", accepted[0] if leaf == PARAM_SET else "list")
    if op == "set" and leaf != PARAM_SET:
        raise PayloadError(f"param set is not served on {PREFIX}/<id>/{PARAM} (protocol {PROTOCOL_VERSION}); "
                           f"accepted here: {', '.join(accepted)}; send a set to {PREFIX}/<id>/{PARAM_SET}")
    if op not in accepted:
        raise PayloadError(f"param request: op {op!r} is not accepted on {PREFIX}/<id>/{leaf}; accepted: "
                           f"{', '.join(accepted)}")
    _fields(msg, {"list": ("op",), "get": ("op", "name"), "set": ("op", "name", "value")}[op],
            f"param {op} request")
    if op == "list":
        return op, None, None
    name = msg.get("name")
    if not isinstance(name, str) or not name:
        raise PayloadError(f"param {op} request: name {name!r} is not accepted; accepted: a parameter name "
                           "(a string)")
    if op == "set" and "value" not in msg:
        raise PayloadError("param set request: no value; accepted: {\"op\": \"set\", \"name\": ..., "
                           "\"value\": number}")
    return op, name, msg.get("value")


def command_request(command: str, **args: Any) -> bytes:
    """A command request: ``arm``, ``disarm`` (force=true: even in the air), ``controller`` (kind=sac|pid),
    ``reset_adaptation``, ``land`` or ``takeoff`` (height_m above home, optional)."""
    return encode({"command": command, **args})


def parse_command_request(msg: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """``(command, args)`` of a decoded command request, or PayloadError."""
    cmd = msg.get("command")
    if not isinstance(cmd, str) or cmd not in COMMANDS:
        raise PayloadError(f"command {cmd!r} is not known; accepted: {', '.join(COMMANDS)}")
    _fields(msg, ("command",) + COMMANDS[cmd], f"command {cmd}")
    args = {k: msg[k] for k in COMMANDS[cmd] if k in msg}
    if cmd == "controller" and args.get("kind") not in CONTROLLER_KINDS:
        raise PayloadError(f"command controller: kind {args.get('kind')!r} is not accepted; accepted: "
                           f"{', '.join(CONTROLLER_KINDS)}")
    if cmd == "disarm" and not isinstance(args.get("force", False), bool):
        raise PayloadError(f"command disarm: force {args['force']!r} is not accepted; accepted: true or false")
    if cmd == "takeoff" and args.get("height_m") is not None:
        args["height_m"] = _number(args["height_m"], "command takeoff: height_m", 0.0, 1e4, "m")
        if args["height_m"] <= 0.0:
            raise PayloadError("command takeoff: height_m must be above home, > 0 m")
    return cmd, args


def fault_request(op: str, fault: str | None = None, args: Mapping[str, Any] | None = None,
                  duration_s: float | None = None) -> bytes:
    """A fault request to :func:`sim_fault_key`: ``inject`` FAULT with its arguments (and a duration in s, or
    none: until cleared), or ``clear`` [FAULT] (none: every active fault)."""
    msg: dict[str, Any] = {"op": op}
    if fault is not None:
        msg["fault"] = fault
    if op == "inject":
        msg["args"] = dict(args or {})
        if duration_s is not None:
            msg["duration_s"] = duration_s
    return encode(msg)


def parse_fault_args(words: list[str]) -> dict[str, float | int]:
    """The ``KEY=VALUE`` words of ``vtav gcs fault inject`` as numbers (integers when written as such), or
    PayloadError; the simulator checks them against its catalogue."""
    out: dict[str, float | int] = {}
    for w in words:
        k, sep, v = w.partition("=")
        k, v = k.strip(), v.strip()
        if not sep or not k:
            raise PayloadError(f"fault argument {w!r} is not accepted; accepted: KEY=VALUE, such as fan=1 or "
                               "scale=0.7")
        if k in out:
            raise PayloadError(f"fault argument {k!r} is given twice; accepted: each argument once")
        try:
            out[k] = int(v)
            continue
        except ValueError:
            pass
        try:
            x = float(v)
        except ValueError:
            raise PayloadError(f"fault argument {k} = {v!r} is not a number; accepted: a number") from None
        if not math.isfinite(x):
            raise PayloadError(f"fault argument {k} = {v!r} is not accepted; accepted: a finite number")
        out[k] = x
    return out


def parse_fault_request(msg: Mapping[str, Any]) -> tuple[str, str | None, dict[str, Any], Any]:
    """``(op, fault, args, duration_s)`` of a decoded fault request, or PayloadError; the fault and its
    arguments are checked by the simulator against its catalogue (``simulator/faults/catalogue.py``)."""
    op = msg.get("op")
    if op not in FAULT_OPS:
        raise PayloadError(f"fault request: op {op!r} is not accepted; accepted: {', '.join(FAULT_OPS)}")
    _fields(msg, {"inject": ("op", "fault", "args", "duration_s"), "clear": ("op", "fault")}[op],
            f"fault {op} request")
    fault = msg.get("fault")
    if fault is not None and not isinstance(fault, str) or op == "inject" and fault is None:
        raise PayloadError(f"fault {op} request: fault {fault!r} is not accepted; accepted: a fault name "
                           "(`vtav gcs fault list`)" + (" or none (every active fault)" if op == "clear" else ""))
    args = msg.get("args", {})
    if not isinstance(args, dict) or not all(isinstance(k, str) for k in args):
        raise PayloadError(f"fault {op} request: args {args!r} is not accepted; accepted: an object of "
                           "argument names and numbers")
    return op, fault, dict(args), msg.get("duration_s")


def setpoint_request(roll_rad: float | None = None, pitch_rad: float | None = None,
                     height_m: float | None = None) -> bytes:
    """A setpoint: any of roll and pitch (rad, paper frame) and height (m, needs height hold)."""
    msg = {k: v for k, v in (("roll_rad", roll_rad), ("pitch_rad", pitch_rad), ("height_m", height_m))
           if v is not None}
    return encode(msg)


def parse_setpoint(msg: Mapping[str, Any]) -> dict[str, float]:
    """The checked setpoint fields of a decoded setpoint message, or PayloadError."""
    _fields(msg, ("roll_rad", "pitch_rad", "height_m"), "setpoint")
    out = {}
    for k in ("roll_rad", "pitch_rad"):
        if msg.get(k) is not None:
            out[k] = _number(msg[k], f"setpoint {k}", -SETPOINT_MAX_TILT_RAD, SETPOINT_MAX_TILT_RAD, "rad")
    if msg.get("height_m") is not None:
        out["height_m"] = _number(msg["height_m"], "setpoint height_m", -1e4, 1e4, "m")
    if not out:
        raise PayloadError("setpoint: no field; accepted: any of roll_rad, pitch_rad, height_m")
    return out


# --- events (built by the autopilot, read by the GCS) --------------------------------------------------

def encode_event(vehicle_id: str, seq: int, wall_time_s: float, time_usec: int | None, t_s: float, kind: str,
                 fields: Mapping[str, Any]) -> bytes:
    """One event of ``vtav/<id>/events`` (``EVENT_COMMON`` then the kind's fields of ``EVENT_KINDS``); strings
    longer than ``EVENT_MAX_TEXT`` characters are cut. On the publisher's thread, never the loop's."""
    body: dict[str, Any] = {"vehicle": vehicle_id, "seq": seq, "wall_time_s": wall_time_s, "time_usec": time_usec,
                            "t_s": t_s, "kind": kind}
    for k, v in fields.items():
        body[k] = v[:EVENT_MAX_TEXT] if isinstance(v, str) else v
    return encode(body)


def _typed(v: object, typ: str, name: str) -> object:
    """``v`` if it is of the event field type ``typ`` (``int``, ``num``, ``bool``, ``str``, with ``?``: or null),
    else PayloadError naming the field, the value and what is accepted."""
    nullable = typ.endswith("?")
    base = typ.rstrip("?")
    if v is None and nullable:
        return None
    if base == "bool":
        ok = isinstance(v, bool)
    elif base == "str":
        ok = isinstance(v, str) and len(v) <= EVENT_MAX_TEXT
    elif base == "int":
        ok = isinstance(v, int) and not isinstance(v, bool)
    else:
        ok = isinstance(v, int) and not isinstance(v, bool) or isinstance(v, float) and math.isfinite(v)
    if not ok:
        accepted = {"int": "a whole number", "num": "a finite number", "bool": "true or false",
                    "str": f"a string of at most {EVENT_MAX_TEXT} characters"}[base]
        shown = repr(v) if not isinstance(v, str) or len(v) <= 60 else f"a string of {len(v)} characters"
        raise PayloadError(f"{name} = {shown} is not accepted; accepted: {accepted}{' or null' if nullable else ''}")
    return v


def telemetry_samples(msg: dict[str, Any], what: str = "telemetry") -> list[dict[str, Any]]:
    """Every sample a decoded telemetry message carries, oldest first: those under ``earlier`` (each given the
    message's ``schema``), then the message itself without them. A malformed ``earlier`` (not a list of at most
    TEL_BATCH_MAX objects) raises PayloadError."""
    if TELEMETRY_EARLIER not in msg:
        return [msg]
    earlier = msg[TELEMETRY_EARLIER]
    if earlier is None:
        earlier = []
    if (not isinstance(earlier, list) or len(earlier) >= TEL_BATCH_MAX
            or not all(isinstance(e, dict) and TELEMETRY_EARLIER not in e for e in earlier)):
        raise PayloadError(f"{what}: {TELEMETRY_EARLIER!r} is not accepted; accepted: null or a list of fewer "
                           f"than {TEL_BATCH_MAX} telemetry samples (JSON objects without {TELEMETRY_EARLIER!r})")
    newest = {k: v for k, v in msg.items() if k != TELEMETRY_EARLIER}
    schema = msg.get("schema")
    return [{"schema": schema, **e} for e in earlier] + [newest]


def decode_event(data: bytes | bytearray | memoryview | str | None, what: str = "event") -> dict[str, Any]:
    """The event in ``data`` (a ``vtav/<id>/events`` payload), checked: :func:`decode`'s checks, then a known
    ``kind``, every field of ``EVENT_COMMON`` and of the kind with its type, and no other. Anything else is
    refused with a PayloadError saying what was wrong and what is accepted."""
    msg = decode(data, what)
    kind = msg.get("kind")
    if not isinstance(kind, str) or kind not in EVENT_KINDS:
        shown = repr(kind) if not isinstance(kind, str) or len(kind) <= 60 else "a long string"
        raise PayloadError(f"{what}: kind {shown} is not accepted; accepted: {', '.join(EVENT_KINDS)}")
    declared = EVENT_COMMON + EVENT_KINDS[kind]
    names = tuple(f[0] for f in declared)
    _fields(msg, names, f"{what} ({kind})")
    missing = [n for n in names if n not in msg]
    if missing:
        raise PayloadError(f"{what} ({kind}): field(s) {', '.join(missing)} missing; accepted: {', '.join(names)}")
    for name, typ, _unit, _meaning in declared[1:]:  # the schema was checked by decode
        _typed(msg[name], typ, f"{what} ({kind}): {name}")
    check_vehicle_id(msg["vehicle"])
    if kind == "text" and msg["severity"] not in SEVERITIES:
        raise PayloadError(f"{what} (text): severity {msg['severity'][:60]!r} is not accepted; accepted: "
                           f"{', '.join(SEVERITIES)}")
    return msg


# --- replies --------------------------------------------------------------------------------------------

def ack(**fields: Any) -> bytes:
    """An acknowledgement: ``{"schema": 1, "ok": true, ...}``."""
    return encode({"ok": True, **fields})


def refusal(message: str) -> bytes:
    """A refusal: ``{"schema": 1, "ok": false, "error": message}`` (sent as a zenoh error reply)."""
    return encode({"ok": False, "error": str(message)})


def param_meta(definition: Any, value: float | int) -> dict[str, Any]:
    """The metadata of one parameter as sent in ``param`` replies (from a ParamDef and its value)."""
    return {"name": definition.name, "value": value, "type": definition.type, "default": definition.default,
            "min": definition.min, "max": definition.max, "unit": definition.unit,
            "description": definition.description, "symbol": definition.symbol}


def check_param_value(meta: Mapping[str, Any], value: object) -> float | int:
    """``value`` converted to the type in ``meta`` (a param reply entry), or PayloadError saying why.

    The GCS's check before it sends; the autopilot checks again (autopilot.params.check_value). Both are
    :func:`protocols.param_values.check_param`, so they refuse the same values with the same words.
    """
    try:
        return check_param(meta["name"], meta["type"], meta["min"], meta["max"], value)
    except ParamValueError as e:
        raise PayloadError(str(e)) from None
