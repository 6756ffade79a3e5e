"""The container's parts that need no docker: the autopilot's health file and checker, the entry point's
command lines (with a stand-in `vtav` on PATH). These run in `make test`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from autopilot import health

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
ENTRY = ROOT / "docker" / "entrypoint.sh"


def fresh(now: float, cycles=(0, 1000, 2000, 3000), age=0.001) -> dict:
    hist = [[now - (len(cycles) - 1 - i), c] for i, c in enumerate(cycles)]
    return {"time": now, "cycles": cycles[-1], "armed": True, "phase": 2, "last_sensor_age_s": age,
            "history": hist}


def test_check_healthy_and_each_way_to_fail():
    now = 1000.0
    ok, why = health.check(fresh(now), now)
    assert ok and why.startswith("ok: 3000 cycles in 3.0 s"), why
    assert not health.check(fresh(now - 10), now)[0]  # stale file: the process is stuck or gone
    assert "no sensor data received" in health.check(fresh(now, age=None), now)[1]
    assert "no sensor data for" in health.check(fresh(now, age=5.0), now)[1]
    assert "did not advance" in health.check(fresh(now, cycles=(7, 7, 7, 7)), now)[1]
    assert "too few writes" in health.check(fresh(now, cycles=(5,)), now)[1]
    assert not health.check({}, now)[0]
    # the loop stopped 4 s ago, though it had advanced before: the window sees it
    assert not health.check(fresh(now, cycles=(0, 1000, 2000, 3000, 3000, 3000, 3000)), now)[0]


def test_writer_and_checker_command(tmp_path):
    loop = SimpleNamespace(stats=SimpleNamespace(cycles=0), _last_sensor_wall=None)
    core = SimpleNamespace(latest=SimpleNamespace(armed=False, phase=1))  # the core's latest step record
    path = tmp_path / "h" / "health.json"
    w = health.HealthWriter(path, loop, core, period_s=0.05)
    try:
        cmd = [sys.executable, "-m", "autopilot.health", str(path), "--max-age", "3", "--window", "0.1"]
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=30)
        assert p.returncode == 1 and "no sensor data" in p.stdout
        stop = threading.Event()

        def steps() -> None:  # a loop that steps, also while the checker starts (a second on a busy host)
            while not stop.wait(0.05):
                loop.stats.cycles += 100
                loop._last_sensor_wall = time.monotonic()

        stepper = threading.Thread(target=steps, daemon=True)
        stepper.start()
        try:
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and len(json.loads(path.read_text())["history"]) < 5:
                time.sleep(0.05)
            p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=30)
        finally:
            stop.set()
            stepper.join(5)
        assert p.returncode == 0, p.stdout
        assert not list(path.parent.glob(".*.tmp"))  # written by rename, no debris
    finally:
        w.close()
    missing = subprocess.run([sys.executable, "-m", "autopilot.health", str(tmp_path / "none.json")],
                             capture_output=True, text=True, cwd=ROOT, timeout=30)
    assert missing.returncode == 1 and "no health file" in missing.stdout


FAKE_RUN_SETTINGS = "--rate 1000.0 --kinematics quaternion"


def entry(tmp_path, *args, env=None, real_sim=False):
    """Run the entry point with a `vtav` that prints its arguments, one per line; asked for the run settings
    (`vtav sim ... --print-run-settings`) it answers FAKE_RUN_SETTINGS, or with ``real_sim`` the simulator's."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    fake = bin_dir / "vtav"
    settings = (f'shift; exec "{sys.executable}" -m simulator "$@"' if real_sim else f"echo {FAKE_RUN_SETTINGS}")
    fake.write_text('#!/bin/sh\n'
                    f'case " $* " in " sim "*" --print-run-settings "*) {settings};; esac\n'
                    'for a in "$@"; do echo "$a"; done\n')
    fake.chmod(0o755)
    py = bin_dir / "python"  # the image's python: this interpreter, with the project on PYTHONPATH
    py.write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    py.chmod(0o755)
    e = {"PATH": f"{bin_dir}:/usr/bin:/bin", "VTAV_DATA": str(tmp_path / "data"), "PYTHONPATH": str(ROOT),
         **(env or {})}
    p = subprocess.run(["sh", str(ENTRY), *args], capture_output=True, text=True, env=e, timeout=30)
    return p, p.stdout.splitlines()[1:] if p.stdout.startswith("entrypoint:") else p.stdout.splitlines()


