"""Runs that start warm (vtav/runner/warm.py): a process forked by the warm server keeps ``Popen``'s contract
(exit codes, a signal as a negative returncode, ``wait``'s timeout, the output in the file given, a crash's
traceback in it, nothing left once the runner is killed), and a run started warm gives the same logs, bit for
bit, as one started cold."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from protocols.columnlog import read_log
from tests.golden._runs import AP_KEPT, METRICS_VOLATILE, SIM_KEPT
from vtav.runner import processes, warm
from vtav.runner.run import RunSpec, run

pytestmark = pytest.mark.sitl

TARGET = '''
import os, signal, sys, time
what = sys.argv[1]
if what == "exit":
    sys.exit(int(sys.argv[2]))
if what == "crash":
    raise RuntimeError("boom in the child")
if what == "show":
    print("argv", sys.argv[1:], "cwd", os.getcwd(), "env", os.environ.get("WARM_TEST"))
    print("handlers", signal.getsignal(signal.SIGTERM) == signal.SIG_DFL,
          signal.getsignal(signal.SIGINT) is signal.default_int_handler)
    print("session leader", os.getsid(0) == os.getpid(), "threads", len(os.listdir("/proc/self/task")))
    print("to stderr", file=sys.stderr)
    sys.exit(0)
if what == "sleep":
    print("sleeping", flush=True)
    time.sleep(float(sys.argv[2]))
'''


@pytest.fixture(scope="module")
def server():
    s = warm.WarmServer(dict(os.environ))
    yield s
    s.close()


@pytest.fixture
def target(tmp_path):
    (tmp_path / "warm_target.py").write_text(textwrap.dedent(TARGET))
    return tmp_path


def _start(server, folder, *args, env=None):
    out = open(folder / "out.log", "w")
    try:
        return server.start("warm_target", list(args), dict(os.environ, **(env or {})), str(folder), out.fileno(),
                            out.fileno(), ["warm_target", *args])
    finally:
        out.close()  # the child has its own copy


def test_exit_codes_output_and_a_crash(server, target):
    assert _start(server, target, "exit", "0").wait(10) == 0
    assert _start(server, target, "exit", "3").wait(10) == 3
    p = _start(server, target, "show", "x", env={"WARM_TEST": "from-the-request", "PYTHONUNBUFFERED": "1"})
    assert p.wait(10) == 0
    text = (target / "out.log").read_text()
    assert f"argv ['show', 'x'] cwd {target} env from-the-request" in text
    assert "handlers True True" in text
    assert "session leader True threads 1" in text
    assert "to stderr" in text
    p = _start(server, target, "crash")
    assert p.wait(10) == 1
    text = (target / "out.log").read_text()
    assert "Traceback (most recent call last)" in text and "RuntimeError: boom in the child" in text


def test_signals_wait_timeout_and_stop_all(server, target):
    p = _start(server, target, "sleep", "30")
    assert p.pid > 0 and p.returncode is None and p.own_group
    with pytest.raises(subprocess.TimeoutExpired):
        p.wait(timeout=0.2)
    assert p.poll() is None
    p.terminate()
    assert p.wait(10) == -signal.SIGTERM
    p = _start(server, target, "sleep", "30")
    p.kill()
    assert p.wait(10) == -signal.SIGKILL
    p = _start(server, target, "sleep", "30")
    processes.stop_all([p], timeout_s=5)
    assert p.returncode == -signal.SIGTERM
    p.send_signal(signal.SIGTERM)  # ended: nothing is sent (nor raised)


RUNNER = '''
import os, sys, time
sys.path.insert(0, {target!r})
from vtav.runner import warm
s = warm.WarmServer(dict(os.environ))
out = open({log!r}, "w")
p = s.start("warm_target", ["sleep", "60"], dict(os.environ), {target!r}, out.fileno(), out.fileno(), [])
print(s.proc.pid, p.pid, flush=True)
time.sleep(60)
'''


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"  # a zombie no one reaped yet: dead
    except FileNotFoundError:
        return True


def test_a_killed_runner_leaves_no_child(target):
    code = RUNNER.format(target=str(target), log=str(target / "out.log"))
    runner = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                              cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    try:
        server_pid, child_pid = map(int, runner.stdout.readline().split())
        assert not _gone(child_pid)
    finally:
        runner.kill()
        runner.wait()
    t_end = time.monotonic() + 15
    while time.monotonic() < t_end and not (_gone(server_pid) and _gone(child_pid)):
        time.sleep(0.05)
    assert _gone(server_pid), "the warm server outlived its runner"
    assert _gone(child_pid), "the warm server's child outlived its runner"


def _same_bits(a, b, columns):
    assert len(a) == len(b)
    for c in columns:
        x, y = a[c].to_numpy(), b[c].to_numpy()
        assert x.dtype == y.dtype, c
        if x.dtype.kind in "fiub":
            assert np.array_equal(x.view(np.uint8), y.view(np.uint8)), f"column {c} differs"
        else:
            assert list(x) == list(y), f"column {c} differs"


def test_a_warm_run_is_the_cold_run_bit_for_bit(tmp_path, monkeypatch):
    def fly(name):
        out = tmp_path / name
        run(RunSpec("hover", duration_s=1.0, out=out, progress=False, figure=False))
        metrics = json.loads((out / "metrics.json").read_text())
        files = sorted(str(f.relative_to(out)) for f in out.rglob("*"))
        return read_log(out / "simulator"), read_log(out / "autopilot"), \
            {k: v for k, v in metrics.items() if k not in METRICS_VOLATILE}, files

    was = warm.active()
    with monkeypatch.context() as m:
        m.setattr(warm, "_enabled", 0)  # cold, whatever this process turned on before
        before = warm.started
        cold = fly("cold")
        assert warm.started == before
    with warm.warm_starts():
        hot = fly("warm")
    assert warm.started == before + 2, "the run did not start warm"
    assert warm.active() == was  # as it was before the ``with`` (on for the session under VTAV_WARM_STARTS=1)
    _same_bits(cold[0], hot[0], SIM_KEPT)
    _same_bits(cold[1], hot[1], AP_KEPT)
    assert cold[2] == hot[2]
    assert cold[3] == hot[3]  # the same files (none left unwritten by a process that ends without finalizing)


def test_what_the_server_cannot_take_starts_cold(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(warm, "_enabled", 1)
    monkeypatch.setattr(warm, "_server", None)
    monkeypatch.setattr(warm, "_broken", None)
    sim = [sys.executable, "-m", "simulator", "--help"]
    assert warm.start([sys.executable, "-m", "gcs"], {}) is None  # not a module it serves
    assert warm.start(sim, {"stdout": subprocess.PIPE}) is None  # a pipe: not an fd it can be given (nor DEVNULL)
    assert warm.start(sim, {"stdin": subprocess.DEVNULL}) is None  # a keyword it does not know

    def refuse(env):
        raise warm.WarmError("no server here")

    monkeypatch.setattr(warm, "WarmServer", refuse)
    with open(tmp_path / "out.log", "w") as out:
        assert warm.start(sim, {"stdout": out}) is None
    assert "no server here" in capsys.readouterr().err
    assert warm._broken and warm.start(sim, {}) is None  # not tried again
    monkeypatch.setattr(processes, "_starter", warm.start)
    p = processes.start_in_group(sim, stdout=subprocess.DEVNULL)  # cold: a Popen
    assert isinstance(p, subprocess.Popen) and p.wait(60) == 0
