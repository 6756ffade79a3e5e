"""`make bench`: lockstep throughput of the whole stack against the ceiling measured in the same run.

The ceiling is two minimal processes exchanging and decoding HIL_SENSOR / HIL_ACTUATOR_CONTROLS with
pymavlink over loopback, busy-polling. The stack runs a scenario in lockstep through the real runner;
its throughput is control cycles per wall second while stepping (from the autopilot's loop period).
The target is at least half of the ceiling."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from vtav.runner.run import RunSpec, free_udp_port, run


def ceiling(n: int) -> float:
    port = free_udp_port()
    ap = subprocess.Popen([sys.executable, "-m", "bench.ceiling_peer", "autopilot", str(port)])
    time.sleep(0.05)
    try:
        out = subprocess.run([sys.executable, "-m", "bench.ceiling_peer", "sim", str(port), str(n)],
                             capture_output=True, text=True, timeout=120, check=True)
    finally:
        try:
            ap.wait(timeout=5)
        except subprocess.TimeoutExpired:
            ap.kill()
            ap.wait()
    return float(out.stdout.strip())


def stack(scenario: str, estimator: str, duration: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        m = run(RunSpec(scenario, "sac", estimator, None, duration, 1, Path(d), progress=False))
        ap = json.loads((Path(d) / "autopilot.json").read_text())
    period = ap["loop"]["period_mean_s"]
    return {"cycles_per_s": 1.0 / period, "real_time_factor": 1.0 / period / m["control_rate_hz"],
            "compute_mean_us": ap["loop"]["compute_mean_us"], "outcome": m["outcome"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    ceil = max(ceiling(20000) for _ in range(a.repeat))
    print(f"ceiling (minimal pymavlink peers, busy-polling): {ceil:8.0f} round trips/s")
    ok = True
    for est in ("truth", "imu"):
        best = max((stack("nominal", est, a.duration) for _ in range(a.repeat)), key=lambda r: r["cycles_per_s"])
        ratio = best["cycles_per_s"] / ceil
        ok &= ratio >= 0.5
        print(f"stack, nominal sac/{est:5s}: {best['cycles_per_s']:8.0f} cycles/s = {best['real_time_factor']:5.2f}x "
              f"real time at 1 kHz; ratio to ceiling {ratio:4.2f} (target >= 0.50); autopilot compute "
              f"{best['compute_mean_us']:.1f} us/step")
    print("target met" if ok else "target NOT met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
