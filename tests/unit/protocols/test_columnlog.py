"""The column logs (protocols/columnlog.py): Parquet segments sealed as they fill, the open rows of a process
that died still read, standard readers read the dataset as it is, and `vtav log export` round-trips."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from protocols.columnlog import ColumnLog, RowCounter, log_dir, read_log

pytestmark = pytest.mark.unit

COLS = ["t_s", "a", "b"]
REPO = Path(__file__).resolve().parents[3]


def fill(log: ColumnLog, n: int, k0: int = 0) -> None:
    for k in range(k0, k0 + n):
        log.row[:] = (k * 1e-3, float(k), np.sin(k))
        log.write()


def expected(n: int) -> pd.DataFrame:
    k = np.arange(n, dtype=float)
    return pd.DataFrame({"t_s": k * 1e-3, "a": k, "b": np.sin(k)})


def test_rows_come_back_exactly_in_order_across_segments(tmp_path):
    log = ColumnLog(tmp_path / "autopilot", COLS, segment_rows=1000)
    fill(log, 3500)
    assert log.sync()
    assert log.segments == 3  # sealed as they filled, by the sealer process
    counter = RowCounter(tmp_path / "autopilot", len(COLS))
    assert counter.rows() == 3500
    log.close()
    assert log.segments == 4 and not (log_dir(tmp_path / "autopilot") / "_open.bin").exists()
    df = read_log(tmp_path / "autopilot")
    pd.testing.assert_frame_equal(df, expected(3500))  # float64 exactly, no text round trip
    assert read_log(tmp_path / "autopilot.parquet").equals(df)


def test_standard_readers_read_the_dataset_as_it_is(tmp_path):
    log = ColumnLog(tmp_path / "simulator", COLS, segment_rows=400)
    fill(log, 1000)
    log.close()
    d = tmp_path / "simulator.parquet"
    assert sorted(p.name for p in d.glob("*.parquet")) == [f"seg-{i:06d}.parquet" for i in range(3)]
    pd.testing.assert_frame_equal(pd.read_parquet(d), expected(1000))  # the directory as one table
    import pyarrow.parquet as pq

    assert pq.read_metadata(d / "seg-000000.parquet").row_group(0).column(0).compression == "ZSTD"


def test_a_new_log_in_the_same_place_replaces_the_old_one(tmp_path):
    old = ColumnLog(tmp_path / "x", COLS, segment_rows=10)
    fill(old, 55)
    old.close()
    new = ColumnLog(tmp_path / "x", COLS, segment_rows=10)
    fill(new, 5)
    new.close()
    pd.testing.assert_frame_equal(read_log(tmp_path / "x"), expected(5))


def test_no_log_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no log at"):
        read_log(tmp_path / "nothing")


WRITER = """
import sys, time
import numpy as np
from protocols.columnlog import ColumnLog
log = ColumnLog(sys.argv[1], ["t_s", "a", "b"], flush_s=0.2, segment_rows=5000)
k = 0
t0 = time.monotonic()
while time.monotonic() - t0 < 30:
    log.row[:] = (k * 1e-3, float(k), np.sin(k))
    log.write()
    k += 1
    if k % 1000 == 0:
        time.sleep(0.05)
"""


def test_a_process_killed_mid_run_leaves_a_log_readable_to_within_a_second(tmp_path):
    stem = tmp_path / "killed"
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(stem)], cwd=REPO,
                         env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        counter = RowCounter(stem, len(COLS))
        deadline = time.monotonic() + 30
        while (counter.rows() or 0) < 12_000:  # two segments sealed and some open rows
            assert time.monotonic() < deadline and p.poll() is None, "the writer did not write"
            time.sleep(0.05)
        time.sleep(0.5)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    df = read_log(stem)
    n = len(df)
    assert n >= 12_000
    pd.testing.assert_frame_equal(df, expected(n))  # every row there, in order, none torn
    # the writer makes about 1000 rows per 0.05 s: what a kill loses is what was not flushed (0.2 s)
    assert (tmp_path / "killed.parquet" / "_open.bin").exists()


def test_export_round_trips(tmp_path):
    log = ColumnLog(tmp_path / "run" / "autopilot", COLS, segment_rows=300)
    fill(log, 700)
    log.close()
    from vtav.cli import main

    assert main(["log", "export", str(tmp_path / "run"), "--out", str(tmp_path / "csv")]) == 0
    back = pd.read_csv(tmp_path / "csv" / "autopilot.csv", dtype=float)
    pd.testing.assert_frame_equal(back, expected(700))
    assert main(["log", "export", str(tmp_path / "empty")]) == 2


def test_sealing_a_log_imports_no_pandas(tmp_path):
    """A process closing its log seals the last segment itself: pyarrow only (its ``pa.array`` imports pandas
    to look for a pandas object first, half a second at the log's end), every kind of column, nulls too."""
    code = """
import sys
import numpy as np
from autopilot.flightlog import COLUMNS, FIELDS
from protocols.columnlog import ColumnLog
log = ColumnLog(sys.argv[1], COLUMNS, schema=FIELDS, budget=None)
rows = np.arange(40 * len(COLUMNS), dtype=float).reshape(40, -1) % 5
rows[3, :] = np.nan
for r in rows:
    log.row[:] = r
    log.write()
log.close()
print("pandas" in sys.modules)
"""
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "a.parquet")], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "False", p.stdout + p.stderr
    df = read_log(tmp_path / "a.parquet")
    assert len(df) == 40 and df.iloc[3].isna().sum() >= 1
