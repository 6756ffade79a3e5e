"""The autopilot's event stream (``vtav/<id>/events``) through the real processes and real zenoh: a raw zenoh
subscriber on a `vtav sitl --lockstep` of the ground start (instance 64) hears an operator's arming (and why), the
flight mode it sets (idle on the ground), a parameter set (with its source, old and new values), and a failsafe
entered and cleared (an IMU dropout injected in the simulator longer than FS_SENS_TO), each a valid event,
numbered in order; `vtav gcs events` prints them. On a secure stack (instance 65) an observer's credential
subscribes and hears an operator's set, while a put on the key by a ground station, observer or operator, reaches
nobody (only the vehicle may put there); `vtav gcs view` with the observer's credential records the vehicle."""

from __future__ import annotations

import json
import threading
import time

import pytest

from plumbing.zenoh_session import open_session
from protocols import zenoh_keys as zk
from tests.sitl import stack

pytestmark = pytest.mark.sitl

INSTANCE, SECURE_INSTANCE = 64, 65


class Heard:
    """A raw zenoh subscriber to one vehicle's events (no project client), each payload decoded and checked."""

    def __init__(self, session, vid: str) -> None:
        self.events: list[dict] = []
        self.refused: list[str] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(zk.events_key(vid), self._on)

    def _on(self, sample) -> None:
        try:
            ev = zk.decode_event(sample.payload.to_bytes())
        except zk.PayloadError as e:
            with self._lock:
                self.refused.append(str(e))
            return
        with self._lock:
            self.events.append(ev)

    def wait(self, what: str, cond, timeout: float, s: stack.Sitl) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                for ev in self.events:
                    if cond(ev):
                        return ev
            assert s.proc.poll() is None, f"vtav sitl exited:\n{s.output()}"
            time.sleep(0.05)
        with self._lock:
            kinds = [(e["kind"], e.get("name") or e.get("monitor") or e.get("text", "")[:60]) for e in self.events]
        raise AssertionError(f"no {what} event within {timeout:g} s; heard {kinds}\n{s.output()}")


