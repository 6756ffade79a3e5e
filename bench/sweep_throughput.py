"""`make bench`: the throughput of campaigns (``vtav sweep``), measured in the same run.

- runs per minute of a 16-run sweep (the unmodeled case, both controllers, 2.2 simulated seconds each) with one
  worker, and with the local cluster as ``vtav sweep run`` sizes it (and with two workers when that is one);
- the parallel efficiency: runs per minute with N workers / (N x runs per minute with one); where the runs'
  processes outnumber the cores, the lockstep processes do not busy-poll (``VTAV_LOCKSTEP_SPIN_S`` = 0, as
  ``vtav sweep`` sets it then), and the same campaign is also flown with the 1 ms busy-poll, for what it costs;
- the fixed cost of a run as a ratio to its stepping time, as the run's metrics give them (``fixed_cost_s``: the
  start up to the first step, the stepping, the stop after the simulator's loop); after them come the metrics
  and the clean-up of the task.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from plumbing.scheduling import LOCKSTEP_SPIN_S, SPIN_ENV
from vtav.sweep import points, results, spec
from vtav.sweep.engine import local_workers, run_campaign
from vtav.sweep.task import run_point

HOLD_S, DURATION_S = 0.2, 2.0


def sweep_doc(gammas: int = 4) -> dict:
    return {"scenario": "unmodeled", "estimator": "truth", "controllers": ["sac", "pid"],
            "set": {"simulator.hold_s": HOLD_S, "run.duration_s": DURATION_S},
            "axes": {"simulator.actuators.lag_rad_s": [2.0, 20.0],
                     "autopilot.params.SAC_GAMMA": [300.0 + 200.0 * i for i in range(gammas)]}}


def campaign(workers: int) -> tuple[float, list[dict]]:
    """Runs per minute of the 16-run sweep on a local cluster of ``workers``, and its rows."""
    runs = points.resolve(spec.parse(sweep_doc(), "bench"))
    out = Path(tempfile.mkdtemp(prefix="vtav-bench-sweep-"))
    try:
        s = run_campaign(runs, out, workers=workers, live=False)
        rows = results.read(out).to_dict("records")
    finally:
        shutil.rmtree(out, ignore_errors=True)
    errors = [r["error"] for r in rows if isinstance(r["error"], str)]  # null: NaN or None
    if errors:
        raise SystemExit(f"bench sweep_throughput: {len(errors)} runs failed, first: {errors[0]}")
    return len(rows) / s.wall_s * 60.0, rows


def fixed_cost(repeat: int) -> tuple[float, float, float, float]:
    """(start, stepping, stop, after) wall seconds of one point run in the worker's code path, medians of
    ``repeat``: the run's own ``fixed_cost_s`` (the runner's clock against the simulator's marks of its first step
    and its loop's end) and the task's time after the runner (metrics, the clean-up)."""
    doc = sweep_doc(1)
    doc["axes"] = {"simulator.actuators.lag_rad_s": [2.0]}
    doc["controllers"] = ["sac"]
    rows = []
    for _ in range(repeat + 1):  # the first starts the warm server a worker keeps: not counted
        (p,) = points.resolve(spec.parse(doc, "bench"))
        row = run_point(p.task())
        if row["error"] is not None:
            raise SystemExit(f"bench sweep_throughput: the run failed: {row['error']}")
        rows.append(row)
    rows = rows[1:]
    start, step, stop = (statistics.median(r[f"fixed_cost_s.{k}"] for r in rows) for k in ("start", "stepping", "stop"))
    return start, step, stop, statistics.median(r["wall_time_s"] - r["run_wall_s"] for r in rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.sweep_throughput", description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="short/long pairs for the fixed cost (median kept)")
    args = ap.parse_args(argv)
    n = local_workers()
    sizes = sorted({1, n, 2 if n == 1 else n})
    print(f"bench sweep_throughput: a 16-run sweep with {', '.join(map(str, sizes))} workers ...", flush=True)
    rate = {}
    for w in sizes:
        t0 = time.monotonic()
        rate[w], rows = campaign(w)
        print(f"  {w} worker{'s' if w > 1 else ' '}: {rate[w]:6.1f} runs/min ({time.monotonic() - t0:.0f} s, "
              f"median run {statistics.median(r['wall_time_s'] for r in rows):.2f} s)"
              + ("" if w == 1 else f", parallel efficiency {rate[w] / (w * rate[1]):.2f} (target 0.8: 1.6x)"),
              flush=True)
        if 2 * w > (os.cpu_count() or 1):  # the same with the busy-poll, for what not spinning gains
            os.environ[SPIN_ENV] = repr(LOCKSTEP_SPIN_S)
            try:
                spun, _ = campaign(w)
            finally:
                del os.environ[SPIN_ENV]
            print(f"    with the {LOCKSTEP_SPIN_S * 1e3:g} ms busy-poll: {spun:6.1f} runs/min, parallel efficiency "
                  f"{spun / (w * rate[1]):.2f}", flush=True)
    start, step_s, stop, after = fixed_cost(args.repeat)
    print(f"  one run of {HOLD_S + DURATION_S:g} simulated s in a worker's code path: stepping {step_s:.2f} s, fixed "
          f"cost {start + stop:.2f} s (start {start:.2f} + stop {stop:.2f}) = {(start + stop) / step_s:.2f} x the "
          f"stepping time (target 0.5); metrics and clean-up after them {after:.2f} s")
    print(f"  the local cluster here: {n} worker{'s' if n > 1 else ''} (one per two cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
