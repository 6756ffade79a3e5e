"""The fault catalogue, the scenario files' [[simulator.events]], the ground station's fault requests and what
the faults do to the world (simulator/faults/: catalogue.py, timeline.py, effects.py)."""

import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plumbing.schema import ConfigError
from protocols import channels as ch
from protocols import zenoh_keys as zk
from simulator import config as simconfig
from simulator.faults.catalogue import BY_NAME, CATALOGUE, NAMES, FaultError, markdown_table
from simulator.faults.effects import DROPOUT_FIELDS, FaultEffects, envelope
from simulator.faults.timeline import Timeline, check_mode, parse_events
from simulator.models import P_ALPHA, P_TAU, VehicleParams

EVERY_FAULT = {"fan_thrust": {"fan": 1, "scale": 0.7}, "fan_stuck": {"fan": 0}, "tilt_offset":
               {"servo": 2, "offset_rad": 0.1}, "lag": {"lag_rad_s": 30.0}, "gyro_noise": {"scale": 3.0},
               "pause": {"ms": 50.0}}


def test_every_fault_of_the_issue_is_in_the_catalogue_and_in_the_docs():
    assert set(NAMES) == {"fan_thrust", "fan_stuck", "tilt_offset", "lag", "gyro_bias", "gyro_stuck", "gyro_noise",
                          "accel_bias", "imu_dropout", "mag_disturbance", "baro_drift", "gps_loss", "gps_jump",
                          "torque_disturbance", "link", "command_loss", "pause"}
    from pathlib import Path

    doc = (Path(__file__).parents[3] / "docs" / "simulator.md").read_text()
    assert markdown_table() in doc  # the docs' table is the catalogue's (regenerate with markdown_table())


def test_a_scenario_event_is_checked_with_the_file_naming_the_key_and_what_is_accepted():
    c = simconfig.parse({"events": [{"at_s": 5, "until_s": 7, "fault": "fan_thrust", "fan": 1, "scale": 0.7}]},
                        "f.toml")
    (e,) = c.events
    assert (e.fault, e.args, e.at_s, e.until_s) == ("fan_thrust", {"fan": 1, "scale": 0.7}, 5.0, 7.0)
    cases = [({"at_s": 1, "fault": "fan_trust", "fan": 1, "scale": 1}, "simulator.events[0].fault", "fan_thrust"),
             ({"at_s": 1, "fault": "fan_thrust", "fan": 1}, "simulator.events[0].scale", "required"),
             ({"at_s": 1, "fault": "fan_thrust", "fan": 1.5, "scale": 1}, "simulator.events[0].fan", "integer"),
             ({"at_s": 1, "fault": "gps_loss", "fan": 1}, "simulator.events[0].fan", "arguments of gps_loss"),
             ({"at_s": -1, "fault": "gps_loss"}, "simulator.events[0].at_s", "seconds from release"),
             ({"at_s": 2, "until_s": 2, "fault": "gps_loss"}, "simulator.events[0].until_s", "after at_s")]
    for table, key, accepted in cases:
        with pytest.raises(ConfigError) as err:
            simconfig.parse({"events": [table]}, "f.toml")
        assert err.value.source == "f.toml" and err.value.key == key and accepted in err.value.accepted


def test_pause_is_refused_in_lockstep_before_the_run():
    events = parse_events([{"at_s": 1, "fault": "pause", "ms": 30}], "f.toml")
    check_mode(events, lockstep=False, source="f.toml")
    with pytest.raises(ConfigError, match="real time only"):
        check_mode(events, lockstep=True, source="f.toml")
    with pytest.raises(FaultError, match="real time only"):
        Timeline(lockstep=True).check_request("inject", "pause", {"ms": 30}, None)


_value = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5),
                   st.booleans(), st.none(), st.lists(st.integers(), max_size=2))


