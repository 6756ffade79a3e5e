"""The autopilot's event stream (``vtav/<id>/events``): its schema and decoder (property tests: any payload is an
event or a clear refusal), the access rules, where the core makes its events, and the zenoh node's hand-over
(numbered, queued, bounded, dropped and counted, published off the loop's thread), in-process on real zenoh."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.events import Events, severity_of
from plumbing import zenoh_security as sec
from protocols import channels as ch
from protocols import zenoh_keys as zk
from tests.unit.protocols.test_zenoh_schema import PARAMS, _free_tcp_port, _Link

pytestmark = pytest.mark.unit
REPO = Path(__file__).resolve().parents[3]

SAMPLES = {
    "text": {"severity": "warning", "text": "warning: a line"},
    "param": {"name": "SAC_KP", "old": 5.0, "new": 4.5, "source": "zenoh"},
    "arming": {"armed": True, "why": "release"},
    "mode": {"old": "hold", "new": "land"},
    "failsafe": {"monitor": "attitude", "entered": True, "action": "land", "detail": "failsafe attitude entered"},
    "k_bound": {"old": 160.0, "new": 80.0, "lowered": True, "why": "limit cycle"},
    "phase": {"old": "hold", "new": "flight"},
    "battery": {"old": "ok", "new": "low", "text": "battery low: 15 % remaining, 44.1 V"},
}


def _event(kind: str, /, **over) -> dict:
    body = {"schema": 1, "vehicle": "v0", "seq": 3, "wall_time_s": 1.7e9, "time_usec": 4_000_000, "t_s": 1.0,
            "kind": kind, **SAMPLES[kind]}
    body.update(over)
    return body


# --- the schema -------------------------------------------------------------------------------------------------

def test_every_kind_has_a_sample_and_round_trips():
    assert set(SAMPLES) == set(zk.EVENT_KINDS)
    for kind, fields in SAMPLES.items():
        data = zk.encode_event("v0", 7, 1.7e9, None, -1.0, kind, fields)
        ev = zk.decode_event(data)
        assert ev == {"schema": 1, "vehicle": "v0", "seq": 7, "wall_time_s": 1.7e9, "time_usec": None, "t_s": -1.0,
                      "kind": kind, **fields}
        assert list(ev)[:7] == [f[0] for f in zk.EVENT_COMMON]


@pytest.mark.parametrize("change, words", [
    ({"kind": "nonsense"}, "kind 'nonsense' is not accepted; accepted: text, param"),
    ({"kind": None}, "kind None is not accepted"),
    ({"seq": "3"}, "seq = '3' is not accepted; accepted: a whole number"),
    ({"seq": 3.5}, "seq = 3.5 is not accepted"),
    ({"t_s": None}, "t_s = None is not accepted; accepted: a finite number"),
    ({"time_usec": True}, "time_usec = True is not accepted; accepted: a whole number or null"),
    ({"extra": 1}, "field(s) 'extra' are not accepted"),
    ({"vehicle": "a/b"}, "vehicle id 'a/b' is not accepted"),
    ({"schema": 2}, "schema 2 is not accepted"),
])
def test_the_decoder_says_what_is_wrong(change, words):
    with pytest.raises(zk.PayloadError, match=None) as e:
        zk.decode_event(json.dumps(_event("param", **change)))
    assert words in str(e.value)


def test_a_missing_field_a_wrong_type_and_a_bad_severity_are_refused():
    body = _event("arming")
    del body["why"]
    with pytest.raises(zk.PayloadError, match="field.s. why missing"):
        zk.decode_event(json.dumps(body))
    with pytest.raises(zk.PayloadError, match="armed = 1 is not accepted; accepted: true or false"):
        zk.decode_event(json.dumps(_event("arming", armed=1)))
    with pytest.raises(zk.PayloadError, match="severity 'loud' is not accepted; accepted: emergency, alert"):
        zk.decode_event(json.dumps(_event("text", severity="loud")))
    with pytest.raises(zk.PayloadError, match="new = NaN is not accepted|new = nan is not accepted"):
        zk.decode_event('{"schema":1,"vehicle":"v0","seq":1,"wall_time_s":1,"time_usec":null,"t_s":0,'
                        '"kind":"param","name":"A","old":1,"new":NaN,"source":"x"}')
    long = zk.encode_event("v0", 1, 1.0, 1, 0.0, "text", {"severity": "info", "text": "x" * 10_000})
    assert len(zk.decode_event(long)["text"]) == zk.EVENT_MAX_TEXT  # cut by the encoder, accepted


JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=20),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                max_size=4), max_leaves=12)


def _decoded_or_refused(data) -> None:
    try:
        ev = zk.decode_event(data)
    except zk.PayloadError as e:
        assert str(e)
        return
    assert ev["kind"] in zk.EVENT_KINDS


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_give_an_event_or_a_refusal(data):
    _decoded_or_refused(data)


@settings(max_examples=300, deadline=None)
@given(JSON)
def test_any_json_gives_an_event_or_a_refusal(value):
    _decoded_or_refused(json.dumps(value))


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(sorted(SAMPLES)), st.data())
def test_a_valid_event_with_a_field_changed_or_dropped_is_an_event_or_a_refusal(kind, data):
    body = _event(kind)
    name = data.draw(st.sampled_from(sorted(body)))
    if data.draw(st.booleans()):
        del body[name]
    else:
        body[name] = data.draw(JSON)
    _decoded_or_refused(json.dumps(body))


def test_every_kind_and_field_is_documented():
    doc = (REPO / "docs" / "protocol.md").read_text(encoding="utf-8")
    assert "vtav/<id>/events" in doc
    for kind, fields in zk.EVENT_KINDS.items():
        assert f"`{kind}`" in doc
        for name, *_ in fields:
            assert f"`{name}`" in doc, f"docs/protocol.md does not describe the {kind} event's {name}"


# --- who may use the key ----------------------------------------------------------------------------------------

def test_observers_may_subscribe_to_the_events_and_nobody_but_the_vehicle_may_put_there():
    assert zk.EVENTS in zk.READ_LEAVES and zk.EVENTS not in zk.WRITE_LEAVES
    acl = sec.access_control()
    rules = {r["id"]: r for r in acl["rules"]}
    pol = {p["id"]: p["rules"] for p in acl["policies"]}

    def allowed(role: str, flow: str = "ingress") -> set:
        return {(m, k) for rid in pol[role] if rules[rid]["permission"] == "allow" and rules[rid]["flows"] == [flow]
                for m in rules[rid]["messages"] for k in rules[rid]["key_exprs"]}

    key = zk.any_vehicle_key(zk.EVENTS)
    assert ("declare_subscriber", key) in allowed("observer") and ("declare_subscriber", key) in allowed("operator")
    for role in ("observer", "operator", "simulator"):
        puts = {k for m, k in allowed(role) if m == "put"}
        assert key not in puts and f"{zk.PREFIX}/**" not in puts, (role, puts)


# --- where the core makes them ----------------------------------------------------------------------------------

def test_severity_of_the_output_lines():
    assert severity_of("t=1.000 s zenoh: param_set {} -> ok") == "info"
    assert severity_of("warning: a saved value set aside") == "warning"
    assert severity_of("t=2.000 s arming refused: estimator: not aligned") == "warning"
    assert severity_of("failsafe attitude entered at t=3.000 s: tilt beyond 0.8 rad") == "critical"
    assert all(severity_of(t) in zk.SEVERITIES for t in ("", "x", "failsafe attitude cleared"))


def test_a_sink_that_raises_is_counted_and_the_others_still_hear():
    ev, got = Events(), []
    ev.emit("text", text="nobody listens")  # no sinks: nothing to do
    ev.subscribe(lambda k, f: 1 / 0)
    unsub = ev.subscribe(lambda k, f: got.append((k, f)))
    ev.emit("mode", old="hold", new="land")
    assert got == [("mode", {"old": "hold", "new": "land"})] and ev.errors == 1
    unsub()
    ev.emit("mode", old="land", new="idle")
    assert len(got) == 1


@pytest.fixture
def core():
    from autopilot import config as apconfig
    from autopilot.core import Autopilot
    from autopilot.params import ParamStore
    from plumbing.scenarios import resolve_scenario

    c = Autopilot(apconfig.load(resolve_scenario("hover")), ParamStore(PARAMS), 1000.0, lockstep=True,
                  say=lambda s: None)
    got: list[tuple[str, dict]] = []
    c.subscribe_events(lambda kind, fields: got.append((kind, dict(fields))))
    return c, got


def _check(kind: str, fields: dict) -> dict:
    """What the core made, as the node would publish it, decoded: every event the core makes is a valid one."""
    return zk.decode_event(zk.encode_event("v0", 1, time.time(), None, -1.0, kind, fields))


def test_the_core_tells_parameter_changes_with_their_source_and_its_lines_as_text(core):
    c, got = core
    old = c.params.get("SAC_GAMMA")
    p = c.submit("param_set", source="zenoh", name="SAC_GAMMA", value=3.5)
    c.process_commands(-1.0)
    assert p.error is None
    params = [f for k, f in got if k == "param"]
    assert params == [{"name": "SAC_GAMMA", "old": old, "new": 3.5, "source": "zenoh"}]
    texts = [f for k, f in got if k == "text"]
    assert any("zenoh: param_set" in f["text"] and f["severity"] == "info" for f in texts)  # the bus's line
    c.params.set("SAC_GAMMA", 3.0)  # a change outside the command path
    assert [f["source"] for k, f in got if k == "param"][-1] == "store"
    c.tell("warning: something to see")
    assert got[-1] == ("text", {"severity": "warning", "text": "warning: something to see"})
    for kind, fields in got:
        _check(kind, fields)


def test_the_core_tells_failsafes_the_bound_of_k_arming_and_the_mode(core):
    c, got = core
    msg = c.failsafe.set("attitude", True, 2.0, "tilt beyond 0.8 rad")
    fs = [f for k, f in got if k == "failsafe"]
    assert fs == [{"monitor": "attitude", "entered": True, "action": c.laws.binding.failsafe.action,
                   "detail": msg}]
    c.failsafe.set("attitude", False, 4.0)
    assert [f["entered"] for k, f in got if k == "failsafe"] == [True, False]
    bound = c.laws.bound
    old = bound.in_force
    bound.limit_cycle(3.0, c.laws.controller)
    kb = [f for k, f in got if k == "k_bound"]
    assert kb == [{"old": old, "new": pytest.approx(old / 2), "lowered": True, "why": "limit cycle"}]
    c._on_armed("zenoh command")
    assert [f for k, f in got if k == "arming"] == [{"armed": True, "why": "zenoh command"}]
    c.flight.mode = type(c.flight.mode)("land")
    c.after_reply()
    assert [f for k, f in got if k == "mode"] == [{"old": "hold", "new": "land"}]
    c.after_reply()  # no change: no event
    assert len([k for k, _ in got if k == "mode"]) == 1
    for kind, fields in got:
        _check(kind, fields)


def test_the_tilts_commanded_are_what_the_controls_carry():
    controls = ch.rotor_controls((5.0, 5.1, 5.2))
    assert ch.tilt_commands(controls) == ch.TILTS_HELD_RAD == (0.0, 0.0)


# --- the node's hand-over ---------------------------------------------------------------------------------------

@pytest.fixture
def node(core):
    from autopilot.links.zenoh_node import ZenohNode
    from autopilot.loop import ControlLoop

    c, _ = core
    loop = ControlLoop(c, _Link(), say=lambda s: None)
    port = _free_tcp_port()
    n = ZenohNode(c, loop, vehicle_id="vunit", listen=f"tcp/127.0.0.1:{port}", say=c.tell)
    yield n, c, f"tcp/127.0.0.1:{port}"
    n.close()


def _subscribe(ep: str):
    from gcs.client import Client

    client = Client(ep, vehicle="vunit", timeout=3.0)
    got: list[dict] = []
    sub = client.session.declare_subscriber(zk.events_key("vunit"),
                                            lambda s: got.append(zk.decode_event(s.payload.to_bytes())))
    return client, sub, got


def test_events_reach_a_subscriber_numbered_and_stamped(node):
    n, c, ep = node
    client, sub, got = _subscribe(ep)
    try:
        deadline = time.monotonic() + 10
        i = 0
        while not any(e["kind"] == "param" for e in got) and time.monotonic() < deadline:
            i += 1  # until the subscription has reached the node: a new value each time
            c.submit("param_set", source="zenoh", name="SAC_GAMMA", value=1.0 + 0.01 * i)
            c.process_commands(-1.0)
            time.sleep(0.05)
        time.sleep(0.2)
    finally:
        sub.undeclare()
        client.close()
    params = [e for e in got if e["kind"] == "param"]
    assert params and params[0]["source"] == "zenoh" and params[0]["vehicle"] == "vunit"
    assert params[0]["time_usec"] is None and params[0]["t_s"] == -1.0  # no sample yet
    seqs = [e["seq"] for e in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    st_ = n.stats.as_dict()
    assert st_["events_published"] >= len(got) and st_["events_dropped"] == 0


def test_a_full_queue_drops_and_counts_and_the_seq_shows_the_gap(node, monkeypatch):
    from autopilot.links import zenoh_node

    n, c, ep = node
    client, sub, got = _subscribe(ep)
    try:
        time.sleep(1.0)  # the subscription reaches the node
        monkeypatch.setattr(zenoh_node, "EVENT_QUEUE", 4)
        woken = n._wake
        n._wake = __import__("queue").SimpleQueue()  # the publisher waits on the old one: nothing is taken
        base = n.stats.events_offered
        for i in range(10):
            c.events.emit("mode", old="hold", new=f"m{i}")
        assert n.stats.events_dropped == 6
        n._wake = woken
        woken.put(None)
        deadline = time.monotonic() + 5
        while len([e for e in got if e["kind"] == "mode"]) < 4 and time.monotonic() < deadline:
            time.sleep(0.02)
        modes = [e for e in got if e["kind"] == "mode"]
        assert [e["new"] for e in modes] == ["m0", "m1", "m2", "m3"]
        assert [e["seq"] for e in modes] == [base + 1, base + 2, base + 3, base + 4]
        assert n.stats.as_dict()["events_dropped"] == 6
        for i in range(4):  # the drops do not use up the queue: once drained it holds as many again
            c.events.emit("mode", old="hold", new=f"again{i}")
        deadline = time.monotonic() + 5
        while len([e for e in got if e["kind"] == "mode"]) < 8 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        sub.undeclare()
        client.close()
    modes = [e for e in got if e["kind"] == "mode"]
    assert [e["new"] for e in modes][4:] == [f"again{i}" for i in range(4)]
    assert [e["seq"] for e in modes][4:] == [base + 11, base + 12, base + 13, base + 14]  # after the gap
    assert n.stats.as_dict()["events_dropped"] == 6


def test_nothing_is_encoded_on_the_emitting_thread(node, monkeypatch):
    """The loop's side of an event: numbered and queued; the encoder runs on the publisher's thread only."""
    n, c, _ = node
    threads: list[str] = []
    real = zk.encode_event

    def spy(*a, **k):
        threads.append(threading.current_thread().name)
        return real(*a, **k)

    monkeypatch.setattr(zk, "encode_event", spy)
    c.events.emit("phase", old="hold", new="flight")
    deadline = time.monotonic() + 3
    while not threads and time.monotonic() < deadline:
        time.sleep(0.01)
    assert threads and set(threads) == {"zenoh-publish"}
