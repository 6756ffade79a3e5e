"""Sensor models and the simulator's messages: support force in hold, specific force in flight, a long fall."""

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from protocols import channels as ch
from simulator import config as simconfig
from simulator.app import Simulator
from simulator.models import SensorConfig, VehicleParams
from simulator.sensors import SensorSuite, isa
from simulator.vehicle import VEL, initial_state

pytestmark = pytest.mark.unit
TRIM = math.sqrt(4.5 * 9.81 / 1.5)
SCEN = Path(__file__).resolve().parents[3] / "vtav" / "scenarios"


def quiet_suite(**kw):
    return SensorSuite(SensorConfig(noise=False, **kw), 1000.0, seed=1)


def test_accelerometer_reads_support_force_when_held_and_specific_force_in_flight():
    vp = VehicleParams()
    p = vp.as_array()
    roll = 0.2
    x = initial_state(vp, roll, 0.0, 0.0)
    u = np.zeros(8)
    u[0:3] = 0.0  # fans off: held, the support force alone
    s = quiet_suite().imu(x, u, p, True)
    # paper body frame (z up): R^T (0, 0, g)
    np.testing.assert_allclose(s[0:3], [0.0, 9.81 * math.sin(roll), 9.81 * math.cos(roll)], atol=1e-12)
    np.testing.assert_allclose(s[3:6], 0.0, atol=1e-15)
    # in flight, without drag, only the thrust along body z: tilt is not observable from it
    u[0:3] = TRIM
    s = quiet_suite().imu(x, u, p, False)
    np.testing.assert_allclose(s[0:3], [0.0, 0.0, 9.81], atol=1e-9)


def test_magnetometer_sees_the_field_rotated_into_the_body():
    vp = VehicleParams()
    x = initial_state(vp, 0.0, 0.0, math.pi / 2)  # paper yaw +90 deg: nose to the paper's +y (west)
    s = quiet_suite(mag_field_ned_gauss=(0.2, 0.0, 0.4)).imu(x, np.zeros(8), vp.as_array(), True)
    # field north (paper +x) is on the body's right (paper -y); down is body -z
    np.testing.assert_allclose(s[6:9], [0.0, -0.2, -0.4], atol=1e-12)


def test_noise_is_seeded_and_scaled():
    vp = VehicleParams()
    x = initial_state(vp, 0.0, 0.0, 0.0)
    a = SensorSuite(SensorConfig(gyro_turn_on_bias=0.0), 1000.0, seed=5)
    b = SensorSuite(SensorConfig(gyro_turn_on_bias=0.0), 1000.0, seed=5)
    ga = np.array([a.imu(x, np.zeros(8), vp.as_array(), True)[3:6].copy() for _ in range(4000)])
    gb = np.array([b.imu(x, np.zeros(8), vp.as_array(), True)[3:6].copy() for _ in range(4000)])
    np.testing.assert_array_equal(ga, gb)
    assert np.std(ga[:, 0]) == pytest.approx(3.3937e-4 * math.sqrt(1000.0), rel=0.1)


def test_standard_atmosphere_is_valid_kilometres_below_sea_level():
    p0, t0 = isa(0.0)
    assert p0 == pytest.approx(101325.0)
    assert t0 == pytest.approx(288.15)
    p_low, t_low = isa(-5000.0)
    assert math.isfinite(p_low) and p_low > 1.5 * p0 and t_low > t0
    assert isa(1000.0)[0] == pytest.approx(89874.6, rel=1e-3)


def _decode_all(frames):
    mav = mavlink.MAVLink(None)
    out = []
    for f in frames:
        out.append(mav.decode(bytearray(f)))
    return out


