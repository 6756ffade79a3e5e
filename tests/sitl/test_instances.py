"""One stack per instance, with real processes on loopback: a second `vtav sitl` on a busy instance is refused
before it starts anything (the first flies on untouched), a busy zenoh port is refused and `--zenoh off` runs
without it, a simulator port is exclusive, and a simulator that dies is reported with how it died."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocols.addresses import Instance
from tests.sitl.peers import free_udp_port
from vtav.runner.sitl import busy_port, port_free

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
ENV = dict(os.environ, PYTHONUNBUFFERED="1")
STATUS = re.compile(r"^(\w+)\s+t=\s*([-\d.]+) s roll=", re.M)  # the runner's status line (not a tty)

# instances no other test uses (tests/sitl/test_sitl_main.py uses 37)
BUSY_INSTANCE = 7
ZENOH_INSTANCE = 8
KILL_INSTANCE = 9
SIM_INSTANCE = 10


def _require_free(inst: Instance) -> None:
    """A test that needs an instance's ports fails clearly (it skips nothing) when something holds them."""
    busy = busy_port(inst, None)
    assert busy is None, f"{busy[0]} port {busy[2]} of instance {inst.index} is held by another process on this " \
                         f"machine; this test needs it free"


def _sitl_cmd(instance: int, log_dir: Path, *args: str) -> list[str]:
    return [PY, "-m", "vtav.cli", "sitl", "--instance", str(instance), "--log-dir", str(log_dir), *args]


def _pid_running(pid: int, what: str) -> bool:
    """Whether ``pid`` is a live (not zombie) process whose command line contains ``what``."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state != "Z" and what in cmdline


class Sitl:
    """A `vtav sitl` running in the background, its output in a file; ``stop`` ends it and what it started."""

    def __init__(self, tmp_path: Path, instance: int, *args: str) -> None:
        self.log_dir = tmp_path / f"sitl-{instance}"
        self.out_path = tmp_path / f"sitl-{instance}.out"
        self._out = open(self.out_path, "w")
        self.proc = subprocess.Popen(_sitl_cmd(instance, self.log_dir, *args), stdout=self._out,
                                     stderr=subprocess.STDOUT, env=ENV, cwd=REPO, text=True)
        self.kids: dict[str, int] = {}

    def text(self) -> str:
        return self.out_path.read_text(errors="replace")

    def flight_times(self, text: str | None = None) -> list[float]:
        return [float(t) for ph, t in STATUS.findall(self.text() if text is None else text) if ph == "flight"]

    def wait_flight(self, after: float = -1.0, timeout_s: float = 60.0) -> float:
        """Wait for a flight status line later than ``after`` s of flight; returns its time."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"vtav sitl ended (code {self.proc.returncode}):\n{self.text()[-3000:]}"
            times = [t for t in self.flight_times() if t > after]
            if times:
                return times[-1]
            time.sleep(0.2)
        raise AssertionError(f"no flight status after t={after:g} s within {timeout_s:g} s:\n{self.text()[-3000:]}")

    def children(self) -> dict[str, int]:
        """The pids of the runner's simulator and autopilot (found in /proc by parent and command line)."""
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
                if ppid != self.proc.pid:
                    continue
                cmdline = (stat.parent / "cmdline").read_bytes().split(b"\0")
            except (OSError, IndexError, ValueError):
                continue
            for name in ("simulator", "autopilot"):
                if b"-m" in cmdline and name.encode() in cmdline:
                    self.kids[name] = int(stat.parent.name)
        return dict(self.kids)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # the runner stops both, as on Ctrl-C
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        for name, pid in self.kids.items():  # anything the runner left behind
            if _pid_running(pid, name):
                os.kill(pid, signal.SIGKILL)
        self._out.close()


def test_a_second_stack_on_a_busy_instance_is_refused_and_the_first_flies_on(tmp_path):
    inst = Instance(BUSY_INSTANCE)
    _require_free(inst)
    first = Sitl(tmp_path, inst.index, "--duration", "0")
    try:
        first.wait_flight()
        first.children()
        sim_log = first.log_dir / "simulator.log"
        log_before = sim_log.read_text()
        # the mistake: the same instance again, and (as by default) the same log folder
        p = subprocess.run(_sitl_cmd(inst.index, first.log_dir), capture_output=True, text=True, timeout=60,
                           env=ENV, cwd=REPO)
        said = p.stdout + p.stderr
        assert p.returncode == 2, said
        assert f"UDP port {inst.sim_port}" in p.stderr and f"instance {inst.index}" in p.stderr, said
        m = re.search(r"--instance (\d+) \(the first free one\)", p.stderr)
        assert m, said
        suggested = int(m.group(1))
        assert suggested != inst.index and busy_port(Instance(suggested), None) is None, said
        assert "vtav sitl: scenario" not in p.stdout and "Traceback" not in said  # refused before starting
        t_refused = first.flight_times()[-1]
        text_refused = first.text()
        first.wait_flight(after=t_refused + 3.0, timeout_s=30)  # longer than the 2.6 s the intruder once lived
        text = first.text()
        phases = [ph for ph, _ in STATUS.findall(text[len(text_refused):])]
        assert phases and set(phases) == {"flight"}, text[len(text_refused):]
        assert "new autopilot session" not in text and "back in the hold phase" not in text, text[-3000:]
        assert sim_log.read_text().startswith(log_before)  # its log was not truncated by the second
        assert first.proc.poll() is None
    finally:
        first.stop()
    assert first.proc.returncode == 0, first.text()[-3000:]


