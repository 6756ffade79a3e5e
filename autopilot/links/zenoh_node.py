"""The autopilot's zenoh side: telemetry, status and event streams, liveliness, and parameter/command/setpoint
queryables, all off the control loop's thread and all through the core's one validated command path.

The loop thread only runs :meth:`ZenohNode._on_step`: a counter, and at the telemetry rate a hand-over into a
bounded queue (TEL_QUEUE; when full the oldest goes, counted as superseded): the step's record (made anyway,
and immutable), the loop's counters (seven numbers) and the wall time. The publisher thread makes every field
of the messages from them, encodes them (orjson, in ``zenoh_keys.encode``) and publishes, at most
``zk.TEL_PUT_MAX_HZ`` puts a second: samples that come faster (lockstep faster than real time) travel
together, the newest as the message and the others under ``earlier`` (``zk.TELEMETRY_EARLIER``), since what
zenoh costs (the put, its transmit thread, each subscriber's callback) is paid per put. A request thread
serves the queries (zenoh's own threads only enqueue them). An event (``autopilot/events.py``) is handed over
too, from whichever thread it happens on: numbered, time-stamped and queued (at most EVENT_QUEUE waiting, the
rest dropped and counted) with a token for the publisher, which encodes and publishes it on
``vtav/<id>/events``. See docs/protocol.md; ``make bench``
measures what telemetry costs the loop (bench/loop_gaps.py) and what an event costs the thread it happens on
(bench/events.py).
"""

from __future__ import annotations

import collections
import itertools
import queue
import threading
import time

from autopilot.commander.land_detector import LandedState
from autopilot.loop import LoopStats
from plumbing import logbudget
from plumbing.zenoh_session import RequestQueue, open_session
from protocols import channels as ch
from protocols import zenoh_keys as zk

REQUEST_QUEUE = 64  # requests waiting beyond this are refused as busy
EVENT_QUEUE = 1024  # events waiting for the publisher beyond this are dropped (counted; a gap in their seq)
TEL_QUEUE = 4 * zk.TEL_BATCH_MAX  # telemetry samples waiting for the publisher: beyond, the oldest is superseded
LOG_REFUSALS = 50  # refusals logged one by one, then every 100th


_LANDED_NAMES = {int(s): s.name.lower() for s in LandedState}


def telemetry_snapshot(core, loop) -> dict:
    """The telemetry fields of the core's latest record now (no schema/vehicle/seq), in the paper's frame."""
    return telemetry_fields(core.latest, loop.stats.raw(), time.time())


def telemetry_fields(rec, loop_raw: tuple, wall_time_s: float) -> dict:
    """The telemetry fields (no schema/vehicle/seq) of a step's record ``rec`` (``StepRecord``), the loop's counters
    as they were then (``LoopStats.raw``) and the wall time then; on the publisher's thread."""
    cycles, period_s, jitter_s, compute_us, compute_max_us, late = LoopStats.summary(loop_raw)
    c0, c1, c2 = rec.cmd
    landed = _LANDED_NAMES.get(rec.landed_state)
    return {
        "wall_time_s": wall_time_s, "time_usec": rec.time_usec, "t_s": rec.t_s,
        "armed": rec.armed, "controller": rec.controller,
        "roll_rad": rec.roll, "pitch_rad": rec.pitch, "yaw_rad": rec.yaw,
        "p_rad_s": rec.p, "q_rad_s": rec.q, "r_rad_s": rec.r,
        "height_m": rec.height_m, "north_m": rec.pos_ned[0], "east_m": rec.pos_ned[1],
        "landed_state": landed if landed is not None else LandedState(rec.landed_state).name.lower(),
        "flight_mode": str(rec.flight_mode),
        "ref_roll_rad": rec.ref_roll, "ref_pitch_rad": rec.ref_pitch,
        "ctl_ref_roll_rad": rec.ctl_ref_roll, "ctl_ref_pitch_rad": rec.ctl_ref_pitch,
        "ref_height_m": rec.ref_height_m,
        "k_roll": rec.k_roll, "k_pitch": rec.k_pitch, "k_bound_active": rec.k_bound_active,
        "k_bound": rec.k_bound,
        "y_a_roll": rec.y_a_roll, "y_a_pitch": rec.y_a_pitch,
        "v_roll": rec.v_roll, "v_pitch": rec.v_pitch, "v_z": rec.v_z,
        "cmd0_rad_s": c0, "cmd1_rad_s": c1, "cmd2_rad_s": c2,
        "tilt1_cmd_rad": rec.tilt_cmd[0], "tilt2_cmd_rad": rec.tilt_cmd[1],
        "est_err_rad": rec.est_err, "tilt_std_rad": rec.tilt_std,
        "loop_cycles": cycles, "loop_period_s": period_s, "loop_jitter_s": jitter_s,
        "loop_compute_us": compute_us, "loop_compute_max_us": compute_max_us, "loop_late": late,
        **rec.battery._asdict(),  # battery_v, battery_a, ...: named as the telemetry fields
    }


