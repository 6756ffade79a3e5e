"""`docker compose up` for real: the image built offline, the stack up and secure (its zenoh secrets made by
the one-shot `secrets` service), a GCS in a container and on the host (with the operator credential copied
out of the stack), nothing for a plain-TCP or credential-less session, a gain change, the credentials
rotated, a crashed autopilot restarted with its parameters, a second vehicle, `down` leaving nothing.

The tests share one compose project (module fixture ``stack``) and run in this order; each checks one thing
and the last one checks the volume for what the earlier ones did (when they ran).
Needs root and dockerd (started if needed); `make test-docker` runs them. Set VTAV_COMPOSE="docker compose"
to drive compose v2 instead of docker-compose 1.29.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import time

import pytest

from tests.compose.conftest import MULTI, PROJECT, run, say

pytestmark = pytest.mark.docker

KP_NEW = 5.5  # SAC_KP: 5 by default; a small, safe change


def json_lines(text: str) -> list[dict]:
    return [json.loads(x) for x in text.splitlines() if x.strip().startswith("{")]


#: Flying upright, not tumbling. Real time on a shared host: a container started beside the stack can hold
#: a process up for a few hundred ms (the commands in force are held meanwhile), after which the vehicle is
#: a few tenths of a radian off and recovers (measured: a 0.3 s pause of the autopilot, 0.28 rad).
UPRIGHT_RAD = 0.5


def check_flying(samples: list[dict], vehicle: str = "v0") -> None:
    assert samples, "no telemetry"
    for t in samples:
        assert t["vehicle"] == vehicle
        assert t["armed"] is True, t
        assert abs(t["roll_rad"]) < UPRIGHT_RAD and abs(t["pitch_rad"]) < UPRIGHT_RAD, t
    seqs = [t["seq"] for t in samples]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), seqs


def wait_status(stack, want_phase: str = "flight", timeout: float = 60, port: int | None = None,
                vehicle: str = "v0") -> dict:
    """Poll `vtav gcs status` (host) until armed and in the phase."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        p = stack.gcs_host("status", "--json", "--timeout", "3", "--vehicle", vehicle, port=port, timeout=30,
                           check=False)
        if p.returncode == 0:
            last = json.loads(p.stdout)
            if last.get("armed") and last.get("phase") == want_phase:
                return last
        time.sleep(1)
    raise AssertionError(f"not armed in phase {want_phase} within {timeout:g} s; last status {last}")


def test_compose_files_are_valid(dockerd):
    """Both compose front ends accept the files (1.29 reads the spec-less format, profiles included)."""
    for files in (["-f", "docker-compose.yml"], MULTI):
        p = run(["docker-compose", *files, "config", "-q"], timeout=60)
        assert p.returncode == 0
    v2 = run(["docker", "compose", "version"], timeout=30, check=False)
    if v2.returncode == 0:
        run(["docker", "compose", *MULTI, "config", "-q"], timeout=60)


def test_compose_build_offline(stack):
    """`docker compose build` with the offline override works too (here: from the layer cache)."""
    t0 = time.monotonic()
    stack.compose("build", "simulator", timeout=900)
    say(stack.config, f"compose build (offline override): {time.monotonic() - t0:.0f} s")


def test_stack_healthy(stack):
    """Both long-running services healthy; the autopilot's check says why."""
    cid = stack.container("autopilot")
    p = run(["docker", "exec", cid, "vtav-entrypoint", "healthcheck", "autopilot"], timeout=30)
    assert p.stdout.startswith("ok:"), p.stdout
    info = stack.inspect(cid)
    assert info["HostConfig"]["Init"] is True
    assert info["HostConfig"]["RestartPolicy"]["Name"] == "unless-stopped"
    assert info["Config"]["User"] == "vtav"


def test_gcs_container_watch(stack):
    """`docker compose run --rm gcs watch`: the gcs CLI in a container reaches the autopilot by name."""
    p = stack.gcs_container("watch", "--count", "5", "--json", timeout=120)
    check_flying(json_lines(p.stdout))


def test_host_gcs_watch(stack):
    """The host's `vtav gcs` through the published zenoh port."""
    p = stack.gcs_host("watch", "--count", "5", "--json")
    samples = json_lines(p.stdout)
    assert len(samples) == 5
    check_flying(samples)


def test_faults_are_injected_at_run_time_from_the_host(stack):
    """The simulator's own zenoh session (the "simulator" credential, a client of the autopilot's listener):
    the host's `vtav gcs fault` lists the catalogue, and an injected fault is acknowledged once applied."""
    deadline = time.monotonic() + 60
    while True:  # the simulator's session opens in the background, once the autopilot listens
        p = stack.gcs_host("fault", "list", check=False)
        if p.returncode == 0 or time.monotonic() > deadline:
            break
        time.sleep(2)
    assert p.returncode == 0 and "fan_thrust" in p.stdout, p.stdout + p.stderr
    p = stack.gcs_host("fault", "inject", "fan_thrust", "fan=1", "scale=0.95", "--duration", "1", check=False)
    assert p.returncode == 0, p.stdout + p.stderr
    p = stack.gcs_host("fault", "inject", "fan_thrust", "fan=7", check=False)
    assert p.returncode == 1 and "accepted" in p.stdout + p.stderr


