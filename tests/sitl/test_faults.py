"""Faults from scenario files through the real processes in lockstep: every fault the lockstep simulator can
inject, carried by one short run (each at its own time), started and ended at the steps its times name, logged
in the summary and the log's column, and the same run again with the same seed; and the fan-failure scenario's
question, answered by the physics: the adaptive controller holds the attitude where the PID does not (over 8 s
of the scenario's 15: the fault at 5 s, the PID past 1.4 rad within half a second, the SAC level to the end)."""

import json
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from protocols.columnlog import read_log
from simulator.faults.catalogue import BITS, BY_NAME
from vtav.runner.run import RunSpec, run

pytestmark = [pytest.mark.sitl]

RATE, HOLD_S = 1000, 0.5
# every fault but pause (real time only), each over its own window of run time
EVENTS = [("fan_thrust", 0.2, 0.4, {"fan": 1, "scale": 0.9}), ("fan_stuck", 0.4, 0.6, {"fan": 0}),
          ("tilt_offset", 0.6, 0.8, {"servo": 1, "offset_rad": 0.02}), ("lag", 0.8, 1.0, {"lag_rad_s": 50.0}),
          ("gyro_bias", 1.0, 1.2, {"x_rad_s": 0.01}), ("gyro_stuck", 1.2, 1.3, {}),
          ("gyro_noise", 1.3, 1.5, {"scale": 2.0}), ("accel_bias", 1.5, 1.7, {"z_m_s2": 0.2}),
          ("imu_dropout", 1.7, 1.75, {}), ("mag_disturbance", 1.8, 2.0, {"x_gauss": 0.05}),
          ("baro_drift", 2.0, 2.2, {"rate_m_s": 1.0}), ("gps_loss", 2.2, 2.6, {}),
          ("gps_jump", 2.6, 2.8, {"north_m": 3.0}),
          ("torque_disturbance", 2.8, 3.2, {"roll_nm": 0.05, "rise_s": 0.1, "fall_s": 0.1}),
          ("link", 3.2, 3.4, {"delay_ms": 1.0, "duplicate": 0.1}), ("command_loss", 3.4, 3.5, {"zero": 0})]
DURATION_S = 3.6


def _scenario(d: Path) -> Path:
    lines = [f'description = "every fault"\n[simulator]\nkinematics = "quaternion"\nsensor_rate_hz = {RATE}\n'
             f"physics_rate_hz = {RATE}\nstart_altitude_m = 1000.0\nground = false\nhold_s = {HOLD_S}\n"
             f"duration_s = {{ sac = {DURATION_S}, pid = {DURATION_S} }}\n"]
    for name, at, until, args in EVENTS:
        lines.append(f'[[simulator.events]]\nat_s = {at}\nuntil_s = {until}\nfault = "{name}"\n'
                     + "".join(f"{k} = {v}\n" for k, v in args.items()))
    lines.append('[autopilot]\ncontroller = "sac"\nestimator = "truth"\narm = "release"\n'
                 "failsafe = { attitude = false, estimator = false }\n")
    path = d / "every-fault.toml"
    path.write_text("\n".join(lines))
    return path


@pytest.fixture(scope="module")
def every_fault():
    d = Path(tempfile.mkdtemp(prefix="vtav-faults-"))
    path = _scenario(d)
    with ThreadPoolExecutor(2) as pool:  # two lockstep pairs side by side: each waits on the other half the time
        list(pool.map(lambda name: run(RunSpec(str(path), "sac", seed=3, out=d / name, progress=False, figure=False,
                                               timeout_s=240)), ("a", "b")))
    return d


def test_every_fault_starts_and_ends_at_the_steps_its_times_name(every_fault):
    res = json.loads((every_fault / "a" / "simulator.json").read_text())
    assert res["outcome"] == "completed"
    got = {r["fault"]: r for r in res["faults"]}
    assert set(got) == {name for name, *_ in EVENTS}
    hold = int(HOLD_S * RATE)
    for name, at, until, args in EVENTS:
        r = got[name]
        full = {a.name: a.default for a in BY_NAME[name].args if a.default is not None} | args
        assert r["args"] == pytest.approx(full), name
        assert r["start_step"] == hold + round(at * RATE) + 1 and r["start_s"] == pytest.approx(at), name
        assert r["end_step"] == hold + round(until * RATE) + 1 and r["ended_by"] == "until", name
        assert r["source"] == "scenario"


