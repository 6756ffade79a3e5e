"""The autopilot's flight log: every control step's inputs, estimate, setpoint, controller internals, outputs."""

from __future__ import annotations

from pathlib import Path

from protocols.columnlog import ColumnLog

COLUMNS = [
    "t_s", "time_usec", "phase", "armed", "failsafe", "controller",
    "est_roll_rad", "est_pitch_rad", "est_yaw_rad", "est_p_rad_s", "est_q_rad_s",
    "truth_roll_rad", "truth_pitch_rad", "est_err_rad",
    "ref_roll_rad", "ref_pitch_rad",
    "ya_roll", "ya_pitch", "k_roll", "k_pitch", "v_roll", "v_pitch", "v_z", "k_bound_active",
    "cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s", "compute_us",
]
IDX = {c: i for i, c in enumerate(COLUMNS)}


def open_flight_log(log_dir: Path) -> ColumnLog:
    """``autopilot.csv`` in the run folder (raw rows while flying, CSV at the end)."""
    return ColumnLog(log_dir / "autopilot", COLUMNS)
