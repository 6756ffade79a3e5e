"""Round trips of a ground station in an open zenoh session, plain against secure, through `vtav sitl`.

``python -m bench.zenoh_roundtrip [--count 200] [--instance 29]``: runs the hover stack in real time twice,
once plain (``tcp/``) and once with ``--secure`` (TLS with client certificates, user/password, access
control), and with one open `gcs.client.Client` each times ``--count`` parameter sets (acknowledged at a
control-step boundary), setpoints (likewise) and status queries (answered at once). Prints p50 and p99 of
each, and the ratio secure / plain of the same run. The first requests of a session are left out (routes
and the parameter's metadata are fetched then).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WARMUP = 10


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
    ap.add_argument("--instance", type=int, default=29)
    a = ap.parse_args(argv)
    plain = one(False, a.instance, a.count)
    secure = one(True, a.instance, a.count)
    print(f"zenoh round trips in an open session, {a.count} of each (ms; ratio secure / plain)")
    for name in plain:
        p50p, p99p = _pct(plain[name], 0.5) * 1e3, _pct(plain[name], 0.99) * 1e3
        p50s, p99s = _pct(secure[name], 0.5) * 1e3, _pct(secure[name], 0.99) * 1e3
        print(f"  {name:10s} plain p50 {p50p:6.2f} p99 {p99p:6.2f} | secure p50 {p50s:6.2f} p99 {p99s:6.2f} | "
              f"ratio p50 {p50s / p50p:4.2f} p99 {p99s / p99p:4.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
