"""Faults at run time from the ground station: one real-time `vtav sitl --secure` (instance 31) for the module,
reached through the real `vtav gcs fault` CLI (and `gcs.client.Client` where it reads better). The catalogue is
listed; a fan's thrust loss is acknowledged, published on the simulator's event stream and ends by itself; an
out-of-range value and an unknown fault are refused with what is accepted and change nothing; a GPS loss is
said by the autopilot and its end too; a pause is taken in real time; an observer cannot inject. The vehicle
is still armed and upright at the end. A roll torque step leaves the adaptive controller upright: on a stack
of its own in paced lockstep (instance 36), since what it measures is the law's rejection at its rate, not
how long this host holds a real-time loop up (that lowers the gain's bound: ``autopilot/control/gain_bound.py``).

The stack is the secure one because it costs nothing more here (the same start, the operator's credential for
every request) and the observer's refusal needs it."""

from __future__ import annotations

import json
import queue
import re
import time

import pytest

from protocols import zenoh_keys as zk
from simulator.faults.catalogue import NAMES
from tests.sitl import stack

pytestmark = pytest.mark.sitl

INSTANCE = 31  # vtav sitl's instance for this module (its own simulator port, 4560 + 31)
LOCKSTEP_INSTANCE = 36  # the torque step's stack
UPRIGHT_RAD = 0.3  # "upright": roll and pitch within this, far below the attitude failsafe's FS_ATT_MAX (1 rad)
TORQUE_NM, TORQUE_S = 1.0, 3.0  # the roll step of the torque test (Ixx = 0.04 kg m2: 25 rad/s2), and how long
TORQUE_BOUND_RAD = 0.1  # the adaptive controller keeps roll and pitch within this through the step
TORQUE_FELT_RAD = 0.005  # ... and the roll is pushed off level by it (about 0.017 rad at the onset, before the
#                           integral takes the torque over; the noise of the hover is about 0.001 rad)


def _flying(s: stack.Sitl, timeout: float) -> dict:
    """The status once armed and in flight (the secrets and the listener come up first; every try bounded)."""
    deadline, last = time.monotonic() + timeout, None
    while time.monotonic() < deadline:
        assert s.proc.poll() is None, f"vtav sitl exited:\n{s.output()}"
        try:
            last = s.status()
            if last["armed"] and last["phase"] == "flight":
                return last
        except Exception as e:  # the secrets, the listener or the vehicle are not there yet
            last = e
        time.sleep(0.25)
    raise AssertionError(f"not armed and flying within {timeout:g} s: {last}\n{s.output()}")


def _faults_served(s: stack.Sitl) -> stack.Sitl:
    """``s`` once armed, flying and serving the simulator's faults."""
    _flying(s, 60)
    with s.client() as c:  # the simulator's session joins after the autopilot's listener is up
        deadline = time.monotonic() + 20
        while True:
            try:
                c.faults()
                return s
            except Exception:
                assert time.monotonic() < deadline, f"the simulator's faults are not served\n{s.output()}"
                time.sleep(0.25)


def _serving(s: stack.Sitl):
    try:
        yield _faults_served(s)
    finally:
        s.stop()


@pytest.fixture(scope="module")
def paced(tmp_path_factory):
    yield from _serving(stack.Sitl(tmp_path_factory.mktemp("fault-torque"), LOCKSTEP_INSTANCE, lockstep=True))


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    yield from _serving(stack.Sitl(tmp_path_factory.mktemp("fault-commands"), INSTANCE, secure=True))


class Events:
    """The simulator's fault events (``vtav/<id>/sim/events``), as a subscriber of the operator's session."""

    def __init__(self, client) -> None:
        self.q: queue.Queue = queue.Queue()
        self._sub = client.session.declare_subscriber(zk.sim_events_key(client.vehicle),
                                                      lambda sample: self.q.put(json.loads(sample.payload.to_bytes())))

    def next(self, fault: str, event: str, timeout: float) -> dict:
        """The next ``event`` (start, end) of ``fault`` within ``timeout`` s, skipping others."""
        deadline = time.monotonic() + timeout
        seen = []
        while (left := deadline - time.monotonic()) > 0:
            try:
                e = self.q.get(timeout=left)
            except queue.Empty:
                break
            if e["fault"] == fault and e["event"] == event:
                return e
            seen.append((e["fault"], e["event"]))
        raise AssertionError(f"no {fault} {event} event within {timeout:g} s; saw {seen}")

    def close(self) -> None:
        self._sub.undeclare()


