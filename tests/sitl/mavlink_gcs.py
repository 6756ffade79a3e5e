"""A pymavlink ground station for the SITL tests: a client (signed or not), STATUSTEXTs kept whatever a test was
waiting for, waits for a message, commands (acknowledged; resent as ground stations do), parameter sets, and
message counts over a window. Importing it makes mavutil speak MAVLink 2 from the first frame."""

from __future__ import annotations

import hashlib
import os
import time

from pymavlink import mavutil

# mavutil starts in MAVLink 1 and switches on the first MAVLink 2 frame it hears; a signing client must
# speak MAVLink 2 from its first frame (and the switch would drop its key), so start in MAVLink 2
os.environ["MAVLINK20"] = "1"
mavutil.set_dialect(mavutil.current_dialect)

M = mavutil.mavlink
# MAVProxy's `signing key PASSPHRASE` uses sha256(PASSPHRASE) as the key; this one has no whitespace byte at
# either end (the autopilot reads the key file with strip())
PASSPHRASE = "vtav-signing-test"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()


def connect(url: str, key: bytes | None = None, wait_s: float = 15.0, component: int = 190):
    """A mavutil client; waits for the first message so it knows where to answer (udpin)."""
    c = mavutil.mavlink_connection(url, source_system=255, source_component=component)
    if key is not None:
        c.setup_signing(key, sign_outgoing=True)
    c.target_system, c.target_component = 1, 1
    if url.startswith("udpin"):
        assert c.recv_match(blocking=True, timeout=wait_s) is not None, "no message from the autopilot"
    return c


TEXTS: dict[int, list[str]] = {}  # every STATUSTEXT a client has seen, whatever it was waiting for


def texts(c) -> list[str]:
    return TEXTS.setdefault(id(c), [])


def seen(c, m) -> None:
    """Keep a STATUSTEXT among the texts the client has seen (whatever it was waiting for)."""
    if m is not None and m.get_type() == "STATUSTEXT":
        texts(c).append(m.text)


def wait_for(c, mtype, cond=lambda m: True, timeout: float = 3.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.recv_match(blocking=True, timeout=max(0.01, deadline - time.monotonic()))
        seen(c, m)
        if m is not None and m.get_type() == mtype and cond(m):
            return m
    return None


def wait_text(c, needle: str, timeout: float = 3.0) -> str | None:
    """A STATUSTEXT containing ``needle``, seen already or arriving within ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        for t in texts(c):
            if needle in t:
                texts(c).remove(t)
                return t
        if time.monotonic() > deadline:
            return None
        wait_for(c, "STATUSTEXT", lambda m: needle in m.text, timeout=min(0.2, timeout))


def drain(c) -> None:
    while (m := c.recv_match(blocking=False)) is not None:
        seen(c, m)


def command(c, cmd: int, *params: float, timeout: float = 3.0):
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(1, 1, cmd, 0, *p)
    return wait_for(c, "COMMAND_ACK", lambda m: m.command == cmd, timeout)


def param_set(c, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32, timeout: float = 3.0):
    c.mav.param_set_send(1, 1, name.encode(), value, ptype)
    return wait_for(c, "PARAM_VALUE", lambda m: m.param_id == name, timeout)


def count(c, seconds: float) -> dict:
    """Messages of each type that arrive within a window of ``seconds``."""
    n: dict[str, int] = {}
    end = time.monotonic() + seconds
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return n
        m = c.recv_match(blocking=True, timeout=left)
        seen(c, m)
        if m is not None:
            n[m.get_type()] = n.get(m.get_type(), 0) + 1


# --- the builders alone (no processes) -------------------------------------------------------------------


def command_resent(c, system: int, cmd: int, *params: float, timeout: float = 2.0, tries: int = 3):
    """COMMAND_LONG, resent (confirmation 1, 2) when no COMMAND_ACK comes, as ground stations do."""
    p = list(params) + [0.0] * (7 - len(params))
    for confirmation in range(tries):
        c.mav.command_long_send(system, 1, cmd, confirmation, *p)
        ack = wait_for(c, "COMMAND_ACK", lambda m: m.command == cmd, timeout)
        if ack is not None:
            return ack
    return None


def joined_text(c, needle: str, timeout: float = 3.0) -> bool:
    """Whether ``needle`` is in the STATUSTEXTs seen, their chunks (50 characters each) joined in order."""
    deadline = time.monotonic() + timeout
    while needle not in "".join(texts(c)):
        if time.monotonic() > deadline:
            return False
        wait_for(c, "STATUSTEXT", timeout=0.2)
    return True
