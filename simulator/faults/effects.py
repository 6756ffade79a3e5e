"""What the active faults (``timeline.py``) do to the world: the plant's truth (a fan's thrust, the lag,
an external torque), the commands that reach the actuators (a stuck fan, a tilt servo's zero), and what the
sensors report (biases, a stuck or noisier gyro, a silent IMU, a disturbed magnetometer, a drifting barometer,
a lost or jumping GPS). The world calls it at each step; with no fault active it does nothing at all.

The extra gyro noise is drawn from a random stream of its own (the third child of the run's seed; the link's
faults have the first two), so a run's sensor noise is the same with faults or without, and a lockstep run
with the same seed and the same events is the same run.
"""

from __future__ import annotations

import math

import numpy as np

from protocols import channels as ch
from protocols.geo import geodetic_from_ne
from simulator.faults.catalogue import BITS
from simulator.models import P_ALPHA, P_LAG, P_TAU
from simulator.sensors import isa
from simulator.vehicle import ROTOR

IMU_BITS = ch.SENSOR_ACCEL | ch.SENSOR_GYRO | ch.SENSOR_MAG
DROPOUT_FIELDS = ch.SENSOR_ALL & ~IMU_BITS


def fault_stream(seed: int) -> np.random.Generator:
    """The faults' random stream: the third child of the run's seed (``simulator/faults/link.streams`` has the
    first two)."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])


def envelope(t: float, start: float, end: float | None, rise: float, fall: float) -> float:
    """A gust's factor at ``t``: 0 -> 1 over ``rise`` from ``start``, 1 -> 0 over ``fall`` before ``end``."""
    f = 1.0 if rise <= 0 else min(1.0, max(0.0, (t - start) / rise))
    if end is not None and fall > 0:
        f = min(f, max(0.0, (end - t) / fall))
    return f


class FaultEffects:
    """The effects of the active events on one world; :meth:`refresh` after the set changes, then per step
    :meth:`plant`, :meth:`command` and :meth:`sensors`."""

    def __init__(self, p: np.ndarray, gyro_sigma: float, seed: int) -> None:
        self.p_nominal = p.copy()
        self.gyro_sigma = gyro_sigma  # the configured white noise per sample (rad/s), noise on or off
        self.rng = fault_stream(seed)
        self.active: list = []
        self.mask = 0  # BITS of the active faults (the log's ``faults`` column)
        self.torque = False
        self._held: dict[int, object] = {}  # id(event) -> what it holds (a fan's command, a gyro reading)
        self._last_imu = None  # (acc, gyro, mag) of the last step with the IMU reporting

    @property
    def any(self) -> bool:
        return bool(self.active)

    def refresh(self, active: list, p: np.ndarray, x: np.ndarray, u: np.ndarray) -> None:
        """The active set changed: the plant's truth made again from its nominal values and the faults."""
        self.active = list(active)
        self.mask = 0
        for e in self.active:
            self.mask |= BITS[e.fault]
        lag_before = p[P_LAG]
        p[:] = self.p_nominal
        for e in self.active:
            a = e.args
            if e.fault == "fan_thrust":
                p[P_ALPHA + a["fan"]] = self.p_nominal[P_ALPHA + a["fan"]] * a["scale"]
            elif e.fault == "lag":
                p[P_LAG] = a["lag_rad_s"]
            elif e.fault == "fan_stuck" and id(e) not in self._held:
                self._held[id(e)] = float(u[a["fan"]])
            elif e.fault == "command_loss" and id(e) not in self._held:
                self._held[id(e)] = u[0:5].copy()  # the command in force (its faults' effects included)
                if a["zero"]:
                    u[0:3] = 0.0
        if lag_before <= 0.0 < p[P_LAG]:
            x[ROTOR:ROTOR + 3] = u[0:3] + u[5:8]  # a lag begins from the speeds the rotors have
        self.torque = any(e.fault == "torque_disturbance" for e in self.active)
        live = {id(e) for e in self.active}
        self._held = {k: v for k, v in self._held.items() if k in live}

    def plant(self, p: np.ndarray, t_s: float) -> None:
        """The external torque at ``t_s`` (gusts change over time)."""
        if not self.torque:
            return
        tau = [0.0, 0.0, 0.0]
        for e in self.active:
            if e.fault == "torque_disturbance":
                a = e.args
                f = envelope(t_s, e.start_s, e.until_s, a["rise_s"], a["fall_s"])
                tau[0] += f * a["roll_nm"]
                tau[1] += f * a["pitch_nm"]
                tau[2] += f * a["yaw_nm"]
        p[P_TAU:P_TAU + 3] = tau

    def command(self, u: np.ndarray) -> None:
        """The command as the actuators take it: a stuck fan keeps its speed, a tilt servo's zero is off; a
        lost command is not taken at all (the one in force at the loss is held, or the thrust is cut)."""
        for e in self.active:
            if e.fault == "command_loss":
                u[0:5] = self._held[id(e)]
                if e.args["zero"]:
                    u[0:3] = 0.0
                return
        for e in self.active:
            if e.fault == "fan_stuck":
                u[e.args["fan"]] = self._held[id(e)]
            elif e.fault == "tilt_offset":
                u[2 + e.args["servo"]] += e.args["offset_rad"]

    def sensors(self, acc, gyro, mag, pressure_hpa, alt_m, gps, t_s: float):
        """The readings of one step as the faulty sensors give them (FRD, NED); and the HIL_SENSOR fields."""
        fields = ch.SENSOR_ALL
        for e in self.active:
            a, f = e.args, e.fault
            if f == "gyro_bias":
                gyro = (gyro[0] + a["x_rad_s"], gyro[1] + a["y_rad_s"], gyro[2] + a["z_rad_s"])
            elif f == "gyro_noise":
                n = self.rng.standard_normal(3) * (self.gyro_sigma * math.sqrt(a["scale"] ** 2 - 1.0))
                gyro = (gyro[0] + n[0], gyro[1] + n[1], gyro[2] + n[2])
            elif f == "accel_bias":
                acc = (acc[0] + a["x_m_s2"], acc[1] + a["y_m_s2"], acc[2] + a["z_m_s2"])
            elif f == "mag_disturbance":
                mag = (mag[0] + a["x_gauss"], mag[1] + a["y_gauss"], mag[2] + a["z_gauss"])
            elif f == "baro_drift":
                alt_m = alt_m + a["offset_m"] + a["rate_m_s"] * max(0.0, t_s - e.start_s)
                pressure_hpa = isa(alt_m)[0] / 100.0
            elif f == "gps_loss":
                gps = None
            elif f == "gps_jump" and gps is not None:
                lat, lon, alt, vel = gps
                lat, lon = geodetic_from_ne(lat, lon, a["north_m"], a["east_m"])
                gps = (lat, lon, alt - a["down_m"], vel)
        for e in self.active:  # a stuck gyro holds what it read (biases and all) when it stuck
            if e.fault == "gyro_stuck":
                gyro = self._held.setdefault(id(e), gyro)
        if any(e.fault == "imu_dropout" for e in self.active) and self._last_imu is not None:
            acc, gyro, mag = self._last_imu
            fields = DROPOUT_FIELDS
        else:
            self._last_imu = (acc, gyro, mag)
        return acc, gyro, mag, pressure_hpa, alt_m, gps, fields

    def keep_imu(self, acc, gyro, mag) -> None:
        """A step without faults: remember the IMU's readings (an IMU that drops out repeats them)."""
        self._last_imu = (acc, gyro, mag)