@settings(max_examples=150, deadline=None)
@given(name=st.one_of(st.sampled_from(NAMES), st.text(max_size=12)),
       args=st.dictionaries(st.one_of(st.sampled_from(sorted({a.name for f in CATALOGUE for a in f.args})),
                                      st.text(max_size=8)), _value, max_size=4),
       at=_value)
def test_any_event_table_is_taken_whole_or_refused_with_a_config_error(name, args, at):
    table = {**args, "fault": name, "at_s": at}
    try:
        (e,) = parse_events([table], "f.toml")
    except ConfigError as err:
        assert err.source == "f.toml" and err.key.startswith("simulator.events[0]") and err.accepted
        return
    f = BY_NAME[e.fault]
    assert set(e.args) == {a.name for a in f.args}
    for a in f.args:
        assert a.lo <= e.args[a.name] <= a.hi


@settings(max_examples=150, deadline=None)
@given(st.lists(st.text(max_size=12), max_size=4))
def test_any_command_line_arguments_are_numbers_or_refused(words):
    try:
        out = zk.parse_fault_args(words)
    except zk.PayloadError as e:
        assert "accepted" in str(e)
        return
    assert len(out) == len(words) and all(isinstance(v, int | float) for v in out.values())


def test_command_line_arguments_keep_integers_integers():
    assert zk.parse_fault_args(["fan=1", "scale=0.7"]) == {"fan": 1, "scale": 0.7}
    assert isinstance(zk.parse_fault_args(["fan=1"])["fan"], int)
    for bad in (["fan"], ["=1"], ["fan=x"], ["fan=1", "fan=2"], ["scale=nan"]):
        with pytest.raises(zk.PayloadError):
            zk.parse_fault_args(bad)


@settings(max_examples=100, deadline=None)
@given(st.dictionaries(st.sampled_from(["op", "fault", "args", "duration_s", "x"]), _value, max_size=4))
def test_any_fault_request_is_parsed_or_refused(msg):
    try:
        op, fault, args, _ = zk.parse_fault_request(msg)
    except zk.PayloadError:
        return
    assert op in zk.FAULT_OPS and isinstance(args, dict) and (fault is None or isinstance(fault, str))


def test_a_request_is_applied_at_the_next_step_boundary_and_acknowledged_with_it():
    tl = Timeline(lockstep=True)
    req = tl.check_request("inject", "gps_loss", {}, 2.0)
    t = threading.Thread(target=tl.submit, args=(req,))
    t.start()
    for _ in range(200):  # bounded: the request is queued within a few ms
        if tl._requests:
            break
        threading.Event().wait(0.005)
    assert not tl.active  # nothing happens between boundaries
    tl.boundary(3.0, 4001)
    t.join(timeout=2)
    assert req.result == {"fault": "gps_loss", "args": {}, "step": 4001, "t_s": 3.0, "until_s": 5.0}
    tl.boundary(5.0, 6001)
    assert not tl.active and tl.records()[0]["end_step"] == 6001 and tl.records()[0]["ended_by"] == "until"


def test_a_request_the_loop_never_reaches_is_withdrawn_and_refused():
    tl = Timeline()
    req = tl.submit(tl.check_request("inject", "gps_loss", {}, None), timeout_s=0.05)
    assert req.withdrawn and "not stepping" in req.error
    tl.boundary(1.0, 10)
    assert not tl.active  # a withdrawn request is never applied later


