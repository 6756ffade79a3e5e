"""`make bench`: the throughput of campaigns (``vtav sweep``), measured in the same run.

- runs per minute of a 16-run sweep (the unmodeled case, both controllers, 2.2 simulated seconds each) with one
  worker, and with the local cluster as ``vtav sweep run`` sizes it (and with two workers when that is one),
  on a cluster already up whose workers have flown a run each (a worker's warm server starts with its first
  run): the rate a campaign keeps; its start-up (the cluster's start, the first runs) is printed beside it, a
  cost paid once per campaign (about 4 s here, against the 16 runs' 10 s, which it would otherwise swamp);
- the parallel efficiency: runs per minute with N workers / (N x runs per minute with one); where the runs'
  processes outnumber the cores, the lockstep processes do not busy-poll (``VTAV_LOCKSTEP_SPIN_S`` = 0, as
  ``vtav sweep`` sets it then), and the same campaign is also flown with each worker's runs pinned to a core of
  their own (``VTAV_RUN_CORE`` = 1) and with the 1 ms busy-poll, for what each choice gains;
  the configurations interleave over the rounds (``--rounds``), the medians are kept;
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

from plumbing.scheduling import LOCKSTEP_SPIN_S, PIN_ENV, SPIN_ENV
from vtav.sweep import points, results, spec
from vtav.sweep.engine import local_workers, run_campaign
from vtav.sweep.task import run_point

HOLD_S, DURATION_S = 0.2, 2.0


def sweep_doc(gammas: int = 4) -> dict:
    return {"scenario": "unmodeled", "estimator": "truth", "controllers": ["sac", "pid"],
            "set": {"simulator.hold_s": HOLD_S, "run.duration_s": DURATION_S},
            "axes": {"simulator.actuators.lag_rad_s": [2.0, 20.0],
                     "autopilot.params.SAC_GAMMA": [300.0 + 200.0 * i for i in range(gammas)]}}


def _campaign(runs, scheduler: str) -> tuple[float, list[dict]]:
    out = Path(tempfile.mkdtemp(prefix="vtav-bench-sweep-"))
    try:
        s = run_campaign(runs, out, scheduler=scheduler, live=False)
        rows = results.read(out).to_dict("records")
    finally:
        shutil.rmtree(out, ignore_errors=True)
    errors = [r["error"] for r in rows if isinstance(r["error"], str)]  # null: NaN or None
    if errors:
        raise SystemExit(f"bench sweep_throughput: {len(errors)} runs failed, first: {errors[0]}")
    return s.wall_s, rows


def campaign(workers: int, env: dict) -> tuple[float, list[dict], float, float]:
    """The 16-run sweep on a local cluster of ``workers`` made as ``vtav sweep`` makes it (its workers'
    environment, and ``env`` over it), once the cluster is up and each worker has flown its first runs (the
    warm server a worker keeps starts with its first run): its runs per minute and rows, and what came
    before it, the cluster's start and the warm-up campaign (seconds): a campaign's start-up, paid once."""
    import logging

    from distributed import LocalCluster

    from vtav.sweep.engine import worker_env

    t0 = time.monotonic()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, silence_logs=logging.ERROR, env={**worker_env(workers), **env})
    try:
        up = time.monotonic() - t0
        warm_doc = sweep_doc()
        warm_doc["axes"] = {"autopilot.params.SAC_GAMMA": [250.0 + i for i in range(workers)]}  # other keys
        warm_s, _ = _campaign(points.resolve(spec.parse(warm_doc, "bench")), cluster.scheduler_address)
        wall_s, rows = _campaign(points.resolve(spec.parse(sweep_doc(), "bench")), cluster.scheduler_address)
    finally:
        cluster.close()
    return len(rows) / wall_s * 60.0, rows, up, warm_s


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
    ap.add_argument("--repeat", type=int, default=3, help="runs for the fixed cost (median kept)")
    ap.add_argument("--rounds", type=int, default=2, help="rounds of the campaigns (medians kept)")
    args = ap.parse_args(argv)
    n = local_workers()
    sizes = sorted({1, n, 2 if n == 1 else n})
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    # the configurations, interleaved over the rounds: where two runs' processes outnumber the cores, the
    # campaign as vtav sweep flies it (no busy-poll), and the other ways, for what each choice gains: each
    # worker's runs pinned to a core of their own (VTAV_RUN_CORE=1), the busy-poll on
    configs = []
    for w in sizes:
        if w > 1 and 2 * w > cores:
            configs += [(w, "", {}), (w, "pinned to a core each", {PIN_ENV: "1"}),
                        (w, "with the 1 ms busy-poll", {SPIN_ENV: repr(LOCKSTEP_SPIN_S)})]
        else:
            configs.append((w, "", {}))
    print(f"bench sweep_throughput: a 16-run sweep with {', '.join(map(str, sizes))} workers, {args.rounds} "
          f"rounds ...", flush=True)
    rates: dict[tuple, list[float]] = {}
    for rnd in range(args.rounds):
        for w, name, env in configs:
            r, rows, up, warm_s = campaign(w, env)
            rates.setdefault((w, name), []).append(r)
            median_run = statistics.median(x["wall_time_s"] for x in rows)
            print(f"  round {rnd + 1}: {w} worker{'s' if w > 1 else ' '} {name:26s} {r:6.1f} runs/min "
                  f"(median run {median_run:.2f} s; before it: the cluster's start {up:.1f} s, {w} warm-up "
                  f"run{'s' if w > 1 else ''} {warm_s:.1f} s; load {os.getloadavg()[0]:.2f})", flush=True)
    one = statistics.median(rates[(1, "")])
    print(f"  medians of {args.rounds} rounds:")
    for (w, name), rs in rates.items():
        r = statistics.median(rs)
        eff = "" if w == 1 else (f", parallel efficiency {r / (w * one):.2f}"
                                 + (" (target 0.8: 1.6x)" if name == "" else ""))
        print(f"    {w} worker{'s' if w > 1 else ' '} {name:26s} {r:6.1f} runs/min{eff}", flush=True)
    start, step_s, stop, after = fixed_cost(args.repeat)
    print(f"  one run of {HOLD_S + DURATION_S:g} simulated s in a worker's code path: stepping {step_s:.2f} s, fixed "
          f"cost {start + stop:.2f} s (start {start:.2f} + stop {stop:.2f}) = {(start + stop) / step_s:.2f} x the "
          f"stepping time (target 0.5); metrics and clean-up after them {after:.2f} s")
    print(f"  the local cluster here: {n} worker{'s' if n > 1 else ''} (one per two cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
