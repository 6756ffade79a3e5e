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
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

#: Rows per sealed segment by default: a minute of a 1 kHz loop (some 2 MB of Parquet for the autopilot).
SEGMENT_ROWS = 60_000
SUFFIX = ".parquet"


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
    """

    def __init__(self, path_stem: str | Path, columns: list[str], flush_s: float = 1.0,
                 segment_rows: int = SEGMENT_ROWS) -> None:
        self.dir = log_dir(path_stem)
        self.columns = list(columns)
        self.dir.mkdir(parents=True, exist_ok=True)
        for old in self.dir.glob("*"):  # a log of an earlier run in the same place
            old.unlink()
        (self.dir / "_columns.json").write_text(json.dumps(self.columns))
        self._flush_s = flush_s
        self._segment_rows = max(1, int(segment_rows))
        self._segments = 0
        self._open()
        self._last = time.monotonic()
        self.row = np.zeros(len(columns))

    def _open(self) -> None:
        self._f = open(self.dir / "_open.bin", "wb", buffering=1 << 20)
        self._n = 0

    def write(self, row: np.ndarray | None = None) -> None:
        """Append one row (default: ``self.row``, which callers may fill in place)."""
        self._f.write((self.row if row is None else row).tobytes())
        self._n += 1
        if self._n >= self._segment_rows:
            self._seal()
            self._open()
        elif self._n & 255 == 0:
            now = time.monotonic()
            if now - self._last >= self._flush_s:
                self._f.flush()
                self._last = now

    def _seal(self) -> None:
        """The open rows as the next Parquet segment (written aside, then renamed), and ``_open.bin`` gone."""
        self._f.flush()
        self._f.close()
        rows = _read_open(self.dir, len(self.columns))
        if len(rows):
            _write_segment(self.dir, self._segments, self.columns, rows)
            self._segments += 1
        os.remove(self.dir / "_open.bin")

    def close(self) -> None:
        """Seal what is open (the end of the process)."""
        if self._f.closed:
            return
        self._seal()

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
    pq.write_table(table, tmp, compression="zstd")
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
