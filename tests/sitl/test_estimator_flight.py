"""The estimator through the real processes, on sensors alone (no ground truth reaches the autopilot):
60 s holding a 0.2 rad roll reference, and a long hover with gyro bias random walk (4 minutes in `make
test`; ``VTAV_LONG_HOVER_S=600`` is the ten minutes of the longer profile). The error is measured here
against the simulator's own state."""

import os

import numpy as np
import pandas as pd
import pytest

from protocols.channels import PHASE_FLIGHT
from protocols.columnlog import read_log
from vtav.runner.run import RunSpec, run

pytestmark = [pytest.mark.sitl, pytest.mark.slow]


def max_attitude_error(out) -> tuple[float, pd.DataFrame]:
    sim = read_log(out / "simulator")
    ap = read_log(out / "autopilot")
    sim = sim[sim["phase"] == PHASE_FLIGHT]
    ap = ap[(ap["phase"] == PHASE_FLIGHT) & (ap["t_s"] >= 0)]
    assert ap["truth_roll_rad"].isna().all()  # the autopilot never saw the truth
    m = pd.merge(sim, ap, left_on=sim["t_s"].mul(1000).round(), right_on=ap["t_s"].mul(1000).round())
    assert len(m) > 0.99 * len(ap)
    err = np.hypot(m["est_roll_rad"] - m["roll_rad"], m["est_pitch_rad"] - m["pitch_rad"])
    return float(err.max()), m


def test_holding_a_tilt_for_60s_on_sensors_alone(tmp_path):
    res = run(RunSpec("tilted", "sac", "imu", None, None, 3, tmp_path, progress=False))
    assert res["outcome"] == "not_settled"  # it holds 0.2 rad, as asked
    err, m = max_attitude_error(tmp_path)
    assert err < 0.01
    late = m[m["t_s_x"] > 5.0]
    assert abs(late["roll_rad"].mean() - 0.2) < 0.01  # the vehicle really is tilted ...
    assert late["vy_m_s"].abs().iloc[-1] > 50.0  # ... and accelerating sideways


LONG_HOVER_S = float(os.environ.get("VTAV_LONG_HOVER_S", "240"))


def test_a_long_hover_with_gyro_bias_random_walk(tmp_path):
    res = run(RunSpec("hover", "sac", "imu", None, LONG_HOVER_S, 4, tmp_path, progress=False))
    err, m = max_attitude_error(tmp_path)
    assert err < 0.01
    assert res["sim_time_s"] == pytest.approx(LONG_HOVER_S)
    # hovering in place: height and horizontal velocity held
    assert abs(m["z_m"].iloc[-1] - 10.0) < 1.0
    assert np.hypot(m["vx_m_s"].iloc[-1], m["vy_m_s"].iloc[-1]) < 0.5
