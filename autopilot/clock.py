"""The step's clock, the first stage of a step: sensor time to the laws' time step and the time since release.

The time step is the difference of two samples' sensor times, bounded to ``DT_BOUNDS`` times the nominal
period (after lost samples, or a clock that jumped: counted); release is the first sample of the flight
phase, and the time since release is what the paper's plots and the log's ``t_s`` count from.
"""

from __future__ import annotations

#: The laws' time step is bounded to these multiples of the nominal period (lost datagrams, a stalled sender)
DT_BOUNDS = (0.2, 5.0)


class StepClock:
    """Sensor time of the steps: the last sample's, the release's, the last new IMU data's, and the steps whose
    time step was bounded."""

    __slots__ = ("nominal_s", "last_usec", "release_usec", "imu_usec", "dt_bounded")

    def __init__(self, rate_hz: float) -> None:
        self.nominal_s = 1.0 / rate_hz
        self.last_usec: int | None = None  # the last sample's sensor time (None before the first)
        self.release_usec: int | None = None  # the first flight sample's (None before release)
        self.imu_usec: int | None = None  # the last sample with new IMU data (the sensor timeout counts from it)
        self.dt_bounded = 0

    def tick(self, time_usec: int, in_flight: bool) -> tuple[float, float]:
        """``(t_s, dt)`` of a sample: its time since release (-1 before it) and the laws' time step."""
        nominal, last = self.nominal_s, self.last_usec
        dt = nominal if last is None or time_usec <= last else (time_usec - last) * 1e-6
        if not DT_BOUNDS[0] * nominal <= dt <= DT_BOUNDS[1] * nominal:
            dt = min(max(dt, DT_BOUNDS[0] * nominal), DT_BOUNDS[1] * nominal)
            self.dt_bounded += 1
        self.last_usec = time_usec
        if in_flight and self.release_usec is None:
            self.release_usec = time_usec
        t_s = (time_usec - self.release_usec) * 1e-6 if self.release_usec is not None else -1.0
        return t_s, dt

    def run_time_s(self) -> float:
        """Time of the last sample since release (negative before it)."""
        rel, last = self.release_usec, self.last_usec
        return -1.0 if rel is None or last is None else (last - rel) * 1e-6
