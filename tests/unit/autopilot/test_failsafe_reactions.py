"""What the core does when a monitor trips (docs/parameters.md, "Failsafe actions"), in process: the
sensor timeout counts in sensor time (a HIL_SENSOR whose IMU bits are cleared is no IMU data), a vehicle in
flight lands rather than falls, and each monitor recovers and says so."""

from __future__ import annotations

import math

import pytest

from autopilot.commander.failsafe import CLEAR_AFTER_S
from autopilot.messages import Sample
from protocols import channels as ch
from protocols.kinds import FlightMode
from tests.unit.autopilot.test_core_commands import Vehicle

pytestmark = pytest.mark.unit

NO_IMU = ch.SENSOR_ALL & ~(ch.SENSOR_ACCEL | ch.SENSOR_GYRO)


class Flying(Vehicle):
    """An armed core on truth, whose attitude (roll) and HIL_SENSOR ``fields_updated`` each step sets."""

    def __init__(self, action: int | None = None, lockstep: bool = True) -> None:
        self.roll, self.fields, self.said = 0.01, ch.SENSOR_ALL, []
        super().__init__("truth", lockstep=lockstep)
        self.core.say = self.said.append
        if action is not None:
            self.core.submit("param_set", source="test", name="FS_ACTION", value=action)
        self.core.submit("arm", source="test")
        for _ in range(5):
            self.step()
        assert self.core.commander.armed

    def step(self, dt_us: int = 1000) -> list[float]:
        c = self.core
        self.t_us += dt_us
        c.on_truth(self.t_us * 1e-6, (self.roll, -0.01, 0.0), (0.0, 0.0, 0.0))
        out = c.step(Sample(self.t_us, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81), (0.2, 0.0, 0.4), 10.0, self.fields))
        c.after_reply()
        return out


def _rotors(controls: list[float]) -> tuple[float, ...]:
    return tuple(ch.fan_command(c) for c in controls[:3])


@pytest.mark.parametrize("lockstep", [True, False])
def test_a_silent_imu_trips_the_sensor_timeout_in_sensor_time_and_descends_blind(lockstep):
    v = Flying(lockstep=lockstep)
    c = v.core
    timeout_s = c.params.get("FS_SENS_TO")
    v.fields = NO_IMU
    steps = 0
    while not c.failsafe.active["sensor_timeout"]:
        out = v.step()
        steps += 1
        assert steps < 1000, "the sensor timeout never tripped"
    assert steps == pytest.approx(timeout_s * 1000, abs=2)  # 1 ms samples: FS_SENS_TO of sensor time
    assert any("no new IMU data" in m for m in v.said)
    trim = c.laws.binding.trim_rad_s
    scale = math.sqrt(c.params.get("FS_DESC_THR"))
    assert _rotors(out) == pytest.approx(tuple(w * scale for w in trim), rel=1e-6)  # not zero: a descent
    v.fields = ch.SENSOR_ALL
    v.step()
    assert not c.failsafe.active["sensor_timeout"] and any("sensor_timeout cleared" in m for m in v.said)
    assert c.latest.flight_mode == FlightMode.LAND  # the landing it started goes on


def test_a_tilt_beyond_the_limit_lands_with_the_law_flying_level():
    v = Flying()
    c = v.core
    v.roll = c.params.get("FS_ATT_MAX") + 0.2
    out = v.step()
    v.step()
    assert c.failsafe.active["attitude"] and c.latest.flight_mode == FlightMode.LAND
    assert max(abs(w) for w in _rotors(out)) > 1.0  # the law still flies (no cut)
    assert (c.latest.ctl_ref_roll, c.latest.ctl_ref_pitch) == (0.0, 0.0)  # level
    v.roll = 0.01
    for _ in range(int(CLEAR_AFTER_S * 1000)):  # clear for CLEAR_AFTER_S of 1 ms steps, then cleared
        assert c.failsafe.active["attitude"]
        v.step()
    v.step()
    assert not c.failsafe.active["attitude"] and any("attitude cleared" in m for m in v.said)


def test_zero_thrust_is_kept_for_experiments():
    v = Flying(action=0)
    c = v.core
    v.roll = c.params.get("FS_ATT_MAX") + 0.2
    out = v.step()
    assert c.failsafe.active["attitude"] and _rotors(out) == (0.0, 0.0, 0.0)
    assert c.latest.flight_mode != FlightMode.LAND
