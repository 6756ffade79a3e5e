"""Columnar logs of the processes, written as they fly and read as they are: a Parquet dataset.

A log ``NAME`` is the directory ``NAME.parquet/``, which ``pandas.read_parquet``, polars
(``pl.read_parquet("NAME.parquet/*.parquet")``) and DuckDB (``FROM 'NAME.parquet/*.parquet'``) read as one
table. It holds:

- sealed segments ``seg-NNNNNN.parquet`` (zstd), each written to a temporary name and renamed when
  complete, so a reader never sees half a file;
- the open segment ``_open.bin``: float64 rows, flushed at least every ``flush_s`` (a crash loses at most
  that), with its columns in ``_columns.json``. Every ``segment_rows`` rows it is sealed into the next
  segment; at the end of the process, so is the rest (a segment at most: milliseconds, never minutes).

A Parquet file is readable only once its footer is written, so the segment being filled cannot itself be
Parquet if a crash is to lose at most a second: that is what ``_open.bin`` is for. :func:`read_log` reads
the sealed segments and the open rows of a process that died, in order.

The cap on a log directory and the stop on a nearly full disk are ``protocols/logbudget.py``'s: the cap
removes the oldest sealed segments, so a capped log starts where its oldest remaining segment does. A real-
time log may be thinned (``rate_hz``) with every event row kept.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from protocols.logbudget import budget_for, stop_writer

#: Rows per sealed segment by default: a minute of a 1 kHz loop (some 2 MB of Parquet for the autopilot).
SEGMENT_ROWS = 60_000
SUFFIX = ".parquet"
_FIND = object()  # ColumnLog's budget: the running budget of its directory


def log_dir(path_stem: str | Path) -> Path:
    """The dataset directory of log ``path_stem`` (``run/autopilot`` -> ``run/autopilot.parquet``)."""
    p = Path(path_stem)
    return p if p.suffix == SUFFIX else p.with_name(p.name + SUFFIX)


class ColumnLog:
    """One process's log; fill :attr:`row` in place (or pass a row) and :meth:`write` it, once per step.

    Parameters
    ----------
    path_stem : str or Path
        ``run/autopilot`` writes ``run/autopilot.parquet/``.
    columns : list of str
    flush_s : float
        The open rows reach the disk at least this often.
    segment_rows : int
        Rows per sealed segment.
    budget : LogBudget or None
        The cap and the disk margin it obeys (``protocols/logbudget.py``); by default the running budget of
        its directory, if any. Once the budget stops logging, or a write fails, the log stops (what it
        wrote stays readable) and the caller goes on: a log never stops the flying.
    rate_hz : float or None
        Keep a row at most this often (wall clock), and every row in which an ``event_columns`` value or
        what ``events()`` returns has changed since the row before; None keeps every row.
    """

    def __init__(self, path_stem: str | Path, columns: list[str], flush_s: float = 1.0,
                 segment_rows: int = SEGMENT_ROWS, *, budget=_FIND, rate_hz: float | None = None,
                 event_columns: tuple[str, ...] = (), events=None) -> None:
        self.dir = log_dir(path_stem)
        self.columns = list(columns)
        self.dir.mkdir(parents=True, exist_ok=True)
        for old in self.dir.glob("*"):  # a log of an earlier run in the same place
            old.unlink()
        (self.dir / "_columns.json").write_text(json.dumps(self.columns))
        self.budget = budget_for(self.dir) if budget is _FIND else budget
        self.halted = self.budget is not None and self.budget.stopped is not None  # a full disk: nothing written
        self._flush_s = flush_s
        self._segment_rows = max(1, int(segment_rows))
        self._segments = 0
        self._every = 1.0 / rate_hz if rate_hz else None
        self._mask = 255 if self._every is None else 0  # a thinned log looks at the clock at every kept row
        self._ev = np.array([self.columns.index(c) for c in event_columns], dtype=int)
        self._last_ev = b""
        self._events, self._last_events = events, None
        self._next_keep = 0.0
        self.rows_skipped = 0
        self._open()
        self._last = time.monotonic()
        self.row = np.zeros(len(columns))

    def _open(self) -> None:
        self._f = open(self.dir / "_open.bin", "wb", buffering=1 << 20)
        self._n = 0
        if self.budget is not None:
            self.budget.opened(self.dir / "_open.bin")

    def write(self, row: np.ndarray | None = None) -> None:
        """Append one row (default: ``self.row``, which callers may fill in place)."""
        r = self.row if row is None else row
        if self.halted or (self._every is not None and not self._keep(r)):
            return
        try:
            self._f.write(r.tobytes())
            self._n += 1
            if self._n >= self._segment_rows:
                self._seal()
                self._open()
            elif self._n & self._mask == 0:
                now = time.monotonic()
                if now - self._last >= self._flush_s:
                    self._f.flush()
                    self._last = now
                    if self.budget is not None and self.budget.stopped:
                        self._halt(None)
        except OSError as e:  # the disk is full, or failing: stop logging, not the caller
            self._halt(f"writing {self.dir} failed: {e}")

    def _keep(self, r: np.ndarray) -> bool:
        """Whether a thinned log keeps row ``r``: an event, or the rate's time has come."""
        ev = r[self._ev].tobytes()  # the bytes: a NaN equals itself
        event = ev != self._last_ev
        self._last_ev = ev
        if self._events is not None:
            e = self._events()
            if e != self._last_events:
                event, self._last_events = True, e
        now = time.monotonic()
        if now >= self._next_keep:
            nxt = self._next_keep + self._every
            self._next_keep = nxt if nxt > now else now + self._every
            return True
        if event:
            return True
        self.rows_skipped += 1
        return False

    def _halt(self, reason: str | None) -> None:
        """Stop writing: flush what is open (it stays readable as open rows), say why through the budget."""
        self.halted = True
        stop_writer(self._f, self.budget, reason, self.dir / "_open.bin")

    def _seal(self) -> None:
        """The open rows as the next Parquet segment (written aside, then renamed), and ``_open.bin`` gone."""
        self._f.flush()
        self._f.close()
        rows = _read_open(self.dir, len(self.columns))
        if len(rows):
            _write_segment(self.dir, self._segments, self.columns, rows)
            self._segments += 1
        os.remove(self.dir / "_open.bin")
        if self.budget is not None:
            self.budget.released(self.dir / "_open.bin")
            self.budget.sealed()

    def close(self) -> None:
        """Seal what is open (the end of the process); a log that stopped keeps its open rows as they are."""
        if self._f.closed:
            return
        if self.halted:
            self._f.close()
            return
        try:
            self._seal()
        except OSError as e:  # the open rows stay readable where they are
            self._halt(f"sealing {self.dir} failed: {e}")

    @property
    def segments(self) -> int:
        """Segments sealed so far."""
        return self._segments


