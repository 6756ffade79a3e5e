"""The bound on a run's logs (plumbing/logbudget.py): the cap removes the oldest sealed segments of every log
in the tree and keeps the newest, a nearly full disk or a failing write stops logging and never the caller,
tlogs are segments that pymavlink reads one by one, a thinned log keeps every event row, and the options
are checked with the reason and what is accepted.

Property-based (hypothesis): ``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import argparse
import contextlib
import errno
import io
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from plumbing import logbudget
from plumbing.logbudget import LogBudget, LogSettings
from protocols.columnlog import ColumnLog, read_log
from protocols.mavlink_link import TlogWriter
from simulator.app import EVENT_COLUMNS as SIM_EVENT_COLUMNS
from simulator.config import LOG_COLUMNS
from simulator.faults.catalogue import BITS

pytestmark = pytest.mark.unit

EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
COLS = ["t_s", "phase", "x"]


def tree_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


@pytest.fixture
def budget(tmp_path):
    said: list[str] = []
    b = LogBudget(tmp_path, LogSettings(max_mb=0.3, min_free_mb=0, segment_mb=0.02), said.append, period_s=60)
    b.said = said
    yield b
    b.close()


def frames(n: int, k0: int = 0) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return [mavlink.MAVLink_hil_sensor_message(k, *([0.0] * 13), 0).pack(mav) if k % 10 else
            mavlink.MAVLink_heartbeat_message(2, 3, 0, k, 4, 3).pack(mav) for k in range(k0, k0 + n)]


def test_the_cap_removes_the_oldest_segments_of_every_log_and_keeps_the_newest(tmp_path, budget):
    log = ColumnLog(tmp_path / "autopilot", COLS, segment_rows=500)  # finds the budget of its directory
    tlog = TlogWriter(str(tmp_path / "autopilot.tlog"))
    assert log.budget is budget and tlog.budget is budget
    rng = np.random.default_rng(1)
    k = 0
    for _ in range(60):  # some 3 MB written through a 0.3 MB cap
        for f in frames(200, k):
            tlog.write(f)
        for _ in range(400):
            log.row[:] = (k * 1e-3, 2.0, rng.normal())  # noise: Parquet cannot shrink it away
            log.write()
            k += 1
        assert log.sync()  # the writer thread and the sealer have done their part
        budget.check()
        assert tree_bytes(tmp_path) <= 0.3e6
    log.close()
    tlog.close()
    budget.check()
    assert tree_bytes(tmp_path) <= 0.3e6 and budget.removed_segments > 10
    segs = sorted(int(p.stem[4:]) for p in (tmp_path / "autopilot.parquet").glob("seg-*.parquet"))
    assert segs == list(range(segs[0], log.segments)) and segs[0] > 0  # the newest, without a gap
    df = read_log(tmp_path / "autopilot")
    assert df["t_s"].iloc[-1] == (k - 1) * 1e-3 and np.all(np.diff(df["t_s"]) > 0)
    parts = TlogWriter.segments(str(tmp_path / "autopilot.tlog"))
    assert len(parts) >= 2 and not Path(parts[0]).name.endswith("-000000.tlog")  # the oldest traffic went
    assert budget.snapshot()["log_max_mb"] == 0.3 and budget.snapshot()["log_size_mb"] <= 0.3


def test_each_tlog_segment_is_read_by_pymavlink_and_together_they_are_the_whole_traffic(tmp_path):
    sent = frames(3000)
    tlog = TlogWriter(str(tmp_path / "sim.tlog"), segment_bytes=5_000)
    for f in sent:
        tlog.write(f)
    tlog.close()
    parts = TlogWriter.segments(str(tmp_path / "sim.tlog"))
    assert len(parts) > 5 and Path(parts[0]).name == "sim-000000.tlog" and parts[-1].endswith("sim.tlog")
    seqs = []
    for p in parts:
        m = mavutil.mavlink_connection(p)
        while (msg := m.recv_match()) is not None:
            seqs.append(msg.time_usec if msg.get_type() == "HIL_SENSOR" else msg.custom_mode)
    assert seqs == list(range(3000))
    again = TlogWriter(str(tmp_path / "sim.tlog"), segment_bytes=5_000)  # a restart continues the numbering
    again.close()
    assert TlogWriter.segments(str(tmp_path / "sim.tlog"))[:-1] == parts[:-1]


def test_a_thinned_tlog_keeps_every_heartbeat_and_few_hil_messages(tmp_path):
    tlog = TlogWriter(str(tmp_path / "ap.tlog"), rate_hz=5.0)
    for f in frames(2000):
        tlog.write(f)
    tlog.close()
    m = mavutil.mavlink_connection(str(tmp_path / "ap.tlog"))
    kinds = []
    while (msg := m.recv_match()) is not None:
        kinds.append(msg.get_type())
    assert kinds.count("HEARTBEAT") == 200 and 1 <= kinds.count("HIL_SENSOR") <= 20


def test_a_thinned_log_keeps_every_event_row(tmp_path):
    events = {"n": 0}
    log = ColumnLog(tmp_path / "x", COLS, rate_hz=2.0, event_columns=("phase",), events=lambda: events["n"],
                    budget=None)
    for k in range(3000):
        if k == 2500:
            events["n"] += 1  # a command, say
        log.row[:] = (k * 1e-3, 1.0 if k < 1000 else 2.0, float(k))
        log.write()
    log.close()
    kept = read_log(tmp_path / "x")["x"].tolist()
    assert 0.0 in kept and 1000.0 in kept and 2500.0 in kept  # the first, the phase change, the command
    assert len(kept) < 20 and log.rows_skipped == 3000 - len(kept)
    # the simulator's log, thinned as it is in real time, keeps each fault's start and end (its ``faults`` bits)
    sim = ColumnLog(tmp_path / "simulator", LOG_COLUMNS, rate_hz=2.0, event_columns=SIM_EVENT_COLUMNS, budget=None)
    t, faults = LOG_COLUMNS.index("t_s"), LOG_COLUMNS.index("faults")
    for k in range(3000):
        sim.row[t], sim.row[faults] = k * 1e-3, float(BITS["gps_loss"] if 1200 <= k < 1800 else 0)
        sim.write()
    sim.close()
    rows = read_log(tmp_path / "simulator")
    assert {1.2, 1.8} <= set(rows["t_s"].round(3)) and len(rows) < 20  # the fault's first row and the row after


def test_a_nearly_full_disk_stops_logging_and_says_so_and_the_writer_goes_on(tmp_path):
    said: list[str] = []
    b = LogBudget(tmp_path, LogSettings(min_free_mb=1e12), said.append, period_s=60)  # "free < a petabyte"
    try:
        assert b.stopped and "disk is nearly full" in b.stopped and said == [f"logging stopped: {b.stopped}; "
                                                                             "the flight goes on"]
        log = ColumnLog(tmp_path / "x", COLS)
        tlog = TlogWriter(str(tmp_path / "x.tlog"))
        for f in frames(50):
            log.write()
            tlog.write(f)
        log.close()
        tlog.close()
        assert log.halted and tlog.halted and len(read_log(tmp_path / "x")) == 0
        assert (tmp_path / "x.tlog").stat().st_size == 0 and b.snapshot()["log_stopped"] == b.stopped
    finally:
        b.close()


class _FullDisk:
    closed = False

    def write(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    flush = write

    def close(self):
        self.closed = True


def test_a_failing_write_stops_that_log_not_its_caller(tmp_path, budget):
    log = ColumnLog(tmp_path / "y", COLS, flush_s=0.0)
    fill = 300
    for _ in range(fill):
        log.write()
    assert log.sync()
    log._f = _FullDisk()  # under the writer thread, which fails at its next write
    log.write()  # no exception: the control loop goes on
    log.sync(timeout=5)
    tlog = TlogWriter(str(tmp_path / "y.tlog"))
    tlog._f = _FullDisk()
    tlog.write(frames(1)[0])
    assert log.halted and tlog.halted and "No space left" in budget.stopped
    assert len(budget.said) == 1  # said once
    log.close()
    assert len(read_log(tmp_path / "y")) == fill  # what was written stays readable


def parse(*argv: str) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    logbudget.add_arguments(ap)
    return ap.parse_args(list(argv))


def test_the_defaults_suit_each_mode_and_a_rate_in_lockstep_is_refused():
    rt = logbudget.settings_from(parse(), lockstep=False)
    assert rt.max_mb == logbudget.DEFAULT_MAX_MB and rt.rate_hz is None and rt.segment_mb == 16
    assert logbudget.settings_from(parse(), lockstep=True).max_mb is None  # the metrics need every step
    assert logbudget.settings_from(parse("--log-max-mb", "0"), lockstep=False).max_mb is None
    small = logbudget.settings_from(parse("--log-max-mb", "8"), lockstep=False)
    assert small.segment_mb == 0.5  # a sixteenth of the cap
    with pytest.raises(ValueError, match="real time only"):
        logbudget.settings_from(parse("--log-rate-hz", "50"), lockstep=True)


@settings(max_examples=EXAMPLES, deadline=None)
@given(flag=st.sampled_from(["--log-max-mb", "--log-segment-mb", "--log-rate-hz", "--log-min-free-mb"]),
       value=st.floats(allow_nan=True, allow_infinity=False, width=32))
def test_any_option_value_is_taken_or_refused_with_what_is_accepted(flag, value):
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):  # refused by the option's type (plumbing/arguments.py), or later
            s = logbudget.settings_from(parse(f"{flag}={value!r}"), lockstep=False)
    except SystemExit as e:
        assert e.code == 2 and "accepted" in err.getvalue() and flag in err.getvalue()
        return
    except ValueError as e:
        assert "accepted" in str(e) and flag in str(e)
        return
    assert s.segment_bytes >= 4096 and (s.max_mb is None or s.max_mb > 0)
    assert s.rate_hz is None or s.rate_hz > 0


def test_watch_shows_the_log_size_against_the_cap_and_why_logging_stopped():
    from gcs.watch import log_line, render

    assert log_line({"log_size_mb": None}) == "log off"
    assert log_line({"log_size_mb": 12.34, "log_max_mb": 1024.0}) == "log 12.3 MB of 1024 MB cap"
    text = log_line({"log_size_mb": 1.0, "log_max_mb": None, "log_removed_segments": 3,
                     "log_stopped": "the disk is nearly full"})
    assert "no cap" in text and "3 oldest segments removed" in text and "LOGGING STOPPED: the disk" in text
    assert "log 2.0 MB of 8 MB cap" in render(None, {"vehicle": "v0", "log_size_mb": 2.0, "log_max_mb": 8.0})