def test_what_the_faults_do_to_the_plant_the_commands_and_the_sensors():
    p = VehicleParams().as_array()
    fx = FaultEffects(p, gyro_sigma=0.01, seed=1)
    events = parse_events([{"at_s": 0, "fault": "fan_thrust", "fan": 1, "scale": 0.7},
                           {"at_s": 0, "until_s": 2, "fault": "torque_disturbance", "roll_nm": 1.0, "rise_s": 1.0,
                            "fall_s": 0.5},
                           {"at_s": 0, "fault": "tilt_offset", "servo": 1, "offset_rad": 0.1},
                           {"at_s": 0, "fault": "gyro_bias", "x_rad_s": 0.05},
                           {"at_s": 0, "fault": "gps_jump", "north_m": 10.0, "down_m": 1.0},
                           {"at_s": 0, "fault": "imu_dropout"}], "f.toml")
    tl = Timeline(events)
    fx.keep_imu((0, 0, -9.8), (0, 0, 0), (0.2, 0, 0.4))
    tl.boundary(0.0, 1)
    x, u = np.zeros(19), np.zeros(8)
    fx.refresh(tl.active, p, x, u)
    assert p[P_ALPHA + 1] == pytest.approx(0.35) and p[P_ALPHA] == 0.5
    fx.plant(p, 0.5)
    assert p[P_TAU] == pytest.approx(0.5)  # half-way up the rise
    assert envelope(1.75, 0.0, 2.0, 1.0, 0.5) == pytest.approx(0.5)  # half-way down the fall
    fx.command(u)
    assert u[3] == pytest.approx(0.1)
    acc, gyro, mag, _, _, gps, fields = fx.sensors((1, 1, 1), (0.1, 0, 0), (0, 0, 0), 1000.0, 50.0,
                                                   (45.0, 7.0, 100.0, (0, 0, 0)), 0.5)
    assert fields == DROPOUT_FIELDS and not fields & ch.SENSOR_GYRO  # the IMU's bits cleared...
    assert gyro == (0, 0, 0) and acc == (0, 0, -9.8)  # ...and its last readings repeated
    assert gps[0] > 45.0 and gps[2] == pytest.approx(99.0)
    tl.finish(3.0, 100)
    fx.refresh(tl.active, p, x, u)
    assert p[P_ALPHA + 1] == 0.5 and p[P_TAU] == 0.0  # the nominal plant again


@pytest.mark.parametrize("zero", [0, 1])
def test_a_lost_command_is_not_taken_the_one_in_force_is_held_or_the_thrust_cut(zero):
    p = VehicleParams().as_array()
    fx = FaultEffects(p, gyro_sigma=0.01, seed=1)
    tl = Timeline(parse_events([{"at_s": 0, "until_s": 1, "fault": "command_loss", "zero": zero}], "f.toml"))
    x, u = np.zeros(19), np.zeros(8)
    u[0:5] = (5.0, 5.1, 5.2, 0.01, -0.02)  # the command in force when the link goes down
    tl.boundary(0.0, 1)
    fx.refresh(tl.active, p, x, u)
    held = (0.0, 0.0, 0.0, 0.01, -0.02) if zero else (5.0, 5.1, 5.2, 0.01, -0.02)
    assert tuple(u[0:5]) == pytest.approx(held)  # at once, not at the next command
    u[0:5] = (9.0, 9.0, 9.0, 0.3, 0.3)  # a command that arrives in the window
    fx.command(u)
    assert tuple(u[0:5]) == pytest.approx(held)
    tl.finish(2.0, 100)
    fx.refresh(tl.active, p, x, u)
    u[0:5] = (9.0, 9.0, 9.0, 0.3, 0.3)
    fx.command(u)
    assert tuple(u[0:5]) == (9.0, 9.0, 9.0, 0.3, 0.3)  # taken again after the window


def test_extra_gyro_noise_comes_from_the_faults_own_stream():
    def draws(seed):
        fx = FaultEffects(VehicleParams().as_array(), gyro_sigma=0.01, seed=seed)
        tl = Timeline(parse_events([{"at_s": 0, "fault": "gyro_noise", "scale": 3.0}], "f"))
        tl.boundary(0.0, 1)
        fx.refresh(tl.active, fx.p_nominal.copy(), np.zeros(19), np.zeros(8))
        return np.array([fx.sensors((0, 0, 0), (0, 0, 0), (0, 0, 0), 1000, 0, None, 0)[1] for _ in range(2000)])

    a, b = draws(1), draws(1)
    assert np.array_equal(a, b) and not np.array_equal(a, draws(2))
    assert a.std() == pytest.approx(0.01 * np.sqrt(8), rel=0.1)
