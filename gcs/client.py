"""The Python ground-station client over zenoh (the CLI is built on it): vehicles, parameters, commands,
setpoints, telemetry and status. Every refusal, timeout or missing vehicle raises a GcsError."""

from __future__ import annotations

import math
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from plumbing import arguments
from plumbing.zenoh_security import Credential, SecretsError, describe, gcs_security, load_credential
from plumbing.zenoh_session import DEFAULT_CONNECT, DEFAULT_TLS_CONNECT, open_session
from protocols import zenoh_keys as zk
from protocols.kinds import CONTROLLER_KINDS


class GcsError(RuntimeError):
    """A failed ground-station operation; ``exit_code`` is what the CLI exits with."""

    exit_code = 1


class Refused(GcsError):
    """The vehicle (or the client's own check) refused the request; the message says why."""

    exit_code = 1


class NoVehicle(GcsError):
    """No (or no such, or more than one) vehicle is alive."""

    exit_code = 3


class NotConnected(NoVehicle):
    """A secure session that reached no peer: the vehicle refused its credential, or no vehicle listens there."""

    exit_code = 3


class Timeout(GcsError):
    """The vehicle is alive but did not answer in time."""

    exit_code = 4


class NotAuthorised(GcsError):
    """A secure session's request got no reply: access control dropped it (the role may not), or the vehicle
    went away. Zenoh's access control answers nothing, so the two cannot be told apart."""

    exit_code = 5