def test_plain_tcp_and_no_credential_see_nothing_and_set_nothing(stack):
    """The published port is TLS with client certificates and passwords: a raw zenoh session on plain TCP, or on
    TLS without a credential, sees no vehicle and its valid parameter set reaches nothing; an observer's set is
    dropped by access control (exit 5); the operator's credential still reads the old value."""
    from plumbing.zenoh_session import open_session
    from protocols import zenoh_keys as zk

    ca_only = {"transport": {"link": {"tls": {"root_ca_certificate": str(stack.copy_credential() / "ca.pem")}}}}
    attempts = {"plain TCP": {"connect": f"tcp/127.0.0.1:{stack.zenoh_port}"},
                "TLS, no credential": {"connect": f"tls/127.0.0.1:{stack.zenoh_port}", "security": ca_only}}
    for what, kw in attempts.items():
        with open_session(**kw) as s:
            time.sleep(0.3)
            assert list(s.info.peers_zid()) == [], what
            assert [r for r in s.liveliness().get(zk.ALIVE_ANY, timeout=1.0) if r.ok is not None] == [], what
            assert list(s.get(zk.param_set_key("v0"), payload=zk.param_request("set", "SAC_KP", 7.75),
                              timeout=1.0)) == [], what
    p = stack.gcs_host("--timeout", "2", "param", "set", "SAC_KP", "7.75", secrets=stack.copy_credential("observer"),
                       check=False)
    assert p.returncode == 5 and "not authorised for observer" in p.stderr, (p.stdout, p.stderr)
    got = json.loads(stack.gcs_host("param", "get", "SAC_KP", "--json").stdout)
    assert got["value"] != 7.75, got


def test_mavlink_gcs_link_reaches_host(stack):
    """The MAVLink GCS link's target is configurable: HEARTBEATs of system 1 reach a port on the host
    (where QGroundControl would listen) through host.docker.internal, signed with the MAVLink key of the
    secrets volume (secure by default; the operator credential holds the key)."""
    from pymavlink.dialects.v20 import common as mavlink

    from plumbing import zenoh_security as sec
    from protocols.mavlink_link import load_signing_key

    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    mav.signing.secret_key = load_signing_key(str((stack.operator or stack.copy_credential()) / sec.MAVLINK_KEY))
    mav.signing.allow_unsigned_callback = None  # a frame unsigned or signed with another key: BAD_DATA, not counted
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", stack.mavlink_port))
        s.settimeout(1.0)
        deadline = time.monotonic() + 20
        beats = 0
        while time.monotonic() < deadline and beats < 2:
            try:
                data, _ = s.recvfrom(65535)
            except TimeoutError:
                continue
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m._signed:
                    beats += 1
    assert beats >= 2, f"no signed HEARTBEAT from system 1 on host UDP port {stack.mavlink_port} in 20 s"


def test_param_set_acknowledged_and_in_effect(stack):
    """A gain set from the gcs container is acknowledged (exit 0) and read back by the host's GCS."""
    p = stack.gcs_container("param", "set", "SAC_KP", str(KP_NEW), "--json")
    ack = json_lines(p.stdout)[-1]
    assert ack["name"] == "SAC_KP" and math.isclose(ack["value"], KP_NEW), ack
    got = json.loads(stack.gcs_host("param", "get", "SAC_KP", "--json").stdout)
    assert math.isclose(got["value"], KP_NEW), got
    stack.kp_set = True
    check_flying(json_lines(stack.gcs_host("watch", "--count", "3", "--json").stdout))


def test_rotated_credentials_take_effect_when_the_autopilot_restarts(stack):
    """`docker compose run --rm secrets rotate` makes new secrets (a new CA) in the volume and `docker compose
    restart autopilot` opens its session with them (docs/docker.md): the old operator credential is refused
    from then on, a new copy is accepted, the parameters stay."""
    old = stack.operator or stack.copy_credential()
    p = stack.compose("run", "--rm", "-T", "secrets", "rotate", timeout=120)
    assert "rotating: removed" in p.stdout and "zenoh secrets made in /secrets" in p.stdout, p.stdout
    stack.compose("restart", "autopilot", timeout=60)
    new = stack.copy_credential()
    deadline = time.monotonic() + 60
    while True:  # the autopilot's new session: its zenoh interface answers within seconds of the start
        got = stack.gcs_host("--timeout", "3", "param", "get", "SAC_KP", "--json", timeout=30, check=False)
        if got.returncode == 0 or time.monotonic() > deadline:
            break
        time.sleep(1)
    assert got.returncode == 0, got.stderr
    if stack.kp_set:
        assert math.isclose(json.loads(got.stdout)["value"], KP_NEW), got.stdout
    p = stack.gcs_host("--timeout", "2", "status", secrets=old, check=False)
    assert p.returncode == 3 and "authentication failed or no vehicle at" in p.stderr, (p.stdout, p.stderr)
    assert stack.operator == new


