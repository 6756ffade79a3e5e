"""Columnar logs of the processes, written as they fly and read as they are: a Parquet dataset.

A log ``NAME`` is the directory ``NAME.parquet/``, which ``pandas.read_parquet``, polars
(``pl.read_parquet("NAME.parquet/*.parquet")``) and DuckDB (``FROM 'NAME.parquet/*.parquet'``) read as one
table. It holds:

- sealed segments ``seg-NNNNNN.parquet`` (zstd), each written to a temporary name and renamed when
  complete, so a reader never sees half a file;
- pending segments ``_pending-NNNNNN.bin``: full segments of raw rows waiting to be sealed;
- the open segment ``_open.bin``: float64 rows, on the disk at least every ``flush_s`` (a crash loses at
  most that), with its columns in ``_columns.json``;
- ``_schema.json``, when the log declares what its columns are (:class:`Field`): the rows stay float64 to the
  end, and a sealed segment stores each declared column as its kind (a dictionary of labels, a boolean, an
  integer, a float whose NaN is null), with its unit and description in the field's metadata.

Nothing of this is done on the caller's thread (the control loop's), which only copies its row into a ring
in memory (:meth:`ColumnLog.write`, a microsecond). A writer thread of the log takes the rows from the ring
to ``_open.bin``; every ``segment_rows`` rows it renames ``_open.bin`` to the next pending segment (O(1))
and hands it to the sealer, one child process per process at low priority (:class:`Sealer`), which writes
the Parquet segment and removes the pending one: a seal never holds up the loop, and the loop's process
never imports pyarrow while it flies. At the end of the process (:meth:`ColumnLog.close`) the rest is sealed
there (a segment at most: milliseconds, never minutes), after the sealer has done the pending ones.

A log that must keep every row (lockstep: its metrics and the golden digests need them) makes its caller
wait when the ring is full; a real-time one (``keep_every_row=False``) drops the row instead and counts it
(:attr:`ColumnLog.rows_dropped`), never the loop.

A Parquet file is readable only once its footer is written, so the segment being filled cannot itself be
Parquet if a crash is to lose at most a second: that is what ``_open.bin`` is for. :func:`read_log` reads
the sealed segments, the pending ones and the open rows of a process that died, in order: as the float64
rows were written (the codes), or labelled as the sealed segments store them, every part alike.

The cap on a log directory and the stop on a nearly full disk are ``plumbing/logbudget.py``'s: the cap
removes the oldest sealed segments, so a capped log starts where its oldest remaining segment does. A real-
time log may be thinned (``rate_hz``) with every event row kept.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from protocols.logcap import budget_for, stop_writer

#: Rows per sealed segment by default: a minute of a 1 kHz loop (some 2 MB of Parquet for the autopilot).
SEGMENT_ROWS = 60_000
#: Rows the ring between the caller and the writer thread holds: 8 s of a 1 kHz loop.
RING_ROWS = 8192
#: The writer thread takes the ring's rows to the disk at least this often (seconds).
WRITER_PERIOD_S = 0.05
#: How long the end of a log waits for the sealer to finish its pending segments before sealing them itself
#: (a 16 MB segment takes the sealer under a second; a process asked to stop must stop within seconds)
SEAL_WAIT_S = 10.0
SUFFIX = ".parquet"
OPEN = "_open.bin"
SCHEMA = "_schema.json"
_PENDING = re.compile(r"_pending-(\d{6})\.bin$")
_SEALED = re.compile(r"seg-(\d{6})\.parquet$")
_FIND = object()  # ColumnLog's budget: the running budget of its directory


#: The kinds of a :class:`Field`: how a sealed segment stores the column's float64 values.
FLOAT, BOOL, INT, ENUM = "float", "bool", "int", "enum"


@dataclass(frozen=True)
class Field:
    """What a column of a log means, and how its sealed segments store it (the rows are float64 until then).

    ``kind``: :data:`FLOAT` (float64; NaN, which the rows use for "no value", is stored as null), :data:`BOOL`
    (0 or 1, stored as a boolean), :data:`INT` (an int64), :data:`ENUM` (code i is ``labels[i]``: a dictionary
    column of the labels, which pandas reads as a Categorical and DuckDB as text; a code beyond them is
    labelled by its number). ``unit`` and ``description`` go into the field's metadata, and ``bits`` (an INT
    that is a set of bits: bit i is ``bits[i]``) too.
    """

    kind: str = FLOAT
    unit: str | None = None
    description: str | None = None
    labels: tuple[str, ...] | None = None
    bits: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.kind not in (FLOAT, BOOL, INT, ENUM):
            raise ValueError(f"kind {self.kind!r}: one of {FLOAT}, {BOOL}, {INT}, {ENUM}")
        if (self.kind == ENUM) != bool(self.labels):
            raise ValueError("labels are for an enum, and an enum has labels")
        if self.bits is not None and self.kind != INT:
            raise ValueError("bits are for an int")

    def to_json(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None}

    @classmethod
    def from_json(cls, d: dict) -> Field:
        return cls(**{k: tuple(v) if k in ("labels", "bits") else v for k, v in d.items()})


def write_schema(directory: Path, schema: Mapping[str, Field]) -> None:
    (directory / SCHEMA).write_text(json.dumps({c: f.to_json() for c, f in schema.items()}, indent=1))


def read_schema(directory: Path) -> dict[str, Field]:
    """The declared columns of the log in ``directory`` (none: every column float64 as written)."""
    try:
        d = json.loads((directory / SCHEMA).read_text())
    except FileNotFoundError:
        return {}
    return {c: Field.from_json(f) for c, f in d.items()}


def log_dir(path_stem: str | Path) -> Path:
    """The dataset directory of log ``path_stem`` (``run/autopilot`` -> ``run/autopilot.parquet``)."""
    p = Path(path_stem)
    return p if p.suffix == SUFFIX else p.with_name(p.name + SUFFIX)


def pending_name(index: int) -> str:
    return f"_pending-{index:06d}.bin"


def segment_name(index: int) -> str:
    return f"seg-{index:06d}{SUFFIX}"


class ColumnLog:
    """One process's log; fill :attr:`row` in place (or pass a row's values) and :meth:`write` it, once per step.

    Parameters
    ----------
    path_stem : str or Path
        ``run/autopilot`` writes ``run/autopilot.parquet/``.
    columns : list of str
    flush_s : float
        The rows reach the disk at least this often.
    segment_rows : int
        Rows per sealed segment.
    budget : LogBudget or None
        The cap and the disk margin it obeys (``plumbing/logbudget.py``); by default the running budget of
        its directory, if any. Once the budget stops logging, or a write fails, the log stops (what it
        wrote stays readable) and the caller goes on: a log never stops the flying.
    rate_hz : float or None
        Keep a row at most this often (wall clock), and every row in which an ``event_columns`` value or
        what ``events()`` returns has changed since the row before; None keeps every row.
    keep_every_row : bool
        True (lockstep): the caller waits for the writer when the ring is full. False (real time): the row
        is dropped and counted.
    say : callable
        Where the writer and the sealer say what went wrong (a failed seal, dropped rows).
    schema : mapping of column -> Field, optional
        What the columns are (:class:`Field`), written to ``_schema.json`` for the sealer and applied to
        every sealed segment; a column it does not name stays float64.
    """

    def __init__(self, path_stem: str | Path, columns: list[str], flush_s: float = 1.0,
                 segment_rows: int = SEGMENT_ROWS, *, budget=_FIND, rate_hz: float | None = None,
                 event_columns: tuple[str, ...] = (), events=None, keep_every_row: bool = True,
                 ring_rows: int = RING_ROWS, say=print, schema: Mapping[str, Field] | None = None) -> None:
        self.dir = log_dir(path_stem)
        self.columns = list(columns)
        self.schema = dict(schema or {})
        if unknown := sorted(set(self.schema) - set(self.columns)):
            raise ValueError(f"the schema of {self.dir} names columns it does not have: {', '.join(unknown)}")
        self.dir.mkdir(parents=True, exist_ok=True)
        for old in self.dir.glob("*"):  # a log of an earlier run in the same place
            old.unlink()
        (self.dir / "_columns.json").write_text(json.dumps(self.columns))
        if self.schema:
            write_schema(self.dir, self.schema)
        self.budget = budget_for(self.dir) if budget is _FIND else budget
        self.halted = self.budget is not None and self.budget.stopped is not None  # a full disk: nothing written
        self.say = say
        self._period = min(WRITER_PERIOD_S, flush_s)
        self._segment_rows = max(1, int(segment_rows))
        self._every = 1.0 / rate_hz if rate_hz else None
        self._ev = np.array([self.columns.index(c) for c in event_columns], dtype=int)
        self._last_ev = b""
        self._events, self._last_events = events, None
        self._next_keep = 0.0
        self.rows_skipped = 0  # thinned out (rate_hz)
        self.rows_dropped = 0  # real time: the ring was full (the writer fell behind)
        self.keep_every_row = keep_every_row
        # the ring: the caller puts rows at _head, the writer thread takes them from _tail (each its own count)
        self._ring = np.zeros((max(16, int(ring_rows)), len(self.columns)))
        self._cap = len(self._ring)
        self._head = 0
        self._tail = 0
        self._wake_at = max(1, self._cap // 4)  # rows waiting that wake the writer before its period
        self._wake = threading.Event()
        self._space = threading.Condition()
        self._closing = False
        self._index = 0  # the segment the open rows will be
        self._sealed = 0
        self._pending: set[int] = set()  # handed to the sealer, not sealed yet
        self._done = threading.Condition()
        self._open()
        self.row = np.zeros(len(columns))
        self._thread = threading.Thread(target=self._drain, name=f"log-{self.dir.name}", daemon=True)
        self._thread.start()

    def _open(self) -> None:
        self._f = open(self.dir / OPEN, "wb", buffering=0)
        self._n = 0
        if self.budget is not None:
            self.budget.opened(self.dir / OPEN)

    # --- the caller's thread: a copy into the ring, nothing else -------------------------------------
    def write(self, row=None) -> None:
        """Append one row (default: ``self.row``, which callers may fill in place; or any sequence of the
        columns' numbers, a tuple being the cheapest to pass: it is copied into the ring in one assignment)."""
        r = self.row if row is None else row
        if self.halted or (self._every is not None and not self._keep(r)):
            return
        waiting = self._head - self._tail
        if waiting >= self._cap:
            if not self.keep_every_row:
                self.rows_dropped += 1
                return
            self._wake.set()
            with self._space:  # lockstep: wait for the writer (every row is kept)
                while self._head - self._tail >= self._cap and not self.halted and self._thread.is_alive():
                    self._space.wait(0.1)
            if self.halted or not self._thread.is_alive():
                return
        self._ring[self._head % self._cap] = r
        self._head += 1
        if waiting + 1 == self._wake_at:
            self._wake.set()

    def _keep(self, r: np.ndarray) -> bool:
        """Whether a thinned log keeps row ``r``: an event, or the rate's time has come."""
        ev = np.asarray(r, dtype=np.float64)[self._ev].tobytes()  # the bytes: a NaN equals itself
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

    # --- the writer thread ---------------------------------------------------------------------------
    def _drain(self) -> None:
        while True:
            self._wake.wait(self._period)
            self._wake.clear()
            closing = self._closing
            try:
                self._take()
            except OSError as e:  # the disk is full, or failing: stop logging, not the caller
                self._halt(f"writing {self.dir} failed: {e}")
            except Exception as e:  # never silently: the log stops, the flying goes on
                self._halt(f"the writer of {self.dir} failed: {type(e).__name__}: {e}")
            with self._space:
                self._space.notify_all()
            if self.halted or (closing and self._tail == self._head):
                return
            if self.budget is not None and self.budget.stopped:
                self._halt(None)

    def _take(self) -> None:
        """The ring's waiting rows to ``_open.bin``; a full segment becomes pending and goes to the sealer."""
        head = self._head
        while self._tail < head and not self.halted:
            a = self._tail % self._cap
            n = min(head - self._tail, self._cap - a, self._segment_rows - self._n)
            self._f.write(memoryview(self._ring[a:a + n]).cast("B"))
            self._tail += n
            self._n += n
            if self._n >= self._segment_rows:
                self._rotate()

    def _rotate(self) -> None:
        """``_open.bin`` is the next pending segment (a rename) and a new one opens; the sealer takes it."""
        self._f.close()
        index = self._index
        os.replace(self.dir / OPEN, self.dir / pending_name(index))
        if self.budget is not None:
            self.budget.released(self.dir / OPEN)
        self._index += 1
        self._open()
        with self._done:
            self._pending.add(index)
        Sealer.instance(self.say).submit(self.dir, index, len(self.columns), self._sealed_one)

    def _sealed_one(self, index: int, error: str | None) -> None:
        """The sealer's answer for pending segment ``index`` (on the sealer's thread)."""
        with self._done:
            self._pending.discard(index)
            if error is None:
                self._sealed += 1
            self._done.notify_all()
        if error is not None:
            self.say(f"sealing {self.dir / pending_name(index)} failed ({error}); its rows stay readable there")
        elif self.budget is not None:
            self.budget.sealed()

    def _halt(self, reason: str | None) -> None:
        """Stop writing: what was written stays readable as open rows; say why through the budget."""
        self.halted = True
        stop_writer(self._f, self.budget, reason, self.dir / OPEN)

    # --- the end -------------------------------------------------------------------------------------
    def sync(self, timeout: float = SEAL_WAIT_S) -> bool:
        """Wait until every row written so far is on the disk and every pending segment is sealed (tests,
        readers in the same process); whether it came to that within ``timeout``."""
        deadline = time.monotonic() + timeout
        target = self._head
        while self._tail < target and not self.halted and self._thread.is_alive():
            self._wake.set()
            with self._space:
                self._space.wait(0.05)
            if time.monotonic() > deadline:
                return False
        with self._done:
            return self._done.wait_for(lambda: not self._pending, max(0.0, deadline - time.monotonic()))

    def close(self) -> None:
        """The rest to the disk and sealed (the end of the process), after the sealer's pending segments;
        a log that stopped keeps its open rows as they are."""
        if self._closing:
            return
        self._closing = True
        self._wake.set()
        self._thread.join(timeout=SEAL_WAIT_S)
        with self._done:  # the sealer's pending segments first; what it has not done by then, done here
            self._done.wait_for(lambda: not self._pending, SEAL_WAIT_S)
            left = sorted(self._pending)
        for index in left:
            try:
                _seal_pending(self.dir, index, len(self.columns), self.schema)
                self._sealed += 1
            except OSError as e:
                self.say(f"sealing {self.dir / pending_name(index)} failed ({e}); its rows stay readable there")
        if self._f.closed:
            return
        if self.halted:
            self._f.close()
            return
        try:
            self._f.close()
            rows = _read_raw(self.dir / OPEN, len(self.columns))
            if len(rows):
                _write_segment(self.dir, self._index, self.columns, rows, self.schema)
                self._sealed += 1
            os.remove(self.dir / OPEN)
            if self.budget is not None:
                self.budget.released(self.dir / OPEN)
                self.budget.sealed()
        except OSError as e:  # the open rows stay readable where they are
            self._halt(f"sealing {self.dir} failed: {e}")

    @property
    def segments(self) -> int:
        """Segments sealed so far."""
        return self._sealed


class Sealer:
    """The child process that turns pending segments into Parquet, one per process, started at the first
    seal (never before: a run that seals nothing starts none) from a thread of its own on the normal
    scheduler, so that it runs at low priority (``nice`` 10) whatever the loop's thread runs under. The
    child is ``python -m protocols.columnlog`` (:func:`_serve`): one line in per segment, one line out."""

    _lock = threading.Lock()
    _one: Sealer | None = None

    @classmethod
    def instance(cls, say=print) -> Sealer:
        with cls._lock:
            if cls._one is None:
                cls._one = cls(say)
            return cls._one

    def __init__(self, say=print) -> None:
        self.say = say
        self._jobs: deque = deque()
        self._have = threading.Condition()
        self._proc: subprocess.Popen | None = None
        self.sealed = 0
        self.failed = 0
        self._thread = threading.Thread(target=self._run, name="log-sealer", daemon=True)
        self._thread.start()

    def submit(self, directory: Path, index: int, ncols: int, done) -> None:
        with self._have:
            self._jobs.append((directory, index, ncols, done))
            self._have.notify()

    def _run(self) -> None:
        try:  # this thread and the child it starts stay on the normal scheduler
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        while True:
            with self._have:
                while not self._jobs:
                    self._have.wait()
                directory, index, ncols, done = self._jobs.popleft()
            try:
                error = self._ask(directory, index, ncols)
            except Exception as e:  # the child died or could not start: the next job starts another
                error = f"the sealer process: {type(e).__name__}: {e}"
                self._stop_child()
            if error is None:
                self.sealed += 1
            else:
                self.failed += 1
            try:
                done(index, error)
            except Exception as e:
                self.say(f"log sealer: {type(e).__name__}: {e}")

    def _ask(self, directory: Path, index: int, ncols: int) -> str | None:
        if self._proc is None or self._proc.poll() is not None:
            self._proc = subprocess.Popen([sys.executable, "-m", "protocols.columnlog"], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, text=True, close_fds=True)
        self._proc.stdin.write(json.dumps({"dir": str(directory), "index": index, "ncols": ncols}) + "\n")
        self._proc.stdin.flush()
        line = self._proc.stdout.readline()
        if not line:
            raise EOFError(f"it ended (code {self._proc.poll()})")
        answer = json.loads(line)
        return answer.get("error")

    def _stop_child(self) -> None:
        p, self._proc = self._proc, None
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(timeout=5)


def _serve() -> None:
    """The sealer's child: for each line ``{"dir", "index", "ncols"}`` seal that pending segment, answer a line."""
    try:
        os.nice(10)
    except OSError:
        pass
    for line in sys.stdin:
        try:
            job = json.loads(line)
            _seal_pending(Path(job["dir"]), int(job["index"]), int(job["ncols"]))
            answer = {"index": job["index"]}
        except Exception as e:  # said to the parent, which keeps the pending rows readable
            answer = {"error": f"{type(e).__name__}: {e}"}
        try:
            sys.stdout.write(json.dumps(answer) + "\n")
            sys.stdout.flush()
        except BrokenPipeError:  # the parent has gone (it ended, or was killed): so does the sealer
            return


def _seal_pending(directory: Path, index: int, ncols: int, schema: Mapping[str, Field] | None = None) -> None:
    """Pending segment ``index`` as ``seg-index.parquet`` (written aside, renamed), then the pending one gone;
    the columns as ``schema`` has them (by default the log's ``_schema.json``)."""
    path = directory / pending_name(index)
    columns = json.loads((directory / "_columns.json").read_text())
    schema = read_schema(directory) if schema is None else schema
    if len(columns) != ncols:
        raise ValueError(f"{directory}: {len(columns)} columns in _columns.json, {ncols} in the log")
    try:
        st = os.stat(path)
    except FileNotFoundError:  # the cap removed it first (the oldest rows go first)
        return
    rows = _read_raw(path, ncols)
    if len(rows):
        final = _write_segment(directory, index, columns, rows, schema)
        os.utime(final, ns=(st.st_atime_ns, st.st_mtime_ns))  # as old as its rows: the cap's order
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def _label(code: float) -> str:
    """The label of a code an enum does not declare: its number (``7``, ``2.5``), which reads back as it."""
    return str(int(code)) if code.is_integer() else repr(code)


def _buffers_array(pa, type_, values: np.ndarray, mask: np.ndarray | None = None):
    """An Arrow array of ``type_`` on ``values``' own bytes (int32, int64, float64; a bool array bit-packed),
    with nulls where ``mask`` is set. Made from buffers rather than with ``pa.array``, which imports pandas
    to look for a pandas object first: half a second at a log's end, in a process that has no other use for
    it."""
    n = len(values)
    if type_ == pa.bool_():
        data = pa.py_buffer(np.packbits(values.astype(bool), bitorder="little"))
    else:
        data = pa.py_buffer(np.ascontiguousarray(values))
    if mask is None or not mask.any():
        return pa.Array.from_buffers(type_, n, [None, data], null_count=0)
    valid = pa.py_buffer(np.packbits(~mask, bitorder="little"))
    return pa.Array.from_buffers(type_, n, [valid, data], null_count=int(mask.sum()))


def _strings(pa, texts: list[str]):
    """An Arrow string array of ``texts`` (no nulls), from its offsets and bytes (see :func:`_buffers_array`)."""
    enc = [t.encode() for t in texts]
    offsets = np.zeros(len(enc) + 1, np.int32)
    np.cumsum([len(e) for e in enc], out=offsets[1:])
    return pa.Array.from_buffers(pa.string(), len(enc), [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(enc))])


