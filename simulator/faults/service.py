"""The simulator's zenoh side: the ground station's faults at run time (``vtav gcs fault``).

The simulator opens a session of its own, a zenoh *client* of the autopilot's listener (it listens nowhere),
with the vehicle's id, and serves under ``vtav/<id>/sim/`` (``protocols/zenoh_keys.py``):

* ``sim/faults``: the catalogue (``simulator/faults/catalogue.py``), the active faults and the mode;
* ``sim/fault``: ``inject`` and ``clear``, checked in full here (an unknown fault or argument is refused with
  what is accepted), then applied by the loop at its next step boundary and only then acknowledged, with the
  step and the run time it took effect at;
* ``sim/events``: a put for every fault that starts or ends, from a scenario event or a ground station.

Requests are served on a thread of their own (zenoh's callbacks only hand them over, through the
``plumbing.zenoh_session.RequestQueue`` the autopilot's node uses too), and a refusal never stops
the loop: the simulator keeps stepping whatever arrives. Under ``vtav sitl --secure`` the session proves the
``simulator`` credential of ``plumbing/zenoh_security.py``, whose rules let it serve these keys and nothing else.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

from plumbing.arguments import seconds
from plumbing.zenoh_session import RequestQueue, open_session
from protocols import zenoh_keys as zk
from simulator.faults.catalogue import CATALOGUE, FaultError, describe
from simulator.faults.timeline import Event, Timeline

REQUEST_QUEUE = 16


class FaultNode:
    """The simulator's zenoh session serving the fault keys of ``vehicle_id`` from ``timeline``."""

    def __init__(self, timeline: Timeline, vehicle_id: str, connect: str, *, security: dict | None = None,
                 say: Callable[[str], None] = print) -> None:
        import zenoh

        self.timeline = timeline
        self.vid = zk.check_vehicle_id(vehicle_id)
        self.say = say
        self._json = zenoh.Encoding.APPLICATION_JSON
        self._requests = RequestQueue(REQUEST_QUEUE, zk.refusal("busy: too many fault requests waiting; try again"))
        self._closing = False
        self.session = open_session(connect=connect, security=security, mode="client")
        s = self.session
        self._events = s.declare_publisher(zk.sim_events_key(self.vid), encoding=self._json)
        self._decls = [s.declare_queryable(zk.sim_faults_key(self.vid), self._requests.callback("list")),
                       s.declare_queryable(zk.sim_fault_key(self.vid), self._requests.callback("fault"))]
        self._thread = threading.Thread(target=self._serve, name="zenoh-faults", daemon=True)
        self._thread.start()
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()  # fault events from the loop, encoded elsewhere
        self._publisher = threading.Thread(target=self._publish, name="zenoh-fault-events", daemon=True)
        self._publisher.start()

    def _serve(self) -> None:
        for kind, query, _ in self._requests.serve(lambda: self._closing):
            try:
                try:
                    data = query.payload.to_bytes() if query.payload is not None else None
                    reply, ok = self.handle(kind, data), True
                except (zk.PayloadError, FaultError) as e:
                    reply, ok = zk.refusal(str(e)), False
                except Exception as e:  # never let one request stop the node
                    reply, ok = zk.refusal(f"internal error: {type(e).__name__}: {e}"), False
                key = zk.sim_faults_key(self.vid) if kind == "list" else zk.sim_fault_key(self.vid)
                if ok:
                    query.reply(key, reply, encoding=self._json)
                else:
                    query.reply_err(reply, encoding=self._json)
            except Exception as e:
                if not self._closing:
                    self.say(f"zenoh: could not answer a fault request: {e}")
            finally:
                query.drop()  # sends the final reply, so the querier does not wait for its timeout

    def handle(self, kind: str, data: bytes | None) -> bytes:
        """The reply to one request (PayloadError or FaultError when it is refused)."""
        tl = self.timeline
        if kind == "list":
            return zk.ack(vehicle=self.vid, lockstep=tl.lockstep, faults=[describe(f) for f in CATALOGUE],
                          active=[e.record() for e in list(tl.active)])
        op, fault, args, duration_s = zk.parse_fault_request(zk.decode(data, "fault request"))
        req = tl.submit(tl.check_request(op, fault, args, duration_s))
        if req.error is not None:
            raise zk.PayloadError(f"fault {op}: {req.error}")
        return zk.ack(op=op, **req.result)

    def publish(self, what: str, e: Event) -> None:
        """A fault started or ended (on the loop's thread: its record handed to the publisher's thread, which
        encodes and puts it; the loop does no JSON)."""
        self._outbox.put((what, e.record()))

    def _publish(self) -> None:
        while True:
            item = self._outbox.get()
            if item is None:
                return
            what, record = item
            try:
                self._events.put(zk.encode({"vehicle": self.vid, "event": what, **record}))
            except Exception as err:
                if not self._closing:
                    self.say(f"zenoh: could not publish a fault event: {err}")

    def close(self) -> None:
        self._outbox.put(None)  # what the loop handed over goes out first
        self._publisher.join(timeout=1.0)
        self._closing = True
        self._requests.put(None)  # wakes the serving thread (full: it sees the flag within 0.2 s)
        self._thread.join(timeout=1.0)
        for d in self._decls:
            d.undeclare()
        self._events.undeclare()
        t = threading.Thread(target=self.session.close, name="zenoh-close", daemon=True)
        t.start()
        t.join(timeout=1.0)