class TelemetryStats:
    """What the publisher did with the samples the loop handed over (``autopilot.json``, ``interfaces``), and
    the CPU its Python takes per sample (making the fields and encoding them, the interpreter's lock held; the
    put releases it), measured on every ``EVERY``-th sample (a thread's CPU clock is a system call)."""

    EVERY = 16
    __slots__ = ("offered", "published", "puts", "python_s", "python_max_s", "measured", "events_offered",
                 "events_published", "events_dropped")

    def __init__(self) -> None:
        self.offered = 0  # handed over by the loop (its thread is the only writer)
        self.published = 0  # samples
        self.puts = 0  # messages (a message carries one sample or several: zk.TELEMETRY_EARLIER)
        self.python_s = 0.0
        self.python_max_s = 0.0
        self.measured = 0
        self.events_offered = self.events_published = self.events_dropped = 0

    def as_dict(self) -> dict:
        return {"telemetry_offered": self.offered, "telemetry_published": self.published,
                "telemetry_puts": self.puts,
                "telemetry_superseded": max(self.offered - self.published, 0),
                "publish_python_us_mean": round(self.python_s / max(self.measured, 1) * 1e6, 2),
                "publish_python_us_max": round(self.python_max_s * 1e6, 2),
                "events_offered": self.events_offered, "events_published": self.events_published,
                "events_dropped": self.events_dropped}


