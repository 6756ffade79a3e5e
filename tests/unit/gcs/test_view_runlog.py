"""A run's folder read for the viewers (gcs/view/runlog.py), on logs written here in the column log's own format
(the open rows of a process, as protocols/columnlog.py reads them after a crash): the columns under the Scene's
names, the simulator's rows on the autopilot's clock, and the events gathered from the state columns, the
processes' lines, the commands and the faults, each at its time."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs.view.runlog import load
from protocols.columnlog import BOOL, ENUM, INT, OPEN, Field, log_dir, write_schema

pytestmark = pytest.mark.unit
DT_US = 1000.0  # 1 kHz
HOLD = 10  # steps held before release


def write_log(stem, schema: dict[str, Field], rows: list[list[float]]) -> None:
    d = log_dir(stem)
    d.mkdir(parents=True)
    (d / "_columns.json").write_text(json.dumps(list(schema)))
    write_schema(d, schema)
    np.asarray(rows, dtype=np.float64).tofile(d / OPEN)


@pytest.fixture
def run(tmp_path):
    nan = float("nan")
    phase = Field(ENUM, labels=("waiting", "hold", "flight", "finished"))
    ap_schema = {"t_s": Field(unit="s"), "time_usec": Field(INT), "phase": phase, "armed": Field(BOOL),
                 "est_roll_rad": Field(unit="rad"), "ref_roll_rad": Field(unit="rad"),
                 "truth_roll_rad": Field(unit="rad"),
                 "flight_mode": Field(ENUM, labels=("hold", "takeoff", "land", "idle")), "k_bound": Field()}
    ap = []
    for k in range(1, 41):  # step k's sample at k ms; released at step HOLD + 1
        t = (k - HOLD - 1) * 1e-3 if k > HOLD else nan
        ap.append([t, k * DT_US, 2.0 if k > HOLD else 1.0, 1.0 if k > HOLD else 0.0, 0.01 * k, 0.0, 0.02 * k,
                   2.0 if k > 30 else 0.0, 498.0 if k <= 25 else 300.0])
    write_log(tmp_path / "autopilot", ap_schema, ap)
    sim_schema = {"t_s": Field(unit="s"), "phase": phase, "roll_rad": Field(unit="rad"), "x_m": Field(unit="m"),
                  "tilt1_rad": Field(unit="rad"), "faults": Field(INT, bits=("fan_thrust", "gyro_bias"))}
    sim = [[(k - HOLD - 1) * 1e-3, 2.0 if k > HOLD else 1.0, 0.03 * k, 0.1 * k, 0.0, 1.0 if k > 15 else 0.0]
           for k in range(1, 41)]
    write_log(tmp_path / "simulator", sim_schema, sim)
    (tmp_path / "autopilot.log").write_text("[autopilot] sac controller\n[autopilot] t=0.000 s armed (release)\n"
                                            "[autopilot] battery ok\n"
                                            "[autopilot] failsafe attitude entered at t=0.012 s\n"
                                            "[autopilot] loop gaps: ...\n")
    (tmp_path / "simulator.log").write_text(f"[sim] waiting\n[sim] released at step {HOLD + 1}\n"
                                            "[sim] fault fan_thrust fan=1 scale=0.7 (scenario) started at t=0.005 s "
                                            "(step 16)\n[sim] completed\n")
    (tmp_path / "simulator.json").write_text(json.dumps({"faults": [
        {"fault": "fan_thrust", "args": {"fan": 1, "scale": 0.7}, "source": "scenario", "start_s": 0.005,
         "end_s": 0.02, "ended_by": "until"}]}))
    (tmp_path / "autopilot.json").write_text(json.dumps({"commands": [
        [0.01, "zenoh", "param_set", {"name": "SAC_GAMMA", "value": 900}, "ok"]]}))
    return load(tmp_path, "r")


def test_the_columns_take_the_scene_s_names_and_the_truth_comes_from_the_simulator(run):
    ap, sim = run.frames["autopilot"], run.frames["simulator"]
    assert list(ap["roll_rad"][:2]) == pytest.approx([0.01, 0.02])
    assert "ctl_ref_roll_rad" in ap and "est_roll_rad" not in ap
    assert "truth_roll_rad" not in ap and "phase" not in ap  # the simulator's log has them
    assert list(sim["truth_roll_rad"][:1]) == pytest.approx([0.03]) and "truth_x_m" in sim
    assert "truth_tilt1_rad" in sim
    assert sim["faults"][14:16] == ["none", "fan_thrust"]
    assert ap["armed"][HOLD - 1: HOLD + 1] == [False, True] and ap["flight_mode"][30] == "land"


def test_the_simulator_s_rows_are_on_the_autopilot_s_clock(run):
    assert run.release_usec == pytest.approx((HOLD + 1) * DT_US)
    assert list(run.time_usec["simulator"]) == pytest.approx(list(run.time_usec["autopilot"]))


def test_the_events_come_at_their_time(run):
    ev = [(e["kind"], e.get("text") or e.get("new") or e.get("armed") or e.get("entered"), e["time_usec"])
          for e in run.events]
    release, last = (HOLD + 1) * DT_US, 40 * DT_US
    assert ("arming", True, release) in ev
    assert ("mode", "land", 31 * DT_US) in ev
    assert ("k_bound", 300.0, 26 * DT_US) in ev and next(e for e in run.events if e["kind"] == "k_bound")["lowered"]
    assert ("phase", "flight", release) in ev
    texts = {e["text"]: (e["time_usec"], e["severity"], e.get("process")) for e in run.events if e["kind"] == "text"}
    assert texts["[autopilot] sac controller"] == (DT_US, "info", "autopilot")  # before any time: the start
    assert texts["[autopilot] t=0.000 s armed (release)"][0] == release
    assert texts["[autopilot] battery ok"][0] == release  # no time of its own: the line before's
    assert texts["[autopilot] failsafe attitude entered at t=0.012 s"][:2] == (release + 12e3, "critical")
    assert texts["[autopilot] loop gaps: ..."][0] == last  # after the last timed line: the end
    assert texts[f"[sim] released at step {HOLD + 1}"][0] == release  # its step's sample time
    assert not any("fault fan_thrust" in t for t in texts)  # the simulator's fault events say it
    cmd = next(t for t in texts if t.startswith("command"))
    assert cmd == "command param_set name=SAC_GAMMA value=900 from zenoh: ok" and texts[cmd][0] == release + 10e3
    assert [(e["event"], e["time_usec"]) for e in run.sim_events] == [("start", release + 5e3),
                                                                     ("end", release + 20e3)]
    assert [e["time_usec"] for e in run.events] == sorted(e["time_usec"] for e in run.events)


def test_a_log_still_being_written_is_read_up_to_the_rows_both_reads_saw(run, monkeypatch):
    """A live `vtav sitl` log grows while it is read (its rows appended to the open part between the plain and the
    labelled read): both are cut to the rows they share, and the clock holds."""
    import gcs.view.runlog as runlog

    folder, real = run.folder, runlog.read_log
    calls = []

    def read_and_grow(path, labels=False):
        df = real(path, labels=labels)
        calls.append(len(df))
        if not labels and "autopilot" in str(path):  # a writer appends two rows after the first read
            last = real(path).iloc[-1].to_numpy()
            with open(log_dir(folder / "autopilot") / OPEN, "ab") as f:
                for k in (41, 42):
                    row = last.copy()
                    row[0], row[1] = (k - HOLD - 1) * 1e-3, k * DT_US
                    row.tofile(f)
        return df

    monkeypatch.setattr(runlog, "read_log", read_and_grow)
    grown = load(folder, "g")
    assert calls[:2] == [40, 42]  # the labelled read saw the two rows more
    assert len(grown.raw["autopilot"]) == len(grown.labelled["autopilot"]) == 40
    assert len(grown.frames["autopilot"]["roll_rad"]) == len(grown.time_usec["autopilot"]) == 40