# --- the process's options (simulator/app.py) ---------------------------------------------------------------

OPEN_RETRY_S = 0.5  # the autopilot's listener may come up after the simulator: try again this often


def add_arguments(ap) -> None:
    """``--zenoh``, ``--vehicle-id``, ``--zenoh-secrets`` of ``vtav sim``."""
    ap.add_argument("--zenoh", default="off", metavar="ENDPOINT|auto|off",
                    help="serve the ground station's faults (vtav gcs fault) on zenoh, connecting to ENDPOINT; "
                         "auto: the autopilot's listener of the instance (tcp/127.0.0.1:7447+i, tls/ with "
                         "--zenoh-secrets); off (the default): no zenoh")
    ap.add_argument("--vehicle-id", default=None, help="zenoh vehicle id (default v<instance>, as the autopilot's)")
    ap.add_argument("--zenoh-secrets", default=None, metavar="DIR",
                    help="secure zenoh: the simulator's credential (DIR/simulator of `vtav sitl --secure`)")
    ap.add_argument("--zenoh-wait", type=seconds(zero="one attempt"), default=60.0, metavar="S",
                    help="keep trying to reach the autopilot's zenoh listener this long (default 60; 0: one attempt)")


def plan(args, inst) -> tuple[str, dict | None, str] | None:
    """(endpoint, security, vehicle id) the options ask for, None for ``--zenoh off``; ValueError when they
    cannot be used (a bad endpoint or id, a missing or incomplete credential)."""
    if args.zenoh == "off":
        return None
    from plumbing.zenoh_security import SIMULATOR, gcs_security, load_credential
    from plumbing.zenoh_session import check_endpoint

    secure = args.zenoh_secrets is not None
    endpoint = inst.zenoh_listen(tls=secure) if args.zenoh == "auto" else check_endpoint(args.zenoh)
    security = gcs_security(load_credential(args.zenoh_secrets, SIMULATOR)) if secure else None
    vid = zk.check_vehicle_id(args.vehicle_id or f"v{inst.index}")
    return endpoint, security, vid


def start(sim, where: tuple[str, dict | None, str], wait_s: float) -> threading.Thread:
    """Open the simulator's node in the background (the run does not wait for zenoh), trying again until the
    autopilot's listener answers or ``wait_s`` has passed; ``sim.fault_node`` is set once it serves."""
    import time

    endpoint, security, vid = where

    def opener() -> None:
        deadline = time.monotonic() + wait_s
        while not sim._stop:
            try:
                sim.fault_node = FaultNode(sim.world.timeline, vid, endpoint, security=security, say=sim.say)
                sim.say(f"zenoh: faults served on {zk.PREFIX}/{vid}/sim/... via {endpoint}")
                return
            except Exception as e:
                if time.monotonic() >= deadline:
                    sim.say(f"zenoh: no faults at run time: could not reach {endpoint} ({e})")
                    return
                time.sleep(OPEN_RETRY_S)

    t = threading.Thread(target=opener, name="zenoh-faults-open", daemon=True)
    t.start()
    return t
