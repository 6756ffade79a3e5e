"""protocols/mavlink_link.py on real localhost sockets: bad input of every kind is counted, never raised;
signing accepts the signed and refuses (and counts) the unsigned, the badly signed and the replayed; a
listening port is exclusive."""

from __future__ import annotations

import os
import random
import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from protocols.mavlink_link import LinkStats, MavlinkLink, PortInUse, TlogWriter, parse_connection

pytestmark = pytest.mark.unit

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))


def heartbeat():
    return mavlink.MAVLink_heartbeat_message(15, 0, 0, 0, 3, 3)


def frame(sys_id: int = 255, comp: int = 190, msg=None, key: bytes | None = None) -> bytes:
    """One frame as a separate sender would pack it (its own MAVLink state, optionally signed)."""
    mav = mavlink.MAVLink(None, srcSystem=sys_id, srcComponent=comp)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        mav.signing.sign_outgoing = True
    return (msg or heartbeat()).pack(mav)


@pytest.fixture
def server():
    links = []

    def make(**kw):
        link = MavlinkLink("udpin:127.0.0.1:0", 1, 1, **kw)
        links.append(link)
        return link

    yield make
    for link in links:
        link.close()


@pytest.fixture
def raw():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s
    s.close()


def deliver(link: MavlinkLink, sock: socket.socket, data: bytes) -> list | None:
    sock.sendto(data, link.local_address)
    return link.recv(1.0)


def test_connection_strings():
    assert parse_connection("udpin:0.0.0.0:14550") == ("udpin", "0.0.0.0", 14550)
    assert parse_connection("udp:127.0.0.1:5") == ("udpin", "127.0.0.1", 5)
    assert parse_connection("udpout:127.0.0.1:14550") == ("udpout", "127.0.0.1", 14550)
    for bad in ("tcp:127.0.0.1:5760", "udpin:127.0.0.1", "udpout:h:99999", "nonsense"):
        with pytest.raises(ValueError, match="bad MAVLink connection string"):
            parse_connection(bad)


def test_round_trip_learns_peer_and_answers_on_the_sending_socket(server):
    srv = server()
    cli = MavlinkLink(f"udpout:127.0.0.1:{srv.local_address[1]}", 255, 190)
    try:
        cli.send(heartbeat())
        got = srv.recv(1.0)
        assert [m.get_type() for m in got] == ["HEARTBEAT"]
        assert srv.peer == cli.local_address
        srv.send(heartbeat(), heartbeat())  # two frames, one datagram, back to where the client sent from
        back = cli.recv(1.0)
        assert [m.get_srcSystem() for m in back] == [1, 1]
        # the sequence number moves on with every frame sent (it stayed 0 before)
        assert [m.get_seq() for m in back] == [0, 1]
        assert srv.stats.messages_in == 1 and srv.stats.dropped == 0
    finally:
        cli.close()


def test_garbage_bad_crc_truncated_empty_and_wrong_system_are_counted(server, raw):
    srv = server(accept_system=255)
    good = frame()
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert deliver(srv, raw, bytes(bad_crc)) == []
    assert srv.stats.bad_crc == 1
    assert deliver(srv, raw, good[:-3]) == []  # truncated
    assert deliver(srv, raw, b"") == []  # empty
    assert deliver(srv, raw, b"\x00\x01garbage\xfd\xfe\xff" * 7) == []
    assert srv.stats.malformed >= 3
    assert deliver(srv, raw, frame(sys_id=7)) == []
    assert srv.stats.wrong_system == 1
    assert srv.peer is None  # nothing usable arrived: no peer learned from junk
    # a good frame after all that is still decoded: no broken state bleeds across datagrams
    got = deliver(srv, raw, good)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    # and a good frame followed by junk in the same datagram: the frame is used, the junk counted
    before = srv.stats.malformed
    got = deliver(srv, raw, good + b"\xfd\x09\x00")
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert srv.stats.malformed == before + 1
    assert srv.stats.datagrams_in == 7


def test_unknown_message_ids_are_counted_and_never_delivered(server, raw):
    srv = server()
    f = bytearray(frame())
    f[7:10] = (60123).to_bytes(3, "little")  # an id this dialect does not know
    assert deliver(srv, raw, bytes(f)) == []
    assert srv.stats.unknown_message == 1
    assert srv.peer is None


