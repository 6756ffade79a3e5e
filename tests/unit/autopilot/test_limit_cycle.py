"""The limit-cycle monitor (``FS_SAT_EN``) alone and on the laws in force: saturated rotor commands trip it
after the running share passes one half; all rotors at full speed does not; each trip lowers the adaptive
gain's bound of both axes by half (K clipped, the rest of the state kept), and arming gives the binding's
bound back."""

from __future__ import annotations

import math

import pytest

from autopilot.commander.failsafe import CLEAR_AFTER_S, Failsafe, FailsafeSettings
from autopilot.laws import InForce
from autopilot.params import PARAMS, ParamStore
from protocols.kinds import Kinematics

pytestmark = pytest.mark.unit

DT = 0.001
FS = FailsafeSettings(sensor_timeout_s=0.1, action="land", attitude=False, attitude_max_rad=1.0, estimator=False,
                      estimator_max=8.0, saturation=True, saturation_time_s=0.3, omega_max_rad_s=10.0)


def _fly(fs: Failsafe, cmds, t0: float = 0.0, on_limit_cycle=None) -> tuple[float, list[float]]:
    """Feed one command per step; returns the end time and the times the monitor tripped."""
    trips, t = [], t0
    for c in cmds:
        if fs.check_saturation(t, DT, c, FS).limit_cycle:  # as the core acts on it
            trips.append(t) if on_limit_cycle is None else on_limit_cycle(t)
        t += DT
    return t, trips


def test_a_chattering_law_trips_after_the_share_passes_one_half_and_the_monitor_clears_after_its_last_trip():
    fs = Failsafe()
    chatter = [(0.0, 10.0, 10.0) if k % 2 else (10.0, -3.0, 0.0) for k in range(500)]
    t, trips = _fly(fs, chatter)
    expected = FS.saturation_time_s * math.log(2.0)  # 1 - exp(-t / tau) = 1/2
    assert trips and trips[0] == pytest.approx(expected, abs=3 * DT)
    assert len(trips) == 2 and fs.active["saturation"] and fs.trips == 1  # the share started again from 0
    t, more = _fly(fs, [(5.0, 5.0, 5.0)] * int((CLEAR_AFTER_S + 0.1) / DT), t)
    assert not more and not fs.active["saturation"]


@pytest.mark.parametrize("cmd", [(10.0, 10.0, 10.0), (12.0, 11.0, 10.5), (5.4, 5.5, 5.3), None])
def test_full_speed_on_every_rotor_normal_flight_or_no_law_never_trip(cmd):
    fs = Failsafe()
    _, trips = _fly(fs, [cmd] * 2000)
    assert not trips and not fs.active["saturation"] and fs.saturated_share < 0.5


def _laws() -> InForce:
    store = ParamStore(PARAMS)
    store.set("SAC_K_MAX", 160.0)
    return InForce(store, rate_hz=1000.0, delay_samples=2, kinematics=Kinematics.QUATERNION, say=lambda s: None)


def test_each_trip_halves_the_bound_of_both_axes_and_arming_gives_the_binding_bound_back():
    laws = _laws()
    axes = (laws.controller.roll, laws.controller.pitch)
    assert [a.gains()["k_max"] for a in axes] == [160.0, 160.0]
    for _ in range(400):  # the pitch axis adapts up to its bound
        axes[1].update(DT, 0.5, 0.0)
    assert axes[1].k == 160.0
    laws.limit_cycle(1.0)
    # K clipped, nothing else of the law's state touched (a reset of its integral and PFC is a bump)
    assert [a.gains()["k_max"] for a in axes] == [80.0, 80.0] and axes[1].k == 80.0 and axes[0].k == 50.0
    integral = axes[1].status()["integral"]
    assert integral != 0.0
    laws.limit_cycle(2.0)
    assert [a.gains()["k_max"] for a in axes] == [40.0, 40.0] and axes[1].k == 40.0
    assert axes[1].status()["integral"] == integral
    for _ in range(20):
        laws.limit_cycle(3.0)
    assert [a.gains()["k_max"] for a in axes] == [1.0, 1.0]  # never below 1
    laws.reset_law()
    assert [a.gains()["k_max"] for a in axes] == [160.0, 160.0] and axes[0].k == 50.0
