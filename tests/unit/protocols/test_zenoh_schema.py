"""Unit tests of the zenoh keys and payload schema, the session config, the GCS's pure helpers, and the
autopilot's zenoh node in-process (a real core and real zenoh sessions on loopback; no processes)."""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.params import PARAMS, ParamError, check_value
from plumbing import zenoh_session as zs
from protocols import zenoh_keys as zk

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parents[3]


# --- keys --------------------------------------------------------------------------------------------

def test_keys_are_under_the_vehicle_id():
    assert zk.alive_key("v0") == "vtav/v0/alive"
    assert zk.telemetry_key("v0") == "vtav/v0/telemetry"
    assert zk.status_key("v0") == "vtav/v0/status"
    assert zk.param_query_key("v1") == "vtav/v1/param"
    assert zk.param_set_key("v1") == "vtav/v1/param/set"
    assert zk.any_vehicle_key(zk.PARAM_SET) == "vtav/*/param/set" and zk.STATUS_ANY == "vtav/*/status"
    assert zk.command_key("v1") == "vtav/v1/command"
    assert zk.setpoint_key("drone_7-a") == "vtav/drone_7-a/setpoint"
    assert zk.vehicle_of("vtav/v3/telemetry") == "v3"
    assert zk.vehicle_of("vtav/v3") is None
    assert zk.vehicle_of("other/v3/alive") is None


def test_instance_vehicle_ids_are_valid_and_distinct():
    from protocols.addresses import Instance

    ids = {Instance(i).vehicle_id for i in range(100)}
    assert len(ids) == 100
    assert all(zk.check_vehicle_id(v) == v for v in ids)
    assert Instance(3).zenoh_listen() == "tcp/127.0.0.1:7450"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "v$", "v 1", "x" * 33, None, 7, "**"])
def test_bad_vehicle_ids_are_refused(bad):
    with pytest.raises(zk.PayloadError, match="vehicle id"):
        zk.telemetry_key(bad)


# --- encoding and decoding -----------------------------------------------------------------------------

def test_encode_puts_schema_and_writes_non_finite_as_null():
    raw = zk.encode({"a": math.nan, "b": [1.0, math.inf], "c": {"d": -math.inf}, "schema": 99})
    text = raw.decode("utf-8")
    assert text.startswith('{"schema":1')
    assert json.loads(text) == {"schema": 1, "a": None, "b": [1.0, None], "c": {"d": None}}
    assert zk.decode(raw)["a"] is None


@pytest.mark.parametrize("data, needle", [
    (None, "empty"),
    (b"\xff\xfe", "not UTF-8"),
    (b"{not json", "not JSON"),
    (b"[1, 2]", "JSON list is not accepted"),
    (b'"text"', "JSON str is not accepted"),
    (b'{"op": "list"}', "schema None"),
    (b'{"schema": 2}', "schema 2"),
    (b'{"schema": true}', "schema True"),
    (b'{"schema": "1"}', "schema '1'"),
    (b"[" * 100000, "too large"),
])
def test_decode_refuses_with_a_reason(data, needle):
    with pytest.raises(zk.PayloadError) as e:
        zk.decode(data, "param request")
    assert needle in str(e.value)
    assert str(e.value).startswith("param request")


def test_decode_reads_nan_literals_so_field_checks_can_name_them():
    msg = zk.decode(b'{"schema": 1, "op": "set", "name": "SAC_KP", "value": NaN}')
    assert math.isnan(msg["value"])


# --- requests ------------------------------------------------------------------------------------------

def test_param_requests_round_trip():
    assert zk.parse_param_request(zk.decode(zk.param_request("list"))) == ("list", None, None)
    assert zk.parse_param_request(zk.decode(zk.encode({}))) == ("list", None, None)
    assert zk.parse_param_request(zk.decode(zk.param_request("get", "SAC_KP"))) == ("get", "SAC_KP", None)
    set_ = zk.decode(zk.param_request("set", "SAC_KP", 3))
    assert zk.parse_param_request(set_, zk.PARAM_SET) == ("set", "SAC_KP", 3)
    bare = zk.decode(zk.encode({"name": "SAC_KP", "value": 3}))  # on param/set the op goes without saying
    assert zk.parse_param_request(bare, zk.PARAM_SET) == ("set", "SAC_KP", 3)


