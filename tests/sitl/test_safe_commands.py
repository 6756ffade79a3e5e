"""Safe commands through the real processes (`vtav sitl`, zenoh and the MAVLink GCS link): a change that
does not bind is refused and nothing is saved; every end of every declared range, set in flight, leaves
the autopilot answering; operator changes survive a restart over the scenario's values; saved entries that
cannot be used are set aside with the reason, and said so on every interface."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from autopilot.links.mavlink_gcs.link import SUBMIT_RATE_HZ
from autopilot.params import PARAMS
from autopilot.params.saved import FORMAT
from protocols.addresses import Instance
from tests.sitl import stack
from tests.sitl.mavlink_gcs import connect, wait_for, wait_text

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
M = mavutil.mavlink
INSTANCE = 23  # vtav sitl's instance for this module (simulator port 4560 + 23)
SYSTEM = Instance(INSTANCE).system_id


def param_set(c, name: str, value: float, ptype: int, timeout: float):
    c.mav.param_set_send(SYSTEM, 1, name.encode(), value, ptype)
    return wait_for(c, "PARAM_VALUE", lambda m: m.param_id == name, timeout)


class Sitl(stack.Sitl):
    """This module's `vtav sitl`: on INSTANCE."""

    def __init__(self, log_dir: Path, *args: str) -> None:
        super().__init__(log_dir, INSTANCE, *args, lockstep=True)


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    s = Sitl(tmp_path_factory.mktemp("safe-commands"))
    try:
        s.wait_armed()
        yield s
    finally:
        s.stop()


def test_a_gain_that_does_not_bind_is_refused_with_the_reason_and_not_saved(sitl):
    p = sitl.gcs(*"param set SAC_KP 0".split())
    assert p.returncode == 1, p.stdout + p.stderr
    said = p.stdout + p.stderr
    assert "refused" in said and "SAC_KP" in said and "bound of the adaptive gain" in said and "accepted" in said
    assert sitl.proc.poll() is None
    with sitl.client() as c:
        assert c.get_param("SAC_KP")["value"] == 5.0
        st = c.status()
        assert st["armed"] and st["commands_refused"] >= 1
    saved = sitl.log_dir / "params.json"
    assert not saved.exists() or "SAC_KP" not in json.loads(saved.read_text())["changes"]


def _restore(c, name: str, old) -> None:
    from gcs.client import Refused

    try:
        c.set_param(name, old, check=False)
    except Refused as e:  # only a value equal to the one in force can be refused on the way back
        assert c.get_param(name)["value"] == old, e


def test_every_end_of_every_range_set_in_flight_leaves_the_autopilot_answering(sitl):
    from gcs.client import GcsError, Refused

    gcs = connect(f"udpin:127.0.0.1:{sitl.gcs_port}")
    outcomes = {"zenoh": {"ok": 0, "refused": 0}, "mavlink": {"echo": 0}}
    try:
        with sitl.client(timeout=5.0) as c:
            for p in PARAMS:
                old = c.get_param(p.name)["value"]
                for value in (p.min, p.max):
                    try:
                        c.set_param(p.name, value, check=False)
                        outcomes["zenoh"]["ok"] += 1
                    except Refused:
                        outcomes["zenoh"]["refused"] += 1
                    try:
                        st = c.status()  # the autopilot answers after each
                    except GcsError as e:
                        raise AssertionError(f"no answer after {p.name} = {value}: {e}\n{sitl.output()}") from e
                    assert st["schema"] and sitl.proc.poll() is None
                    _restore(c, p.name, old)
                    ptype = M.MAV_PARAM_TYPE_INT32 if p.type == "int" else M.MAV_PARAM_TYPE_REAL32
                    applied = c.status()["commands_applied"]
                    time.sleep(1.0 / SUBMIT_RATE_HZ)  # within the link's budget (more is refused as too many)
                    echo = param_set(gcs, p.name, float(value), ptype, timeout=5.0)
                    assert echo is not None, f"no PARAM_VALUE after {p.name} = {value} over MAVLink"
                    deadline = time.monotonic() + 5.0
                    while c.status()["commands_applied"] <= applied:  # the set itself, not an earlier echo
                        assert time.monotonic() < deadline, f"{p.name} = {value} over MAVLink never applied"
                        time.sleep(0.01)
                    outcomes["mavlink"]["echo"] += 1
                    _restore(c, p.name, old)
                assert c.get_param(p.name)["value"] == old
            assert c.status()["schema"]
    finally:
        gcs.close()
    assert sitl.proc.poll() is None, sitl.output()
    log = (sitl.log_dir / "autopilot.log").read_text(errors="replace")
    assert "internal error" not in log and "Traceback" not in log  # refusals are reasons, not defects
    assert outcomes["mavlink"]["echo"] == 2 * len(PARAMS)
    assert outcomes["zenoh"]["ok"] > len(PARAMS) and outcomes["zenoh"]["refused"] >= 1  # both kinds happened