class ZenohNode:
    """Zenoh peer of one vehicle; ``close()`` undeclares everything and stops both threads.

    Parameters
    ----------
    core : autopilot.core.Autopilot
    loop : autopilot.loop.ControlLoop
        Its ``on_step`` hook is taken (and a previous hook still called).
    vehicle_id : str
        The key chunk ``vtav/<vehicle_id>/...``.
    listen, connect : str or list of str, optional
        Zenoh endpoints (``tcp/127.0.0.1:7447``); comma-separated lists are accepted.
    request_timeout_s : float
        How long a request waits for the step boundary that applies it.
    security : dict, optional
        The security sections of the session (``plumbing.zenoh_security.vehicle_security``: TLS,
        authentication, access control); None for a plain session.
    mode : str
        ``peer``, or ``client`` for a secure vehicle behind a router.
    """

    def __init__(self, core, loop, *, vehicle_id: str, listen=None, connect=None, say=print,
                 request_timeout_s: float = 2.0, security: dict | None = None, mode: str = "peer") -> None:
        import zenoh

        self.vid = zk.check_vehicle_id(vehicle_id)
        self.core, self.loop, self.say = core, loop, say
        self.params = core.params  # the parameter store the core was given (thread-safe)
        self._rate_hz = core.status().rate_hz
        self.request_timeout_s = request_timeout_s
        self.refused = 0
        self.snapshot_errors = 0
        self._status_seqs = itertools.count(1)
        self.last_refusal: str | None = None
        self.mavlink = None  # the MAVLink GCS link (autopilot/links/mavlink_gcs/link.py), for the status; None: off
        self._closing = False
        self._tel_seq = 0
        self._count = 0
        self._every = 1
        # (record, loop counters, wall time): the loop's hand-overs; append and popleft are atomic
        self._handed: collections.deque = collections.deque(maxlen=TEL_QUEUE)
        self._last_put = 0.0  # monotonic time of the last telemetry put
        self._put_min_s = 1.0 / zk.TEL_PUT_MAX_HZ
        self._wake = queue.SimpleQueue()  # a token per hand-over while the publisher is not already woken
        self._woken = False
        self._events: queue.SimpleQueue = queue.SimpleQueue()  # (seq, wall, time_usec, t_s, kind, fields)
        # next() is atomic: events may come from several threads. What waits is queued - taken: counted by the
        # producers and by the publisher each on its own side (the seq counts the dropped ones too)
        self._event_seqs = itertools.count(1)
        self._event_drops = itertools.count(1)
        self._event_queued = itertools.count(1)
        self._events_queued = 0
        self._events_taken = 0  # by the publisher (its thread is the only writer)
        self._event_errors = 0
        self.stats = TelemetryStats()
        self._requests = RequestQueue(REQUEST_QUEUE, zk.refusal("busy: too many requests waiting; try again"))
        self._json = zenoh.Encoding.APPLICATION_JSON
        self._set_rate()
        # replies go out on the concrete key (a query may have used a wildcard such as vtav/*/status)
        self._reply_key = {"param": zk.param_query_key(self.vid), "param_set": zk.param_set_key(self.vid),
                           "command": zk.command_key(self.vid), "setpoint": zk.setpoint_key(self.vid),
                           "status": zk.status_key(self.vid)}
        self.session = open_session(listen=listen, connect=connect, security=security, mode=mode)
        self._prev_hook = loop.on_step
        try:
            s = self.session
            for reply in s.liveliness().get(zk.alive_key(self.vid), timeout=1.0):
                if reply.ok is not None:  # commands for this id would reach both vehicles
                    raise zk.PayloadError(f"vehicle id {self.vid!r} is already alive on this zenoh network; "
                                          "choose another with --vehicle-id")
            self._tel_pub = s.declare_publisher(zk.telemetry_key(self.vid), encoding=self._json,
                                                congestion_control=zenoh.CongestionControl.DROP, express=True)
            self._status_pub = s.declare_publisher(zk.status_key(self.vid), encoding=self._json)
            self._event_pub = s.declare_publisher(zk.events_key(self.vid), encoding=self._json)
            self._decls = [
                s.declare_queryable(zk.param_query_key(self.vid), self._requests.callback("param")),
                s.declare_queryable(zk.param_set_key(self.vid), self._requests.callback("param_set")),
                s.declare_queryable(zk.command_key(self.vid), self._requests.callback("command")),
                s.declare_queryable(zk.setpoint_key(self.vid), self._requests.callback("setpoint")),
                s.declare_queryable(zk.status_key(self.vid), self._requests.callback("status")),
                s.declare_subscriber(zk.setpoint_key(self.vid), self._on_setpoint_put),
            ]
            self._unsubscribe = self.params.subscribe(self._on_param)
            self._unsubscribe_events = core.subscribe_events(self._on_event)
            loop.on_step = self._on_step
            self._threads = [threading.Thread(target=self._publish, name="zenoh-publish", daemon=True),
                             threading.Thread(target=self._serve, name="zenoh-requests", daemon=True)]
            for t in self._threads:
                t.start()
            self._token = s.liveliness().declare_token(zk.alive_key(self.vid))
        except Exception:
            self._closing = True
            if loop.on_step == self._on_step:
                loop.on_step = self._prev_hook
            if hasattr(self, "_unsubscribe"):
                self._unsubscribe()
            if hasattr(self, "_unsubscribe_events"):
                self._unsubscribe_events()
            self.session.close()
            raise
        where = f"listening on {listen}" if listen else ""
        if connect:
            where += f"{', ' if where else ''}connecting to {connect}"
        if security:
            where += (" (TLS, the router's access control)" if mode == "client" else
                      " (TLS with client certificates, user/password, access control by role)")
        say(f"zenoh: vehicle {self.vid} {where}; telemetry every {self._every} steps on vtav/{self.vid}/...")

    # --- the loop thread ---------------------------------------------------------------------------
    def _on_step(self, core) -> None:
        self._count += 1
        if self._count >= self._every:
            self._count = 0
            try:  # references and seven numbers: every field is made on the publisher's thread
                self._handed.append((core.latest, self.loop.stats.raw(), time.time()))
                self.stats.offered += 1
                if not self._woken:
                    self._woken = True
                    self._wake.put(None)
            except Exception as e:  # telemetry must never stop the loop
                self._snapshot_failed(e)
        if self._prev_hook is not None:
            self._prev_hook(core)

    def _on_event(self, kind: str, fields: dict) -> None:
        """An event, on the thread it happened on (the loop's among them): numbered, stamped and queued for the
        publisher, or dropped (counted) when EVENT_QUEUE are waiting. Nothing is encoded here."""
        seq = next(self._event_seqs)
        if self._events_queued - self._events_taken >= EVENT_QUEUE:
            self.stats.events_dropped = next(self._event_drops)
            return
        self._events_queued = next(self._event_queued)
        time_usec, t_s = self.core.event_clock()
        self._events.put((seq, time.time(), time_usec, t_s, kind, fields))
        self.stats.events_offered = seq
        self._wake.put(None)

    def _publish_events(self) -> None:
        """Every event waiting, encoded and published (the publisher's thread)."""
        get = self._events.get_nowait
        while True:
            try:
                seq, wall, time_usec, t_s, kind, fields = get()
            except queue.Empty:
                return
            self._events_taken += 1
            try:
                self._event_pub.put(zk.encode_event(self.vid, seq, wall, time_usec, t_s, kind, fields))
                self.stats.events_published += 1
            except Exception as e:  # said once: a line said is itself an event
                self._event_errors += 1
                if self._event_errors == 1 and not self._closing:
                    self.say(f"zenoh: an event was not published ({type(e).__name__}: {e}); counting the rest")

    def _publish_telemetry(self) -> None:
        """The samples handed over since the last put (at most TEL_BATCH_MAX), in one message: the newest, with
        the others under ``earlier``, oldest first (each with its own ``seq``)."""
        stats, handed = self.stats, self._handed
        measure = self._tel_seq % stats.EVERY < len(handed)
        c0 = time.thread_time() if measure else 0.0
        samples = []
        while handed and len(samples) < zk.TEL_BATCH_MAX:
            one = handed.popleft()
            try:
                samples.append({"vehicle": self.vid, "seq": self._tel_seq + 1, **telemetry_fields(*one)})
            except Exception as e:
                self._snapshot_failed(e)
                continue
            self._tel_seq += 1
        if not samples:
            return
        msg = samples[-1]
        if len(samples) > 1:
            msg[zk.TELEMETRY_EARLIER] = samples[:-1]
        try:
            data = zk.encode(msg)
        except Exception as e:
            self._snapshot_failed(e)
            return
        if measure:
            used = (time.thread_time() - c0) / len(samples)
            stats.python_s += used
            stats.measured += 1
            if used > stats.python_max_s:
                stats.python_max_s = used
        self._last_put = time.monotonic()
        try:
            self._tel_pub.put(data)
            stats.published += len(samples)
            stats.puts += 1
        except Exception as e:
            if not self._closing:
                self.say(f"zenoh: telemetry not published: {e}")

    def _snapshot_failed(self, e: Exception) -> None:
        self.snapshot_errors += 1
        if self.snapshot_errors == 1:
            self.say(f"zenoh: telemetry snapshot failed ({type(e).__name__}: {e}); skipping samples")

    def _on_param(self, name: str, old, new) -> None:
        if name == "TEL_RATE_HZ":
            self._set_rate()

    def _set_rate(self) -> None:
        rate = self.params.get("TEL_RATE_HZ")
        self._every = max(1, round(self._rate_hz / rate))

    @property
    def telemetry_rate_hz(self) -> float:
        return self._rate_hz / self._every

    # --- the publisher thread ----------------------------------------------------------------------
    def _publish(self) -> None:
        next_status = time.monotonic()
        wait = self._wake.get
        while not self._closing:
            now = time.monotonic()
            if now >= next_status:
                try:
                    self._status_pub.put(zk.encode(self.status()))
                except Exception as e:  # a closing session; never crash the thread silently
                    if not self._closing:
                        self.say(f"zenoh: status not published: {e}")
                next_status = now + 1.0 / max(self.params.get("TEL_STATUS_HZ"), 0.1)
            if not self._handed:
                try:
                    wait(timeout=max(0.0, min(next_status - now, 0.1)))
                except queue.Empty:
                    continue
            self._woken = False  # before the samples are taken: a hand-over after this wakes the thread again
            self._publish_events()
            if not self._handed or self._closing:
                continue
            early = self._last_put + self._put_min_s - time.monotonic()
            if early > 0.0:  # put at most TEL_PUT_MAX_HZ: what comes meanwhile goes in the same message
                time.sleep(early)
            self._publish_telemetry()

        self._publish_events()  # the last ones (a disarm at the end, say), before the session closes

    def status(self) -> dict:
        """The status message (see protocols.zenoh_keys.STATUS_FIELDS)."""
        st, loop = self.core.status(), self.loop
        age = loop.last_sensor_age_s()
        return {
            "schema": zk.SCHEMA_VERSION, "vehicle": self.vid, "seq": next(self._status_seqs),
            "wall_time_s": time.time(),
            "armed": st.armed, "phase": ch.PHASE_NAMES.get(st.phase, str(st.phase)),
            "controller": st.controller, "estimator": st.estimator, "aligned": st.aligned,
            "arm_refusal": st.arm_refusal, "failsafe": list(st.failsafe),
            "failsafe_trips": st.failsafe_trips, "height_hold": st.height_hold,
            "lockstep": st.lockstep, "rate_hz": st.rate_hz, "tel_rate_hz": self.telemetry_rate_hz,
            "sensor_age_s": age, "link_ok": age is not None and age <= self.params.get("FS_SENS_TO"),
            "link": loop.link.stats.as_dict(), "commands_applied": st.commands_applied,
            "requests_refused": self.refused, "last_refusal": self.last_refusal,
            "commands_refused": st.commands_refused, "dt_bounded": st.dt_bounded,
            "param_notices": list(st.notices), "landed_state": LandedState(st.landed_state).name.lower(),
            "flight_mode": str(st.flight_mode), "home": list(st.home) if st.home is not None else None,
            "mavlink": self.mavlink.status() if self.mavlink is not None else None,
            **logbudget.status_fields(getattr(loop.log, "budget", None)),  # size and cap of the logs
            "log_rows_dropped": getattr(loop.log, "rows_dropped", 0),
            "loop_gaps": loop.gaps.snapshot(), "sensor_timeouts": st.failsafe_trips_by.get("sensor_timeout", 0),
            "gain_bound": st.gain_bound,
        }

    # --- requests ------------------------------------------------------------------------------------
    def _on_setpoint_put(self, sample) -> None:
        if not self._requests.put(("setpoint", None, sample.payload.to_bytes())):
            self._refuse("setpoint (put)", "busy: too many requests waiting")

    def _serve(self) -> None:
        for kind, query, data in self._requests.serve(lambda: self._closing):
            try:
                if query is not None:
                    data = query.payload.to_bytes() if query.payload is not None else None
                    if data is None and kind in ("param", "status"):
                        data = zk.encode({})  # a bare `get` lists the parameters / reads the status
                try:
                    reply, ok = self.handle(kind, data), True
                except (zk.PayloadError, ValueError, TimeoutError) as e:  # CommandError, ParamError too
                    reply, ok = zk.refusal(str(e)), False
                    self._refuse(kind if query is not None else f"{kind} (put)", str(e))
                except Exception as e:  # never let one request stop the node
                    reply, ok = zk.refusal(f"internal error: {type(e).__name__}: {e}"), False
                    self._refuse(kind, f"internal error: {type(e).__name__}: {e}")
                if query is not None:
                    if ok:
                        query.reply(self._reply_key[kind], reply, encoding=self._json)
                    else:
                        query.reply_err(reply, encoding=self._json)
            except Exception as e:
                if not self._closing:
                    self.say(f"zenoh: could not answer a {kind} request: {e}")
            finally:
                if query is not None:
                    query.drop()  # sends the final reply, so the querier does not wait for its timeout

    def _refuse(self, kind: str, message: str) -> None:
        self.refused += 1
        self.last_refusal = f"{kind}: {message}"
        if self.refused <= LOG_REFUSALS or self.refused % 100 == 0:
            self.say(f"zenoh: refused {kind} request #{self.refused}: {message}")

    def handle(self, kind: str, data: bytes | None) -> bytes:
        """Serve one request payload; returns the acknowledgement, raises with the reason of a refusal."""
        msg = zk.decode(data, f"{kind} request")
        if kind == "status":
            return zk.ack(status=self.status())
        if kind in ("param", "param_set"):  # the reads and the writes come on keys of their own
            return self._param(msg, zk.PARAM_SET if kind == "param_set" else zk.PARAM)
        if kind == "command":
            cmd, args = zk.parse_command_request(msg)
            result = self._submit(cmd, **args)
            return zk.ack(command=cmd, result=result)
        if kind == "setpoint":
            result = self._submit("setpoint", **zk.parse_setpoint(msg))
            return zk.ack(command="setpoint", result=result)
        raise zk.PayloadError(f"request kind {kind!r} is not served")

    def _submit(self, command: str, /, **args):
        """Through the core's one validated path; applied at the next step boundary and logged there."""
        pending = self.core.submit(command, source="zenoh", **args)
        return pending.wait(self.request_timeout_s)

    def _param(self, msg: dict, leaf: str) -> bytes:
        op, name, value = zk.parse_param_request(msg, leaf)
        params = self.params
        if op == "list":
            return zk.ack(params=[zk.param_meta(e.definition, e.value) for e in params.list()])
        definition = params.definition(name)  # ParamError naming close matches when unknown
        if op == "get":
            return zk.ack(param=zk.param_meta(definition, params.get(name)))
        old = params.get(name)
        stored = self._submit("param_set", name=name, value=value)
        return zk.ack(param=zk.param_meta(definition, stored), old=old)

    # --- shutdown ------------------------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare the token first (the GCS sees the vehicle go), then stop the threads and the session."""
        if self._closing:
            return
        self._closing = True
        if self.loop.on_step == self._on_step:
            self.loop.on_step = self._prev_hook
        self._unsubscribe()
        self._unsubscribe_events()
        try:
            self._token.undeclare()
        except Exception:
            pass
        self._wake.put(None)
        for t in self._threads:
            t.join(timeout=3.0)
        try:
            self.session.close()
        except Exception as e:
            self.say(f"zenoh: session close: {e}")
