"""The bound on a run's logs: a cap on the size of a log directory, and a stop when the disk is nearly full.

One :class:`LogBudget` per process watches a directory tree (``--log-cap-dir``, by default the process's
``--log-dir``) on a thread of its own, once a second and at once when a writer seals a segment:

- when the tree holds more than the cap (``--log-max-mb``), the oldest sealed segments are removed first,
  of any log in the tree (the Parquet segments ``NAME.parquet/seg-*.parquet`` and the sealed tlogs
  ``NAME-NNNNNN.tlog``), until the sealed ones fit beside a full segment of every open log; the two
  processes of a stack enforce the same cap on the same tree, so the tree as a whole stays under it;
- when the disk has less free space than the margin (``--log-min-free-mb``), logging stops (every writer
  of the process stops writing, what it wrote stays readable) and says so, once: the flying goes on. A
  write that fails (the disk full, an I/O error) stops logging the same way, never the control loop.

The writers (:class:`protocols.columnlog.ColumnLog`, :class:`protocols.mavlink_link.TlogWriter`) find the
budget of their directory through ``protocols/logcap.py`` (where a budget registers itself), so a writer made
anywhere in the process obeys it, and the log formats need nothing of this module.
"""

from __future__ import annotations

import os
import re
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from plumbing import arguments
from protocols import logcap
from protocols.logcap import DEFAULT_SEGMENT_MB, MB

#: The cap of a real-time stack when none is given: a laptop's share of disk (some hours of a stack).
DEFAULT_MAX_MB = 1024
#: Logging stops when the disk has less free space than this.
DEFAULT_MIN_FREE_MB = 512
#: An "open" file (``_open.bin``, ``NAME.tlog``) untouched this long is a dead process's: removable too.
STALE_S = 600.0
#: What the cap keeps free for each open log, in segments (a Parquet seal holds both forms for a moment).
OPEN_RESERVE = 1.25
SEALED_TLOG = re.compile(r".+-\d{6}\.tlog$")
SEALED_PARQUET = re.compile(r"seg-\d{6}\.parquet$")
#: A full segment of raw rows waiting for the sealer (protocols/columnlog.py): removable as a sealed one is
#: (its sealed form keeps its time, so the oldest rows go first whichever form they are in).
PENDING_RAW = re.compile(r"_pending-\d{6}\.bin$")


@dataclass
class LogSettings:
    """The log options of a process (``add_arguments``): None for a cap is no cap; None for a rate is every step."""

    max_mb: float | None = None
    min_free_mb: float = DEFAULT_MIN_FREE_MB
    segment_mb: float = DEFAULT_SEGMENT_MB
    rate_hz: float | None = None
    cap_dir: Path | None = None
    #: lockstep: the loop waits for a log's writer rather than lose a row; real time: a row is dropped, counted
    keep_every_row: bool = True

    @property
    def segment_bytes(self) -> int:
        return max(4096, int(self.segment_mb * MB))


def add_arguments(ap) -> None:
    """The log options both processes take (docs/architecture.md, "Logs of a run")."""
    ap.add_argument("--log-max-mb", type=arguments.megabytes_or_none, default=None, metavar="MB",
                    help=f"cap on the log directory: the oldest sealed segments are removed first (default: "
                         f"{DEFAULT_MAX_MB} in real time, none in lockstep, whose metrics need every step; 0: none)")
    ap.add_argument("--log-cap-dir", default=None, metavar="DIR",
                    help="the tree the cap covers (default: --log-dir; the containers give the logs' root)")
    ap.add_argument("--log-min-free-mb", type=arguments.megabytes_or_zero, default=DEFAULT_MIN_FREE_MB, metavar="MB",
                    help="stop logging (never the flying) when the disk has less free space than this")
    ap.add_argument("--log-segment-mb", type=arguments.megabytes, default=None, metavar="MB",
                    help=f"seal the open part of a log at this size (default {DEFAULT_SEGMENT_MB:g}, at most a "
                         "sixteenth of the cap)")
    ap.add_argument("--log-rate-hz", type=arguments.rate_hz, default=None, metavar="HZ",
                    help="real time only: log the steps at most this often (events are always kept: arming, "
                         "failsafes, commands, mode changes); default every step")


def settings_from(args, lockstep: bool) -> LogSettings:
    """The settings of parsed options, or ValueError saying what is wrong and what is accepted."""
    def positive(name: str, v: float | None, zero_ok: bool = False) -> None:
        if v is not None and not (v > 0 or (zero_ok and v == 0)):  # NaN fails both
            raise ValueError(f"--{name} {v:g} is not accepted; accepted: a number above 0"
                             + (" (0: none)" if zero_ok else ""))

    positive("log-max-mb", args.log_max_mb, zero_ok=True)
    positive("log-segment-mb", args.log_segment_mb)
    positive("log-rate-hz", args.log_rate_hz)
    if args.log_min_free_mb is None or not args.log_min_free_mb >= 0:
        raise ValueError(f"--log-min-free-mb {args.log_min_free_mb} is not accepted; accepted: 0 or more")
    if lockstep and args.log_rate_hz is not None:
        raise ValueError("--log-rate-hz is for real time only; a lockstep run logs every step (the metrics need "
                         "them)")
    max_mb = args.log_max_mb if args.log_max_mb is not None else (None if lockstep else DEFAULT_MAX_MB)
    max_mb = max_mb or None  # 0: no cap
    segment = args.log_segment_mb
    if segment is None:
        segment = DEFAULT_SEGMENT_MB if max_mb is None else min(DEFAULT_SEGMENT_MB, max_mb / 16)
    return LogSettings(max_mb=max_mb, min_free_mb=args.log_min_free_mb, segment_mb=segment,
                       rate_hz=args.log_rate_hz, cap_dir=Path(args.log_cap_dir) if args.log_cap_dir else None,
                       keep_every_row=lockstep)


