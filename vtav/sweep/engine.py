"""Running a campaign on Dask (``distributed``), the one engine: a LocalCluster sized for the machine (a run is
two busy processes, so one worker per two cores, one thread each), or a running cluster at ``--scheduler``.
The points already in the results are skipped; the rows are written in batches as runs finish; a run whose
task failed or whose worker died (KilledWorker) is an ``error`` row, and the campaign goes on."""

from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from plumbing.scheduling import SPIN_ENV
from vtav.sweep import results
from vtav.sweep.points import Point
from vtav.sweep.task import error_row, run_point

BATCH_ROWS = 32  # a results file is written after this many rows ...
BATCH_S = 30.0  # ... or this long after the last one, whichever comes first
CONNECT_TIMEOUT_S = 30.0


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def worker_env(n: int, cores: int | None = None) -> dict[str, str]:
    """The environment of a local cluster's ``n`` workers: one thread for the numerical libraries, and, where
    the runs' processes (two a run) outnumber the cores, no lockstep busy-poll (``VTAV_LOCKSTEP_SPIN_S`` = 0,
    unless this process's environment sets it). Each worker's runs are pinned to a core of their own only when
    the environment asks (``VTAV_RUN_CORE`` = 1, ``plumbing.scheduling.pin_runs``): measured, it gains nothing
    here (``bench/sweep_throughput.py``)."""
    env = {"OMP_NUM_THREADS": "1"}
    if 2 * n > (cores or _cores()):
        env[SPIN_ENV] = os.environ.get(SPIN_ENV, "0")
    return env


def local_workers() -> int:
    """Workers of a local cluster: one per two cores this process may use (at least one)."""
    return max(1, _cores() // 2)


@dataclass
class Summary:
    total: int  # runs in the sweep
    skipped: int  # already in the results
    ran: int
    errors: int
    wall_s: float
    interrupted: bool = False


class Progress:
    """done/total, errors, runs per minute and the ETA: on a terminal one line redrawn in place; elsewhere (a
    log file, CI) a line of its own every tenth of the runs or every ``LOG_EVERY_S``, whichever comes first."""

    LOG_EVERY_S = 60.0

    def __init__(self, total: int, stream=None, live: bool | None = None) -> None:
        self.total, self.done, self.errors = total, 0, 0
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty() if live is None else live
        self.t0 = time.monotonic()
        self._last = self.t0

    def line(self) -> str:
        el = time.monotonic() - self.t0
        rate = self.done / el * 60.0 if el > 0 and self.done else 0.0
        left = self.total - self.done
        eta = f"{left / rate:.1f} min" if rate > 0 else "-"
        return (f"[sweep] {self.done}/{self.total} done, {self.errors} errors, {rate:.1f} runs/min, "
                f"ETA {eta if left else '0'}")

    def update(self, error: bool) -> None:
        self.done += 1
        self.errors += int(error)
        now = time.monotonic()
        if self.live and (now - self._last > 0.5 or self.done == self.total):
            self._last = now
            self.stream.write("\r" + self.line() + " ")
            self.stream.flush()
        elif not self.live and self.done < self.total and (
                now - self._last > self.LOG_EVERY_S or self.done % max(1, self.total // 10) == 0):
            self._last = now
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def close(self) -> None:
        self.stream.write(("\r" if self.live else "") + self.line() + "\n")
        self.stream.flush()


def client_for(workers: int | None, scheduler: str | None):
    """A Dask client: to the cluster at ``scheduler``, or to a new LocalCluster of ``workers`` processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s"), None
    n = workers or local_workers()
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, silence_logs=logging.ERROR, env=worker_env(n))
    return Client(cluster), cluster


def run_campaign(points: list[Point], out: Path, *, workers: int | None = None, scheduler: str | None = None,
                 keep_logs: bool = False, live: bool | None = None, stream=None,
                 retry_errors: bool = False) -> Summary:
    """Run every point not yet in ``out``'s results (with ``retry_errors``, also those whose row is an error);
    rows are written as they come. Returns the summary."""
    from distributed import as_completed

    out = Path(out).resolve()
    unique = list({p.key: p for p in points}.values())  # the same run reached twice (two maps) runs once
    done = results.done_keys(out, errors=not retry_errors)
    todo = [p for p in unique if p.key not in done]
    sch = results.schema(results.axis_types(_axis_values(unique)))
    progress = Progress(len(todo), stream, live)
    summary = Summary(len(unique), len(unique) - len(todo), 0, 0, 0.0)
    t0 = time.monotonic()
    if not todo:
        summary.wall_s = time.monotonic() - t0
        return summary
    logs = str(out / "logs") if keep_logs else None
    out.mkdir(parents=True, exist_ok=True)
    client, cluster = client_for(workers, scheduler)
    batch: list[dict] = []
    last_write = time.monotonic()
    try:
        futures = {client.submit(run_point, p.task(), logs, key=f"vtav-run-{p.key}", pure=False): p for p in todo}
        for fut in as_completed(futures):
            p = futures.pop(fut)
            row = result_row(fut, p)
            batch.append(row)
            summary.ran += 1
            summary.errors += row["error"] is not None
            progress.update(row["error"] is not None)
            if len(batch) >= BATCH_ROWS or time.monotonic() - last_write > BATCH_S:
                results.write_batch(out, batch, sch)
                batch, last_write = [], time.monotonic()
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        results.write_batch(out, batch, sch)
        progress.close()
        client.close()
        if cluster is not None:
            cluster.close()
    summary.wall_s = time.monotonic() - t0
    return summary


def result_row(fut, p: Point) -> dict:
    """The result of a finished future, or the ``error`` row saying why there is none."""
    from distributed import KilledWorker

    try:
        row = fut.result()
    except KilledWorker as e:
        row = error_row(p.task(), f"the worker running it died (KilledWorker: {e})")
    except Exception as e:  # the task itself raised: a bug, or a worker that could not import the project
        row = error_row(p.task(), f"the task failed: {type(e).__name__}: {e}")
    fut.release()
    return row


def _axis_values(points: list[Point]) -> dict[str, list]:
    vals: dict[str, list] = {}
    for p in points:
        for k, v in p.inputs.items():
            vals.setdefault(k, []).append(v)
    return vals