def test_every_write_has_a_key_of_its_own():
    """Protocol 2: access control sees keys, not payloads, so a set on the read key is refused, naming its key,
    and the read ops are refused on the write key."""
    with pytest.raises(zk.PayloadError, match=r"param set is not served on vtav/<id>/param \(protocol 2\).*"
                                              r"vtav/<id>/param/set"):
        zk.parse_param_request(zk.decode(zk.param_request("set", "SAC_KP", 3)))
    for op in ("list", "get"):
        with pytest.raises(zk.PayloadError, match=f"op '{op}' is not accepted on vtav/<id>/param/set"):
            zk.parse_param_request({"schema": 1, "op": op, "name": "SAC_KP"}, zk.PARAM_SET)
    assert set(zk.WRITE_LEAVES).isdisjoint(zk.READ_LEAVES)
    assert zk.PROTOCOL_VERSION == 2


@pytest.mark.parametrize("msg, needle", [
    ({"op": "delete"}, "op 'delete'"),
    ({"op": "get"}, "name None"),
    ({"op": "get", "name": 5}, "name 5"),
    ({"op": "set", "name": "SAC_KP"}, "no value"),
    ({"op": "set", "name": "SAC_KP", "value": 1, "force": True}, "'force' are not accepted"),
    ({"op": "list", "name": "x"}, "'name' are not accepted"),
])
def test_bad_param_requests_are_refused(msg, needle):
    leaf = zk.PARAM_SET if msg.get("op") == "set" else zk.PARAM
    with pytest.raises(zk.PayloadError, match=needle):
        zk.parse_param_request({"schema": 1, **msg}, leaf)


def test_commands_parse_and_bad_ones_are_refused():
    assert zk.parse_command_request(zk.decode(zk.command_request("arm"))) == ("arm", {})
    assert zk.parse_command_request(zk.decode(zk.command_request("controller", kind="pid"))) == \
        ("controller", {"kind": "pid"})
    for msg, needle in (({"command": "selfdestruct"}, "not known"), ({}, "command None"),
                        ({"command": "controller", "kind": "lqr"}, "kind 'lqr'"),
                        ({"command": "arm", "force": 1}, "'force' are not accepted")):
        with pytest.raises(zk.PayloadError, match=needle):
            zk.parse_command_request(msg)


def test_setpoints_are_checked():
    assert zk.parse_setpoint(zk.decode(zk.setpoint_request(roll_rad=0.1, height_m=2))) == \
        {"roll_rad": 0.1, "height_m": 2.0}
    for msg, needle in (({"roll_rad": math.nan}, "finite"), ({"pitch_rad": 0.9}, "-0.8 to 0.8"),
                        ({"roll_rad": "0.1"}, "not a number"), ({"roll_rad": True}, "not a number"),
                        ({}, "no field"), ({"yaw_rad": 0.1}, "'yaw_rad' are not accepted"),
                        ({"height_m": math.inf}, "finite")):
        with pytest.raises(zk.PayloadError, match=needle):
            zk.parse_setpoint(msg)


def test_gcs_check_agrees_with_the_autopilot_check_for_every_parameter():
    """The GCS's check of a value against the fetched metadata refuses exactly what the autopilot does."""
    probes = [0, 1, -1, 0.5, 1e9, -1e9, math.nan, math.inf, "1", None, True, [1]]
    for p in PARAMS:
        meta = zk.param_meta(p, p.default)
        for v in probes + [p.min, p.max, p.default, (p.min + p.max) / 2]:
            try:
                ap = check_value(p, v)
            except ParamError:
                ap = "refused"
            try:
                gcs = zk.check_param_value(meta, v)
            except zk.PayloadError as e:
                assert p.name in str(e)
                gcs = "refused"
            assert ap == gcs, (p.name, v, ap, gcs)


def test_field_tables_are_unique_and_documented():
    assert len(set(zk.TELEMETRY_NAMES)) == len(zk.TELEMETRY_NAMES)
    assert len(set(zk.STATUS_NAMES)) == len(zk.STATUS_NAMES)
    doc = (REPO / "docs" / "protocol.md").read_text(encoding="utf-8")
    assert "## Zenoh" in doc
    for name in zk.TELEMETRY_NAMES + zk.STATUS_NAMES:
        assert f"`{name}`" in doc, f"docs/protocol.md does not describe the field {name}"
    for key in (*zk.READ_LEAVES, *zk.WRITE_LEAVES):
        assert f"vtav/<id>/{key}" in doc


# --- session config ------------------------------------------------------------------------------------

