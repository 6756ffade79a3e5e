"""The ceilings of lockstep, each two minimal processes on loopback UDP busy-polling non-blocking sockets:

- ``sim`` / ``autopilot``: exchange and decode HIL_SENSOR and HIL_ACTUATOR_CONTROLS with pymavlink (the
  reference the stack's targets use);
- ``raw-sim`` / ``raw-ap``: a raw ping-pong of datagrams of given sizes, nothing packed or parsed (the
  physical limit of the link: the system calls and the wake-ups alone).

The simulator side runs for a fixed wall time (bounded) and prints round trips per second."""

from __future__ import annotations

import socket
import struct
import sys
import time

#: The autopilot side stops by itself after this long, even if the other side never says STOP
PEER_MAX_S = 120.0
_K = struct.Struct("<Q")


def _bind(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    return s


def _greeted(s: socket.socket):
    """The peer's address, once its first hello came; the extra hellos drained."""
    peer = None
    while peer is None:
        try:
            _, peer = s.recvfrom(65535)
        except BlockingIOError:
            pass
    time.sleep(0.05)
    while True:
        try:
            s.recvfrom(65535)
        except BlockingIOError:
            return peer


def _pingpong(port: int, seconds: float, make, answers, first: bytes | None = None) -> None:
    """The simulator side: once the peer said hello (and was sent ``first``), ``make(k)`` out and, busy-polling,
    wait for the datagram that ``answers(data, k)``, for ``seconds``; prints round trips per second."""
    s = _bind(port)
    peer = _greeted(s)
    if first is not None:
        s.sendto(first, peer)
    t0 = time.perf_counter()
    t_end = t0 + seconds
    k = 0
    while True:
        k += 1
        s.sendto(make(k), peer)
        while True:
            try:
                data = s.recv(65535)
            except BlockingIOError:
                continue
            if answers(data, k):
                break
        if not k & 255 and time.perf_counter() >= t_end:
            break
    dt = time.perf_counter() - t0
    s.sendto(b"STOP", peer)
    print(f"{k / dt:.1f}")


def sim(port: int, seconds: float) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=220)

    def make(k):
        return mavlink.MAVLink_hil_sensor_message(k, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0,
                                                  0.0, 10.0, 20.0, 0x1FFF, 0).pack(mav)

    def answers(data, k):
        if data == b"hello":  # a late greeting of the peer, not MAVLink
            return False
        msgs = mav.parse_buffer(data)
        return bool(msgs) and msgs[0].time_usec == k

    _pingpong(port, seconds, make, answers)


def _serve(port: int, reply) -> None:
    """The autopilot side: say hello until the simulator is there, then answer each datagram with ``reply(data)``
    (None: no answer) until STOP."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setblocking(False)
    last_hello = 0.0
    started = False
    t_end = time.perf_counter() + PEER_MAX_S
    while time.perf_counter() < t_end:
        if not started and time.perf_counter() - last_hello > 0.01:
            s.sendto(b"hello", ("127.0.0.1", port))  # until the simulator is there
            last_hello = time.perf_counter()
        try:
            data, addr = s.recvfrom(65535)
        except (BlockingIOError, ConnectionRefusedError):
            continue
        started = True
        if data == b"STOP":
            return
        out = reply(data)
        if out is not None:
            s.sendto(out, addr)


def autopilot(port: int) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    controls = [0.5] * 16

    def reply(data):
        msgs = mav.parse_buffer(data)
        if not msgs:
            return None
        return mavlink.MAVLink_hil_actuator_controls_message(msgs[0].time_usec, controls, 0, 1).pack(mav)

    _serve(port, reply)


def raw_sim(port: int, seconds: float, up: int, down: int) -> None:
    """``up`` bytes out (the step's count in the first 8), a reply of ``down`` bytes back carrying it."""
    pad = bytes(max(up - 8, 0))

    def make(k):
        return _K.pack(k) + pad

    def answers(data, k):
        return data[:8] == _K.pack(k)

    _pingpong(port, seconds, make, answers, first=_K.pack(0) + bytes([down & 255, down >> 8]))


def raw_ap(port: int) -> None:
    pad = []  # the reply's padding, once the simulator said its size

    def reply(data):
        if pad:
            return data[:8] + pad[0]
        if len(data) == 10 and data[:8] == bytes(8):
            pad.append(bytes(max(data[8] | data[9] << 8, 8) - 8))
        return None

    _serve(port, reply)


if __name__ == "__main__":
    role = sys.argv[1]
    if role == "sim":
        sim(int(sys.argv[2]), float(sys.argv[3]))
    elif role == "autopilot":
        autopilot(int(sys.argv[2]))
    elif role == "raw-sim":
        raw_sim(int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]))
    else:
        raw_ap(int(sys.argv[2]))