def _attitude(s: stack.Sitl, seconds: float) -> list[tuple[float, float, float]]:
    """(seconds since the call, roll, pitch) of the telemetry samples over ``seconds``."""
    t0 = time.monotonic()
    with s.client() as c:
        return [(time.monotonic() - t0, t["roll_rad"], t["pitch_rad"]) for t in c.telemetry(duration=seconds)]


def _attitude_count(s: stack.Sitl, n: int) -> list[tuple[float, float, float]]:
    """(vehicle time, roll, pitch) of the next ``n`` telemetry samples."""
    return [(t["t_s"], t["roll_rad"], t["pitch_rad"]) for t in s.telemetry(n)]


def _attitude_until(s: stack.Sitl, t_end_s: float, timeout: float) -> list[tuple[float, float, float]]:
    """(vehicle time, roll, pitch) of the telemetry samples until the vehicle's clock passes ``t_end_s`` (paced
    lockstep: a busy host slows the vehicle's clock, so wall time does not say where the vehicle is)."""
    out: list[tuple[float, float, float]] = []
    with s.client() as c:
        for t in c.telemetry(duration=timeout):
            out.append((t["t_s"], t["roll_rad"], t["pitch_rad"]))
            if t["t_s"] >= t_end_s:
                break
    return out


def _worst(att) -> float:
    return max(max(abs(r), abs(p)) for _, r, p in att)


