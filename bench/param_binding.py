"""`make bench`: what a parameter set costs the control loop's step.

A core flies in process on level samples (truth estimator, lockstep). Measured, as ratios to a plain step
in the same run:

- a step that applies a gain change whose binding was computed beforehand by ``submit`` (on the caller's
  thread, as zenoh and the MAVLink link do): the stability limit of K comes from the cache;
- a step that applies a gain change whose binding is computed at the step boundary (a cold cache): what
  the loop would pay without the warm-up.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from autopilot import config as apconfig
from autopilot.core import Autopilot, Sample
from autopilot.params import PARAMS, ParamStore
from plumbing.scenarios import resolve_scenario
from protocols import channels as ch


def make_core() -> tuple[Autopilot, list[int]]:
    cfg = apconfig.load(resolve_scenario("nominal"))
    store = ParamStore(PARAMS)
    store.apply_overrides(cfg.params)
    store.set("EST_MODE", 1)
    core = Autopilot(cfg, store, 1000.0, lockstep=True, say=lambda s: None)
    core.on_phase(ch.PHASE_FLIGHT, 0.0)
    return core, [1_000_000]


def step(core: Autopilot, clock: list[int]) -> float:
    clock[0] += 1000
    t = clock[0]
    core.on_truth(t * 1e-6, (0.01, -0.01, 0.0), (0.0, 0.0, 0.0))
    t0 = time.perf_counter()
    core.step(Sample(t, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81), (0.2, 0.0, 0.4), 10.0))
    dt = time.perf_counter() - t0
    core.after_reply()
    return dt


def measure(n: int) -> dict:
    core, clock = make_core()
    for _ in range(200):
        step(core, clock)
    plain, warm, cold = [], [], []
    for i in range(n):
        for _ in range(9):
            plain.append(step(core, clock))
        kp = 5.0 + 1e-3 * (i + 1)  # a new value each time: never cached before
        if i % 2 == 0:
            core.submit("param_set", name="SAC_KP", value=kp)  # warms the cache on this thread
            warm.append(step(core, clock))
        else:  # queued without the warm-up: the boundary computes the stability limit itself
            from autopilot.core import Pending

            core.bus.put(Pending("param_set", {"name": "SAC_KP", "value": kp}, "bench"))
            cold.append(step(core, clock))
    med = statistics.median
    return {"plain_us": med(plain) * 1e6, "warm_us": med(warm) * 1e6, "cold_us": med(cold) * 1e6}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sets", type=int, default=200, help="parameter sets measured (half warm, half cold)")
    a = ap.parse_args()
    r = measure(a.sets)
    print(f"step, plain:                         {r['plain_us']:8.1f} us (median)")
    print(f"step applying a set, binding cached: {r['warm_us']:8.1f} us = {r['warm_us'] / r['plain_us']:5.1f}x plain")
    print(f"step applying a set, binding cold:   {r['cold_us']:8.1f} us = {r['cold_us'] / r['plain_us']:5.1f}x plain "
          f"(what the warm-up in submit saves the loop)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
