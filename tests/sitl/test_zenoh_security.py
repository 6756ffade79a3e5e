"""Zenoh security through the real processes: a `vtav sitl --secure` stack (instance 28) started here, real
zenoh sessions on loopback. Without credentials, or on plain TCP, nothing is seen and nothing is set; an
observer reads everything and zenoh's access control drops each of its writes before the vehicle sees it; an
operator sets, arms and flies through `vtav gcs`; a certificate of another CA and a wrong password are said
as such within the timeout. Behind `vtav router` (which makes its secrets) a `vtav sitl --secure --router`
stack (instance 29) is reached through the router, whose access control drops an observer's writes."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from plumbing import zenoh_security as sec
from plumbing.zenoh_session import open_session
from protocols import zenoh_keys as zk
from tests.sitl.stack import Sitl, free_port

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
INSTANCE = 28
ROUTED_INSTANCE = 29  # the stack behind a router
VID = f"v{INSTANCE}"
SET_KP = zk.param_request("set", "SAC_KP", 7.75)  # a valid set: only access control can keep it out


class SecureSitl(Sitl):
    """`vtav sitl --secure` on INSTANCE (tests/sitl/stack.py), its ground station timed and given any
    credential or environment."""

    def __init__(self, log_dir: Path) -> None:
        super().__init__(log_dir, INSTANCE, secure=True, lockstep=True)
        self.port = int(self.endpoint.rsplit(":", 1)[1])

    def client(self, role: str = "operator", timeout: float = 3.0):
        return super().client(timeout=timeout, role=role)

    def gcs(self, *args: str, env: dict | None = None,
            secrets: Path | None = None) -> tuple[subprocess.CompletedProcess, float]:
        """`vtav gcs` with the operator credential (unless ``secrets`` or ``env`` say otherwise), and its time."""
        pre = [] if env and "VTAV_ZENOH_SECRETS" in env else ["--secrets", str(secrets or self.secrets)]
        t0 = time.monotonic()
        r = subprocess.run([PY, "-m", "vtav.cli", "gcs", *pre, "--connect", self.endpoint, "--vehicle", VID, *args],
                           capture_output=True, text=True, timeout=60, cwd=REPO, env=dict(os.environ, **(env or {})))
        return r, time.monotonic() - t0


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = SecureSitl(tmp_path_factory.mktemp("zenoh-secure"))
    try:
        s.wait("armed and flying", lambda st: st["armed"] and st["phase"] == "flight", 60)
        yield s
    finally:
        s.stop()


def _writes_left_out(stack: SecureSitl, before: dict) -> None:
    """Nothing reached the vehicle: no value changed, no request was even refused by the node (access control
    dropped them before it), it is still armed and flying level."""
    with stack.client() as c:
        st = c.status()
        assert c.get_param("SAC_KP")["value"] == before["kp"]
        tel = list(c.telemetry(count=2))
    assert st["armed"] is True and st["requests_refused"] == before["refused"]
    assert st["commands_applied"] == before["applied"]
    assert all(t["ref_roll_rad"] == 0.0 for t in tel)


def _before(stack: SecureSitl) -> dict:
    with stack.client() as c:
        st = c.status()
        return {"kp": c.get_param("SAC_KP")["value"], "refused": st["requests_refused"],
                "applied": st["commands_applied"]}


def test_the_stack_listens_on_tls_and_says_how_to_connect(stack):
    out = stack.output()
    assert f"zenoh: {stack.endpoint}   (TLS, authentication, access control; secrets in {stack.secrets})" in out
    assert f"vtav gcs --secrets {stack.secrets} --connect {stack.endpoint} watch" in out
    assert f"vtav gcs --secrets {stack.secrets} --role observer --connect {stack.endpoint} watch" in out
    assert stat.S_IMODE(stack.secrets.stat().st_mode) == 0o700
    assert "(TLS with client certificates, user/password, access control by role)" in out


def test_no_credentials_or_plain_tcp_see_no_vehicle_and_set_nothing(stack):
    before = _before(stack)
    ca_only = {"transport": {"link": {"tls": {"root_ca_certificate": str(stack.secrets / "ca.pem")}}}}
    attempts = {"no credentials": {"connect": stack.endpoint},
                "the CA but no certificate or password": {"connect": stack.endpoint, "security": ca_only},
                "plain TCP": {"connect": f"tcp/127.0.0.1:{stack.port}"}}
    for what, kw in attempts.items():
        with open_session(**kw) as s:
            time.sleep(0.3)
            assert list(s.info.peers_zid()) == [], what
            alive = [r for r in s.liveliness().get(zk.ALIVE_ANY, timeout=1.0) if r.ok is not None]
            replies = list(s.get(zk.param_set_key(VID), payload=SET_KP, timeout=1.0))
            assert alive == [] and replies == [], what
    _writes_left_out(stack, before)


def test_an_observer_reads_everything(stack):
    with stack.client("observer") as c:
        assert c.vehicles() == [VID] and c.role == "observer"
        assert c.status()["vehicle"] == VID
        assert {e["name"] for e in c.params()} >= {"SAC_KP", "SAC_GAMMA"}
        assert c.get_param("SAC_KP")["name"] == "SAC_KP"
        t = list(c.telemetry(count=3))
        assert [s["vehicle"] for s in t] == [VID] * 3 and t[-1]["seq"] > t[0]["seq"]
    env = {"VTAV_ZENOH_SECRETS": str(stack.secrets), "VTAV_ZENOH_ROLE": "observer"}  # as a script would
    r, _ = stack.gcs("param", "get", "SAC_KP", "--json", env=env)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["name"] == "SAC_KP"


def test_every_write_of_an_observer_is_dropped_by_zenoh(stack):
    """Raw zenoh operations from an observer session: the valid writes an operator would make, to the write
    keys, as queries and as a put; none reaches the vehicle."""
    import zenoh

    before = _before(stack)
    cred = sec.load_credential(stack.secrets, "observer")
    writes = {zk.param_set_key(VID): SET_KP, zk.command_key(VID): zk.command_request("disarm", force=True),
              zk.setpoint_key(VID): zk.setpoint_request(roll_rad=0.1)}
    with open_session(connect=stack.endpoint, security=sec.gcs_security(cred)) as s:
        deadline = time.monotonic() + 3
        while not list(s.info.peers_zid()):
            assert time.monotonic() < deadline, "the observer's credential was not accepted"
            time.sleep(0.02)
        assert [str(r.ok.key_expr) for r in s.liveliness().get(zk.ALIVE_ANY, timeout=2.0) if r.ok] == [
            zk.alive_key(VID)]  # the control: this session does reach the vehicle
        assert [r.ok is not None for r in s.get(zk.param_query_key(VID), timeout=2.0)] == [True]
        for key, payload in writes.items():
            assert list(s.get(key, payload=payload, timeout=1.5)) == [], key
        for key in (f"{zk.PREFIX}/**", f"{zk.PREFIX}/{VID}/**"):  # a wider key does not get around the rules
            assert [r for r in s.get(key, payload=SET_KP, timeout=1.5) if r.ok is not None] == [], key
        s.put(zk.setpoint_key(VID), zk.setpoint_request(roll_rad=0.1), encoding=zenoh.Encoding.APPLICATION_JSON)
        time.sleep(0.5)
    _writes_left_out(stack, before)


def test_the_observer_is_told_it_is_not_authorised_within_the_timeout(stack):
    before = _before(stack)
    for args in (("param", "set", "SAC_KP", "7.75"), ("arm",), ("setpoint", "--roll-deg", "3")):
        r, took = stack.gcs("--role", "observer", "--timeout", "2", *args)
        assert r.returncode == 5, (args, r.stdout, r.stderr)
        assert "no reply: not authorised for observer, or the vehicle is gone" in r.stderr, r.stderr
        assert took < 2 + 5  # the timeout, and a process starting up
    _writes_left_out(stack, before)


def test_an_operator_sets_arms_and_flies_a_setpoint(stack):
    r, _ = stack.gcs("param", "set", "SAC_KP", "5.5")
    assert r.returncode == 0 and f"{VID}: SAC_KP" in r.stdout and "-> 5.5" in r.stdout, r.stderr
    r, _ = stack.gcs("disarm", "--force")
    assert r.returncode == 0 and "disarmed (forced)" in r.stdout, r.stderr
    assert stack.status()["armed"] is False
    r, _ = stack.gcs("arm")
    assert r.returncode == 0 and f"{VID}: armed" in r.stdout, r.stderr
    assert stack.status()["armed"] is True
    r, _ = stack.gcs("setpoint", "--roll-deg", "2", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["result"]["roll_rad"] == pytest.approx(math.radians(2))
    with stack.client() as c:
        t = list(c.telemetry(count=4))[2:]  # the first may predate the setpoint
        assert all(s["ref_roll_rad"] == pytest.approx(math.radians(2)) for s in t)
        assert c.setpoint(roll_rad=0.0)["roll_rad"] == 0.0
        assert c.get_param("SAC_KP")["value"] == 5.5


def test_another_ca_and_a_wrong_password_are_said_within_the_timeout(stack, tmp_path):
    other = tmp_path / "other"
    sec.make_secrets(other)
    wrong = tmp_path / "wrong"
    shutil.copytree(stack.secrets / "operator", wrong)
    body = json.loads((wrong / sec.CREDENTIAL_FILE).read_text())
    (wrong / sec.CREDENTIAL_FILE).write_text(json.dumps({**body, "password": "not-the-password"}))
    for what, secrets in (("a certificate of another CA", other), ("a wrong password", wrong)):
        r, took = stack.gcs("--timeout", "2", "param", "set", "SAC_KP", "6", secrets=secrets)
        assert r.returncode == 3, (what, r.stdout, r.stderr)
        assert f"authentication failed or no vehicle at {stack.endpoint}" in r.stderr, (what, r.stderr)
        assert took < 2 + 5, what
    with stack.client() as c:
        assert c.get_param("SAC_KP")["value"] != 6


# --- behind a zenoh router: the router's rules ---------------------------------------------------------

class Routed:
    """`vtav router` on a new secrets directory (it makes the secrets, being the first to start), and `vtav sitl
    --secure --router` on ROUTED_INSTANCE with them: its vehicle the router's client, listening nowhere."""

    VID = f"v{ROUTED_INSTANCE}"

    def __init__(self, log_dir: Path) -> None:
        self.secrets, self.log_dir = log_dir / "secrets", log_dir
        self.endpoint = f"tls/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.logs = {name: open(log_dir / f"{name}.log", "w") for name in ("router", "sitl")}
        self.router = subprocess.Popen([PY, "-m", "vtav.cli", "router", "--secrets", str(self.secrets), "--listen",
                                        self.endpoint], stdout=self.logs["router"], stderr=subprocess.STDOUT,
                                       env=env, cwd=REPO)
        deadline = time.monotonic() + 20  # the vehicle, a client of the router, needs it up when it starts
        while "listening on" not in (log_dir / "router.log").read_text():
            assert self.router.poll() is None and time.monotonic() < deadline, self.log("router")
            time.sleep(0.05)
        self.ap = subprocess.Popen([PY, "-m", "vtav.cli", "sitl", "--secure", "--secrets", str(self.secrets),
                                    "--router", self.endpoint, "--instance", str(ROUTED_INSTANCE), "--log-dir",
                                    str(log_dir / "run"), "--gcs-link",
                                    f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"],
                                   stdout=self.logs["sitl"], stderr=subprocess.STDOUT, env=env, cwd=REPO)

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")[-3000:]

    def client(self, role: str = "operator", timeout: float = 3.0):
        from gcs.client import Client

        return Client(self.endpoint, vehicle=self.VID, timeout=timeout, secrets=self.secrets, role=role)

    def wait_armed(self, timeout: float = 60.0) -> None:
        from gcs.client import GcsError

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.ap.poll() is None, f"vtav sitl exited:\n{self.log('sitl')}"
            try:
                with self.client(timeout=1.0) as c:
                    if c.status()["armed"]:
                        return
            except GcsError:
                pass
            time.sleep(0.25)
        raise AssertionError(f"not armed within {timeout:g} s:\n{self.log('sitl')}\n{self.log('router')}")

    def stop(self) -> None:
        for p in (self.ap, self.router):  # the stack first: SIGTERM stops it as Ctrl-C does
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (self.ap, self.router):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        for f in self.logs.values():
            f.close()


@pytest.fixture(scope="module")
def routed(tmp_path_factory):
    r = Routed(tmp_path_factory.mktemp("zenoh-router"))
    try:
        r.wait_armed()
        yield r
    finally:
        r.stop()


def test_behind_a_router_an_observer_reads_and_its_writes_are_dropped_there(routed):
    import zenoh

    out = (routed.log_dir / "sitl.log").read_text(errors="replace")  # its first lines
    assert "(TLS, the router's access control)" in out and f"zenoh: the router {routed.endpoint}   (TLS" in out
    assert f"zenoh secrets made in {routed.secrets}" in routed.log("router")
    with routed.client("observer") as c:
        assert c.vehicles() == [routed.VID]
        assert [s["vehicle"] for s in c.telemetry(count=2)] == [routed.VID] * 2
        kp, refused = c.get_param("SAC_KP")["value"], c.status()["requests_refused"]
        writes = {zk.param_set_key(routed.VID): zk.param_request("set", "SAC_KP", kp + 1.0),
                  zk.command_key(routed.VID): zk.command_request("disarm", force=True)}
        for key, payload in writes.items():  # raw operations of an observer session
            assert list(c.session.get(key, payload=payload, timeout=1.5)) == [], key
        c.session.put(zk.setpoint_key(routed.VID), zk.setpoint_request(roll_rad=0.1),
                      encoding=zenoh.Encoding.APPLICATION_JSON)
        time.sleep(0.5)
    with routed.client() as c:
        st = c.status()
        assert c.get_param("SAC_KP")["value"] == kp and st["armed"] is True
        assert st["requests_refused"] == refused  # dropped by the router: the vehicle never saw them
        assert all(t["ref_roll_rad"] == 0.0 for t in c.telemetry(count=2))


def test_behind_a_router_an_operator_commands_and_strangers_get_nothing(routed):
    r = subprocess.run([PY, "-m", "vtav.cli", "gcs", "--secrets", str(routed.secrets / "operator"), "--connect",
                        routed.endpoint, "--vehicle", routed.VID, "param", "set", "SAC_KP", "6.25"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 0 and "-> 6.25" in r.stdout, r.stderr
    with routed.client() as c:
        assert c.setpoint(roll_rad=0.02)["roll_rad"] == pytest.approx(0.02)
        assert c.setpoint(roll_rad=0.0)["roll_rad"] == 0.0
    for kw in ({"connect": routed.endpoint}, {"connect": routed.endpoint, "mode": "client"}):
        try:
            s = open_session(**kw)
        except Exception:  # a client that reaches no router does not open at all: nothing to see either way
            continue
        with s:
            assert [r for r in s.liveliness().get(zk.ALIVE_ANY, timeout=1.0) if r.ok is not None] == []
            assert list(s.get(zk.param_set_key(routed.VID), payload=SET_KP, timeout=1.0)) == []
    with routed.client() as c:
        assert c.get_param("SAC_KP")["value"] == 6.25