def test_session_config_is_peer_with_multicast_off_by_default():
    import zenoh

    d = zs.config_dict(listen="tcp/127.0.0.1:7447")
    assert d["mode"] == "peer"
    assert d["scouting"]["multicast"]["enabled"] is False
    assert d["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert "connect" not in d
    d = zs.config_dict(connect=["tcp/127.0.0.1:7447,tcp/127.0.0.1:7448", "tcp/10.0.0.1:7447"])
    assert d["connect"]["endpoints"] == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448", "tcp/10.0.0.1:7447"]
    assert zs.config_dict(multicast=True)["scouting"]["multicast"]["enabled"] is True
    cfg = zs.make_config(listen="tcp/0.0.0.0:7447", connect="tcp/127.0.0.1:7448")
    assert isinstance(cfg, zenoh.Config)
    assert json.loads(cfg.get_json("mode")) == "peer"


@pytest.mark.parametrize("bad", ["127.0.0.1:7447", "tcp:127.0.0.1:7447", "", 7447, "http/x"])
def test_bad_endpoints_are_refused(bad):
    with pytest.raises(zs.EndpointError, match="accepted: PROTO/ADDRESS"):
        zs.config_dict(listen=[bad] if bad == "" else bad)


# --- GCS helpers ---------------------------------------------------------------------------------------

def test_cli_parses_values_and_global_options_anywhere():
    from gcs.cli import build_parser

    a = build_parser().parse_args(["--connect", "tcp/127.0.0.1:1", "param", "set", "SAC_KP", "2",
                                   "--vehicle", "v2", "--json"])
    assert (a.connect, a.vehicle, a.json, a.name, a.value) == (["tcp/127.0.0.1:1"], "v2", True, "SAC_KP", 2)
    assert isinstance(a.value, int)  # as typed: an int parameter takes it; a float one takes 2.0
    assert build_parser().parse_args(["param", "set", "SAC_KP", "-2.5"]).value == -2.5
    a = build_parser().parse_args(["setpoint", "--roll-deg", "2"])
    assert a.roll_deg == 2.0 and not hasattr(a, "connect")


def test_record_formats():
    from gcs.client import GcsError
    from gcs.record import file_format

    assert file_format("a.csv") == "csv"
    assert file_format("a.JSONL") == "jsonl"
    with pytest.raises(GcsError, match="accepted: .csv, .jsonl"):
        file_format("a.txt")


def _sample(i: int) -> dict:
    m = {name: 0.01 * i for name, unit, _ in zk.TELEMETRY_FIELDS
         if unit or name.startswith(("k_", "y_a", "v_"))}
    m.update(schema=1, vehicle="v0", seq=i, armed=True, controller="sac", k_bound_active=False,
             ref_height_m=None, t_s=0.02 * i, wall_time_s=1000.0 + 0.02 * i, loop_late=0, loop_cycles=20 * i)
    return m


def test_watch_table_renders_partial_and_full_samples():
    from gcs.watch import render

    assert render(None, None) == ["(no status yet)", "(no telemetry yet)"]
    lines = render(_sample(3), {"vehicle": "v0", "armed": True, "phase": "flight", "failsafe": ["attitude"],
                                "link_ok": True, "controller": "sac", "estimator": "imu"})
    text = "\n".join(lines)
    assert "ARMED" in text and "attitude" in text and "flight" in text
    assert f"{math.degrees(0.03):+8.2f}°" in text  # roll 0.03 rad shown in degrees


def test_plot_of_a_recorded_file_makes_a_png(tmp_path):
    import csv

    from gcs.client import GcsError
    from gcs.plot import plot

    f = tmp_path / "rec.csv"
    with open(f, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(zk.TELEMETRY_NAMES))
        w.writeheader()
        for i in range(30):
            w.writerow({k: ("" if v is None else v) for k, v in _sample(i).items()})
    png = plot(f, tmp_path / "out.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "empty.csv").write_text("a,b\n")
    with pytest.raises(GcsError, match="no telemetry samples"):
        plot(tmp_path / "empty.csv", tmp_path / "x.png")


# --- the autopilot's node in-process: a real core, real zenoh sessions ---------------------------------

def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Link:
    class stats:  # noqa: N801 - the attribute the node reads from a real link
        @staticmethod
        def as_dict():
            return {"datagrams_in": 0}


@pytest.fixture
def node():
    """A ZenohNode on a real Autopilot core; a thread applies queued commands like the loop's idle path."""
    from autopilot import config as apconfig
    from autopilot.core import Autopilot
    from autopilot.links.zenoh_node import ZenohNode
    from autopilot.loop import ControlLoop
    from autopilot.params import ParamStore
    from plumbing.scenarios import resolve_scenario

    core = Autopilot(apconfig.load(resolve_scenario("hover")), ParamStore(PARAMS), 1000.0, lockstep=True,
                     say=lambda s: None)
    loop = ControlLoop(core, _Link(), say=lambda s: None)
    port = _free_tcp_port()
    n = ZenohNode(core, loop, vehicle_id="vunit", listen=f"tcp/127.0.0.1:{port}", say=lambda s: None)
    stop = threading.Event()

    def boundary():
        while not stop.is_set():
            core.process_commands(-1.0)
            time.sleep(0.002)

    t = threading.Thread(target=boundary, daemon=True)
    t.start()
    yield n, core, loop, f"tcp/127.0.0.1:{port}"
    stop.set()
    t.join(2)
    n.close()


def test_a_client_s_telemetry_stream_starts_at_the_newest_sample_and_then_misses_none(node):
    """Client.telemetry: the newest sample of the first message it receives (the earlier ones of that message
    may predate the subscription), then every sample after it, in order, across batched messages."""
    from gcs.client import Client

    n, core, _, ep = node
    core.params.set("TEL_RATE_HZ", 1000)  # a sample at every step
    stop = threading.Event()

    def steps():  # faster than the put rate: several samples a message
        while not stop.is_set():
            n._on_step(core)
            time.sleep(0.0005)

    t = threading.Thread(target=steps, daemon=True)
    with Client(ep, vehicle="vunit", timeout=5.0) as c:
        t.start()
        try:
            got = list(c.telemetry(count=120))
        finally:
            stop.set()
            t.join(2)
    seqs = [m["seq"] for m in got]
    assert len(got) == 120 and seqs == list(range(seqs[0], seqs[0] + 120))
    assert all(zk.TELEMETRY_EARLIER not in m and set(m) == set(zk.TELEMETRY_NAMES) for m in got)
    assert n.stats.puts < n.stats.published  # the samples did share messages


def test_node_snapshot_has_every_telemetry_field(node):
    from autopilot.links.zenoh_node import telemetry_snapshot

    n, core, loop, _ = node
    snap = telemetry_snapshot(core, loop)
    assert set(snap) | {"schema", "vehicle", "seq"} == set(zk.TELEMETRY_NAMES)
    assert set(n.status()) | {"schema"} == set(zk.STATUS_NAMES)
    assert snap["k_roll"] == core.params.get("SAC_K0")


def test_node_publishes_what_the_loop_handed_over(node):
    """The loop's thread hands over the record and the loop's counters; the publisher makes the whole message."""
    from gcs.client import Client

    n, core, loop, ep = node
    core.params.set("TEL_RATE_HZ", 1000)  # a sample at every step
    got = []
    with Client(ep, vehicle="vunit", timeout=3.0) as c:
        sub = c.session.declare_subscriber(zk.telemetry_key("vunit"),
                                           lambda sample: puts.append(zk.decode(sample.payload.to_bytes())))
        puts = []
        deadline = time.monotonic() + 10
        while len(puts) < 5 and time.monotonic() < deadline:  # until the subscription has reached the node
            n._on_step(core)
            time.sleep(0.005)
        # then a burst, as lockstep hands samples over faster than real time: fewer puts, every sample kept
        before, seq0 = len(puts), n.stats.published
        for _ in range(200):
            n._on_step(core)
            time.sleep(0.0002)
        while n.stats.published < seq0 + 200 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)
        sub.undeclare()
    for msg in puts:
        got.extend(zk.telemetry_samples(msg))
    burst = [s for m in puts[before:] for s in zk.telemetry_samples(m)]
    assert len(puts) - before < 100 and len(burst) >= 200  # batched, at most TEL_PUT_MAX_HZ puts
    assert max(len(zk.telemetry_samples(m)) for m in puts) <= zk.TEL_BATCH_MAX
    from autopilot.links.zenoh_node import telemetry_snapshot

    assert len(got) >= 5
    now = zk.decode(zk.encode(telemetry_snapshot(core, loop)))  # no step in between: the same record and counters
    for msg in got:
        assert set(msg) == set(zk.TELEMETRY_NAMES) and msg["vehicle"] == "vunit"
        assert {k: v for k, v in msg.items() if k not in ("vehicle", "seq", "wall_time_s")} == \
            {k: v for k, v in now.items() if k != "wall_time_s"}
        assert msg["k_roll"] == core.params.get("SAC_K0") and abs(msg["wall_time_s"] - time.time()) < 60
    seqs = [m["seq"] for m in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # in order, none lost
    st = n.stats.as_dict()
    assert st["telemetry_offered"] >= st["telemetry_published"] >= len(got)
    assert st["telemetry_superseded"] == st["telemetry_offered"] - st["telemetry_published"]
    assert 0 <= st["publish_python_us_mean"] <= st["publish_python_us_max"]
    assert n.snapshot_errors == 0


def test_node_telemetry_rate_follows_the_parameter(node):
    n, core, _, _ = node
    assert n._every == 20  # 1000 Hz / TEL_RATE_HZ 50
    core.params.set("TEL_RATE_HZ", 200)
    assert n._every == 5
    core.params.set("TEL_RATE_HZ", 1000)
    assert n._every == 1 and n.telemetry_rate_hz == 1000.0


def test_node_serves_and_refuses_over_real_sessions(node):
    from gcs.client import Client, Refused

    n, core, _, ep = node
    with Client(ep, timeout=3.0) as c:
        assert c.vehicles() == ["vunit"]
        assert c.set_param("SAC_KP", 2.5)["value"] == 2.5
        assert core.params.get("SAC_KP") == 2.5
        key = zk.param_set_key("vunit")
        for payload, needle in ((b'{"schema":1,"op":"set","name":"SAC_KP","value":NaN}', "not finite"),
                                (b'{"schema":1,"op":"set","name":"SAC_KP","value":"7"}', "not a number"),
                                (b'{"schema":1,"op":"set","name":"SAC_KP","value":1e9}', "out of range"),
                                (b'{"schema":1,"op":"set","name":"NOPE","value":1}', "unknown parameter"),
                                (b'{"schema":1,"op":"set","name":["SAC_KP"],"value":1}', "name ["),
                                (b"\xff", "not UTF-8"), (b"{", "not JSON"), (b'{"schema":3}', "schema 3")):
            with pytest.raises(Refused, match=needle.replace("[", r"\[")):
                c.request(key, payload)
        assert core.params.get("SAC_KP") == 2.5
        with pytest.raises(Refused, match="not known"):
            c.request(zk.command_key("vunit"), b'{"schema":1,"command":"fly"}')
        assert c.controller("pid") == "pid" and core.controller_kind == "pid"
        assert n.refused == 9
    assert any(entry[2] == "controller" and entry[1] == "zenoh" for entry in core.command_log)


def test_node_close_makes_the_vehicle_vanish(node):
    from gcs.client import Client

    n, _, _, ep = node
    events = []
    with Client(ep) as c:
        sub = c.watch_vehicles(lambda vid, alive: events.append((vid, alive)))
        deadline = time.monotonic() + 5
        while ("vunit", True) not in events and time.monotonic() < deadline:
            time.sleep(0.02)
        n.close()
        while ("vunit", False) not in events and time.monotonic() < deadline:
            time.sleep(0.02)
        sub.undeclare()
    assert events[:1] == [("vunit", True)] and ("vunit", False) in events


def test_a_second_node_with_the_same_vehicle_id_is_refused(node):
    from autopilot.links.zenoh_node import ZenohNode
    from autopilot.loop import ControlLoop

    n, core, _, ep = node
    loop2 = ControlLoop(core, _Link(), say=lambda s: None)
    with pytest.raises(zk.PayloadError, match="'vunit' is already alive"):
        ZenohNode(core, loop2, vehicle_id="vunit", connect=ep, say=lambda s: None)
    assert loop2.on_step is None  # the failed node left the loop as it was


_json_value = st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
                           lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=5), c, max_size=4),
                           max_leaves=12)


@settings(max_examples=int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", 100)), deadline=None)
@given(earlier=_json_value)
def test_a_telemetry_message_s_earlier_samples_are_checked(earlier):
    """Whatever a peer puts under ``earlier``: the samples (dicts, the newest last, none with ``earlier``) or a
    PayloadError that says what is accepted."""
    msg = zk.decode(zk.encode({"vehicle": "v1", "seq": 9, zk.TELEMETRY_EARLIER: earlier}))
    try:
        samples = zk.telemetry_samples(msg)
    except zk.PayloadError as e:
        assert "accepted" in str(e)
        return
    assert all(isinstance(s, dict) for s in samples) and samples[-1]["seq"] == 9
    assert zk.TELEMETRY_EARLIER not in samples[-1] and all(s["schema"] == zk.SCHEMA_VERSION for s in samples)
    assert len(samples) == (1 if earlier is None else len(earlier) + 1) <= zk.TEL_BATCH_MAX
    assert all(zk.TELEMETRY_EARLIER not in s for s in samples)