def _log_has(s: stack.Sitl, name: str, pattern: str, timeout: float) -> str:
    """The first line of ``log_dir/name`` matching ``pattern`` within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        path = s.log_dir / name
        text = path.read_text(errors="replace") if path.exists() else ""
        m = re.search(f"^.*{pattern}.*$", text, re.M)
        if m:
            return m.group(0)
        assert time.monotonic() < deadline, f"{pattern!r} not in {name} within {timeout:g} s:\n{text[-3000:]}"
        time.sleep(0.2)


def test_fault_list_shows_the_catalogue(sitl):
    r = sitl.gcs("fault", "list")
    assert r.returncode == 0, r.stderr
    for name in NAMES:
        assert re.search(rf"^{name}\s", r.stdout, re.M), (name, r.stdout)
    assert "fan=[0..2]" in r.stdout and "scale=[0..2]" in r.stdout and "active: none" in r.stdout
    with sitl.client() as c:
        res = c.faults()
    assert [f["name"] for f in res["faults"]] == list(NAMES) and res["lockstep"] is False and res["active"] == []


def test_a_fan_thrust_loss_is_acknowledged_published_and_ends_by_itself(sitl):
    with sitl.client() as c:
        events = Events(c)
        try:
            r = sitl.gcs("fault", "inject", "fan_thrust", "fan=1", "scale=0.7", "--duration", "2")
            assert r.returncode == 0, (r.stdout, r.stderr)
            m = re.search(r"fault fan_thrust injected at t=([\d.]+) s \(step (\d+)\), until t=([\d.]+) s", r.stdout)
            assert m, r.stdout
            start = events.next("fan_thrust", "start", 5)
            assert start["args"] == {"fan": 1, "scale": 0.7} and start["source"] == "gcs"
            assert start["start_step"] == int(m[2]) and start["until_s"] == pytest.approx(float(m[3]), abs=1e-3)
            end = events.next("fan_thrust", "end", 2 + 5)
            assert end["ended_by"] == "until" and end["end_s"] == pytest.approx(start["start_s"] + 2, abs=0.01)
        finally:
            events.close()
        assert c.faults()["active"] == []
    _log_has(sitl, "simulator.log", r"fault fan_thrust fan=1 scale=0.7 \(gcs\) started at t=", 2)
    _log_has(sitl, "simulator.log", r"fault fan_thrust fan=1 scale=0.7 \(gcs\) ended at t=", 2)


def test_an_out_of_range_value_and_an_unknown_fault_are_refused_with_what_is_accepted(sitl):
    r = sitl.gcs("fault", "inject", "fan_thrust", "fan=1", "scale=3")
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "scale = 3" in r.stderr and "accepted: a number in [0 .. 2]" in r.stderr, r.stderr
    r = sitl.gcs("fault", "inject", "rotor_fire")
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "'rotor_fire'" in r.stderr and "accepted: one of fan_thrust" in r.stderr and "gps_loss" in r.stderr
    with sitl.client() as c:
        assert c.faults()["active"] == []  # the old state kept: nothing injected


def test_a_gps_loss_is_said_by_the_autopilot_and_its_end_too(sitl):
    r = sitl.gcs("fault", "inject", "gps_loss")
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert "until cleared" in r.stdout
    lost = _log_has(sitl, "autopilot.log", "GPS lost:", 5)
    assert "height from the barometer" in lost
    with sitl.client() as c:
        assert [e["fault"] for e in c.faults()["active"]] == ["gps_loss"]
    r = sitl.gcs("fault", "clear", "gps_loss")
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert "cleared gps_loss" in r.stdout
    _log_has(sitl, "autopilot.log", "GPS back:", 5)
    assert sitl.status()["armed"] is True


def test_a_roll_torque_step_leaves_the_adaptive_controller_upright(paced):
    sitl = paced
    assert sitl.status()["controller"] == "sac"
    before = _attitude_count(sitl, 25)  # 0.5 s of the vehicle's telemetry (50 Hz)
    r = sitl.gcs("fault", "inject", "torque_disturbance", f"roll_nm={TORQUE_NM}", "--duration", str(TORQUE_S))
    assert r.returncode == 0, (r.stdout, r.stderr)
    m = re.search(r"injected at t=([\d.]+) s \(step \d+\), until t=([\d.]+) s", r.stdout)
    assert m, r.stdout
    start, until = float(m[1]), float(m[2])
    att = _attitude_until(sitl, until + 1.0, 60)  # through the step (it began before the CLI returned), past its end
    assert att and att[-1][0] >= until + 1.0, att[-3:]
    during = [roll for t, roll, _ in att if start <= t < until - 0.5]  # within the step, its onset included
    assert len(before) > 5 and len(during) > 10, (before, att)
    assert _worst(before + att) < TORQUE_BOUND_RAD, att
    level = sum(roll for _, roll, _ in before) / len(before)
    felt = max(abs(roll - level) for roll in during)
    assert felt > TORQUE_FELT_RAD, (felt, att)  # the step did reach the vehicle: the roll is pushed off level
    with sitl.client() as c:
        assert c.faults()["active"] == []  # over by itself
        st = c.status()
    assert st["armed"] is True and st["failsafe"] == [], st


def test_a_pause_is_taken_in_real_time(sitl):
    with sitl.client() as c:
        events = Events(c)
        try:
            r = sitl.gcs("fault", "inject", "pause", "ms=50")
            assert r.returncode == 0, (r.stdout, r.stderr)
            start = events.next("pause", "start", 5)
            assert start["args"] == {"ms": 50.0} and start["source"] == "gcs"
            assert events.next("pause", "end", 5)["end_step"] >= start["start_step"]
        finally:
            events.close()
    assert sitl.status()["armed"] is True


def test_an_observer_cannot_inject(sitl):
    r = sitl.gcs("--timeout", "2", "fault", "list", role="observer")
    assert r.returncode == 0 and "fan_thrust" in r.stdout, r.stderr  # the observer reads the catalogue
    r = sitl.gcs("--timeout", "2", "fault", "inject", "gyro_bias", "x_rad_s=0.5", role="observer")
    assert r.returncode == 5, (r.stdout, r.stderr)
    assert "not authorised for observer" in r.stderr, r.stderr
    with sitl.client() as c:
        assert c.faults()["active"] == []  # zenoh's access control dropped it before the simulator saw it


def test_the_vehicle_is_still_flying_upright_at_the_end(sitl):
    st = sitl.status()
    assert st["armed"] is True and st["phase"] == "flight" and st["failsafe"] == [], st
    att = _attitude(sitl, 0.5)
    assert att and _worst(att) < UPRIGHT_RAD, att
