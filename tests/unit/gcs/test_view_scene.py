"""The one layout of a flight (gcs/view/scene.py), read back with Rerun's own reader: the body drawn in the
paper's frame as docs/protocol.md maps it (a positive roll lowers the right side, a positive paper pitch lowers
the nose), fans 1 and 2 at their tilt, samples without some fields (older logs, telemetry before the new fields)
skipped without an error, events as text log lines and state lanes on the simulated clock, several vehicles side
by side; the geometry is the vehicle's; the run folders a viewer accepts, and the lines of its refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from gcs.view.runlog import NotARun, find_run, run_name
from gcs.view.scene import BODY_RGB, PAPER_ARMS, SERIES, TIMELINE, Scene, event_text, side_by_side
from protocols.zenoh_keys import TELEMETRY_NAMES

pytestmark = pytest.mark.unit


def recording(tmp_path, draw, name="t.rrd"):
    """Draw with ``draw(rec)`` into a file and read it back: {entity: [record batch rows as dicts]}."""
    path = tmp_path / name
    rec = rr.RecordingStream("vtav-test", recording_id="t")
    rec.save(path)
    draw(rec)
    rec.flush()
    rec.disconnect()
    out: dict[str, list[dict]] = {}
    for ch in RrdReader(path).stream():
        rb = ch.to_record_batch().to_pylist()
        out.setdefault(ch.entity_path, []).extend(rb)
    return out


def values(rows, component):
    return [r[component] for r in rows if r.get(component) is not None]


def rotate(q_xyzw, v):
    x, y, z, w = q_xyzw
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


def test_the_arms_are_the_vehicle_s():
    from autopilot.params.table import BY_NAME
    from simulator.vehicle import VehicleParams

    vp = VehicleParams()
    assert PAPER_ARMS == (vp.arm_a_m, vp.arm_b_m, vp.arm_l0_m)
    assert PAPER_ARMS == tuple(BY_NAME[n].default for n in ("VEH_ARM_A", "VEH_ARM_B", "VEH_ARM_L0"))


def test_the_body_is_drawn_in_the_paper_frame_with_its_fans_at_their_tilt(tmp_path):
    roll, pitch = 0.3, 0.2

    def draw(rec):
        s = Scene(rec, "v1")
        s.telemetry({"time_usec": 1_000_000, "t_s": 0.0, "roll_rad": roll, "pitch_rad": 0.0, "yaw_rad": 0.0,
                     "height_m": 10.0, "north_m": 2.0, "east_m": 1.0, "tilt1_cmd_rad": 0.25})
        s.telemetry({"time_usec": 2_000_000, "t_s": 1.0, "roll_rad": 0.0, "pitch_rad": pitch, "height_m": 11.0})

    got = recording(tmp_path, draw)
    flu = rr.ViewCoordinates.FLU.as_component_batches()[0].as_arrow_array().to_pylist()
    assert values(got["/v1/world"], "ViewCoordinates:xyz") == [flu]  # x forward, y left, z up: the paper's
    hub = got["/v1/world/vehicle/hub"][0]
    colour = hub["Boxes3D:colors"][0]
    assert ((colour >> 24) & 255, (colour >> 16) & 255, (colour >> 8) & 255) == BODY_RGB
    poses = [r for r in got["/v1/world/vehicle"] if r.get("Transform3D:quaternion")]
    q_roll, q_pitch = (np.array(p["Transform3D:quaternion"][0]) for p in poses)
    # fan 1 (right, at -a, -b) goes down for a positive roll; the nose (+x) goes down for a positive paper pitch
    fan1 = np.array([-PAPER_ARMS.a, -PAPER_ARMS.b, 0.0])
    assert rotate(q_roll, fan1)[2] == pytest.approx(-PAPER_ARMS.b * math.sin(roll), rel=1e-5)
    assert rotate(q_pitch, [1.0, 0.0, 0.0])[2] == pytest.approx(-math.sin(pitch), rel=1e-5)
    # north 2, east 1 -> (2, -1) in the paper's world; the second sample has no north/east: at (0, 0)
    assert poses[0]["Transform3D:translation"][0] == pytest.approx([2.0, -1.0, 10.0])
    follow = [r for r in got["/v1/world/follow"] if r.get("Transform3D:translation")]  # the 3D view's origin
    assert follow[0]["Transform3D:translation"][0] == pytest.approx([2.0, -1.0, 10.0])
    assert not any(r.get("Transform3D:quaternion") for r in follow)  # it moves with the body, never turns
    assert got["/v1/world/vehicle/fan1"][0]["Transform3D:translation"][0] == pytest.approx(fan1)  # static
    tilt = [r for r in got["/v1/world/vehicle/fan1/tilt"] if r.get("Transform3D:rotation_axis_angle")]
    assert tilt[0]["Transform3D:rotation_axis_angle"][0]["angle"] == pytest.approx(0.25)
    assert tilt[0]["Transform3D:rotation_axis_angle"][0]["axis"] == pytest.approx([0.0, 1.0, 0.0])


def test_a_sample_without_fields_draws_what_it_has_and_a_full_one_every_line(tmp_path):
    full = {n: 0.5 for n in TELEMETRY_NAMES} | {"time_usec": 3_000_000, "t_s": 1.0, "armed": True,
                                                "controller": "sac", "flight_mode": "hold", "north_m": 1.0,
                                                "east_m": 2.0, "tilt1_cmd_rad": 0.0, "tilt2_cmd_rad": 0.0}
    full.update({f: 0.1 for f in ("truth_roll_rad", "truth_pitch_rad", "truth_z_m", "truth_tilt1_rad",
                                  "truth_tilt2_rad", "truth_rotor0_rad_s", "truth_rotor1_rad_s",
                                  "truth_rotor2_rad_s")})

    def draw(rec):
        s = Scene(rec, "v1")
        s.telemetry({})  # no time: nothing
        s.telemetry({"time_usec": 1_000_000, "roll_rad": None, "pitch_rad": float("nan"), "k_roll": "x"})
        s.telemetry({"time_usec": 2_000_000, "roll_rad": 0.1})  # an older sample: roll alone
        s.telemetry(full)

    got = recording(tmp_path, draw)
    roll = [r for r in got["/v1/attitude/roll/estimate"] if r.get("Scalars:scalars")]
    assert [r["Scalars:scalars"][0] for r in roll] == [0.1, 0.5]
    for entity, field, _, _ in SERIES:  # every line has the full sample's value
        rows = [r for r in got.get(f"/v1/{entity}", []) if r.get("Scalars:scalars")]
        assert rows and rows[-1]["Scalars:scalars"][0] == pytest.approx(full[field]), entity
        assert rows[-1][TIMELINE].total_seconds() == pytest.approx(3.0)
    assert values(got["/v1/state/armed"], "StateChange:state") == [["yes"]]


def test_events_are_text_lines_and_state_lanes_at_their_time(tmp_path):
    def draw(rec):
        s = Scene(rec, "v1")
        s.telemetry({"time_usec": 3_001_000, "t_s": 0.0, "roll_rad": 0.0})  # release at 3.001 s
        s.event({"kind": "arming", "armed": True, "why": "release", "t_s": 0.0, "time_usec": 3_001_000})
        s.event({"kind": "mode", "old": "hold", "new": "land", "t_s": 2.0, "time_usec": 5_001_000})
        s.event({"kind": "failsafe", "monitor": "attitude", "entered": True, "action": "land", "t_s": 2.5,
                 "time_usec": None})  # no time_usec: its run time on the release
        s.event({"kind": "text", "severity": "warning", "text": "refused", "t_s": -1, "time_usec": 1000})
        s.sim_event({"event": "start", "fault": "fan_thrust", "args": {"fan": 1, "scale": 0.7}, "start_s": 5.0,
                     "source": "scenario"})

    got = recording(tmp_path, draw)
    lines = {r["TextLog:text"][0]: (r[TIMELINE].total_seconds(), r["TextLog:level"][0])
             for ent, rows in got.items() if ent.startswith("/v1/events") for r in rows if r.get("TextLog:text")}
    assert lines["t=0.000 s armed (release)"] == (pytest.approx(3.001), "INFO")
    assert lines["t=2.000 s flight mode hold -> land"][0] == pytest.approx(5.001)
    assert lines["t=2.500 s failsafe attitude entered, action land"] == (pytest.approx(5.501), "CRITICAL")
    assert lines["refused"] == (pytest.approx(0.001), "WARN")
    assert lines["fault fan_thrust fan=1 scale=0.7 injected [scenario]"] == (pytest.approx(8.001), "WARN")
    assert values(got["/v1/state/flight_mode"], "StateChange:state") == [["land"]]
    assert values(got["/v1/state/failsafe"], "StateChange:state") == [["attitude"]]


def test_columns_draw_every_row_in_the_plots_and_fewer_poses(tmp_path):
    n = 3000
    usec = np.arange(1, n + 1) * 1000.0
    roll = np.sin(usec * 1e-6)
    frame = {"time_usec": usec, "t_s": np.where(usec >= 1_001_000, (usec - 1_001_000) * 1e-6, np.nan),
             "roll_rad": roll, "pitch_rad": -roll, "armed": [False] * 1000 + [True] * 2000,
             "phase": ["hold"] * 1000 + ["flight"] * 1999 + [None]}

    def draw(rec):
        assert Scene(rec, "v2").columns(frame) == n

    got = recording(tmp_path, draw)
    rows = [r for r in got["/v2/attitude/roll/estimate"] if r.get("Scalars:scalars")]
    assert len(rows) == n
    at = {round(r[TIMELINE].total_seconds(), 6): r["Scalars:scalars"][0] for r in rows}
    for i in (0, 1234, n - 1):
        assert at[round(usec[i] * 1e-6, 6)] == pytest.approx(roll[i])
    poses = [r for r in got["/v2/world/vehicle"] if r.get("Transform3D:quaternion")]
    assert len(poses) == 150  # 3 s at 50 Hz
    assert values(got["/v2/state/armed"], "StateChange:state") == [["no"], ["yes"]]
    assert values(got["/v2/state/phase"], "StateChange:state") == [["hold"], ["flight"]]


def test_vehicles_go_side_by_side_in_one_blueprint(tmp_path):
    rec = rr.RecordingStream("vtav-test", recording_id="b")
    path = tmp_path / "b.rrd"
    a, b = Scene(rec, "sac"), Scene(rec, "pid")
    rec.save(path, default_blueprint=side_by_side([a, b]))
    rec.send_blueprint(a.blueprint())
    rec.flush()
    rec.disconnect()
    assert len(RrdReader(path).blueprints()) >= 1
    with pytest.raises(Exception, match="vehicle id"):
        Scene(rec, "not a vehicle id")


def test_an_event_reads_as_one_line():
    assert event_text({"kind": "param", "name": "SAC_GAMMA", "old": 1000, "new": 900.0, "source": "zenoh",
                       "t_s": 1.5}) == "t=1.500 s param SAC_GAMMA 1000 -> 900 (zenoh)"
    assert event_text({"kind": "k_bound", "old": 498.0, "new": 300.0, "lowered": True, "why": "a limit cycle",
                       "t_s": -1}) == "K bound 498 -> 300 lowered (a limit cycle)"
    assert event_text({"kind": "something", "x": 1, "t_s": 2.0}) == "t=2.000 s something: x=1"


def test_a_viewer_takes_a_run_or_its_log_and_says_what_else_is_there(tmp_path):
    run = tmp_path / "sweep" / "logs" / "k1" / "run"  # what vtav sweep run --keep-logs keeps
    (run / "autopilot.parquet").mkdir(parents=True)
    (run / "autopilot.parquet" / "_columns.json").write_text("[]")
    assert find_run(run) == run
    assert find_run(run / "autopilot.parquet") == run
    assert find_run(run / "autopilot") == run
    assert find_run(run.parent) == run  # a folder holding one run names it
    other = tmp_path / "sweep" / "logs" / "k2" / "run" / "simulator.parquet"
    other.mkdir(parents=True)
    (other / "_columns.json").write_text("[]")
    with pytest.raises(NotARun, match="a folder of runs, not a run; give one of them: .*logs/k1/run"):
        find_run(tmp_path / "sweep" / "logs")
    with pytest.raises(NotARun, match="no such run folder or log"):
        find_run(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(NotARun, match="no run's logs here"):
        find_run(tmp_path / "empty")
    (tmp_path / "f.txt").write_text("x")
    with pytest.raises(NotARun, match="not a run's folder or log"):
        find_run(tmp_path / "f.txt")
    with pytest.raises(NotARun, match="not a path to a run"):
        find_run("x" * 5000)
    assert len(str(pytest.raises(NotARun, find_run, "y" * 5000).value).splitlines()) == 1
    taken: set[str] = set()
    assert [run_name(run, taken), run_name(run, taken)] == ["k1", "k1-2"]  # KEY/run is named after KEY
    assert run_name(tmp_path / "a b+c") == "a-b-c"
