"""The contract of the Estimator protocol, for both attitude sources: the same methods, the sensor inputs a
source does not use accepted and ignored, an Estimate out at every point of its life."""

from __future__ import annotations

import math

import pytest

from autopilot.estimator import AttitudeEkf, Estimate, Estimator, TruthEstimator

pytestmark = pytest.mark.unit

SOURCES = {"ekf": lambda: AttitudeEkf(), "truth": lambda: TruthEstimator()}


@pytest.fixture(params=sorted(SOURCES))
def est(request):
    return SOURCES[request.param]()


def test_both_sources_are_estimators(est):
    assert isinstance(est, Estimator)


def test_every_input_is_taken_and_an_estimate_comes_out(est):
    assert isinstance(est.estimate(), Estimate) and est.aligned in (True, False)
    est.set_held(True)
    for k in range(1, 200):
        t = k * 1e-3
        est.update_truth(t, 0.01, -0.02, 0.3, 0.0, 0.0, 0.0)
        est.update_imu(t, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81), (0.2, 0.0, 0.4), 10.0)
        if k % 100 == 0:
            est.update_gps(t, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0))
        est.post_step()
    e = est.estimate()
    assert isinstance(e, Estimate)
    assert all(math.isfinite(x) for x in (e.roll, e.pitch, e.yaw, e.p, e.q, e.r, e.tilt_std))
    assert len(e.vel_ned) == 3 and len(e.pos_ned) == 3 and len(e.quaternion) == 4
    assert isinstance(est.alignment_report(), str)
    assert math.isfinite(est.innovation_check()) and est.innovation_check() >= 0.0


def test_the_truth_is_the_truth_and_the_ekf_ignores_it():
    tr, ekf = TruthEstimator(), AttitudeEkf()
    tr.update_truth(0.1, 0.2, -0.1, 0.5, 0.01, 0.02, 0.03)
    ekf.update_truth(0.1, 0.2, -0.1, 0.5, 0.01, 0.02, 0.03)
    e = tr.estimate()
    assert (e.roll, e.pitch, e.yaw, e.p, e.q, e.r) == (0.2, -0.1, 0.5, 0.01, 0.02, 0.03) and tr.aligned
    assert ekf.estimate().roll == 0.0 and not ekf.aligned