def test_a_busy_zenoh_port_is_refused_and_zenoh_off_runs_without_it(tmp_path):
    inst = Instance(ZENOH_INSTANCE)
    _require_free(inst)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as listener:  # someone else's zenoh peer
        listener.bind(("127.0.0.1", inst.zenoh_port))
        listener.listen()
        assert port_free("UDP", "127.0.0.1", inst.sim_port)
        p = subprocess.run(_sitl_cmd(inst.index, tmp_path / "refused", "--duration", "2"), capture_output=True,
                           text=True, timeout=60, env=ENV, cwd=REPO)
        said = p.stdout + p.stderr
        assert p.returncode == 2, said
        assert f"TCP port {inst.zenoh_port} (the zenoh listener of instance {inst.index})" in p.stderr, said
        assert "--zenoh off" in p.stderr and "--instance" in p.stderr, said
        assert not (tmp_path / "refused").exists()  # nothing started, nothing written
        p = subprocess.run(_sitl_cmd(inst.index, tmp_path / "off", "--duration", "2", "--zenoh", "off"),
                           capture_output=True, text=True, timeout=120, env=ENV, cwd=REPO)
        said = p.stdout + p.stderr
        assert p.returncode == 0, said
        assert "flight t=" in p.stdout and "vtav sitl: done" in p.stdout, said
        assert "zenoh: off" in p.stdout and "zenoh: vehicle" not in p.stdout, said  # no zenoh node at all


def test_the_autopilot_with_zenoh_required_exits_when_its_listener_cannot_open(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        endpoint = f"tcp/127.0.0.1:{listener.getsockname()[1]}"
        p = subprocess.run([PY, "-m", "autopilot", "--scenario", "hover", "--mode", "realtime", "--connect",
                            f"udpout:127.0.0.1:{free_udp_port()}", "--gcs-link", "off", "--zenoh", endpoint,
                            "--zenoh-required", "--log-dir", str(tmp_path)],
                           capture_output=True, text=True, timeout=60, env=ENV, cwd=REPO)
    said = p.stdout + p.stderr
    assert p.returncode == 2, said
    assert "the zenoh interface is required" in p.stderr and endpoint in p.stderr, said
    assert "--zenoh off" in p.stderr and "Traceback" not in said, said


def test_a_killed_simulator_is_reported_and_the_autopilot_stopped(tmp_path):
    inst = Instance(KILL_INSTANCE)
    _require_free(inst)
    st = Sitl(tmp_path, inst.index, "--duration", "0")
    try:
        st.wait_flight()
        kids = st.children()
        assert set(kids) == {"simulator", "autopilot"}, kids
        os.kill(kids["simulator"], signal.SIGKILL)
        rc = st.proc.wait(timeout=30)
        text = st.text()
        assert rc == 128 + signal.SIGKILL, text[-3000:]
        assert f"the simulator was killed by SIGKILL; see {st.log_dir / 'simulator.log'}" in text, text[-3000:]
        assert "vtav sitl: done" not in text
        assert not _pid_running(kids["autopilot"], "autopilot"), "the autopilot was left running"
    finally:
        st.stop()


def test_the_simulator_refuses_a_port_that_is_bound(tmp_path):
    for reuse in (False, True):  # a socket with SO_REUSEADDR (as the simulator's own once was) holds it too
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
            if reuse:
                holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            holder.bind(("127.0.0.1", 0))
            port = holder.getsockname()[1]
            p = subprocess.run([PY, "-m", "simulator", "--scenario", "hover", "--mode", "realtime", "--duration",
                                "0", "--listen", f"udpin:127.0.0.1:{port}", "--wait", "5", "--log-dir",
                                str(tmp_path)], capture_output=True, text=True, timeout=60, env=ENV, cwd=REPO)
        said = p.stdout + p.stderr
        assert p.returncode == 2, said
        assert f"vtav sim: UDP port {port} is in use" in p.stderr and "--listen" in p.stderr, said
        assert "Traceback" not in said and "waiting for an autopilot" not in said, said


def test_the_simulator_of_a_busy_instance_names_the_instance(tmp_path):
    inst = Instance(SIM_INSTANCE)
    _require_free(inst)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", inst.sim_port))
        p = subprocess.run([PY, "-m", "simulator", "--scenario", "hover", "--mode", "realtime", "--duration", "0",
                            "--instance", str(inst.index), "--wait", "5"],
                           capture_output=True, text=True, timeout=60, env=ENV, cwd=REPO)
    said = p.stdout + p.stderr
    assert p.returncode == 2, said
    assert f"UDP port {inst.sim_port} is in use (another stack on instance {inst.index}?)" in p.stderr, said
    assert "--instance N" in p.stderr and "Traceback" not in said, said
