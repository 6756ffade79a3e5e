"""One run of a campaign, as a Dask worker executes it: the scenario's text written to a scratch folder of the
worker, the run made by the scenario runner (real processes, lockstep, own process groups, a timeout), the
metrics made into a row, the logs deleted (or kept under ``--keep-logs``). A run that fails is a row too."""

from __future__ import annotations

import os
import re
import shutil
import socket
import tempfile
import time
from pathlib import Path

from plumbing.scheduling import pin_runs
from plumbing.schema import ConfigError
from vtav.runner import warm
from vtav.runner.run import RunError, RunSpec, run

SCRATCH_ENV = "VTAV_SWEEP_SCRATCH"  # where a worker makes its runs' folders (default: the system's temp folder)
RUN_PREFIX = "vtav-sweep-"  # a run's folder: RUN_PREFIX KEY -p PID - suffix; its processes can be found by it
_FOLDER = re.compile(re.escape(RUN_PREFIX) + r"[0-9a-f]+-p(\d+)-")


def scratch_dir() -> Path:
    return Path(os.environ.get(SCRATCH_ENV) or tempfile.gettempdir())


def clean_stale(scratch: Path) -> list[Path]:
    """Remove the run folders left by worker processes that died mid-run (their pid is gone); returns them."""
    gone = []
    for d in scratch.glob(RUN_PREFIX + "*"):
        m = _FOLDER.match(d.name)
        if m and d.is_dir() and not _alive(int(m.group(1))):
            shutil.rmtree(d, ignore_errors=True)
            gone.append(d)
    return gone


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive, and not ours to clean
        return True
    return True


def _prepare_worker() -> None:
    """Done once per worker process: one thread for numerical libraries (a run is two busy processes already),
    a writable numba cache when the installed one is not (a cluster's read-only image), the scratch folders
    of workers that died mid-run removed, and warm starts on (``vtav.runner.warm``: one pre-imported server
    per worker, started with its first run, forks each run's processes; ``VTAV_WARM_STARTS=0``: cold)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    clean_stale(scratch_dir())
    if "NUMBA_CACHE_DIR" not in os.environ:
        import simulator

        if not os.access(Path(simulator.__file__).parent, os.W_OK):
            cache = Path(tempfile.gettempdir()) / f"vtav-numba-{os.getuid()}"
            cache.mkdir(exist_ok=True)
            os.environ["NUMBA_CACHE_DIR"] = str(cache)
    if warm.wanted():
        warm.enable()


_prepared = False


def _worker_index() -> int:
    """This Dask worker's number (a local cluster names its workers 0, 1, ...); 0 outside a worker."""
    try:
        from distributed import get_worker

        name = get_worker().name
    except (ImportError, ValueError):  # not in a worker
        return 0
    return name if isinstance(name, int) else int(name) if str(name).isdigit() else 0


def run_point(task: dict, keep_logs: str | None = None) -> dict:
    """The result row of one run (``vtav.sweep.points.Point.task()``); never raises for a run that fails.
    ``keep_logs``: a folder to move the run's logs into (``KEY/``), else they are deleted."""
    global _prepared
    pin_runs(_worker_index())  # before anything starts: the warm server and the runs inherit the core
    if not _prepared:
        _prepare_worker()
        _prepared = True
    t0 = time.monotonic()
    scratch = scratch_dir()
    scratch.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f"{RUN_PREFIX}{task['key']}-p{os.getpid()}-", dir=scratch))
    row = base_row(task)
    try:
        scenario = folder / f"{task['scenario_name']}.toml"
        scenario.write_text(task["scenario_text"])
        spec = RunSpec(str(scenario), task["controller"], task["estimator"], task["rate_hz"], task["duration_s"],
                       task["seed"], folder / "run", progress=False, kinematics=task["kinematics"],
                       timeout_s=task["timeout_s"], figure=False)
        m = run(spec)
        row["reason"] = m.pop("_reason", None)
        m.pop("_out", None)
        m.pop("_warm", None)
        row.update(flatten(m))
        row["run_wall_s"] = m["wall_time_s"]  # the processes' part: from the start to both stopped
    except (RunError, ConfigError, FileNotFoundError, OSError, ValueError, KeyError) as e:
        row["error"] = f"{type(e).__name__}: {e}" if not isinstance(e, RunError) else str(e)
    finally:
        if keep_logs:
            dest = Path(keep_logs) / task["key"]
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.rmtree(dest, ignore_errors=True)
            shutil.move(str(folder), dest)
        else:
            shutil.rmtree(folder, ignore_errors=True)
    row["wall_time_s"] = round(time.monotonic() - t0, 3)
    return row


def base_row(task: dict) -> dict:
    """The columns every row has, failed or not: the inputs and what identifies the run."""
    row = {k: encode(v) for k, v in task["inputs"].items()}
    row.update(key=task["key"], map=task["map"], scenario=task["scenario_name"], controller=task["controller"],
               estimator=task["estimator"], seed=task["seed"], error=None, reason=None, host=socket.gethostname())
    return row


def error_row(task: dict, reason: str) -> dict:
    """The row of a run that never returned one (its worker died, the task was lost)."""
    row = base_row(task)
    row["error"] = reason
    row["host"] = None
    return row


def encode(v):
    """An input value as a column holds it: a vector as its JSON text (one value), anything else as it is."""
    if isinstance(v, (list, tuple)):
        import json

        return json.dumps(list(v))
    return v


def flatten(m: dict, prefix: str = "") -> dict:
    """``{"gain_max": {"roll": 1}}`` -> ``{"gain_max.roll": 1}``; a None where a table may be stays one column."""
    out = {}
    for k, v in m.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
