"""Loop jitter with zenoh telemetry at 200 Hz (and a GCS subscribed) against zenoh off, through the runner.

``python -m bench.telemetry_jitter [--scenario nominal] [--duration 5] [--repeat 2]``: each repeat runs
the scenario in lockstep twice, once with ``--zenoh off`` and once with the zenoh node on
(``TEL_RATE_HZ=200``) while a GCS client counts the samples it receives, and prints the loop's
``jitter_s`` and ``period_mean_s`` from each run's autopilot.json and their ratio (on / off).
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import tempfile
import threading
import time
from pathlib import Path

from vtav.runner.run import RunSpec, run


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one(scenario: str, duration: float, zenoh_on: bool) -> dict:
    """One lockstep run; returns the loop statistics (and the telemetry samples a GCS received)."""
    extra: tuple = ()
    endpoint = None
    if zenoh_on:
        endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
        extra = ("--zenoh", endpoint, "--param", "TEL_RATE_HZ=200", "--vehicle-id", "vbench")
    received = [0]
    stop = threading.Event()

    def count(_sample) -> None:
        received[0] += 1

    def gcs() -> None:  # subscribe as soon as the autopilot's node is up, count until the run ends
        from gcs.client import Client
        from protocols.zenoh_keys import telemetry_key

        with Client(endpoint, vehicle="vbench", timeout=1.0) as c:
            sub = c.session.declare_subscriber(telemetry_key("vbench"), count)
            stop.wait(duration * 20 + 60)
            sub.undeclare()

    t = threading.Thread(target=gcs, daemon=True) if zenoh_on else None
    if t:
        t.start()
    with tempfile.TemporaryDirectory() as d:
        t0 = time.monotonic()
        run(RunSpec(scenario, "sac", None, None, duration, 1, Path(d), progress=False, extra_ap_args=extra))
        wall = time.monotonic() - t0
        loop = json.loads((Path(d) / "autopilot.json").read_text())["loop"]
    stop.set()
    if t:
        t.join(5)
    return {"jitter_s": loop["jitter_s"], "period_s": loop["period_mean_s"], "late": loop["late_samples"],
            "cycles": loop["cycles"], "received": received[0] if zenoh_on else None, "wall_s": wall}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.telemetry_jitter", description=__doc__)
    ap.add_argument("--scenario", default="nominal")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds after release")
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args(argv)
    res = {"off": [], "on": []}
    for i in range(a.repeat):
        for key in ("off", "on"):
            r = one(a.scenario, a.duration, key == "on")
            res[key].append(r)
            got = f", GCS received {r['received']} samples" if r["received"] is not None else ""
            print(f"run {i + 1} zenoh {key:3s}: jitter {r['jitter_s'] * 1e6:8.1f} us, period "
                  f"{r['period_s'] * 1e6:8.1f} us, late {r['late']}, {r['cycles']} cycles{got}", flush=True)
    med = {k: {m: statistics.median(r[m] for r in v) for m in ("jitter_s", "period_s")}
           for k, v in res.items()}
    for m in ("jitter_s", "period_s"):
        off, on = med["off"][m], med["on"][m]
        print(f"median {m}: zenoh off {off * 1e6:.1f} us, telemetry at 200 Hz {on * 1e6:.1f} us, "
              f"ratio on/off {on / off:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