class Client:
    """A zenoh session of the GCS, addressing one vehicle (``vehicle``, or the only one alive).

    Parameters
    ----------
    connect : str or list of str, optional
        Endpoint(s) to connect to; comma-separated lists are accepted. Default: where a local ``vtav sitl``
        listens, ``tcp/127.0.0.1:7447``, or ``tls/127.0.0.1:7447`` with ``secrets``.
    vehicle : str, optional
        Vehicle id; without it, the only vehicle alive is used.
    timeout : float
        Seconds to wait for a reply (and, for a secure session, for the vehicle to accept the credential).
    secrets : path or Credential, optional
        A secure session (docs/security.md): the secrets directory of ``vtav sitl --secure`` or a copy of one of
        its role directories. The CLI takes it from ``--secrets`` or ``VTAV_ZENOH_SECRETS``; the client reads
        no environment of its own, so a script says which credential it uses.
    role : str, optional
        ``observer`` or ``operator`` (default: the one the directory holds, else operator).

    Raises
    ------
    ValueError
        A timeout that is not above 0 (NaN, a negative one) or beyond ``plumbing.arguments.MAX_SECONDS``.
    NotConnected
        A secure session that reaches no vehicle within ``timeout``: a wrong credential, a certificate of
        another CA, or nobody listening at ``connect``.
    plumbing.zenoh_security.SecretsError
        A credential that is missing, incomplete or readable by others.
    """

    def __init__(self, connect: str | list[str] | None = None, *, vehicle: str | None = None,
                 timeout: float = 3.0, listen: str | None = None, secrets: str | os.PathLike | Credential | None = None,
                 role: str | None = None) -> None:
        if not 0.0 < float(timeout) <= arguments.MAX_SECONDS:  # NaN too: a wait that never ends, or none at all
            raise ValueError(f"timeout {timeout!r} is not accepted; accepted: {arguments.timeout.accepted}")
        if vehicle is not None:
            zk.check_vehicle_id(vehicle)
        self.credential: Credential | None = None
        if role is not None and secrets is None:
            raise SecretsError(f"role {role!r} needs the credentials: give secrets (a secrets directory)")
        if secrets is not None:
            self.credential = secrets if isinstance(secrets, Credential) else load_credential(secrets, role)
        self.role = self.credential.role if self.credential else None
        if connect is None:
            connect = DEFAULT_TLS_CONNECT if self.credential else DEFAULT_CONNECT
        self.connect = connect
        self.timeout = float(timeout)
        self._vehicle = vehicle
        self._meta: dict[str, dict[str, dict]] = {}
        security = gcs_security(self.credential) if self.credential else None
        deadline = time.monotonic() + self.timeout  # zenoh's own connection attempt counts too
        self.session = open_session(connect=connect, listen=listen, security=security)
        if self.credential is not None:
            self._await_peer(deadline)

    def _await_peer(self, deadline: float) -> None:
        """Wait (until ``deadline``) for the first peer or router. Zenoh opens a peer session even when every
        connection was refused (a TLS handshake or the user/password check failed): without one, say so."""
        info = self.session.info
        while True:
            if any(True for _ in info.peers_zid()) or any(True for _ in info.routers_zid()):
                return
            if time.monotonic() >= deadline:
                break
            time.sleep(0.02)
        self.close()
        raise NotConnected(f"authentication failed or no vehicle at {_where(self.connect)} (no peer within "
                           f"{self.timeout:g} s; {describe(self.credential)}): is a stack running there with --secure, "
                           "and is this credential from its secrets directory?")

    def close(self, wait: float = 1.0) -> None:
        """Close the session; waits at most ``wait`` s (a stopped peer can hold zenoh's close for ~10 s)."""
        t = threading.Thread(target=self.session.close, name="zenoh-close", daemon=True)
        t.start()
        t.join(wait)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- vehicles ------------------------------------------------------------------------------------
    def vehicles(self, timeout: float | None = None) -> list[str]:
        """The ids of the vehicles alive (their liveliness tokens), sorted."""
        t = self.timeout if timeout is None else timeout
        found: set[str] = set()
        deadline = time.monotonic() + min(t, 1.0)
        for _attempt in range(3):  # a fresh session may need a moment before its first route exists
            for reply in self.session.liveliness().get(zk.ALIVE_ANY, timeout=t):
                if reply.ok is not None:
                    vid = zk.vehicle_of(reply.ok.key_expr)
                    if vid:
                        found.add(vid)
            if found or time.monotonic() >= deadline:
                break
            time.sleep(0.2)
        return sorted(found)

    def is_alive(self, vehicle: str) -> bool:
        return vehicle in self.vehicles()

    @property
    def vehicle(self) -> str:
        """The addressed vehicle id (resolved once: the only one alive when none was given)."""
        if self._vehicle is None:
            alive = self.vehicles()
            if not alive:
                raise NoVehicle(f"no vehicle alive via {_where(self.connect)} (is `vtav sitl` running? "
                                f"check --connect{'' if self.credential else '; a secure stack needs --secrets DIR'})")
            if len(alive) > 1:
                raise NoVehicle(f"{len(alive)} vehicles are alive ({', '.join(alive)}); choose one with "
                                "--vehicle ID")
            self._vehicle = alive[0]
        return self._vehicle

    def watch_vehicles(self, callback: Callable[[str, bool], None]):
        """Call ``callback(vehicle_id, alive)`` as vehicles appear and vanish (those alive now first).

        Returns the liveliness subscriber; ``undeclare()`` it to stop.
        """
        import zenoh

        def on_sample(sample) -> None:
            vid = zk.vehicle_of(sample.key_expr)
            if vid:
                callback(vid, sample.kind == zenoh.SampleKind.PUT)

        return self.session.liveliness().declare_subscriber(zk.ALIVE_ANY, on_sample, history=True)

    # --- requests ------------------------------------------------------------------------------------
    def request(self, key: str, payload: bytes) -> dict:
        """Send one query, return the decoded acknowledgement; Refused / Timeout / NoVehicle (and, for a
        secure session, NotAuthorised) otherwise."""
        for reply in self.session.get(key, payload=payload, timeout=self.timeout):
            if reply.ok is not None:
                return _decode_reply(reply.ok.payload, key)
            try:
                body = zk.decode(reply.err.payload.to_bytes(), key)
            except zk.PayloadError:  # not the vehicle's refusal: zenoh's own error (its query timeout)
                text = reply.err.payload.to_string() if reply.err.payload is not None else ""
                if "timeout" in text.lower():
                    break
                raise Refused(f"{key}: zenoh error: {text[:200]}") from None
            raise Refused(body.get("error") or f"{key}: refused without a reason")
        vid = zk.vehicle_of(key)
        if vid and vid not in self.vehicles(timeout=min(self.timeout, 1.0)):
            raise NoVehicle(f"vehicle {vid!r} is not alive via {_where(self.connect)}")
        if self.role is not None:  # access control drops what a role may not do, without a word
            raise NotAuthorised(f"{key}: no reply: not authorised for {self.role}, or the vehicle is gone")
        raise Timeout(f"{key}: no reply within {self.timeout:g} s (the vehicle is alive but did not answer)")

    def status(self) -> dict:
        """The vehicle's current status (see docs/protocol.md)."""
        return self.request(zk.status_key(self.vehicle), zk.encode({}))["status"]

    def statuses(self) -> dict[str, dict]:
        """Status of every vehicle that answers, by id (one query to all)."""
        import zenoh

        out = {}
        for reply in self.session.get(zk.STATUS_ANY, payload=zk.encode({}), timeout=self.timeout,
                                      target=zenoh.QueryTarget.ALL):
            if reply.ok is not None:
                try:
                    st = _decode_reply(reply.ok.payload, zk.STATUS_ANY)["status"]
                    out[st["vehicle"]] = st
                except (GcsError, KeyError, TypeError):
                    continue
        return out

    # --- parameters ----------------------------------------------------------------------------------
    def params(self, refresh: bool = False) -> list[dict]:
        """All parameters with their metadata and values (name, value, type, default, min, max, unit, ...)."""
        reply = self.request(zk.param_query_key(self.vehicle), zk.param_request("list"))
        entries = reply.get("params")
        if not isinstance(entries, list):
            raise Refused("param list: the reply has no parameter list")
        self._meta[self.vehicle] = {e["name"]: e for e in entries}
        return entries

    def get_param(self, name: str) -> dict:
        """One parameter with its metadata; Refused naming close matches when unknown."""
        entry = self.request(zk.param_query_key(self.vehicle), zk.param_request("get", name))["param"]
        self._meta.setdefault(self.vehicle, {})[name] = entry
        return entry

    def check_param(self, name: str, value: object) -> float | int:
        """Validate ``value`` against the parameter's metadata from the vehicle (fetched once)."""
        meta = self._meta.get(self.vehicle, {}).get(name) or self.get_param(name)
        try:
            return zk.check_param_value(meta, value)
        except zk.PayloadError as e:
            raise Refused(f"{e} (checked by the GCS; nothing was sent)") from None

    def set_param(self, name: str, value: object, check: bool = True) -> dict:
        """Set a parameter (checked here, then by the autopilot); returns the new entry and ``old``."""
        if check:
            value = self.check_param(name, value)
        reply = self.request(zk.param_set_key(self.vehicle), zk.param_request("set", name, value))
        entry = dict(reply["param"])
        self._meta.setdefault(self.vehicle, {})[name] = entry
        entry["old"] = reply.get("old")
        return entry

    # --- commands and setpoints ----------------------------------------------------------------------
    def command(self, command: str, **args: Any) -> Any:
        """Send a command; returns its result (arm/disarm/reset_adaptation: true, controller: the kind,
        land/takeoff: the flight mode)."""
        return self.request(zk.command_key(self.vehicle), zk.command_request(command, **args)).get("result")

    def arm(self) -> Any:
        return self.command("arm")

    def disarm(self, force: bool = False) -> Any:
        """Disarm; refused in the air unless ``force`` (the rotors stop at once)."""
        return self.command("disarm", force=True) if force else self.command("disarm")

    def land(self) -> Any:
        """Land where the vehicle is (needs the height hold); returns the flight mode."""
        return self.command("land")

    def takeoff(self, height_m: float | None = None) -> Any:
        """Take off from the ground to ``height_m`` above home (None: NAV_TKO_HGT); returns the flight mode."""
        return self.command("takeoff", height_m=height_m) if height_m is not None else self.command("takeoff")

    def controller(self, kind: str) -> Any:
        if kind not in CONTROLLER_KINDS:
            raise Refused(f"controller {kind!r} is not known; accepted: {', '.join(CONTROLLER_KINDS)}")
        return self.command("controller", kind=kind)

    def reset_adaptation(self) -> Any:
        return self.command("reset_adaptation")

    def setpoint(self, roll_rad: float | None = None, pitch_rad: float | None = None,
                 height_m: float | None = None) -> dict:
        """Set roll/pitch (rad, paper frame) and/or height (m, needs height hold); returns what is in use."""
        msg = {k: v for k, v in (("roll_rad", roll_rad), ("pitch_rad", pitch_rad), ("height_m", height_m))
               if v is not None}
        try:
            zk.parse_setpoint(msg)
        except zk.PayloadError as e:
            raise Refused(f"{e} (checked by the GCS; nothing was sent)") from None
        return self.request(zk.setpoint_key(self.vehicle), zk.setpoint_request(**msg)).get("result")

    # --- the simulator's faults (served by the simulator's own zenoh session) -------------------------
    def faults(self) -> dict:
        """The simulator's fault catalogue, the active faults and its mode (``vtav gcs fault list``)."""
        return self.request(zk.sim_faults_key(self.vehicle), zk.encode({}))

    def inject_fault(self, fault: str, args: dict | None = None, duration_s: float | None = None) -> dict:
        """Inject ``fault`` with its arguments (for ``duration_s``, or until cleared); returns the step and
        the run time it took effect at. Refused, with what is accepted, when the simulator's check fails."""
        return self.request(zk.sim_fault_key(self.vehicle), zk.fault_request("inject", fault, args, duration_s))

    def clear_fault(self, fault: str | None = None) -> dict:
        """End the active faults called ``fault`` (None: every one); returns which ended, and the step."""
        return self.request(zk.sim_fault_key(self.vehicle), zk.fault_request("clear", fault))

    # --- streams -------------------------------------------------------------------------------------
    def telemetry(self, count: int | None = None, duration: float | None = None,
                  first_timeout: float | None = None) -> Iterator[dict]:
        """Telemetry samples of the vehicle as they arrive, until ``count`` or ``duration`` (or forever): the
        newest of the first message received, then every sample after it, oldest first (a message may carry
        several: ``zenoh_keys.TELEMETRY_EARLIER``; those before the first message's newest may predate the
        subscription, and are not yielded).

        Raises Timeout when no sample arrives for ``first_timeout`` (default: the client timeout).
        """
        yield from self._stream(zk.telemetry_key(self.vehicle), count, duration, first_timeout,
                                decode=_telemetry_samples)

    def events(self, count: int | None = None, duration: float | None = None,
               vehicle: str | None = None) -> Iterator[dict]:
        """The autopilot's events (``vtav/<id>/events``, decoded and checked by ``zenoh_keys.decode_event``) as they
        happen, until ``count`` or ``duration`` (or forever); events may be minutes apart, so no silence ends it.
        A payload that is not an event is skipped. ``vehicle="*"``: every vehicle's."""
        key = zk.any_vehicle_key(zk.EVENTS) if vehicle == "*" else zk.events_key(vehicle or self.vehicle)
        yield from self._stream(key, count, duration, None, decode=zk.decode_event, silence_ok=True)

    def status_stream(self, count: int | None = None, duration: float | None = None) -> Iterator[dict]:
        """Status samples as they are published (TEL_STATUS_HZ)."""
        yield from self._stream(zk.status_key(self.vehicle), count, duration, None)

    def _stream(self, key: str, count, duration, first_timeout, decode=zk.decode,
                silence_ok: bool = False) -> Iterator[dict]:
        """What comes on ``key``, decoded by ``decode`` (payloads it refuses are skipped); Timeout after
        ``first_timeout`` (default: the client's) without a sample, unless ``silence_ok``."""
        q: queue.Queue = queue.Queue(maxsize=10000)

        def on_sample(sample) -> None:
            try:
                q.put_nowait(sample.payload.to_bytes())
            except queue.Full:
                pass

        sub = self.session.declare_subscriber(key, on_sample)
        try:
            n, started = 0, False
            end = time.monotonic() + duration if duration is not None else math.inf
            wait = self.timeout if first_timeout is None else first_timeout
            while (count is None or n < count) and time.monotonic() < end:
                try:
                    data = q.get(timeout=max(0.0, min(0.2 if silence_ok else wait, end - time.monotonic())))
                except queue.Empty:
                    if time.monotonic() >= end:
                        break
                    if silence_ok:
                        continue
                    raise Timeout(f"{key}: no sample for {wait:g} s") from None
                try:
                    msg = decode(data, key)
                except zk.PayloadError:
                    continue  # not ours to judge; skip it
                if isinstance(msg, list):  # a message may carry several samples; a stream starts at the newest
                    msg = msg if started else msg[-1:]
                    started = True
                for one in (msg if isinstance(msg, list) else (msg,)):
                    if count is not None and n >= count:
                        break
                    n += 1
                    yield one
        finally:
            sub.undeclare()


