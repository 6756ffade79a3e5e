"""The paper's numerical study (Section 4, Figs. 5-10) through the real processes at 1 kHz in lockstep,
with the printed decoupling: once with the truth estimator (the paper's assumption), once with the real
estimator on sensors alone (default noise, no ground truth at the autopilot).

Bounds come from the paper's figures (K about 50-53 nominal, about 250 with perturbations; PID far slower,
with radian excursions in the parametric case, and unstable with the lag) and from measured runs, with
margins. A change that breaks the reproduction fails here."""

import functools
import json
import tempfile
from pathlib import Path

import pytest

from vtav.runner.metrics import METRIC_KEYS
from vtav.runner.run import RunSpec, run

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

ESTIMATORS = ("truth", "imu")
_ROOT = Path(tempfile.mkdtemp(prefix="vtav-paper-"))


@functools.cache
def result(scenario: str, controller: str, estimator: str, kinematics: str | None = None) -> dict:
    out = _ROOT / f"{scenario}-{controller}-{estimator}-{kinematics}"
    m = run(RunSpec(scenario, controller, estimator, None, None, 1, out, progress=False, kinematics=kinematics))
    on_disk = json.loads((out / "metrics.json").read_text())
    assert list(on_disk) == list(METRIC_KEYS)  # exactly the keys of the schema, in its order
    return m


def kmax(m: dict) -> float:
    return max(m["gain_max"].values())


@pytest.mark.parametrize("est", ESTIMATORS)
def test_nominal_both_settle_and_the_proposed_one_is_many_times_faster(est):
    sac, pid = result("nominal", "sac", est), result("nominal", "pid", est)
    assert sac["outcome"] == "settled" and pid["outcome"] == "settled"
    assert sac["settling_time_s"] < 0.6  # measured 0.27 s
    assert 1.0 < pid["settling_time_s"] < 4.0  # measured 2.1 s
    assert pid["settling_time_s"] > 4 * sac["settling_time_s"]
    assert 48.0 < kmax(sac) < 58.0  # the paper: K stays about 50-53
    assert sac["gain_max"]["roll"] > sac["gain_max"]["pitch"]  # the larger initial roll error adapts more
    assert pid["gain_max"] is None and pid["gain_final"] is None
    assert sac["sim_time_s"] == pytest.approx(10.0) and pid["sim_time_s"] == pytest.approx(10.0)
    assert sac["cycles"] == 12000  # 2 s hold + 10 s flight at 1 kHz, one step per sample


@pytest.mark.parametrize("est", ESTIMATORS)
def test_parametric_proposed_settles_within_30s_pid_far_slower_with_radian_excursions(est):
    sac, pid = result("parametric", "sac", est), result("parametric", "pid", est)
    assert sac["outcome"] == "settled" and sac["settling_time_s"] < 20.0  # measured 11-13 s
    assert 180.0 < kmax(sac) < 400.0  # the paper: about 250; measured 275
    assert max(sac["max_abs_roll_rad"], sac["max_abs_pitch_rad"]) < 0.25  # no large deviation
    assert pid["outcome"] != "diverged"
    assert pid["settling_time_s"] is None or pid["settling_time_s"] > 3 * sac["settling_time_s"]
    assert max(pid["max_abs_roll_rad"], pid["max_abs_pitch_rad"]) > 1.0  # excursions of radians
    assert pid["sim_time_s"] == pytest.approx(100.0)


@pytest.mark.parametrize("est", ESTIMATORS)
def test_unmodeled_proposed_settles_after_a_violent_start_pid_diverges(est):
    sac, pid = result("unmodeled", "sac", est), result("unmodeled", "pid", est)
    assert sac["outcome"] == "settled" and sac["settling_time_s"] < 25.0  # measured 12.7 s
    assert kmax(sac) > 150.0  # K must pass the region (about 110-200) where the lagged loop is unstable
    assert max(sac["max_abs_roll_rad"], sac["max_abs_pitch_rad"]) > 0.22  # worse than the initial error
    assert sac["max_abs_rotor_delta"] > 10.0  # commands of several times Omega passed the lag unclipped
    assert pid["outcome"] == "diverged"


def test_estimator_error_is_small_on_sensors_alone():
    for scenario in ("nominal", "parametric", "unmodeled"):
        m = result(scenario, "sac", "imu")
        assert m["estimator_rms_error_rad"] is not None and m["estimator_rms_error_rad"] < 0.01, scenario
    assert result("nominal", "sac", "truth")["estimator_rms_error_rad"] is None


def test_lockstep_lost_nothing():
    for est in ESTIMATORS:
        m = result("nominal", "sac", est)
        assert m["dropped_packets"] == 0 and m["control_rate_hz"] == 1000.0


def test_rigid_body_kinematics_change_the_tumbling_pid_run_not_the_proposed_one():
    """The paper integrates Euler angles as if they were body rates; with proper rigid-body kinematics the
    small-angle SAC run is unchanged, while the PID run, which tumbles, comes out differently."""
    sac_p, sac_q = result("parametric", "sac", "truth"), result("parametric", "sac", "truth", "quaternion")
    pid_p, pid_q = result("parametric", "pid", "truth"), result("parametric", "pid", "truth", "quaternion")
    assert sac_q["outcome"] == "settled"
    assert abs(sac_q["settling_time_s"] - sac_p["settling_time_s"]) < 0.2
    assert abs(max(sac_q["gain_max"].values()) - max(sac_p["gain_max"].values())) < 5.0
    assert pid_q["outcome"] != "diverged"
    assert pid_q["max_abs_roll_rad"] <= 3.1416 < pid_p["max_abs_roll_rad"]  # wrapped vs unwrapped angles
    assert pid_q["settling_time_s"] is None or abs(pid_q["settling_time_s"] - pid_p["settling_time_s"]) > 5.0


@pytest.mark.parametrize("scenario", ["nominal", "parametric", "unmodeled"])
def test_the_land_detector_reads_in_the_air_all_through_the_papers_runs(scenario):
    """No ground, 1000 m up: in the air from the hold to the end, with either law and either estimator."""
    from autopilot.commander.land_detector import LandedState
    from protocols.columnlog import read_log

    for est in ESTIMATORS:
        result(scenario, "sac", est)
        log = read_log(_ROOT / f"{scenario}-sac-{est}-None" / "autopilot")
        assert len(log) > 1000
        assert set(log["landed_state"].astype(int)) == {int(LandedState.IN_AIR)}, (scenario, est)
