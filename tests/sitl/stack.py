"""A `vtav sitl` for SITL tests: the real runner on an instance of its own, its zenoh listener and its
MAVLink GCS link on free loopback ports, its output in a file; the ground station reached through the
`vtav gcs` CLI or `gcs.client.Client`. Every wait is bounded and says what it saw when it fails."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from protocols.addresses import Instance

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free loopback port of ``kind`` (SOCK_STREAM for zenoh, SOCK_DGRAM for MAVLink)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Sitl:
    """`vtav sitl --instance INSTANCE ARGS...` with logs in ``log_dir``; stop it with :meth:`stop`. With
    ``secure``: `--secure` on a TLS listener, reached with the credentials it makes in ``log_dir/secrets``.
    With ``lockstep``: `--lockstep`, paced at real time, for the tests of what a ground station sees and
    commands, whose flight must not depend on how busy the host is (the real-time tests fly without it)."""

    def __init__(self, log_dir: Path, instance: int, *args: str, secure: bool = False,
                 lockstep: bool = False) -> None:
        self.instance, self.log_dir = instance, log_dir
        self.secrets = log_dir / "secrets" if secure else None
        self.vehicle = f"v{instance}"
        self.system = Instance(instance).system_id
        self.endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
        self.gcs_port = free_port(socket.SOCK_DGRAM)
        self.out_path = log_dir / f"sitl-{time.monotonic_ns()}.out"
        self._out = open(self.out_path, "w")
        self.proc = subprocess.Popen(
            [PY, "-m", "vtav.cli", "sitl", *(["--secure"] if secure else []), *(["--lockstep"] if lockstep else []),
             "--instance", str(instance),
             "--log-dir", str(log_dir), "--zenoh", self.endpoint, "--gcs-link", f"udpout:127.0.0.1:{self.gcs_port}",
             *args],
            stdout=self._out, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"), cwd=REPO)

    def output(self) -> str:
        return self.out_path.read_text(errors="replace")[-5000:]

    def gcs(self, *args: str, timeout: float = 60.0, role: str = "operator") -> subprocess.CompletedProcess:
        """`vtav gcs --connect ENDPOINT --vehicle ID --timeout 5 ARGS...` (secure: with ``role``'s credential),
        its output captured."""
        cred = ["--secrets", str(self.secrets), "--role", role] if self.secrets else []
        return subprocess.run([PY, "-m", "vtav.cli", "gcs", *cred, "--connect", self.endpoint, "--vehicle",
                               self.vehicle, "--timeout", "5", *args],
                              capture_output=True, text=True, timeout=timeout, cwd=REPO)

    def client(self, timeout: float = 5.0, role: str = "operator"):
        from gcs.client import Client

        cred = {"secrets": self.secrets, "role": role} if self.secrets else {}
        return Client(self.endpoint, vehicle=self.vehicle, timeout=timeout, **cred)

    def status(self) -> dict:
        with self.client(timeout=3.0) as c:
            return c.status()

    def telemetry(self, n: int) -> list[dict]:
        with self.client(timeout=3.0) as c:
            return list(c.telemetry(count=n))

    def wait(self, what: str, cond, timeout: float) -> dict:
        """Poll the status until ``cond(status)``; fail with the last status and the output."""
        deadline = time.monotonic() + timeout
        st = c = None
        try:
            while time.monotonic() < deadline:
                assert self.proc.poll() is None, f"vtav sitl exited:\n{self.output()}"
                try:
                    c = c or self.client(timeout=1.0)  # (a secure stack makes its secrets as it starts)
                    st = c.status()
                    if cond(st):
                        return st
                except Exception as e:  # not up yet
                    st = st or e
                time.sleep(0.2)
        finally:
            if c is not None:
                c.close()
        raise AssertionError(f"{what}: not within {timeout:g} s; last status {st}\n{self.output()}")

    def wait_armed(self, timeout: float = 60.0) -> dict:
        return self.wait("armed", lambda st: st["armed"], timeout)

    def stop(self) -> int:
        """SIGINT, as a user's Ctrl-C; killed if it has not stopped after 30 s. Returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self._out.close()
        return self.proc.returncode