def _array(values: np.ndarray, f: Field):
    """One column of float64 rows as ``f`` stores it (nulls where the rows have NaN)."""
    import pyarrow as pa

    none = np.isnan(values)
    if f.kind == FLOAT:
        return _buffers_array(pa, pa.float64(), values, none)
    if f.kind == BOOL:
        return _buffers_array(pa, pa.bool_(), values != 0.0, none)
    if f.kind == INT:
        bad = ~np.isfinite(values)
        return _buffers_array(pa, pa.int64(), np.where(bad, 0.0, values).astype(np.int64), bad)
    n = len(f.labels)
    declared = (values >= 0) & (values < n) & (values == np.floor(values))  # NaN and inf are not
    idx = np.where(declared, values, -1.0).astype(np.int32)
    labels = list(f.labels)
    other = ~declared & ~none
    if other.any():  # a code the enum does not declare keeps its number as its label
        extra = np.unique(values[other])
        idx[other] = n + np.searchsorted(extra, values[other])
        labels += [_label(float(c)) for c in extra]
    return pa.DictionaryArray.from_arrays(_buffers_array(pa, pa.int32(), idx, none), _strings(pa, labels))


def _table(columns: list[str], rows: np.ndarray, schema: Mapping[str, Field]):
    """The Arrow table of a segment's float64 rows: each declared column as its :class:`Field` says, with its
    unit, description, labels and bits in the field's metadata and, for pandas, the units, descriptions and
    labels as the frame's ``attrs`` (which ``pandas.read_parquet`` restores); the others as float64."""
    import pyarrow as pa

    arrays, fields = [], []
    attrs: dict[str, dict] = {"units": {}, "descriptions": {}, "labels": {}, "bits": {}}
    for i, c in enumerate(columns):
        f = schema.get(c)
        if f is None:
            arrays.append(_buffers_array(pa, pa.float64(), rows[:, i]))
            fields.append(pa.field(c, pa.float64()))
            continue
        arrays.append(_array(rows[:, i], f))
        meta = {"kind": f.kind}
        for key, v in (("unit", f.unit), ("description", f.description)):
            if v is not None:
                meta[key] = attrs[key + "s"][c] = v
        for key, v in (("labels", f.labels), ("bits", f.bits)):
            if v is not None:
                attrs[key][c] = list(v)
                meta[key] = json.dumps(list(v))
        fields.append(pa.field(c, arrays[-1].type, metadata=meta))
    metadata = {"PANDAS_ATTRS": json.dumps({k: v for k, v in attrs.items() if v})} if schema else None
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=metadata))