def test_entrypoint_simulator(tmp_path):
    p, argv = entry(tmp_path, "simulator", "--seed", "3", env={"VTAV_INSTANCE": "1", "VTAV_SCENARIO": "tilted"})
    assert p.returncode == 0, p.stderr
    assert argv[:3] == ["sim", "--scenario", "tilted"]
    s = " ".join(argv)
    assert "--listen udpin:0.0.0.0:4561" in s and "--instance 1" in s and "--hold-on-new-session" in s
    assert "--duration 0" in s and "--mode realtime" in s and "--seed 3" in s
    log = Path(argv[argv.index("--log-dir") + 1])
    assert log.parent == tmp_path / "data" / "logs" / "simulator" and log.is_dir()


def test_entrypoint_autopilot(tmp_path):
    p, argv = entry(tmp_path, "autopilot", env={"VTAV_PARAMS": "SAC_KP=6 SAC_KI=0.4", "VTAV_LOGS": "off",
                                                "VTAV_GCS_HOST": "qgc.example"})
    assert p.returncode == 0, p.stderr
    s = " ".join(argv)
    assert "--connect udpout:simulator:4560" in s and "--zenoh tls/0.0.0.0:7447 --zenoh-secrets /secrets" in s
    assert "--insecure" not in s  # secure by default: never a plain listener
    assert "--gcs-link udpout:qgc.example:14550" in s and "--vehicle-id v0" in s
    assert f"--params-file {tmp_path}/data/params/hover.json" in s
    assert "--param SAC_KP=6 --param SAC_KI=0.4" in s and "--health-file" in s and "--log-dir" not in s
    assert FAKE_RUN_SETTINGS in s  # the simulator's rate and kinematics of the scenario
    p, argv = entry(tmp_path, "autopilot", env={"VTAV_GCS_LINK": "off", "VTAV_INSTANCE": "2",
                                                "VTAV_SCENARIO": "/data/my.toml"})
    s = " ".join(argv)
    assert "--gcs-link off" in s and "--zenoh tls/0.0.0.0:7449" in s and "--vehicle-id v2" in s
    assert f"{tmp_path}/data/params/my.json" in s


def test_entrypoint_autopilot_gets_the_rate_and_kinematics_the_simulator_runs_with(tmp_path):
    scen = tmp_path / "slow.toml"
    scen.write_text('[simulator]\nsensor_rate_hz = 500\nkinematics = "paper"\n[autopilot]\n')
    p, argv = entry(tmp_path, "autopilot", env={"VTAV_SCENARIO": str(scen), "VTAV_LOGS": "off"}, real_sim=True)
    assert p.returncode == 0, p.stderr
    assert "--rate 500.0 --kinematics paper" in " ".join(argv)
    p, argv = entry(tmp_path, "autopilot", env={"VTAV_LOGS": "off"}, real_sim=True)
    assert p.returncode == 0, p.stderr
    assert "--rate 1000.0 --kinematics quaternion" in " ".join(argv)  # hover
    # the operator's own arguments come after, so they win (argparse takes the last)
    p, argv = entry(tmp_path, "autopilot", env={"VTAV_SCENARIO": str(scen), "VTAV_AUTOPILOT_ARGS": "--rate 250"},
                    real_sim=True)
    assert [argv[i + 1] for i, a in enumerate(argv) if a == "--rate"] == ["500.0", "250"]
    bad = tmp_path / "bad.toml"
    bad.write_text('[simulator]\nkinematics = "euler"\n')
    p, argv = entry(tmp_path, "autopilot", env={"VTAV_SCENARIO": str(bad)}, real_sim=True)
    assert p.returncode == 2 and argv == []  # the autopilot is not started
    assert "simulator.kinematics = 'euler' is not valid" in p.stderr and "was refused" in p.stderr


def test_entrypoint_gcs_and_others(tmp_path):
    _, argv = entry(tmp_path, "gcs", "watch", "--count", "5")
    assert argv == ["gcs", "--connect", "tls/autopilot:7447", "watch", "--count", "5"]
    _, argv = entry(tmp_path, "gcs", "list", "--connect", "tcp/x:1")
    assert argv == ["gcs", "list", "--connect", "tcp/x:1"]
    _, argv = entry(tmp_path, "gcs", "list", env={"VTAV_GCS_CONNECT": "tls/autopilot-1:7448"})
    assert argv[:3] == ["gcs", "--connect", "tls/autopilot-1:7448"]
    _, argv = entry(tmp_path, "vtav", "scenario", "list")
    assert argv == ["scenario", "list"]
    p, _ = entry(tmp_path, "autopilot", env={"VTAV_INSTANCE": "x"})
    assert p.returncode == 2
    p, _ = entry(tmp_path)
    assert p.returncode == 2