def test_a_fall_past_327_m_s_keeps_every_message_valid(tmp_path):
    cfg = simconfig.load(SCEN / "parametric.toml")
    sim = Simulator(cfg, controller="pid", duration_s=100.0, seed=1, listen="udpin:127.0.0.1:0", system_id=1,
                    log_dir=None, quiet=True)
    try:
        w = sim.world
        w.start()
        w.phase = ch.PHASE_FLIGHT
        w.k = 90000
        w.x[2] = -12000.0
        w.x[VEL:VEL + 3] = (150.0, -40.0, -420.0)
        msgs = _decode_all(sim._frames())
        kinds = {m.get_type(): m for m in msgs}
        assert {"HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "HIL_STATE"} <= set(kinds)
        st = kinds["HIL_STATE"]
        assert st.vz == 32767  # 420 m/s down, clamped at the int16 limit of cm/s
        assert kinds["HIL_GPS"].vd == 32767
        assert sim.clamp.fields >= 3 and sim.clamp.messages >= 2
        hs = kinds["HIL_SENSOR"]
        assert math.isfinite(hs.abs_pressure) and hs.abs_pressure > 1013.0  # far below the start
        assert hs.fields_updated == ch.SENSOR_ALL
    finally:
        sim.close()


def test_rates_are_checked_with_a_message_that_says_what_to_change():
    with pytest.raises(simconfig.ConfigError, match="whole multiple of sensor_rate_hz"):
        simconfig.parse({"sensor_rate_hz": 1000, "physics_rate_hz": 1500}, "x.toml")
    with pytest.raises(simconfig.ConfigError, match="gps_rate_hz"):
        simconfig.parse({"sensor_rate_hz": 1000, "sensors": {"gps_rate_hz": 7}}, "x.toml")
    assert simconfig.parse({"sensor_rate_hz": 500, "physics_rate_hz": 2000}, "x.toml").substeps == 4


@pytest.mark.parametrize("table,key", [
    ({"kinematics": "euler"}, "simulator.kinematics"),
    ({"vehicle": {"alpha": [0.5, 0.5]}}, "simulator.vehicle.alpha"),
    ({"vehicle": {"mass_kg": float("nan")}}, "simulator.vehicle.mass_kg"),
    ({"actuators": {"lag_rad_s": -1}}, "simulator.actuators.lag_rad_s"),
    ({"ground": "yes"}, "simulator.ground"),
    ({"hold_ss": 1.0}, "simulator.hold_ss"),
])
def test_bad_simulator_section_names_file_key_value_and_what_is_accepted(table, key):
    with pytest.raises(simconfig.ConfigError) as e:
        simconfig.parse(table, "bad.toml")
    msg = str(e.value)
    assert msg.startswith("bad.toml: " + key) and "accepted:" in msg


def test_the_paper_scenarios_parse_as_the_paper_gives_them():
    nom, par, unm = (simconfig.load(SCEN / f"{n}.toml") for n in ("nominal", "parametric", "unmodeled"))
    for c in (nom, par, unm):
        assert c.kinematics == "paper" and not c.ground
        assert (c.initial.roll_rad, c.initial.pitch_rad) == (0.2, -0.1)
    assert par.vehicle.alpha == (0.6, 0.3, 0.5) and unm.vehicle.alpha == (0.6, 0.3, 0.5)
    assert unm.vehicle.lag_rad_s == 2.0 and par.vehicle.lag_rad_s == 0.0
    assert unm.initial.rotor_rad_s == (6.4249, 4.4249, 5.4249)
    assert nom.duration_s == {"sac": 10.0, "pid": 10.0}
    assert par.duration_s == {"sac": 30.0, "pid": 100.0}
    assert unm.duration_s == {"sac": 30.0, "pid": 10.0}


def test_the_accelerometer_feels_the_ground_a_touchdown_and_the_support_at_rest():
    """Dropped from 1 m with the rotors stopped: the world-frame specific force, gravity added back and
    integrated over the fall and the touchdown, is the velocity the vehicle has (the impact included: the
    estimator's velocity follows the stop), and at rest it reads the support force, R^T (0, 0, g)."""
    from simulator.world import World

    cfg = simconfig.parse({"hold_s": 0.0, "start_altitude_m": 1.0, "ground": True, "sensors": {"noise": False},
                           "initial": {"rotor_rad_s": [0.0, 0.0, 0.0], "roll_rad": 0.1}}, "drop.toml")
    w = World(cfg, duration_s=0.0, seed=1, say=lambda s: None)
    w.start()
    dt = w.dt
    v_imu = 0.0  # up, integrated from the accelerometer
    touched = False
    for _ in range(800):  # 0.45 s to the ground, then at rest
        r = w.readings()
        w.command(ch.rotor_controls((0.0, 0.0, 0.0)))
        f_body = np.array(r.acc) * np.array((1.0, -1.0, -1.0))  # FRD -> the paper's FLU body
        roll = 0.1
        up = f_body[1] * math.sin(roll) + f_body[2] * math.cos(roll)  # world z of the body-frame force
        v_imu += (up - 9.81) * dt
        assert v_imu == pytest.approx(w.x[VEL + 2], abs=0.02)  # the IMU's velocity is the vehicle's
        w.integrate()
        w.k += 1
        touched = touched or w.resting
    assert touched and w.resting and w.x[VEL + 2] == 0.0
    np.testing.assert_allclose(np.array(w.readings().acc) * np.array((1.0, -1.0, -1.0)),
                               [0.0, 9.81 * math.sin(0.1), 9.81 * math.cos(0.1)], atol=1e-6)