def _write_segment(directory: Path, index: int, columns: list[str], rows: np.ndarray,
                   schema: Mapping[str, Field] | None = None) -> Path:
    import pyarrow.parquet as pq

    table = _table(columns, rows, schema or {})
    final = directory / segment_name(index)
    tmp = directory / f".seg-{index:06d}.tmp"
    try:
        pq.write_table(table, tmp, compression="zstd")
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, final)
    return final


def _read_raw(path: Path, ncols: int) -> np.ndarray:
    """The rows of a raw file (open or pending); a row cut short by a crash is left out."""
    try:
        raw = np.fromfile(path, dtype=np.float64)
    except FileNotFoundError:
        return np.zeros((0, ncols))
    n = len(raw) // ncols
    return raw[: n * ncols].reshape(n, ncols)


def parts(directory: Path) -> list[Path]:
    """The files of a log in the order of its rows: for each segment its sealed Parquet file, or the pending
    raw one while it waits for the sealer; then ``_open.bin`` (whether or not it exists)."""
    found: dict[int, Path] = {}
    for p in directory.iterdir():
        m = _SEALED.fullmatch(p.name)
        if m:
            found[int(m.group(1))] = p
        else:
            m = _PENDING.fullmatch(p.name)
            if m:
                found.setdefault(int(m.group(1)), p)
    return [found[i] for i in sorted(found)] + [directory / OPEN]