class LogBudget:
    """The cap and the free-space margin of one process's logs; see the module's docstring."""

    def __init__(self, log_dir: Path, settings: LogSettings, say=print, period_s: float = 1.0) -> None:
        self.log_dir = Path(log_dir).resolve()
        self.root = Path(settings.cap_dir or log_dir).resolve()
        self.settings = settings
        self.max_bytes = int(settings.max_mb * MB) if settings.max_mb else None
        self.say = say
        self.period_s = period_s
        self.stopped: str | None = None  # why logging stopped, once it has
        self.size_bytes = 0
        self.removed_segments = 0
        self.removed_bytes = 0
        self._own_open: set[str] = set()  # this process's open files: never removed
        self._wake = threading.Event()
        self._closing = False
        self._lock = threading.Lock()
        self.check()
        logcap.register(self.log_dir, self)
        self._thread = threading.Thread(target=self._run, name="log-budget", daemon=True)
        self._thread.start()

    # --- what the writers call ------------------------------------------------------------------------
    def opened(self, path: Path) -> None:
        self._own_open.add(str(Path(path).resolve()))

    def released(self, path: Path) -> None:
        self._own_open.discard(str(Path(path).resolve()))

    def sealed(self) -> None:
        """A writer sealed a segment: check the cap now (on the budget's thread)."""
        self._wake.set()

    def stop(self, reason: str) -> None:
        """Stop every writer of this process, and say why (once)."""
        if self.stopped is None:
            self.stopped = reason
            self.say(f"logging stopped: {reason}; the flight goes on")

    # --- the watch -----------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._closing:
            self._wake.wait(self.period_s)
            self._wake.clear()
            if not self._closing:
                try:
                    self.check()
                except Exception as e:  # never let the watch end: say it and try again
                    self.say(f"log budget check failed: {type(e).__name__}: {e}")

    def check(self) -> None:
        """Stop logging on a nearly full disk; remove the oldest sealed segments while over the cap."""
        with self._lock:
            if self.stopped is None:
                free = shutil.disk_usage(self.root if self.root.exists() else self.log_dir).free
                margin = self.settings.min_free_mb * MB
                if free < margin:
                    self.stop(f"the disk is nearly full ({free / MB:.0f} MB free, below the margin of "
                              f"{margin / MB:.0f} MB, --log-min-free-mb)")
            total, sealed, open_bytes, n_open = self._scan()
            self.size_bytes = total
            if self.max_bytes is None:
                return
            kept = sum(s for _, s, _ in sealed)
            fixed = total - kept - open_bytes  # reports, text logs: never removed
            # every open log may grow to a full segment, and a seal briefly holds both forms of it
            room = self.max_bytes - fixed - n_open * OPEN_RESERVE * self.settings.segment_bytes
            for _, size, path in sorted(sealed):  # the oldest first
                if kept <= room:
                    break
                try:
                    os.remove(path)
                except FileNotFoundError:  # the other process of the stack removed it first
                    pass
                kept -= size
                total -= size
                self.removed_segments += 1
                self.removed_bytes += size
            self.size_bytes = total

    def _scan(self) -> tuple[int, list[tuple[float, int, str]], int, int]:
        """(bytes in the tree, [(mtime, bytes, path)] of the removable segments, bytes and number of the open
        logs)."""
        total, sealed, open_bytes, n_open = 0, [], 0, 0
        now = time.time()
        for dirpath, _dirs, files in os.walk(self.root):
            for name in files:
                path = os.path.join(dirpath, name)
                try:
                    st = os.stat(path)
                except FileNotFoundError:
                    continue
                total += st.st_size
                is_open = name == "_open.bin" or (name.endswith(".tlog") and not SEALED_TLOG.match(name))
                if SEALED_PARQUET.match(name) or SEALED_TLOG.match(name) or PENDING_RAW.match(name):
                    sealed.append((st.st_mtime, st.st_size, path))
                elif is_open:
                    if path in self._own_open or now - st.st_mtime < STALE_S:
                        n_open += 1
                        open_bytes += st.st_size
                    else:  # a process that is gone left it: as old as its last write
                        sealed.append((st.st_mtime, st.st_size, path))
        return total, sealed, open_bytes, n_open

    def snapshot(self) -> dict:
        """What the status and the run's report say of the logs."""
        return {"log_size_mb": round(self.size_bytes / MB, 3),
                "log_max_mb": self.settings.max_mb,
                "log_stopped": self.stopped,
                "log_removed_segments": self.removed_segments}

    def close(self) -> None:
        self._closing = True
        self._wake.set()
        self._thread.join(timeout=2.0)
        logcap.unregister(self.log_dir, self)


def status_fields(budget: LogBudget | None) -> dict:
    """The status fields of the logs (protocols.zenoh_keys.STATUS_FIELDS): nulls when nothing is logged."""
    if budget is None:
        return {"log_size_mb": None, "log_max_mb": None, "log_stopped": None, "log_removed_segments": 0}
    return budget.snapshot()
