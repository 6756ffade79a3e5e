"""Fixtures of the compose tests: a running dockerd, the image built offline, a compose project.

Everything here runs only when a test of tests/compose is selected (`make test-docker`); collecting the
folder (as `make test` does, with -m "not docker") starts nothing.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROJECT = os.environ.get("VTAV_TEST_PROJECT", "vtav-sitl-test")
IMAGE = os.environ.get("VTAV_TEST_IMAGE", "vtav-sitl:offline")
BASE = os.environ.get("VTAV_BASE_IMAGE", "vtav-base:bookworm")
# docker-compose 1.29 (Debian's) unless told otherwise, e.g. VTAV_COMPOSE="docker compose" for v2
COMPOSE = shlex.split(os.environ.get("VTAV_COMPOSE", "docker-compose"))
FILES = ["-f", "docker-compose.yml", "-f", "docker-compose.offline.yml"]
MULTI = FILES + ["-f", "docker-compose.multi.yml"]


def say(config, text: str) -> None:
    """A line on the terminal even while pytest captures output (timings, progress)."""
    tr = config.pluginmanager.get_plugin("terminalreporter")
    cap = config.pluginmanager.get_plugin("capturemanager")
    if tr is None or cap is None:
        print(f"[compose] {text}", file=sys.stderr)
        return
    with cap.global_and_fixture_disabled():
        tr.write_line(f"[compose] {text}")


def run(cmd, *, timeout: float, check: bool = True, env=None, **kw) -> subprocess.CompletedProcess:
    """A command with a bounded time; its output in the failure message."""
    try:
        p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout, **kw)
    except subprocess.TimeoutExpired as e:
        raise AssertionError(f"{shlex.join(map(str, cmd))}: no end within {timeout:g} s\n"
                             f"stdout: {e.stdout}\nstderr: {e.stderr}") from None
    if check and p.returncode != 0:
        raise AssertionError(f"{shlex.join(map(str, cmd))}: exit {p.returncode}\nstdout: {p.stdout[-4000:]}\n"
                             f"stderr: {p.stderr[-4000:]}")
    return p


def docker_ok() -> bool:
    try:
        return subprocess.run(["docker", "info"], capture_output=True, timeout=20).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.fixture(scope="session")
def dockerd(request):
    """dockerd, started here if it is not running (needs root); left running afterwards."""
    if shutil.which("docker") is None:
        pytest.fail("the docker CLI is missing: apt-get install -y docker.io docker-compose debootstrap "
                    "(or run .ci/docker-setup.sh)")
    if not docker_ok():
        if os.geteuid() != 0 or shutil.which("dockerd") is None:
            pytest.fail("dockerd is not running, and this test can start it only as root with dockerd installed")
        log = open("/var/log/dockerd.log", "ab")
        subprocess.Popen(["dockerd"], stdout=log, stderr=log, stdin=subprocess.DEVNULL, start_new_session=True)
        say(request.config, "started dockerd (log /var/log/dockerd.log)")
        deadline = time.monotonic() + 60
        while not docker_ok():
            if time.monotonic() > deadline:
                pytest.fail("dockerd did not answer within 60 s; see /var/log/dockerd.log")
            time.sleep(1)
    if shutil.which(COMPOSE[0]) is None:
        pytest.fail(f"{COMPOSE[0]} is missing: apt-get install -y docker-compose")


@pytest.fixture(scope="session")
def image(dockerd, request):
    """The image, built with no registry and no network (docker/build-offline.sh; its caches make a
    second run take seconds)."""
    t0 = time.monotonic()
    p = run(["bash", "docker/build-offline.sh", IMAGE], timeout=1500)
    for line in p.stderr.splitlines():
        if line.startswith("[build-offline]"):
            say(request.config, line)
    say(request.config, f"image {IMAGE} ready in {time.monotonic() - t0:.0f} s")
    return IMAGE


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Stack:
    """One compose project (`-p PROJECT`) with the test's environment; helpers to drive it."""

    def __init__(self, config, tmp: Path) -> None:
        self.config = config
        self.tmp = tmp
        self.operator: Path | None = None  # the operator credential, copied from the stack (copy_credential)
        self.zenoh_port = int(os.environ.get("VTAV_TEST_ZENOH_PORT") or free_port(socket.SOCK_STREAM))
        self.zenoh_port_1 = free_port(socket.SOCK_STREAM)
        self.mavlink_port = free_port(socket.SOCK_DGRAM)
        env = {k: v for k, v in os.environ.items() if not k.startswith(("VTAV_", "COMPOSE_"))}
        env.update({
            "COMPOSE_PROJECT_NAME": PROJECT,
            "VTAV_IMAGE": IMAGE,
            "VTAV_BASE_IMAGE": BASE,
            "VTAV_ZENOH_PORT": str(self.zenoh_port),
            "VTAV_ZENOH_PORT_1": str(self.zenoh_port_1),
            # MAVLink to this machine, on a port of the test's own (QGroundControl would listen on 14550)
            "VTAV_GCS_LINK": f"udpout:host.docker.internal:{self.mavlink_port}",
            "VTAV_GCS_LINK_1": "off",
        })
        self.env = env
        self.kp_set = False  # what the tests did, for the last one's checks of the volume
        self.crashed = False

    def compose(self, *args, files=None, timeout: float = 120, check: bool = True):
        return run([*COMPOSE, "-p", PROJECT, *(files or FILES), *args], timeout=timeout, check=check, env=self.env)

    def container(self, service: str, files=None) -> str:
        cid = self.compose("ps", "-q", service, files=files, timeout=30).stdout.strip()
        assert cid, f"no container of service {service}"
        return cid.splitlines()[0]

    def inspect(self, cid: str) -> dict:
        return json.loads(run(["docker", "inspect", cid], timeout=30).stdout)[0]

    def wait_healthy(self, service: str, timeout: float = 120, files=None, restarts: int | None = None) -> dict:
        """Until the service's container is running and healthy (and, if given, has restarted that often)."""
        deadline = time.monotonic() + timeout
        info = {}
        while time.monotonic() < deadline:
            try:
                info = self.inspect(self.container(service, files=files))
            except AssertionError:
                time.sleep(1)
                continue
            st = info["State"]
            if (st.get("Running") and (st.get("Health") or {}).get("Status") == "healthy"
                    and (restarts is None or info.get("RestartCount", 0) >= restarts)):
                return info
            time.sleep(1)
        logs = self.compose("logs", "--tail", "40", files=files, timeout=30, check=False)
        health = (info.get("State") or {}).get("Health")
        raise AssertionError(f"{service} not healthy within {timeout:g} s; state {info.get('State')}\n"
                             f"health {health}\nlogs:\n{logs.stdout[-6000:]}")

    def copy_credential(self, role: str = "operator") -> Path:
        """One role's credential copied out of the stack as docs/docker.md says (`docker cp` from the autopilot's
        container, modes kept), into a new folder of the test's; the operator's becomes the host's default."""
        dest = self.tmp / f"{role}-{len(list(self.tmp.iterdir()))}"
        run(["docker", "cp", f"{self.container('autopilot')}:/secrets/{role}", str(dest)], timeout=30)
        if role == "operator":
            self.operator = dest
        return dest

    def gcs_host(self, *args, port: int | None = None, connect: str | None = None, timeout: float = 60,
                 check: bool = True, secrets: Path | None = None):
        """`vtav gcs ...` of the host's environment with the operator credential (or ``secrets``), connected over
        TLS to the published zenoh port (or ``connect``)."""
        exe = Path(sys.executable).with_name("vtav")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "vtav.cli"]
        ep = connect or f"tls/127.0.0.1:{port or self.zenoh_port}"
        cred = secrets or self.operator or self.copy_credential()
        return run([*cmd, "gcs", "--secrets", str(cred), *args, "--connect", ep], timeout=timeout, check=check)

    def gcs_container(self, *args, files=None, extra=(), timeout: float = 120, check: bool = True):
        """`docker compose run --rm -T gcs ...`: the gcs CLI in a container of the stack's network."""
        return self.compose("run", "--rm", "-T", *extra, "gcs", *args, files=files, timeout=timeout, check=check)

    def down(self, timeout: float = 120, volumes: bool = False):
        args = ["down", "--remove-orphans", "--timeout", "10"] + (["--volumes"] if volumes else [])
        return self.compose(*args, files=MULTI, timeout=timeout, check=False)

    def leftovers(self) -> list[str]:
        out = run(["docker", "ps", "-a", "--filter", f"label=com.docker.compose.project={PROJECT}",
                   "--format", "{{.Names}} {{.Status}}"], timeout=30).stdout
        return [x for x in out.splitlines() if x.strip()]


@pytest.fixture(scope="module")
def stack(image, request, tmp_path_factory):
    """The stack up (its secrets made, simulator + autopilot, offline image), healthy; everything removed at
    the end."""
    s = Stack(request.config, tmp_path_factory.mktemp("compose-credentials"))
    s.down(volumes=True)  # what an aborted earlier run may have left
    t0 = time.monotonic()
    s.compose("up", "-d", timeout=180)
    s.wait_healthy("simulator", timeout=120)
    s.wait_healthy("autopilot", timeout=120)
    say(request.config, f"stack up and healthy in {time.monotonic() - t0:.0f} s (zenoh on 127.0.0.1:"
                        f"{s.zenoh_port}, MAVLink to host port {s.mavlink_port})")
    yield s
    s.down(volumes=True)
