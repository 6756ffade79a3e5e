"""The ceiling of lockstep: two minimal processes that only exchange and decode HIL_SENSOR and
HIL_ACTUATOR_CONTROLS with pymavlink over loopback UDP, busy-polling non-blocking sockets."""

from __future__ import annotations

import socket
import sys
import time

from pymavlink.dialects.v20 import common as mavlink


def sim(port: int, n: int) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=220)
    peer = None
    while peer is None:
        try:
            _, peer = s.recvfrom(65535)
        except BlockingIOError:
            pass
    time.sleep(0.05)
    while True:  # drain the extra hellos
        try:
            s.recvfrom(65535)
        except BlockingIOError:
            break
    t0 = time.perf_counter()
    for k in range(1, n + 1):
        msg = mavlink.MAVLink_hil_sensor_message(k, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0,
                                                 0.0, 10.0, 20.0, 0x1FFF, 0)
        s.sendto(msg.pack(mav), peer)
        while True:
            try:
                data, _ = s.recvfrom(65535)
            except BlockingIOError:
                continue
            if data == b"hello":  # a late greeting of the peer, not MAVLink
                continue
            msgs = mav.parse_buffer(data)
            if msgs and msgs[0].time_usec == k:
                break
    dt = time.perf_counter() - t0
    s.sendto(b"STOP", peer)
    print(f"{n / dt:.1f}")


def autopilot(port: int) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setblocking(False)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    controls = [0.5] * 16
    last_hello = 0.0
    started = False
    t_end = time.perf_counter() + 120.0  # bounded: stops by itself even if the other side never says STOP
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
        msgs = mav.parse_buffer(data)
        if not msgs:
            continue
        m = msgs[0]
        s.sendto(mavlink.MAVLink_hil_actuator_controls_message(m.time_usec, controls, 0, 1).pack(mav), addr)


if __name__ == "__main__":
    if sys.argv[1] == "sim":
        sim(int(sys.argv[2]), int(sys.argv[3]))
    else:
        autopilot(int(sys.argv[2]))
