"""Round trips of a ground station in an open zenoh session, plain against secure, through `vtav sitl`.

``python -m bench.zenoh_roundtrip [--count 200] [--rounds 2] [--instance 29]``: runs the hover stack in real
time, plain (``tcp/``) and with ``--secure`` (TLS with client certificates, user/password, access control)
in turn, ``--rounds`` times each (plain, secure, plain, secure: a change of the host's load falls on both),
and with one open `gcs.client.Client` each times ``--count`` parameter sets whose binding was made before
(``SAC_KP`` between two values, acknowledged at a control-step boundary), setpoints (likewise) and status
queries (answered at once), and a quarter as many sets of a new value each (the binding made for the set:
its stability limits searched in the autopilot's child process). Prints p50 and p99 of each, the median of
the rounds, the targets (issue 27: a set at most 5 ms at p99, a setpoint and a status 2 ms), and the ratio
secure / plain of the same run. The first requests of a session are left out (routes and the parameter's
metadata are fetched then).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WARMUP = 10
TARGET_P99_MS = {"param set": 5.0, "setpoint": 2.0, "status": 2.0}


def _free(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


def one(secure: bool, instance: int, count: int) -> dict[str, list[float]]:
    """Start the stack, time the round trips in one session, stop it; seconds per request by kind."""
    from gcs.client import Client, GcsError
    from plumbing.zenoh_security import SecretsError

    with tempfile.TemporaryDirectory() as d:
        log = Path(d)
        endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{_free(socket.SOCK_STREAM)}"
        cmd = [sys.executable, "-m", "vtav.cli", "sitl", "--instance", str(instance), "--log-dir", str(log),
               "--zenoh", endpoint, "--gcs-link", f"udpout:127.0.0.1:{_free(socket.SOCK_DGRAM)}"]
        if secure:
            cmd.append("--secure")
        with open(log / "sitl.out", "w") as out:
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=REPO,
                                    env=dict(os.environ, PYTHONUNBUFFERED="1"))
            try:
                kw = {"secrets": log / "secrets"} if secure else {}
                deadline = time.monotonic() + 60
                while True:
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise RuntimeError(f"the stack did not come up:\n{(log / 'sitl.out').read_text()[-3000:]}")
                    try:
                        with Client(endpoint, vehicle=f"v{instance}", timeout=1.0, **kw) as c:
                            if c.status()["armed"]:
                                break
                    except (GcsError, SecretsError, OSError):
                        pass
                    time.sleep(0.25)
                with Client(endpoint, vehicle=f"v{instance}", timeout=3.0, **kw) as c:
                    ops = {"param set": lambda i: c.set_param("SAC_KP", 5.0 + 0.01 * (i % 2)),
                           "setpoint": lambda i: c.setpoint(roll_rad=0.0, pitch_rad=0.0),
                           "status": lambda i: c.status()}
                    times: dict[str, list[float]] = {k: [] for k in ops}
                    for i in range(WARMUP + count):
                        for name, op in ops.items():
                            t0 = time.perf_counter()
                            op(i)
                            if i >= WARMUP:
                                times[name].append(time.perf_counter() - t0)
                    times["new value"] = []  # never bound before: the set waits for its binding
                    for i in range(max(4, count // 4)):
                        t0 = time.perf_counter()
                        c.set_param("SAC_KP", 4.0 + 0.001 * (i + 1) + (0.5 if secure else 0.0))
                        times["new value"].append(time.perf_counter() - t0)
                return times
            finally:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.zenoh_roundtrip", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=200, help="requests of each kind per stack")
    ap.add_argument("--rounds", type=int, default=2, help="stacks of each kind, alternated (median kept)")
    ap.add_argument("--instance", type=int, default=29)
    a = ap.parse_args(argv)
    runs: dict[bool, list[dict[str, list[float]]]] = {False: [], True: []}
    loads = []
    for r in range(a.rounds):
        for secure in (False, True):
            runs[secure].append(one(secure, a.instance, a.count))
            loads.append(os.getloadavg()[0])
            print(f"  round {r + 1}/{a.rounds} {'secure' if secure else 'plain'} done", flush=True)

    def med(secure: bool, name: str, q: float) -> float:
        return statistics.median(_pct(t[name], q) for t in runs[secure]) * 1e3

    print(f"zenoh round trips in an open session, {a.count} of each ({max(4, a.count // 4)} sets of a new value), "
          f"median of {a.rounds} rounds (ms; ratio secure / plain; load average {min(loads):.1f} to "
          f"{max(loads):.1f})")
    for name in runs[False][0]:
        p50p, p99p = med(False, name, 0.5), med(False, name, 0.99)
        p50s, p99s = med(True, name, 0.5), med(True, name, 0.99)
        target = TARGET_P99_MS.get(name)
        worst = max(p99p, p99s)
        verdict = "" if target is None else \
            f" | target p99 <= {target:g}: {'met' if worst <= target else f'{worst / target:.1f}x over'}"
        each = ", ".join(f"{_pct(t[name], 0.99) * 1e3:.1f}" for t in runs[False] + runs[True])
        print(f"  {name:10s} plain p50 {p50p:6.2f} p99 {p99p:6.2f} | secure p50 {p50s:6.2f} p99 {p99s:6.2f} | "
              f"ratio p50 {p50s / p50p:4.2f} p99 {p99s / p99p:4.2f}{verdict} (p99 of each round, plain then secure: "
              f"{each})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
