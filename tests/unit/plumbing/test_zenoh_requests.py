"""The hand-over of queries from zenoh's threads to a node's serving thread (plumbing/zenoh_session.py,
RequestQueue, used by the autopilot's and the simulator's nodes): a full queue refuses at once as busy and
closes the query, the serving thread takes the items in order and stops on the node's flag or a wake-up."""

import time

import pytest

from plumbing.zenoh_session import RequestQueue

pytestmark = pytest.mark.unit


class Query:
    def __init__(self) -> None:
        self.errors: list[bytes] = []
        self.dropped = 0

    def reply_err(self, payload: bytes, encoding=None) -> None:
        self.errors.append(payload)

    def drop(self) -> None:
        self.dropped += 1


def test_a_full_queue_refuses_as_busy_and_the_items_come_in_order_until_a_wake_up():
    rq = RequestQueue(2, b'{"ok": false, "error": "busy"}')
    a, b, c = Query(), Query(), Query()
    for q in (a, b, c):
        rq.callback("param")(q)
    assert (a.errors, b.errors, c.errors) == ([], [], [b'{"ok": false, "error": "busy"}'])
    assert (a.dropped, b.dropped, c.dropped) == (0, 0, 1)  # only the refused one is answered here
    assert rq.put(("setpoint", None, b"{}")) is False  # still full
    got = []
    for item in rq.serve(lambda: False):
        got.append(item)
        if len(got) == 2:
            assert rq.put(None) and rq.put(("late", None, None))  # a wake-up: what follows it is not served
    assert got == [("param", a, None), ("param", b, None)]


def test_serving_stops_on_the_closing_flag_within_its_poll():
    rq = RequestQueue(4, b"busy")
    closing = {"now": False}
    t0 = time.monotonic()
    gen = rq.serve(lambda: closing["now"])
    rq.put(("status", None, None))
    assert next(gen) == ("status", None, None)
    closing["now"] = True
    assert list(gen) == [] and time.monotonic() - t0 < 1.0
