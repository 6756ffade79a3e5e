"""The fixed cost of a run, started cold and started warm (issue 27, vtav/runner/warm.py), measured in the
same run: a hover of 2.2 s (after its hold) through the real runner (``vtav.runner.run.run``), its phases
timed as the run's metrics have them (``fixed_cost_s``, ``vtav/runner/run.py``):

- **start**: from ``run()`` called to the simulator's first sensor datagram (the lockstep's first step);
- **stepping**: from there to the end of the simulator's loop;
- **stop**: from there to ``run()`` having its metrics (both processes closed their logs and ended, the logs
  read back).

Cold: every run starts ``python -m simulator`` and ``python -m autopilot``; warm: the first run starts the
warm server (its own cost, printed apart), every run forks both from it. Medians of ``--repeat`` runs of
each, the rounds interleaved so that a change of the host's load falls on both, the 1-minute load average
beside them. The target (issue 27): the fixed cost (start + stop) at most 0.5 of the stepping time of a 2.2 s
run."""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from plumbing.scenarios import resolve_scenario
from simulator import config as simconfig
from vtav.runner import warm
from vtav.runner.run import RunSpec, run

DURATION_S = 2.2
FIRST, LAST = "autopilot connected", "completed:"
TARGET = 0.5  # fixed cost / stepping


def phases(out: Path) -> tuple[float, float, float]:
    """(start, stepping, stop) wall seconds of one hover run into ``out``, as the run's metrics give them
    (``fixed_cost_s``: the runner's clock against the simulator's marks of its first step and its loop's end)."""
    out.mkdir(parents=True, exist_ok=True)
    f = run(RunSpec("hover", duration_s=DURATION_S, out=out, progress=False, figure=False))["fixed_cost_s"]
    if f["stepping"] is None:
        raise SystemExit(f"bench warm_start: the run in {out} marked no step")
    return f["start"], f["stepping"], f["stop"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.warm_start", description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs of each (median kept)")
    args = ap.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="vtav-bench-warm-"))
    res: dict[str, list[tuple[float, float, float]]] = {"cold": [], "warm": []}
    loads = []
    print(f"bench warm_start: a hover of {DURATION_S:g} s (after its hold), {args.repeat} runs cold and warm ...",
          flush=True)
    warm.enable()
    try:
        t = time.monotonic()
        warm._server_for(dict(os.environ, PYTHONUNBUFFERED="1"))  # the runs' environment (run.py's)
        server_s = time.monotonic() - t
        for i in range(args.repeat):
            for mode in ("cold", "warm"):
                with _mode(mode):
                    res[mode].append(phases(root / f"{mode}{i}"))
                loads.append(os.getloadavg()[0])
    finally:
        warm.disable()
    shutil.rmtree(root, ignore_errors=True)
    hold = simconfig.load(resolve_scenario("hover")).hold_s
    for mode, rows in res.items():
        start, step, stop = (statistics.median(r[k] for r in rows) for k in range(3))
        step_22 = step * DURATION_S / (hold + DURATION_S)  # the stepping of 2.2 simulated s
        print(f"  {mode}: start {start:.2f} s, stepping {step:.2f} s ({hold:g} s hold + {DURATION_S:g} s), stop "
              f"{stop:.2f} s: fixed cost {start + stop:.2f} s = {(start + stop) / step_22:.2f} x the stepping of "
              f"{DURATION_S:g} s (target {TARGET:g})")
    print(f"  the warm server's own start (once per runner): {server_s:.2f} s; load average "
          f"{min(loads):.1f} to {max(loads):.1f} (1 min)")
    return 0


class _mode:
    """Warm starts on or off for the runs inside (the server stays up across both)."""

    def __init__(self, mode: str):
        self.mode = mode

    def __enter__(self):
        self.saved = warm._enabled
        warm._enabled = self.saved if self.mode == "warm" else 0

    def __exit__(self, *exc):
        warm._enabled = self.saved


if __name__ == "__main__":
    raise SystemExit(main())