def _number(label: str) -> float:
    try:
        return float(label)
    except ValueError:  # not a label this module wrote
        return math.nan


def _codes(field, column) -> np.ndarray:
    """A sealed column as the float64 values of its rows: the labels of a dictionary column as their codes
    (the position in the field's declared ``labels``, else the number they are), nulls as NaN."""
    import pyarrow as pa

    if not pa.types.is_dictionary(field.type):
        return column.cast(pa.float64(), safe=False).to_numpy()
    declared = {label: float(i) for i, label in enumerate(json.loads((field.metadata or {}).get(b"labels", b"[]")))}
    out = [np.zeros(0)]
    for chunk in column.chunks:
        labels = chunk.dictionary.to_pylist()
        lookup = np.array([declared.get(label, _number(label)) for label in labels] + [math.nan])
        out.append(lookup[chunk.indices.fill_null(len(labels)).to_numpy()])
    return np.concatenate(out)


def _read_part(path: Path, columns: list[str], schema: Mapping[str, Field] | None):
    """One part of a log: as float64 rows (a DataFrame), or with ``schema`` as the Arrow table it is sealed
    as; a pending segment sealed meanwhile is read from its Parquet file."""
    import pandas as pd
    import pyarrow.parquet as pq

    if path.suffix != SUFFIX:
        rows = _read_raw(path, len(columns))
        m = _PENDING.fullmatch(path.name)
        sealed = path.with_name(segment_name(int(m.group(1)))) if m else None
        if len(rows) or path.exists() or sealed is None or not sealed.exists():
            return pd.DataFrame(rows, columns=columns) if schema is None else _table(columns, rows, schema)
        path = sealed  # sealed between the listing and the reading
    table = pq.read_table(path)
    if schema is not None:
        return table
    return pd.DataFrame({f.name: _codes(f, c) for f, c in zip(table.schema, table.columns, strict=True)})