def _alive(s: stack.Sitl, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert s.proc.poll() is None, f"vtav sitl exited:\n{s.output()}"
        try:
            with s.client(timeout=1.0) as c:
                if s.vehicle in c.vehicles(timeout=1.0):
                    return
        except Exception:  # a secure stack makes its secrets as it starts
            pass
        time.sleep(0.1)
    raise AssertionError(f"{s.vehicle} not alive within {timeout:g} s\n{s.output()}")


def test_arming_a_param_set_and_a_failsafe_reach_a_raw_subscriber(tmp_path):
    s = stack.Sitl(tmp_path, INSTANCE, "--scenario", "ground-start", "--duration", "90", lockstep=True)
    session = None
    try:
        s.wait("released on the ground", lambda st: st["phase"] == "flight" and st["aligned"], 60)
        session = open_session(connect=s.endpoint)
        heard = Heard(session, s.vehicle)
        time.sleep(1.0)  # the subscription reaches the vehicle
        r = s.gcs("arm")
        assert r.returncode == 0, r.stdout + r.stderr
        arming = heard.wait("arming", lambda e: e["kind"] == "arming" and e["armed"], 20, s)
        assert arming["why"] == "zenoh command" and arming["time_usec"] > 0 and arming["t_s"] > 0
        mode = heard.wait("mode", lambda e: e["kind"] == "mode", 20, s)
        assert (mode["old"], mode["new"]) == ("hold", "idle")  # armed on the ground: the rotors at idle

        r = s.gcs("param", "set", "SAC_K_MAX", "120")
        assert r.returncode == 0, r.stdout + r.stderr
        param = heard.wait("param", lambda e: e["kind"] == "param" and e["name"] == "SAC_K_MAX", 20, s)
        assert param["new"] == 120 and param["old"] != 120 and param["source"] == "zenoh"
        assert param["time_usec"] > arming["time_usec"] and param["vehicle"] == s.vehicle

        r = s.gcs("fault", "inject", "imu_dropout", "--duration", "0.4")
        assert r.returncode == 0, r.stdout + r.stderr
        entered = heard.wait("failsafe entered", lambda e: e["kind"] == "failsafe" and e["entered"], 20, s)
        assert entered["monitor"] == "sensor_timeout" and entered["action"] in ("zero", "trim", "hold", "land")
        assert "sensor_timeout entered" in entered["detail"]
        cleared = heard.wait("failsafe cleared", lambda e: e["kind"] == "failsafe" and not e["entered"]
                             and e["monitor"] == "sensor_timeout", 20, s)
        assert cleared["time_usec"] > entered["time_usec"] and cleared["t_s"] > entered["t_s"] > 0
        heard.wait("text", lambda e: e["kind"] == "text" and "SAC_K_MAX" in e["text"], 5, s)  # the bus's line

        seqs = [e["seq"] for e in heard.events]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs) and not heard.refused

        setter = threading.Timer(3.0, lambda: s.gcs("param", "set", "SAC_K_MAX", "110"))
        setter.start()  # while `vtav gcs events` listens
        r = s.gcs("events", "--json", "--duration", "8", timeout=60)
        setter.join()
        assert r.returncode == 0, r.stdout + r.stderr
        lines = [json.loads(x) for x in r.stdout.splitlines()]
        assert all(zk.decode_event(json.dumps(x)) == x for x in lines)
        assert any(x["kind"] == "param" and x["new"] == 110 for x in lines), r.stdout
        setter = threading.Timer(3.0, lambda: s.gcs("param", "set", "SAC_K_MAX", "105"))
        setter.start()
        t0 = time.monotonic()
        r = s.gcs("events", "--count", "1", "--duration", "40", timeout=60)  # ended by the count, not the duration
        setter.join()
        assert r.returncode == 0 and time.monotonic() - t0 < 30, r.stdout + r.stderr
        assert len(r.stdout.splitlines()) == 1 and f"{s.vehicle} #" in r.stdout, r.stdout
    finally:
        if session is not None:
            session.close()
        s.stop()


def test_an_observer_hears_the_events_of_a_secure_stack_and_no_ground_station_puts_there(tmp_path):
    s = stack.Sitl(tmp_path, SECURE_INSTANCE, "--duration", "90", secure=True, lockstep=True)
    try:
        _alive(s, 90)
        with s.client(role="observer") as observer, s.client(role="observer") as other, \
                s.client(role="operator") as operator:
            heard = Heard(observer.session, s.vehicle)
            time.sleep(1.0)  # the subscription reaches the vehicle
            fake = zk.encode_event(s.vehicle, 1, time.time(), 0, 0.0, "text",
                                   {"severity": "info", "text": "a ground station posing as the vehicle"})
            for gcs in (other, operator):  # (a session's own put would reach its own subscribers locally)
                gcs.session.put(zk.events_key(s.vehicle), fake)
            operator.set_param("SAC_K_MAX", 115)
            param = heard.wait("param", lambda e: e["kind"] == "param" and e["name"] == "SAC_K_MAX", 20, s)
            assert param["new"] == 115 and param["source"] == "zenoh"
            time.sleep(1.0)
            assert not [e for e in heard.events if "posing" in e.get("text", "")], "a ground station's put got through"
        rrd = tmp_path / "observed.rrd"  # and the live view with the observer's credential
        r = s.gcs("view", "--save", str(rrd), "--duration", "5", "--instance", str(SECURE_INSTANCE), "--json",
                  role="observer")
        assert r.returncode == 0, r.stdout + r.stderr
        shown = json.loads(r.stdout.splitlines()[-1])
        assert shown["vehicles"] == [s.vehicle] and shown["telemetry"] > 100 and rrd.stat().st_size > 0, shown
    finally:
        s.stop()
