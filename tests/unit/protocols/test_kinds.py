"""The shared vocabularies (protocols.kinds): the attitude laws and sources in the order of their parameters,
the kinematics under one name on both sides, the exit codes and reasons the processes and runners agree on."""

from __future__ import annotations

import json
import math
import re

import pytest

from autopilot.control import KINDS, AttitudeController, PidAxis, SacAxis
from autopilot.estimator import AttitudeEkf
from autopilot.params import BY_NAME
from protocols import zenoh_keys as zk
from protocols.kinds import (
    CONTROLLER_KINDS,
    ESTIMATOR_MODES,
    ControllerKind,
    EstimatorMode,
    ExitCode,
    ExitReason,
    Kinematics,
    SimOutcome,
    crash_reason,
)

pytestmark = pytest.mark.unit


def _choices(description: str) -> dict[int, str]:
    """``{0: 'simple adaptive control (SAC)', 1: 'PID'}`` from a parameter's ``0 = ..., 1 = ...`` description."""
    return {int(n): text.strip() for n, text in re.findall(r"(\d+) = ([^,]+)", description)}


def test_controller_kinds_are_in_the_order_of_ctl_type():
    p = BY_NAME["CTL_TYPE"]
    choices = _choices(p.description)
    assert [k.value for k in CONTROLLER_KINDS] == ["sac", "pid"]
    assert (p.min, p.max) == (0, len(ControllerKind) - 1) and sorted(choices) == [0, 1]
    for kind in ControllerKind:
        assert kind.value.upper() in choices[kind.code]  # "0 = ... (SAC)", "1 = PID"
        assert ControllerKind.from_code(kind.code) is kind
    assert KINDS == CONTROLLER_KINDS and zk.CONTROLLER_KINDS == CONTROLLER_KINDS


def test_estimator_modes_are_in_the_order_of_est_mode():
    p = BY_NAME["EST_MODE"]
    choices = _choices(p.description)
    assert [m.value for m in ESTIMATOR_MODES] == ["imu", "truth"]
    assert (p.min, p.max) == (0, len(EstimatorMode) - 1)
    assert "IMU" in choices[EstimatorMode.IMU.code] and "truth" in choices[EstimatorMode.TRUTH.code]


@pytest.mark.parametrize("code", [2, -1, 0.5, True, math.nan, math.inf, "0", None])
def test_a_parameter_value_that_is_no_choice_is_refused(code):
    with pytest.raises(ValueError, match=r"is not a choice of ControllerKind; accepted: 0 = sac, 1 = pid"):
        ControllerKind.from_code(code)


def test_members_are_their_values_in_json_dicts_and_messages():
    assert ControllerKind.SAC == "sac" and {"pid": 1}[ControllerKind.PID] == 1
    assert {ControllerKind.SAC: 0}["sac"] == 0
    assert json.dumps({"controller": ControllerKind.PID, EstimatorMode.TRUTH: Kinematics.PAPER}) == \
        '{"controller": "pid", "truth": "paper"}'
    assert f"{Kinematics.QUATERNION}" == "quaternion" and ", ".join(CONTROLLER_KINDS) == "sac, pid"
    assert ControllerKind.names() == ("sac", "pid") and Kinematics.names() == ("quaternion", "paper")
    assert all(type(n) is str for n in ControllerKind.names())  # plain strings for argparse and messages


def test_the_estimator_takes_the_simulators_names_and_the_old_one():
    assert AttitudeEkf().kinematics is Kinematics.QUATERNION
    assert AttitudeEkf(kinematics="quaternion").kinematics is Kinematics.QUATERNION
    assert AttitudeEkf(kinematics="rigid").kinematics is Kinematics.QUATERNION  # the estimator's earlier name
    assert AttitudeEkf(kinematics=Kinematics.PAPER).kinematics is Kinematics.PAPER
    with pytest.raises(ValueError, match="accepted quaternion, paper"):
        AttitudeEkf(kinematics="euler")


def test_the_attitude_controller_takes_a_kind_by_name_or_member():
    sac = AttitudeController("sac", (SacAxis(), SacAxis()))
    pid = AttitudeController(ControllerKind.PID, (PidAxis(), PidAxis()))
    assert sac.kind is ControllerKind.SAC and pid.kind is ControllerKind.PID
    assert SacAxis.kind == "sac" and PidAxis.kind == "pid"
    with pytest.raises(ValueError, match=r"kind: 'lqr' is not accepted; accepted: 'sac', 'pid'"):
        AttitudeController("lqr", (SacAxis(), SacAxis()))
    with pytest.raises(ValueError, match=r"accepted for kind 'sac': SacAxis"):
        AttitudeController("sac", (PidAxis(), PidAxis()))


def test_exit_codes_and_reasons():
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 4, 5, 6]
    assert (ExitCode.OK, ExitCode.CRASHED, ExitCode.REFUSED, ExitCode.DIVERGED) == (0, 1, 2, 3)
    assert ExitReason.SIMULATOR_FINISHED == "simulator finished" and ExitReason.STOPPED_BY_SIGNAL == "stopped by signal"
    assert ExitReason.SIMULATOR_SILENT == "simulator silent" and ExitCode.SIMULATOR_LOST == 6
    assert SimOutcome.names() == ("completed", "stopped", "aborted")
    assert crash_reason(ZeroDivisionError("division by zero")) == "crashed: ZeroDivisionError: division by zero"


def test_the_simulator_refuses_a_bad_start_with_the_refused_code(capsys):
    from simulator.app import main

    assert main(["--scenario", "no-such-scenario"]) == ExitCode.REFUSED
    assert "unknown scenario 'no-such-scenario'" in capsys.readouterr().err
