"""Lockstep is repeatable: the same seed gives the same trajectory and metrics, also when the autopilot
process is paused for 200 ms mid-run."""

import json

import pandas as pd
import pytest

from protocols.columnlog import read_log
from vtav.runner.run import RunSpec, run

pytestmark = pytest.mark.sitl

VOLATILE = {"wall_time_s", "resends", "dropped_packets", "fixed_cost_s"}  # wall clock, not behaviour


def _run(tmp_path, name, **kw):
    out = tmp_path / name
    m = run(RunSpec("nominal", "sac", "imu", None, 20.0, 7, out, progress=False, **kw))
    return m, read_log(out / "simulator"), read_log(out / "autopilot"), out


def test_same_seed_same_run_and_a_paused_autopilot_changes_nothing(tmp_path):
    m1, s1, a1, o1 = _run(tmp_path, "a")
    m2, s2, a2, _ = _run(tmp_path, "b")
    m3, s3, a3, o3 = _run(tmp_path, "paused", pause_autopilot_s=0.2)
    pd.testing.assert_frame_equal(s1, s2)
    pd.testing.assert_frame_equal(s1, s3)
    cols = [c for c in a1.columns if c != "compute_us"]
    pd.testing.assert_frame_equal(a1[cols], a2[cols])
    pd.testing.assert_frame_equal(a1[cols], a3[cols])
    on_disk = [json.loads((d / "metrics.json").read_text()) for d in (o1, o3)]
    for m in on_disk[1:]:
        assert {k: v for k, v in m.items() if k not in VOLATILE} == \
            {k: v for k, v in on_disk[0].items() if k not in VOLATILE}
    assert m3["resends"] >= 1  # the pause really happened, and was bridged by resends
    assert m1["outcome"] == "settled"


def test_another_seed_gives_another_noise(tmp_path):
    _, s1, _, _ = _run(tmp_path, "a")
    out = tmp_path / "seed8"
    run(RunSpec("nominal", "sac", "imu", None, 20.0, 8, out, progress=False))
    s2 = read_log(out / "simulator")
    assert len(s1) == len(s2)
    assert not s1.equals(s2)
