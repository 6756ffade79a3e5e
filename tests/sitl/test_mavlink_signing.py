"""`--secure` secures the MAVLink ground-station link too, through the real processes (`vtav sitl --secure
--lockstep`, pymavlink clients on the link's UDP port).

A secure stack (instance 32) signs its GCS link with the MAVLink 2 key of its secrets: an unsigned client's
parameter sets and commands, the forced disarm in flight included, change nothing and are counted (in the zenoh
status and `vtav gcs status`); a client with the key is served, a forced disarm in flight included.
`--mavlink-unsigned` (instance 33) runs the link unsigned on request, says so at start and in the status, and
lets an unsigned client set parameters; a forced disarm in flight over it is refused: it needs a signed link.

The `--mavlink-unsigned` stack is started and stopped inside its test, the first of this module, so that only
one stack runs at a time (the secure one is the module's fixture, started by the first test that uses it)."""

from __future__ import annotations

import json
import stat
import time

import pytest
from pymavlink import mavutil

from plumbing import zenoh_security as sec
from protocols.mavlink_link import load_signing_key
from tests.sitl.mavlink_gcs import command_resent, connect, wait_for, wait_text
from tests.sitl.stack import Sitl

pytestmark = pytest.mark.sitl

M = mavutil.mavlink
INSTANCE, UNSIGNED_INSTANCE = 32, 33
FORCE = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in flight


def flying(s: Sitl) -> dict:
    return s.wait("armed and flying", lambda st: st["armed"] and st["phase"] == "flight", 60)


def param_set(c, system: int, name: str, value: float, timeout: float = 3.0):
    """PARAM_SET, and its echo (PARAM_VALUE of that name), or None."""
    c.mav.param_set_send(system, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    return wait_for(c, "PARAM_VALUE", lambda m: m.param_id == name, timeout)


def gcs_status(s: Sitl) -> tuple[dict, str]:
    """`vtav gcs status` as JSON, and as the table it prints."""
    r = s.gcs("status", "--json")
    assert r.returncode == 0, r.stderr
    table = s.gcs("status")
    assert table.returncode == 0, table.stderr
    return json.loads(r.stdout), table.stdout


def test_mavlink_unsigned_is_said_lets_unsigned_sets_through_but_not_a_forced_disarm_in_flight(tmp_path):
    s = Sitl(tmp_path, UNSIGNED_INSTANCE, "--mavlink-unsigned", secure=True, lockstep=True)
    try:
        flying(s)
        out = s.output()
        assert f"MAVLink GCS: udpout:127.0.0.1:{s.gcs_port}   (UNSIGNED, --mavlink-unsigned:" in out, out
        st, table = gcs_status(s)
        assert st["mavlink"]["signed"] is False and st["mavlink"]["unsigned_asked"] is True
        assert "UNSIGNED (--mavlink-unsigned)" in table, table
        c = connect(f"udpin:127.0.0.1:{s.gcs_port}", wait_s=10)
        try:
            p = param_set(c, s.system, "SAC_GAMMA", 900.0)
            assert p is not None and p.param_value == 900.0
            ack = command_resent(c, s.system, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE)
            assert ack is not None and ack.result == M.MAV_RESULT_DENIED
            assert wait_text(c, "disarm refused: forced disarm needs a signed link") is not None
        finally:
            c.close()
        with s.client() as z:
            assert z.get_param("SAC_GAMMA")["value"] == 900.0
            st = z.status()
            heights = [t["height_m"] for t in z.telemetry(count=5)]
        assert st["armed"] is True and st["landed_state"] == "in_air", st
        assert all(8.0 < h < 12.0 for h in heights), heights
    finally:
        s.stop()


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    s = Sitl(tmp_path_factory.mktemp("mavlink-secure"), INSTANCE, secure=True, lockstep=True)
    try:
        flying(s)
        yield s
    finally:
        s.stop()


def test_the_secure_stack_signs_its_mavlink_link_with_a_key_of_its_secrets(secure):
    key_file = secure.secrets / sec.MAVLINK_KEY
    copy = secure.secrets / "operator" / sec.MAVLINK_KEY
    out = secure.output()
    assert f"MAVLink GCS: udpout:127.0.0.1:{secure.gcs_port}   (signed, MAVLink 2 signing: the key is " \
           f"{copy}" in out, out
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600 and stat.S_IMODE(copy.stat().st_mode) == 0o600
    assert load_signing_key(str(key_file)) == load_signing_key(str(copy))
    assert not (secure.secrets / "observer" / sec.MAVLINK_KEY).exists()  # the observer only reads
    st, table = gcs_status(secure)
    assert st["mavlink"]["signed"] is True and st["mavlink"]["unsigned_asked"] is False
    line = next(line for line in table.splitlines() if line.startswith("mavlink"))
    assert f"udpout:127.0.0.1:{secure.gcs_port} signed; unsigned refused " in line, table


def test_unsigned_parameter_sets_and_commands_change_nothing_and_are_counted(secure):
    with secure.client() as z:
        gamma = z.get_param("SAC_GAMMA")["value"]
        refused = z.status()["mavlink"]["unsigned_refused"]
    c = connect(f"udpin:127.0.0.1:{secure.gcs_port}", wait_s=10)  # it reads the vehicle: signing is no secret
    try:
        sent = 0
        for _ in range(3):
            c.mav.param_set_send(secure.system, 1, b"SAC_GAMMA", 777.0, M.MAV_PARAM_TYPE_REAL32)
            c.mav.command_long_send(secure.system, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE, 0, 0, 0, 0, 0)
            c.mav.command_long_send(secure.system, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
            sent += 3
            time.sleep(0.1)
        assert wait_for(c, "COMMAND_ACK", timeout=2.0) is None  # not even refused: never seen
        assert wait_for(c, "PARAM_VALUE", lambda m: m.param_id == "SAC_GAMMA", timeout=0.5) is None
    finally:
        c.close()
    with secure.client() as z:
        assert z.get_param("SAC_GAMMA")["value"] == gamma
        st = z.status()
        heights = [t["height_m"] for t in z.telemetry(count=5)]
    assert st["armed"] is True and st["landed_state"] == "in_air" and st["flight_mode"] == "hold", st
    assert all(8.0 < h < 12.0 for h in heights), heights
    assert st["mavlink"]["unsigned_refused"] >= refused + sent, st["mavlink"]
    shown, table = gcs_status(secure)
    assert shown["mavlink"]["unsigned_refused"] >= refused + sent
    line = next(line for line in table.splitlines() if line.startswith("mavlink"))
    assert f"unsigned refused {shown['mavlink']['unsigned_refused']}" in line, table


def test_a_client_with_the_key_sets_parameters_and_may_force_a_disarm_in_flight(secure):
    key = load_signing_key(str(secure.secrets / "operator" / sec.MAVLINK_KEY))
    c = connect(f"udpin:127.0.0.1:{secure.gcs_port}", key=key, wait_s=10)
    try:
        p = param_set(c, secure.system, "SAC_GAMMA", 900.0)
        assert p is not None and p._signed and p.param_value == 900.0
        with secure.client() as z:
            assert z.get_param("SAC_GAMMA")["value"] == 900.0
        ack = command_resent(c, secure.system, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    finally:
        c.close()
    assert secure.status()["armed"] is False