def test_the_log_column_carries_each_fault_over_its_window(every_fault):
    log = read_log(every_fault / "a" / "simulator")
    t, faults = np.asarray(log["t_s"]), np.asarray(log["faults"]).astype(int)
    for name, at, until, _ in EVENTS:
        on = t[(faults & BITS[name]) != 0]
        assert on.min() == pytest.approx(at, abs=1.5 / RATE) and on.max() == pytest.approx(until, abs=1.5 / RATE), name
    assert not faults[t < EVENTS[0][1]].any()
    lost = (faults & BITS["command_loss"]) != 0  # the command in force when it began, held over the window
    cmd = np.asarray(log["cmd1_rad_s"])[lost]
    assert cmd.size > 90 and np.all(cmd == cmd[0])
    assert np.asarray(log["cmd1_rad_s"])[(t > 3.5 + 2.0 / RATE) & (t < 3.6)].std() > 0.0  # taken again after


def test_the_same_seed_and_events_are_the_same_run(every_fault):
    a, b = (read_log(every_fault / n / "simulator") for n in ("a", "b"))
    for col in ("roll_rad", "pitch_rad", "z_m", "faults", "cmd1_rad_s"):
        assert np.array_equal(np.asarray(a[col]), np.asarray(b[col])), col


FAN_FAILURE_S = 8.0  # the scenario's 15 s cut short: the fault at 5 s, the outcome is plain within 1 s of it


@pytest.fixture(scope="module")
def fan_failure():
    d = Path(tempfile.mkdtemp(prefix="vtav-fan-failure-"))
    with ThreadPoolExecutor(2) as pool:  # both controllers side by side
        runs = pool.map(lambda c: run(RunSpec("fan-failure", c, duration_s=FAN_FAILURE_S, seed=1, out=d / c,
                                              progress=False, figure=False, timeout_s=200)), ("sac", "pid"))
        return dict(zip(("sac", "pid"), runs, strict=True))


def _attitude(out: str):
    log = read_log(Path(out) / "simulator")
    return np.asarray(log["t_s"]), np.maximum(np.abs(log["roll_rad"]), np.abs(log["pitch_rad"]))


def test_fan_failure_the_adaptive_controller_holds_the_attitude_the_pid_does_not(fan_failure):
    sac, pid = fan_failure["sac"], fan_failure["pid"]
    assert max(sac["max_abs_roll_rad"], sac["max_abs_pitch_rad"]) < 0.1  # measured 0.027 rad
    assert max(pid["max_abs_roll_rad"], pid["max_abs_pitch_rad"]) > 0.5  # measured 1.6 rad
    (ts, sa), (tp, pa) = _attitude(sac["_out"]), _attitude(pid["_out"])
    assert ts.max() == pytest.approx(FAN_FAILURE_S) and tp.max() == pytest.approx(FAN_FAILURE_S)
    assert sa[ts < 5.0].max() < 1e-3 and pa[tp < 5.0].max() < 1e-3  # both level until the fan fails
    assert sa[ts > FAN_FAILURE_S - 1].max() < 0.05  # the SAC still holds it at the end (measured 0.021 rad)
    assert pa[(tp > 5.0) & (tp < 6.0)].max() > 0.5  # the PID has lost it within a second (measured 1.4 rad)
    for c in ("sac", "pid"):
        res = json.loads((Path(fan_failure[c]["_out"]) / "simulator.json").read_text())
        (r,) = res["faults"]
        assert (r["fault"], r["args"], r["start_step"]) == ("fan_thrust", {"fan": 1, "scale": 0.7}, 7001)


def test_through_every_fault_the_adaptive_controller_keeps_the_vehicle_upright(every_fault):
    """docs/simulator.md, "The vehicle's answers": the actuator, world and link faults are the attitude law's
    to answer (the sensor faults do not reach it here: the laws fly on the truth), and the run never needed
    a failsafe."""
    log = read_log(every_fault / "a" / "simulator")
    flying = log[log["phase"] == 2]
    assert np.abs(flying[["roll_rad", "pitch_rad"]].to_numpy()).max() < 0.1
    assert json.loads((every_fault / "a" / "autopilot.json").read_text())["failsafe_trips"] == 0