def read_log(path_stem: str | Path, labels: bool = False):
    """A DataFrame of log ``path_stem`` (``run/autopilot`` or ``run/autopilot.parquet``): its segments in
    order (sealed or pending), then the open rows of a process that did not end.

    By default every column is float64 as the rows were written: an enumeration's codes, 0/1 for a boolean,
    NaN where a sealed segment has null. ``labels=True`` gives every part as the sealed segments store it
    (what ``pandas.read_parquet`` shows): Categoricals of the labels, booleans, integers, nulls, and the
    units, descriptions and labels in the frame's ``attrs``."""
    import pandas as pd
    import pyarrow as pa

    d = log_dir(path_stem)
    if not d.is_dir():
        raise FileNotFoundError(f"no log at {d} (a run writes NAME.parquet/ in its --log-dir)")
    columns = json.loads((d / "_columns.json").read_text())
    schema = read_schema(d) if labels else None
    found = [f for f in (_read_part(p, columns, schema) for p in parts(d)) if len(f)]
    if labels:
        table = pa.concat_tables(found) if found else _table(columns, np.zeros((0, len(columns))), schema)
        df = table.select(columns).to_pandas()
        attrs = (table.schema.metadata or {}).get(b"PANDAS_ATTRS")
        df.attrs = json.loads(attrs) if attrs else {}
        return df
    if not found:
        return pd.DataFrame({c: np.zeros(0) for c in columns})
    return pd.concat(found, ignore_index=True)[columns]