def test_entrypoint_gcs_uses_the_secrets_of_the_stack(tmp_path):
    """`vtav gcs` in the container finds the operator credential of the stack's secrets (VTAV_ZENOH_SECRETS,
    which the fake vtav prints here); a credential given by the caller wins."""
    bin_dir = tmp_path / "bin"
    entry(tmp_path, "vtav")  # makes the fakes
    (bin_dir / "vtav").write_text('#!/bin/sh\necho "$VTAV_ZENOH_SECRETS"\n')
    p = subprocess.run(["sh", str(ENTRY), "gcs", "list"], capture_output=True, text=True, timeout=30,
                       env={"PATH": f"{bin_dir}:/usr/bin:/bin"})
    assert p.stdout.strip() == "/secrets", p.stdout
    p = subprocess.run(["sh", str(ENTRY), "gcs", "list"], capture_output=True, text=True, timeout=30,
                       env={"PATH": f"{bin_dir}:/usr/bin:/bin", "VTAV_ZENOH_SECRETS": "/data/observer"})
    assert p.stdout.strip() == "/data/observer", p.stdout


def test_entrypoint_secrets_made_kept_and_rotated(tmp_path):
    """The one-shot `secrets` role makes the secrets for the compose service names, keeps them on the next start
    (a new name re-issues the vehicle's certificate by the same CA), and `rotate` replaces them all."""
    from plumbing import zenoh_security as sec

    d = tmp_path / "secrets"
    env = {"VTAV_SECRETS_DIR": str(d), "VTAV_SECRETS_HOSTS": "autopilot"}
    p, _ = entry(tmp_path, "secrets", env=env)
    assert p.returncode == 0, p.stderr
    assert f"the operator credential is {d / 'operator'}" in p.stdout
    assert "autopilot" in sec.certificate_names(d / "vehicle.pem")["hosts"]
    ca = (d / "ca.pem").read_bytes()
    key = (d / sec.MAVLINK_KEY).read_bytes()  # the MAVLink signing key the autopilot signs its GCS link with
    assert (d / "operator" / sec.MAVLINK_KEY).read_bytes() == key
    p, _ = entry(tmp_path, "secrets", env={**env, "VTAV_SECRETS_HOSTS": "autopilot autopilot-1"})
    assert p.returncode == 0 and "issued again to add autopilot-1" in p.stdout, p.stdout + p.stderr
    assert (d / "ca.pem").read_bytes() == ca  # kept: the copied credentials stay valid
    assert (d / sec.MAVLINK_KEY).read_bytes() == key
    assert sec.load_credential(d).role == "operator"
    p, _ = entry(tmp_path, "secrets", "rotate", env=env)
    assert p.returncode == 0 and "rotating: removed" in p.stdout, p.stdout + p.stderr
    assert (d / "ca.pem").read_bytes() != ca and sec.load_credential(d, "observer").role == "observer"
    assert (d / sec.MAVLINK_KEY).read_bytes() != key  # a new MAVLink key too
    assert (d / "operator" / sec.MAVLINK_KEY).read_bytes() == (d / sec.MAVLINK_KEY).read_bytes()
    assert "autopilot-1" in sec.certificate_names(d / "vehicle.pem")["hosts"]  # the names stay
    for name in sec.CREDENTIALS:  # every credential is of the new CA
        assert (d / name / "ca.pem").read_bytes() == (d / "ca.pem").read_bytes(), name
    assert sorted(x.name for x in d.iterdir() if x.name.startswith(".")) == []  # nothing left aside
    p, _ = entry(tmp_path, "secrets", "again", env=env)
    assert p.returncode == 2 and "secrets [rotate]" in p.stderr


@pytest.mark.skipif(not os.path.exists("/proc/net/udp"), reason="needs /proc/net/udp")
def test_entrypoint_simulator_healthcheck(tmp_path):
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for inst in range(99, 59, -1):  # an instance whose simulator port (4560 + instance) is free
        try:
            s.bind(("127.0.0.1", 4560 + inst))
            break
        except OSError:
            continue
    else:
        pytest.skip("no free port in 4620..4659")
    try:
        p, _ = entry(tmp_path, "healthcheck", "simulator", env={"VTAV_INSTANCE": str(inst)})
        assert p.returncode == 0, p.stdout
    finally:
        s.close()
    p, _ = entry(tmp_path, "healthcheck", "simulator", env={"VTAV_INSTANCE": str(inst)})
    assert p.returncode == 1, p.stdout