def test_crashed_autopilot_restarts_with_its_params(stack):
    """SIGKILL the autopilot process (a crash): the restart policy brings the container back, the
    parameters come back from the volume, the simulator holds for the new session and it flies again.
    (`docker kill` itself would not do: Docker never restarts a container that it was told to kill.)"""
    got = json.loads(stack.gcs_host("param", "get", "SAC_KP", "--json").stdout)
    assert math.isclose(got["value"], KP_NEW), "the previous test's change is not there"
    cid = stack.container("autopilot")
    before = stack.inspect(cid).get("RestartCount", 0)
    top = run(["docker", "top", cid, "-eo", "pid,args"], timeout=30).stdout.splitlines()
    pids = [int(line.split()[0]) for line in top[1:] if "vtav autopilot" in line]
    assert len(pids) == 1, top
    t0 = time.monotonic()
    os.kill(pids[0], signal.SIGKILL)
    stack.crashed = True
    stack.wait_healthy("autopilot", timeout=120, restarts=before + 1)
    st = wait_status(stack, "flight", timeout=90)
    say(stack.config, f"autopilot back, healthy and flying {time.monotonic() - t0:.0f} s after the crash")
    assert st["vehicle"] == "v0"
    got = json.loads(stack.gcs_host("param", "get", "SAC_KP", "--json").stdout)
    assert math.isclose(got["value"], KP_NEW), got
    check_flying(json_lines(stack.gcs_host("watch", "--count", "5", "--json").stdout))
    logs = stack.compose("logs", "--no-color", "simulator", timeout=30).stdout
    assert "new autopilot session" in logs and "back in the hold phase" in logs, logs[-3000:]


def test_second_vehicle(stack):
    """docker-compose.multi.yml adds a second pair: vehicle v1 on its own port, system id and volume."""
    stack.compose("up", "-d", files=MULTI, timeout=180)
    stack.wait_healthy("autopilot-1", timeout=150, files=MULTI)
    st = wait_status(stack, "flight", timeout=90, port=stack.zenoh_port_1, vehicle="v1")
    assert st["vehicle"] == "v1"
    both = f"tls/127.0.0.1:{stack.zenoh_port},tls/127.0.0.1:{stack.zenoh_port_1}"  # one credential for both
    p = stack.gcs_host("list", "--json", connect=both)
    assert sorted(r["vehicle"] for r in json.loads(p.stdout)) == ["v0", "v1"], p.stdout
    # its own parameters (its own volume): SAC_KP still the default; the gcs container reaches it by name.
    # (its certificate names the service autopilot-1: the secrets service added it when the multi file came up)
    p = stack.gcs_container("param", "get", "SAC_KP", "--vehicle", "v1", "--json", files=MULTI,
                            extra=("-e", "VTAV_GCS_CONNECT=tls/autopilot-1:7448"))
    assert math.isclose(json_lines(p.stdout)[-1]["value"], 5.0), p.stdout
    # the first vehicle flies on
    assert stack.wait_healthy("autopilot", timeout=30)


def test_down_stops_everything(stack):
    """`down` stops every container within seconds (SIGTERM handled: the flight logs are closed cleanly),
    leaves nothing running, and the parameters and logs stay in the volume."""
    t0 = time.monotonic()
    p = stack.down(timeout=120)
    took = time.monotonic() - t0
    say(stack.config, f"docker-compose down: {took:.1f} s")
    assert p.returncode == 0, p.stderr
    assert took < 30, f"down took {took:.1f} s"
    assert stack.leftovers() == []
    nets = run(["docker", "network", "ls", "--filter", f"label=com.docker.compose.project={PROJECT}", "-q"],
               timeout=30).stdout.split()
    assert nets == []
    vol = f"{PROJECT}_vtav-data"
    script = ("import json, pathlib; d = pathlib.Path('/data'); "
              "print(json.dumps({'secrets': sorted(p.name for p in pathlib.Path('/secrets/operator').iterdir()), "
              "'kp': json.loads((d / 'params/hover.json').read_text())['changes'].get('SAC_KP'), "
              "'ap': sorted(p.name for p in (d / 'logs/autopilot').iterdir() if (p / 'autopilot.parquet').is_dir()), "
              "'ap_all': sorted(p.name for p in (d / 'logs/autopilot').iterdir()), "
              "'sim': sorted(p.name for p in (d / 'logs/simulator').iterdir() if (p / 'simulator.json').exists())}))")
    out = run(["docker", "run", "--rm", "-v", f"{vol}:/data", "-v", f"{PROJECT}_vtav-secrets:/secrets:ro",
               "--entrypoint", "python", stack.env["VTAV_IMAGE"], "-c", script], timeout=60).stdout
    kept = json.loads(out)
    assert kept["secrets"] == ["ca.pem", "cert.pem", "credential.json", "key.pem", "mavlink-signing.txt"], kept  # kept
    assert kept["ap"] and kept["sim"], kept  # closed by SIGTERM: the logs sealed and the results written
    if stack.kp_set:
        assert math.isclose(kept["kp"], KP_NEW), kept
    if stack.crashed:
        assert len(kept["ap_all"]) >= 2, kept  # one log folder per start: the crash did not overwrite the first
