"""`vtav gcs view`'s layer in-process: a real autopilot core and zenoh node on loopback (no processes) feed the live
view, which saves a recording that Rerun's own reader loads back with the body, the series, an autopilot event
and a simulator fault event; its refusals (usage, the viewer extra missing, a port taken) are exit 2 with what
was wrong and what is accepted."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from protocols import zenoh_keys as zk
from protocols.addresses import Instance
from tests.unit.protocols.test_zenoh_schema import PARAMS, _free_tcp_port, _Link

pytestmark = pytest.mark.unit
PORTS_INSTANCE = 64  # the viewer's ports of this file's --web test: 9090 + 64, 9876 + 64


@pytest.fixture
def vehicle():
    from autopilot import config as apconfig
    from autopilot.core import Autopilot
    from autopilot.links.zenoh_node import ZenohNode
    from autopilot.loop import ControlLoop
    from autopilot.params import ParamStore
    from plumbing.scenarios import resolve_scenario

    core = Autopilot(apconfig.load(resolve_scenario("hover")), ParamStore(PARAMS), 1000.0, lockstep=True,
                     say=lambda s: None)
    port = _free_tcp_port()
    node = ZenohNode(core, ControlLoop(core, _Link(), say=lambda s: None), vehicle_id="vview",
                     listen=f"tcp/127.0.0.1:{port}", say=core.tell)
    core.params.set("TEL_RATE_HZ", 1000)  # a sample at every hand-over
    stop = threading.Event()

    def steps() -> None:  # the loop's hand-over of telemetry, at about 100 Hz
        while not stop.is_set():
            node._on_step(core)
            time.sleep(0.01)

    t = threading.Thread(target=steps, daemon=True)
    t.start()
    yield core, node, f"tcp/127.0.0.1:{port}"
    stop.set()
    t.join(2)
    node.close()


def test_a_saved_live_view_reads_back_with_the_body_the_series_and_the_events(vehicle, tmp_path):
    from rerun.chunk import RrdReader

    from gcs.client import Client
    from gcs.view.live import view

    core, node, ep = vehicle
    rrd = tmp_path / "live.rrd"

    def later() -> None:  # while the view subscribes: autopilot events, and fault events as the simulator says
        with Client(ep, vehicle="vview") as other:
            for i in range(6):
                time.sleep(0.5)
                core.tell(f"warning: a line to see ({i})")
                other.session.put(zk.sim_events_key("vview"), zk.encode(
                    {"vehicle": "vview", "event": "start", "fault": "fan_thrust", "args": {"fan": 1, "scale": 0.7},
                     "source": "gcs", "at_s": None, "until_s": None, "start_s": -1.0, "start_step": 1,
                     "end_s": None, "end_step": None, "ended_by": None}))

    threading.Thread(target=later, daemon=True).start()
    with Client(ep, vehicle="vview") as cl:
        shown = view(cl, all_vehicles=False, web=False, save=rrd, duration=5.0, instance=Instance(PORTS_INSTANCE),
                     say=lambda s: None)
    assert shown["vehicles"] == ["vview"] and shown["telemetry"] > 50 and shown["events"] >= 1
    assert shown["sim_events"] >= 1 and shown["refused"] == 0 and shown["dropped"] == 0
    paths: dict[str, int] = {}
    texts: dict[str, list[str]] = {}
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        if not chunk.is_static:  # (the static parts: the body's shape, the series' names and colours)
            paths[chunk.entity_path] = paths.get(chunk.entity_path, 0) + chunk.num_rows
        if not chunk.is_static and "/events/" in chunk.entity_path:
            texts.setdefault(chunk.entity_path, []).extend(
                f"{level} {t}" for row in chunk.to_record_batch().to_pylist()
                for t, level in zip(row["TextLog:text"], row["TextLog:level"] or ["?"], strict=False))
    assert paths["/vview/world/vehicle"] >= shown["telemetry"] - 1
    assert paths["/vview/attitude/roll/estimate"] == shown["telemetry"]
    assert any(t.startswith("WARN ") and "a line to see" in t for t in texts["/vview/events/autopilot/text"]), \
        texts  # its severity, warning, as Rerun's level
    assert any("fan_thrust" in t for t in texts["/vview/events/simulator/fault"]), texts


def _gcs(*args: str) -> int:
    from gcs.cli import main

    return main(list(args))


def test_usage_refusals_are_exit_2_and_say_what_is_accepted(capsys, tmp_path):
    assert _gcs("view", "--all", "--vehicle", "v0") == 2
    assert "--all and --vehicle contradict" in capsys.readouterr().err
    assert _gcs("view", "--save", str(tmp_path / "x.csv")) == 2
    assert "suffix '.csv' is not accepted; accepted: .rrd" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        _gcs("view", "--duration", "nan")
    assert e.value.code == 2 and "not finite" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        _gcs("events", "--count", "0")
    assert e.value.code == 2 and "a whole number from 1" in capsys.readouterr().err


def test_without_the_viewer_extra_the_view_says_how_to_install_it(monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rerun" else real(name, *a))
    assert _gcs("view", "--duration", "1") == 2
    err = capsys.readouterr().err
    assert "pip install '.[view]'" in err and "rerun-sdk" in err


def test_a_viewer_port_taken_is_refused_naming_it(vehicle, capsys):
    core, node, ep = vehicle
    inst = Instance(PORTS_INSTANCE)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", inst.viewer_relay_port))
        taken.listen(1)
        code = _gcs("--connect", ep, "--vehicle", "vview", "view", "--web", "--duration", "1",
                    "--instance", str(PORTS_INSTANCE))
    err = capsys.readouterr().err
    assert code == 2 and f"port {inst.viewer_relay_port} (instance {PORTS_INSTANCE})" in err, err


def test_all_shows_every_vehicle_alive_side_by_side(vehicle, tmp_path):
    from rerun.chunk import RrdReader

    from autopilot import config as apconfig
    from autopilot.core import Autopilot
    from autopilot.links.zenoh_node import ZenohNode
    from autopilot.loop import ControlLoop
    from autopilot.params import ParamStore
    from gcs.client import Client
    from gcs.view.live import view
    from plumbing.scenarios import resolve_scenario

    core, node, ep = vehicle
    second = Autopilot(apconfig.load(resolve_scenario("hover")), ParamStore(PARAMS), 1000.0, lockstep=True,
                       say=lambda s: None)
    port = _free_tcp_port()
    node2 = ZenohNode(second, ControlLoop(second, _Link(), say=lambda s: None), vehicle_id="vview2",
                      listen=f"tcp/127.0.0.1:{port}", say=second.tell)
    stop = threading.Event()

    def steps() -> None:
        while not stop.is_set():
            node2._on_step(second)
            time.sleep(0.01)

    t = threading.Thread(target=steps, daemon=True)
    t.start()
    rrd = tmp_path / "all.rrd"
    try:
        second.params.set("TEL_RATE_HZ", 1000)
        with Client([ep, f"tcp/127.0.0.1:{port}"]) as cl:
            shown = view(cl, all_vehicles=True, web=False, save=rrd, duration=4.0, instance=Instance(PORTS_INSTANCE),
                         say=lambda s: None)
    finally:
        stop.set()
        t.join(2)
        node2.close()
    assert shown["vehicles"] == ["vview", "vview2"] and shown["telemetry"] > 100
    reader = RrdReader(str(rrd))
    entities = {c.entity_path for c in reader.stream().to_chunks() if not c.is_static}
    assert {"/vview/world/vehicle", "/vview2/world/vehicle"} <= entities
    assert reader.blueprints(), "the layout of both, side by side, is in the file"
