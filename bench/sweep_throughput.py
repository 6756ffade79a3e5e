"""`make bench`: the throughput of campaigns (``vtav sweep``), measured in the same run.

- runs per minute of a 16-run sweep (the unmodeled case, both controllers, 2.2 simulated seconds each) with one
  worker, and with the local cluster as ``vtav sweep run`` sizes it (and with two workers when that is one);
- the parallel efficiency: runs per minute with N workers / (N x runs per minute with one); where the runs'
  processes outnumber the cores, the lockstep processes do not busy-poll (``VTAV_LOCKSTEP_SPIN_S`` = 0, as
  ``vtav sweep`` sets it then), and the same campaign is also flown with the 1 ms busy-poll, for what it costs;
- the fixed cost of a run as a ratio to its stepping time: the stepping time per simulated second is the slope
  between a short and a long run of the same point; the rest of the runner's wall time is the start (processes
  up to the first step) and the stop; after it come the metrics and the clean-up of the task.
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


def stepping(repeat: int) -> tuple[float, float, float]:
    """(stepping time per simulated second, the runner's wall minus stepping, after the runner) from the same
    point run short and long, in the worker's code path; medians of ``repeat``."""
    doc = sweep_doc(1)
    doc["axes"] = {"simulator.actuators.lag_rad_s": [2.0]}
    doc["controllers"] = ["sac"]
    slopes, fixed, after = [], [], []
    for _ in range(repeat):
        walls = {}
        for d in (DURATION_S, 4 * DURATION_S):
            doc["set"]["run.duration_s"] = d
            (p,) = points.resolve(spec.parse(doc, "bench"))
            row = run_point(p.task())
            if row["error"] is not None:
                raise SystemExit(f"bench sweep_throughput: the run failed: {row['error']}")
            walls[d] = row
        slope = (walls[4 * DURATION_S]["run_wall_s"] - walls[DURATION_S]["run_wall_s"]) / (3 * DURATION_S)
        short = walls[DURATION_S]
        slopes.append(slope)
        fixed.append(short["run_wall_s"] - slope * (HOLD_S + DURATION_S))
        after.append(short["wall_time_s"] - short["run_wall_s"])
    return statistics.median(slopes), statistics.median(fixed), statistics.median(after)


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
    slope, fixed, after = stepping(args.repeat)
    step_s = slope * (HOLD_S + DURATION_S)
    print(f"  one run of {HOLD_S + DURATION_S:g} simulated s: stepping {step_s:.2f} s "
          f"({slope:.3f} ms per step at 1 kHz), fixed cost {fixed + after:.2f} s = "
          f"{(fixed + after) / step_s:.2f} x the stepping time")
    print(f"    start and stop of the processes {fixed:.2f} s ({fixed / step_s:.2f} x), metrics and clean-up "
          f"after them {after:.2f} s ({after / step_s:.2f} x)")
    print(f"  the local cluster here: {n} worker{'s' if n > 1 else ''} (one per two cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
