"""`make bench`: what the column logs cost, the Parquet datasets against the earlier raw-rows-then-CSV form.

A real 12 s lockstep run of the nominal scenario (real estimator, sensor noise) gives the rows: the
autopilot's log as the processes write it. Both forms then log the same rows, in the same run:

- bytes per simulated second (what a long real-time run puts on the disk);
- cost per step of ``write`` while flying (the control loop pays it), as a ratio;
- the same cost of a thinned log (``--log-rate-hz``), which tests every step for events;
- the work at the end of the process (the earlier form turned the whole log into CSV; this one seals one
  segment at most), as a ratio.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from autopilot.flightlog import EVENT_COLUMNS
from protocols.columnlog import ColumnLog, log_dir, read_log
from vtav.runner.run import RunSpec, run


def _rows() -> tuple[list[str], np.ndarray, float]:
    out = Path(tempfile.mkdtemp(prefix="vtav-bench-log-"))
    try:
        m = run(RunSpec("nominal", "sac", "imu", None, None, 1, out, progress=False))
        df = read_log(out / "autopilot")
        return list(df.columns), df.to_numpy(dtype=float), float(m["sim_time_s"]) + 2.0  # + the hold
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _old_form(path: Path, columns: list[str], rows: np.ndarray) -> tuple[float, float, int]:
    """Raw rows appended to NAME.bin while flying, the whole log turned into CSV at the end."""
    import pandas as pd

    t0 = time.perf_counter()
    with open(path / "old.bin", "wb", buffering=1 << 20) as f:
        for r in rows:
            f.write(r.tobytes())
    t1 = time.perf_counter()
    raw = np.fromfile(path / "old.bin", dtype=np.float64).reshape(-1, len(columns))
    pd.DataFrame(raw, columns=columns).to_csv(path / "old.csv", index=False, float_format="%.9g")
    os.remove(path / "old.bin")
    t2 = time.perf_counter()
    return (t1 - t0) / len(rows), t2 - t1, (path / "old.csv").stat().st_size


def _new_form(path: Path, columns: list[str], rows: np.ndarray, **thin) -> tuple[float, float, int]:
    log = ColumnLog(path / "new", columns, budget=None, **thin)
    t0 = time.perf_counter()
    for r in rows:
        log.write(r)
    t1 = time.perf_counter()
    log.close()
    t2 = time.perf_counter()
    size = sum(p.stat().st_size for p in log_dir(path / "new").iterdir())
    return (t1 - t0) / len(rows), t2 - t1, size


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.column_logs", description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="each form is timed this many times (best kept)")
    args = ap.parse_args(argv)
    print("bench column_logs: a 12 s nominal run for the rows ...", flush=True)
    columns, rows, seconds = _rows()
    best = {}
    def thinned(d, c, r):  # --log-rate-hz 50: each step's test of the events and the clock, few rows written
        return _new_form(d, c, r, rate_hz=50.0, event_columns=EVENT_COLUMNS)

    for name, fn in (("old", _old_form), ("new", _new_form), ("thinned", thinned)):
        runs = []
        for _ in range(args.repeat):
            d = Path(tempfile.mkdtemp(prefix="vtav-bench-log-"))
            try:
                runs.append(fn(d, columns, rows))
            finally:
                shutil.rmtree(d, ignore_errors=True)
        best[name] = (min(r[0] for r in runs), min(r[1] for r in runs), runs[0][2])
    (ow, oe, ob), (nw, ne, nb), tw = best["old"], best["new"], best["thinned"][0]
    print(f"bench column_logs: {len(rows)} rows x {len(columns)} columns, {seconds:g} s simulated")
    print(f"  bytes per simulated second: CSV {ob / seconds / 1e3:.0f} kB/s, Parquet {nb / seconds / 1e3:.0f} kB/s"
          f"  -> ratio {nb / ob:.2f}")
    print(f"  write per step (the loop pays it): ratio new/old {nw / ow:.2f}")
    print(f"  write per step at --log-rate-hz 50 (events tested every step): ratio thinned/old {tw / ow:.2f}")
    print(f"  work at the end of the process: ratio new/old {ne / oe:.3f} (old: the whole log to CSV; new: one "
          "segment at most)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