def test_operator_changes_survive_a_restart_and_a_restart_always_flies(sitl):
    assert sitl.gcs(*"param set SAC_DEADZONE 0.05".split()).returncode == 0  # a value the hover scenario sets
    assert sitl.gcs(*"controller pid".split()).returncode == 0
    assert sitl.stop() == 0, sitl.output()
    saved = json.loads((sitl.log_dir / "params.json").read_text())
    assert saved == {"format": FORMAT, "changes": {"SAC_DEADZONE": 0.05, "CTL_TYPE": 1}}
    again = Sitl(sitl.log_dir)
    try:
        again.wait_armed()
        with again.client() as c:
            assert c.get_param("SAC_DEADZONE")["value"] == 0.05  # not the scenario's 0.02
            assert c.status()["controller"] == "pid" and c.status()["param_notices"] == []
    finally:
        assert again.stop() == 0, again.output()
    # the start line names the law in force (the saved CTL_TYPE), not the scenario's
    started = (again.log_dir / "autopilot.log").read_text(errors="replace")  # the second run's
    assert "pid controller, " in started and "sac controller, " not in started, started[:2000]


def test_saved_entries_that_cannot_be_used_are_set_aside_and_said(tmp_path):
    saved = tmp_path / "params.json"
    saved.write_text(json.dumps({"format": FORMAT, "changes": {"SAC_GAMMA": 650.0, "SAC_KP": 0.0,
                                                                "CTL_RATE_HZ": 500.0, "NO_SUCH": 1}}))
    s = Sitl(tmp_path)
    gcs = connect(f"udpin:127.0.0.1:{s.gcs_port}", wait_s=30.0)
    try:
        assert wait_text(gcs, "set aside", timeout=10.0) is not None  # STATUSTEXT on the MAVLink link
        s.wait_armed()
        with s.client() as c:
            notices = c.status()["param_notices"]
            assert len(notices) == 3 and any("SAC_KP" in n for n in notices)
            assert c.get_param("SAC_GAMMA")["value"] == 650.0 and c.get_param("SAC_KP")["value"] == 5.0
    finally:
        gcs.close()
        assert s.stop() == 0, s.output()
    aside = json.loads((tmp_path / "params.json.rejected").read_text())
    assert {r["name"] for r in aside} == {"SAC_KP", "CTL_RATE_HZ", "NO_SUCH"} and all(r["reason"] for r in aside)
    assert json.loads(saved.read_text()) == {"format": FORMAT, "changes": {"SAC_GAMMA": 650.0}}
    assert "set aside" in (tmp_path / "autopilot.log").read_text()


def test_session_parameters_apply_to_the_session_only(tmp_path):
    """`--param` (and VTAV_PARAMS, which becomes --param) wins over the saved value and is never saved."""
    from tests.sitl.peers import ScriptedSimulator

    saved = tmp_path / "params.json"
    saved.write_text(json.dumps({"format": FORMAT, "changes": {"SAC_DEADZONE": 0.05}}))
    port, zport = stack.free_port(socket.SOCK_DGRAM), stack.free_port(socket.SOCK_STREAM)
    sim = ScriptedSimulator(port, steps=3000, lockstep=False)
    sim.start()
    ap = subprocess.Popen([PY, "-m", "autopilot", "--scenario", "hover", "--estimator", "truth", "--mode",
                           "realtime", "--connect", f"udpout:127.0.0.1:{port}", "--zenoh", f"tcp/127.0.0.1:{zport}",
                           "--vehicle-id", "vsession", "--gcs-link", "off", "--params-file", str(saved),
                           "--param", "SAC_DEADZONE=0.03"], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    from gcs.client import Client

    try:
        with Client(f"tcp/127.0.0.1:{zport}", vehicle="vsession", timeout=5.0) as c:
            deadline = time.monotonic() + 30
            while "vsession" not in c.vehicles(timeout=1.0):
                assert ap.poll() is None and time.monotonic() < deadline, "the autopilot did not come up"
            assert c.get_param("SAC_DEADZONE")["value"] == 0.03
            c.set_param("SAC_GAMMA", 800.0)
    finally:
        ap.terminate()
        ap.wait(timeout=20)
        sim.join(timeout=10)
    assert json.loads(saved.read_text())["changes"] == {"SAC_DEADZONE": 0.05, "SAC_GAMMA": 800.0}