def test_flood_of_hostile_datagrams_is_counted_within_bounds(server, raw):
    srv = server()
    rng = random.Random(7)
    good = frame()
    kinds = [
        lambda: os.urandom(rng.randint(1, 300)),
        lambda: b"\xfd" + os.urandom(rng.randint(0, 280)),  # starts like MAVLink 2
        lambda: b"\xfe" + os.urandom(rng.randint(0, 270)),  # starts like MAVLink 1
        lambda: good[: rng.randint(1, len(good) - 1)],
        lambda: bytes(b ^ (1 << rng.randint(0, 7)) if i == rng.randint(10, len(good) - 1) else b
                      for i, b in enumerate(good)),
    ]
    n = 1500
    delivered = 0
    processed = 0
    t0 = time.perf_counter()
    for i in range(n):
        raw.sendto(kinds[i % len(kinds)](), srv.local_address)
        if i % 50 == 49:  # drain as we go so the socket buffer never overflows
            for _ in srv.drain():
                delivered += 1
    while processed < n and time.perf_counter() - t0 < 10.0:
        r = srv.recv(0.2)
        if r is None:
            break
        delivered += len(r)
        processed = srv.stats.datagrams_in
    elapsed = time.perf_counter() - t0
    st = srv.stats
    assert st.datagrams_in == n
    # every datagram was either a (rarely, by chance) valid frame or counted as refused
    assert st.dropped + delivered >= n
    assert st.malformed > 0 and st.bad_crc > 0
    assert elapsed < 10.0


def test_signed_link_pair_accepts_signed_and_refuses_unsigned(server, raw):
    srv = server(signing_key=KEY)
    cli = MavlinkLink(f"udpout:127.0.0.1:{srv.local_address[1]}", 255, 190, signing_key=KEY)
    try:
        cli.send(heartbeat())
        got = srv.recv(1.0)
        assert len(got) == 1 and got[0]._signed
        srv.send(heartbeat())
        back = cli.recv(1.0)
        assert len(back) == 1 and back[0]._signed
        # unsigned, MAVLink 1, and signed with another key: all refused and counted
        assert deliver(srv, raw, frame()) == []
        assert deliver(srv, raw, heartbeat().pack(mavlink.MAVLink(None, 255, 191), force_mavlink1=True)) == []
        assert deliver(srv, raw, frame(comp=192, key=OTHER_KEY)) == []
        assert srv.stats.unsigned_refused == 3
        # an unknown message id is not a way around signing
        f = bytearray(frame(comp=193))
        f[7:10] = (60123).to_bytes(3, "little")
        assert deliver(srv, raw, bytes(f)) == []
        assert srv.stats.messages_in == 1
        assert srv.peer == cli.local_address  # refused senders never take the link over
    finally:
        cli.close()


def test_signing_refuses_replays(server, raw):
    srv = server(signing_key=KEY)
    f = frame(comp=194, key=KEY)
    assert len(deliver(srv, raw, f)) == 1
    assert deliver(srv, raw, f) == []  # the very same frame again
    assert srv.stats.unsigned_refused == 1


def test_a_forged_future_timestamp_cannot_lock_out_the_real_sender(server, raw):
    srv = server(signing_key=KEY)
    real = mavlink.MAVLink(None, srcSystem=255, srcComponent=195)
    real.signing.secret_key = KEY
    real.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    real.signing.sign_outgoing = True
    assert len(deliver(srv, raw, heartbeat().pack(real))) == 1
    # the attacker copies the real stream's header, sets a far-future timestamp, cannot sign it
    forged = bytearray(heartbeat().pack(real))
    forged[-12:-6] = struct.pack("<IH", 0xFFFFFFFF, 0xFFFF)
    assert deliver(srv, raw, bytes(forged)) == []
    assert srv.stats.unsigned_refused == 1
    # the real sender carries on (pymavlink 2.4 alone would now refuse it as 'old timestamp')
    assert len(deliver(srv, raw, heartbeat().pack(real))) == 1


def test_signing_key_must_be_32_bytes():
    with pytest.raises(ValueError, match="32 bytes"):
        MavlinkLink("udpin:127.0.0.1:0", 1, 1, signing_key=b"short")


def test_stats_report_drops():
    s = LinkStats(bad_crc=1, malformed=2, unknown_message=3, wrong_system=4, unsigned_refused=5)
    d = s.as_dict()
    assert s.dropped == 15 and d["dropped"] == 15



def test_a_listening_port_is_exclusive_and_free_again_at_once(server, tmp_path):
    first = server()
    port = first.local_address[1]
    tlog = TlogWriter(str(tmp_path / "refused.tlog"))
    with pytest.raises(PortInUse, match=f"UDP port {port} on 127.0.0.1 is in use") as e:
        MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 1, tlog=tlog)
    assert e.value.port == port
    assert tlog._f.closed  # the refused link closed what it was given
    first.close()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # SO_REUSEADDR (as the simulator once set) too
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        with pytest.raises(PortInUse):
            MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 1)
    again = MavlinkLink(f"udpin:127.0.0.1:{port}", 1, 1)  # UDP has no TIME_WAIT: a restart binds at once
    assert again.local_address[1] == port
    again.close()
    with pytest.raises(OSError, match="cannot listen on udpin:192.0.2.1:"):  # an address not on this host
        MavlinkLink(f"udpin:192.0.2.1:{port}", 1, 1)
