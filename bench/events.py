"""`make bench`: what the autopilot's event stream (``vtav/<id>/events``) costs the thread that emits an event (the
control loop's among them), and the rate its publisher sustains, in-process on real zenoh (loopback).

``python -m bench.events [--rounds 7] [--events 2000] [--burst 5000]``

- **Cost on the emitting thread**: ``Autopilot.events.emit`` of a parameter event, timed over ``--events`` calls,
  with no sink (no zenoh node: the call and its keyword arguments) and with the zenoh node's sink (numbered,
  stamped, queued, a token for the publisher), a subscriber listening; the two alternate, ``--rounds`` times, and
  each round's ratio is taken (the host's drift cancels); the medians are printed, and the node's cost per event
  (the difference) against the control period at 1 kHz.
- **Rate**: a burst of ``--burst`` events emitted as fast as one thread can; how long the publisher takes to put
  them all, the events a second that makes, what the subscriber received and what the queue dropped (it holds
  1024: a burst beyond that is dropped, counted, never waited for).

A flight emits a few events a second at most (a line said, a parameter set, a mode change); ``bench.loop_gaps``
counts the events its ground station receives in each flight.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from protocols import zenoh_keys as zk


def _core():
    from autopilot import config as apconfig
    from autopilot.core import Autopilot
    from autopilot.params import PARAMS, ParamStore
    from plumbing.scenarios import resolve_scenario

    return Autopilot(apconfig.load(resolve_scenario("hover")), ParamStore(PARAMS), 1000.0, lockstep=True,
                     say=lambda s: None)


class _Link:
    class stats:  # noqa: N801 - the attribute the node reads from a real link
        @staticmethod
        def as_dict():
            return {"datagrams_in": 0}


def _emit_cost(core, n: int) -> float:
    """Seconds per ``emit`` of a parameter event, over ``n`` calls."""
    emit = core.events.emit
    t0 = time.perf_counter()
    for i in range(n):
        emit("param", name="SAC_KP", old=5.0, new=5.0 + i * 1e-6, source="bench")
    return (time.perf_counter() - t0) / n


def _drain(node, target: int, limit_s: float = 30.0) -> None:
    deadline = time.monotonic() + limit_s
    while node.stats.events_published + node.stats.events_dropped < target and time.monotonic() < deadline:
        time.sleep(0.005)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.events", description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--events", type=int, default=2000, help="events timed per round and side")
    ap.add_argument("--burst", type=int, default=5000, help="events of the rate's burst")
    a = ap.parse_args(argv)
    import socket

    from autopilot.links.zenoh_node import EVENT_QUEUE, ZenohNode
    from autopilot.loop import ControlLoop
    from gcs.client import Client

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bare, core = _core(), _core()
    node = ZenohNode(core, ControlLoop(core, _Link(), say=lambda s: None), vehicle_id="vbench",
                     listen=f"tcp/127.0.0.1:{port}", say=lambda s: None)
    received = [0]
    client = Client(f"tcp/127.0.0.1:{port}", vehicle="vbench", timeout=3.0)
    def count(_sample) -> None:
        received[0] += 1

    sub = client.session.declare_subscriber(zk.events_key("vbench"), count)
    try:
        deadline = time.monotonic() + 10
        while received[0] == 0 and time.monotonic() < deadline:  # the subscription has reached the node
            core.events.emit("text", severity="info", text="hello")
            time.sleep(0.05)
        print(f"bench events: {a.rounds} rounds of {a.events} events each, without and with the zenoh node's sink "
              f"(load average {os.getloadavg()[0]:.2f})", flush=True)
        without, with_node, ratios = [], [], []
        for _ in range(a.rounds):
            before = node.stats.events_published + node.stats.events_dropped
            b = _emit_cost(bare, a.events)
            w = _emit_cost(core, a.events)
            _drain(node, before + a.events)  # the publisher idle again before the next round
            without.append(b)
            with_node.append(w)
            ratios.append(w / b)
        b, w = statistics.median(without), statistics.median(with_node)
        print(f"  emit on the emitting thread: {b * 1e6:.2f} us without a sink, {w * 1e6:.2f} us with the node's "
              f"(median ratio {statistics.median(ratios):.2f}x); the node's hand-over {(w - b) * 1e6:.2f} us an "
              f"event, {(w - b) / 1e-3:.2%} of a 1 kHz control period")
        time.sleep(1.0)  # the rounds' last events received
        st0 = node.stats.as_dict()
        got0 = received[0]
        t0 = time.perf_counter()
        for i in range(a.burst):
            core.events.emit("mode", old="hold", new=f"m{i}")
        emitted = time.perf_counter() - t0
        _drain(node, st0["events_published"] + st0["events_dropped"] + a.burst)
        took = time.perf_counter() - t0
        st = node.stats.as_dict()
        published = st["events_published"] - st0["events_published"]
        dropped = st["events_dropped"] - st0["events_dropped"]
        time.sleep(0.5)
        print(f"  a burst of {a.burst} events (queue {EVENT_QUEUE}): emitted in {emitted * 1e3:.1f} ms, published "
              f"{published} in {took * 1e3:.0f} ms ({published / max(took, 1e-9):,.0f} events/s), dropped {dropped}, "
              f"received {received[0] - got0}")
    finally:
        sub.undeclare()
        client.close()
        node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