def _write_segment(directory: Path, index: int, columns: list[str], rows: np.ndarray) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({c: rows[:, i] for i, c in enumerate(columns)})
    final = directory / f"seg-{index:06d}{SUFFIX}"
    tmp = directory / f".seg-{index:06d}.tmp"
    try:
        pq.write_table(table, tmp, compression="zstd")
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, final)
    return final


def _read_open(directory: Path, ncols: int) -> np.ndarray:
    path = directory / "_open.bin"
    if not path.exists():
        return np.zeros((0, ncols))
    raw = np.fromfile(path, dtype=np.float64)
    n = len(raw) // ncols  # a row cut short by a crash is left out
    return raw[: n * ncols].reshape(n, ncols)


def read_log(path_stem: str | Path):
    """A DataFrame of log ``path_stem`` (``run/autopilot`` or ``run/autopilot.parquet``): its sealed
    segments in order, then the open rows of a process that did not end."""
    import pandas as pd

    d = log_dir(path_stem)
    if not d.is_dir():
        raise FileNotFoundError(f"no log at {d} (a run writes NAME.parquet/ in its --log-dir)")
    columns = json.loads((d / "_columns.json").read_text())
    parts = [pd.read_parquet(p) for p in sorted(d.glob(f"seg-*{SUFFIX}"))]
    tail = _read_open(d, len(columns))
    if len(tail):
        parts.append(pd.DataFrame(tail, columns=columns))
    if not parts:
        return pd.DataFrame({c: np.zeros(0) for c in columns})
    return pd.concat(parts, ignore_index=True)[columns]


class RowCounter:
    """Rows written so far to log ``path_stem`` by a running process (sealed segments and open rows), cheap
    to ask often: a sealed segment's count is read once from its footer."""

    def __init__(self, path_stem: str | Path, ncols: int) -> None:
        self.dir = log_dir(path_stem)
        self.row_bytes = 8 * ncols
        self._sealed: dict[str, int] = {}

    def rows(self) -> int | None:
        """None before the process has opened its log."""
        if not (self.dir / "_columns.json").exists():
            return None
        import pyarrow.parquet as pq

        for p in self.dir.glob(f"seg-*{SUFFIX}"):
            if p.name not in self._sealed:
                self._sealed[p.name] = pq.read_metadata(p).num_rows
        try:
            open_rows = (self.dir / "_open.bin").stat().st_size // self.row_bytes
        except FileNotFoundError:  # between a seal and the next open
            open_rows = 0
        return sum(self._sealed.values()) + open_rows