class RowCounter:
    """Rows written so far to log ``path_stem`` by a running process (sealed, pending and open segments),
    cheap to ask often: a sealed segment's count is read once from its footer."""

    def __init__(self, path_stem: str | Path, ncols: int) -> None:
        self.dir = log_dir(path_stem)
        self.row_bytes = 8 * ncols
        self._sealed: dict[str, int] = {}

    def rows(self) -> int | None:
        """None before the process has opened its log."""
        if not (self.dir / "_columns.json").exists():
            return None
        total = 0
        for p in parts(self.dir):
            if p.suffix == SUFFIX:
                if p.name not in self._sealed:
                    import pyarrow.parquet as pq

                    self._sealed[p.name] = pq.read_metadata(p).num_rows
                total += self._sealed[p.name]
                continue
            try:
                total += p.stat().st_size // self.row_bytes
            except FileNotFoundError:  # sealed meanwhile, or between a rotation and the next open
                m = _PENDING.fullmatch(p.name)
                sealed = p.with_name(segment_name(int(m.group(1)))) if m else None
                if sealed is not None and sealed.exists():
                    import pyarrow.parquet as pq

                    total += pq.read_metadata(sealed).num_rows
        return total


if __name__ == "__main__":  # the sealer's child process (Sealer)
    _serve()