def _telemetry_samples(data, key: str) -> list[dict]:
    """The samples of one telemetry message, oldest first (``zenoh_keys.telemetry_samples``)."""
    return zk.telemetry_samples(zk.decode(data, key), key)


def _where(connect) -> str:
    if connect is None:
        return "the zenoh network"
    return ", ".join([connect] if isinstance(connect, str) else list(connect))


def _decode_reply(zbytes, key: str, error: bool = False) -> dict:
    try:
        body = zk.decode(zbytes.to_bytes() if zbytes is not None else None, f"reply on {key}")
    except zk.PayloadError as e:
        raise Refused(f"unreadable reply: {e}") from None
    if not error and body.get("ok") is not True:
        raise Refused(body.get("error") or f"{key}: the reply is not an acknowledgement")
    return body


class Collector:
    """Keeps the latest telemetry and status of a vehicle, from zenoh's callbacks (for the live table)."""

    def __init__(self, client: Client) -> None:
        self.client = client
        self.telemetry: dict | None = None
        self.status: dict | None = None
        self.samples = 0
        self._subs = []

    def start(self) -> None:
        s, vid = self.client.session, self.client.vehicle

        def keep(attr):
            def cb(sample) -> None:
                try:
                    msg = zk.decode(sample.payload.to_bytes())
                    if attr == "telemetry":  # the newest; those before it in the message counted too
                        n = len(zk.telemetry_samples(msg))
                        msg = {k: v for k, v in msg.items() if k != zk.TELEMETRY_EARLIER}
                except zk.PayloadError:
                    return
                setattr(self, attr, msg)
                if attr == "telemetry":
                    self.samples += n
            return cb

        self._subs = [s.declare_subscriber(zk.telemetry_key(vid), keep("telemetry")),
                      s.declare_subscriber(zk.status_key(vid), keep("status"))]
        try:
            self.status = self.status or self.client.status()  # do not wait for the first publication
        except GcsError:
            pass

    def stop(self) -> None:
        for sub in self._subs:
            sub.undeclare()
