"""MAVLink 2 over UDP, chosen by a pymavlink-style connection string, with counted (never fatal) bad input.

``udpin:HOST:PORT`` binds and answers whoever spoke last; ``udpout:HOST:PORT`` sends to that address
and receives the replies on the same socket. Several messages of one step travel in one datagram.

A ``udpin`` port is exclusive (no ``SO_REUSEADDR``): a second listener on it would share the datagrams
with the first and steal its peer, so it is refused with :class:`PortInUse` instead. A UDP port has no
TIME_WAIT, so a process restarted on the same port binds at once.

Signing (MAVLink 2, pymavlink's): with a key, outgoing frames are signed and incoming frames that are
unsigned, badly signed or replayed are refused and counted in ``LinkStats.unsigned_refused``; frames of
message ids this dialect does not know are counted as ``unknown_message`` and never delivered (pymavlink
returns them before it checks a signature, so delivering them would let unsigned frames through).
"""

from __future__ import annotations

import errno
import hashlib
import operator
import os
import select
import socket
import struct
import time
import types
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

UDP_MAX = 65535

try:  # pymavlink uses fastcrc too when it is installed; this path needs it
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover
    _mcrf4xx = None


class _HotType:
    """Precomputed decoding of one message type without strings (the messages of every lockstep step)."""

    def __init__(self, cls) -> None:
        self.cls = cls
        self.crc_extra = bytes((cls.crc_extra,))
        self.unpacker = cls.unpacker
        self.size = cls.unpacker.size
        lengths = cls.array_lengths
        starts = [sum(max(n, 1) for n in lengths[:i]) for i in range(len(lengths))]
        # for each field in declaration order: (start in the wire tuple, length or 0 for a scalar)
        self.fields = [(starts[o], lengths[o]) for o in cls.orders]
        # without arrays, the constructor's arguments are the wire tuple's items reordered: one C call
        self.args = None if any(lengths) else operator.itemgetter(*(starts[o] for o in cls.orders))


_HOT = {cls.id: _HotType(cls) for cls in (
    mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_hil_actuator_controls_message,
    mavlink.MAVLink_hil_state_message, mavlink.MAVLink_hil_state_quaternion_message,
    mavlink.MAVLink_hil_gps_message, mavlink.MAVLink_heartbeat_message)}


def decode_hot(frame: bytes):
    """Decode an unsigned MAVLink 2 frame of a hot type with its CRC checked, about twice as fast as
    pymavlink's general ``decode``; None for anything else (the caller then uses pymavlink's)."""
    if _mcrf4xx is None or frame[2] != 0:
        return None
    plen = frame[1]
    ht = _HOT.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
    if ht is None or len(frame) != plen + 12:
        return None
    if _mcrf4xx(frame[1:10 + plen] + ht.crc_extra) != (frame[10 + plen] | (frame[11 + plen] << 8)):
        return None  # let pymavlink classify the bad CRC
    payload = frame[10:10 + plen]
    if plen < ht.size:
        payload += bytes(ht.size - plen)
    t = ht.unpacker.unpack(payload[:ht.size])
    args = ht.args(t) if ht.args is not None else [t[a] if n == 0 else list(t[a:a + n]) for a, n in ht.fields]
    m = ht.cls(*args)
    m._msgbuf = frame
    m._crc = frame[10 + plen] | (frame[11 + plen] << 8)
    m._header = mavlink.MAVLink_header(m.id, 0, frame[3], plen, frame[4], frame[5], frame[6])
    return m


@dataclass
class LinkStats:
    """Counters of one link; bad input is counted here, never raised."""

    datagrams_in: int = 0
    datagrams_out: int = 0
    messages_in: int = 0
    bad_crc: int = 0
    malformed: int = 0
    unknown_message: int = 0
    wrong_system: int = 0
    unsigned_refused: int = 0
    peer_changes: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return (self.bad_crc + self.malformed + self.unknown_message + self.wrong_system
                + self.unsigned_refused)

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "extra"}
        d["dropped"] = self.dropped
        d.update(self.extra)
        return d


class PortInUse(OSError):
    """The UDP port a ``udpin`` link would listen on is already bound by another socket."""

    def __init__(self, host: str, port: int) -> None:
        super().__init__(errno.EADDRINUSE, f"UDP port {port} on {host} is in use (another process listens there)")
        self.host, self.port = host, port

    def __str__(self) -> str:
        return self.strerror


def parse_connection(url: str) -> tuple[str, str, int]:
    """Split ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` (``udp:`` means ``udpin:``) into its parts."""
    try:
        kind, host, port_s = url.split(":")
        port = int(port_s)
    except ValueError:
        raise ValueError(
            f"bad MAVLink connection string {url!r}: expected udpin:HOST:PORT or udpout:HOST:PORT"
        ) from None
    if kind == "udp":
        kind = "udpin"
    if kind not in ("udpin", "udpout"):
        raise ValueError(
            f"bad MAVLink connection string {url!r}: transport {kind!r} is not one of udpin, udpout")
    if not (0 <= port <= 65535):
        raise ValueError(f"bad MAVLink connection string {url!r}: port must be 0..65535")
    return kind, host, port


def load_signing_key(path: str) -> bytes:
    """A MAVLink 2 signing key from a file: 32 raw bytes, or 64 hexadecimal digits, or else a passphrase
    whose SHA-256 is the key (MAVProxy's ``signing key PASSPHRASE`` convention)."""
    import hashlib

    raw = open(path, "rb").read()
    if len(raw) == 32:
        return raw
    text = raw.decode("utf-8", errors="replace").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    if not text:
        raise ValueError(f"signing key file {path} is empty; accepted: 32 bytes, 64 hex digits, or a passphrase")
    return hashlib.sha256(text.encode()).digest()


class TlogWriter:
    """Writes MAVLink frames in the .tlog format (8-byte big-endian microseconds, then the frame), in segments.

    ``NAME.tlog`` is the open segment; at ``segment_bytes`` it is renamed ``NAME-NNNNNN.tlog`` (sealed,
    numbered in order) and a new ``NAME.tlog`` begins, so the cap (``plumbing/logbudget.py``) can remove
    the oldest traffic first. Every segment starts on a frame: mavlogdump.py, MAVProxy and MAVExplorer read
    each one, and the whole traffic is :meth:`segments` in order (``cat NAME-*.tlog NAME.tlog``). A crash
    loses at most the last second. With ``rate_hz`` (a thinned real-time log) each per-step HIL message
    type is kept at most that often; every other message (commands, heartbeats, text) is kept. A write
    that fails, or a budget that stopped logging, stops this log and never its caller.
    """

    HOT_IDS = frozenset({mavlink.MAVLINK_MSG_ID_HIL_SENSOR, mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,
                         mavlink.MAVLINK_MSG_ID_HIL_STATE, mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
                         mavlink.MAVLINK_MSG_ID_HIL_GPS})

    def __init__(self, path: str, segment_bytes: int | None = None, rate_hz: float | None = None,
                 budget=None) -> None:
        from protocols.logcap import DEFAULT_SEGMENT_MB, MB, budget_for

        self.path = str(path)
        self.budget = budget if budget is not None else budget_for(self.path)
        settings = self.budget.settings if self.budget is not None else None
        self._segment_bytes = segment_bytes or (settings.segment_bytes if settings else int(DEFAULT_SEGMENT_MB * MB))
        rate_hz = rate_hz if rate_hz is not None else (settings.rate_hz if settings else None)
        self._every = 1.0 / rate_hz if rate_hz else None
        self._next: dict[int, float] = {}
        self.halted = self.budget is not None and self.budget.stopped is not None  # a full disk: nothing written
        stem = self.path[:-5] if self.path.endswith(".tlog") else self.path
        self._sealed_pattern = stem + "-{:06d}.tlog"
        done = self.segments(self.path)[:-1]  # an earlier run's segments: this one continues the numbering
        self._index = int(done[-1][len(stem) + 1:-5]) + 1 if done else 0
        self._open()

    @staticmethod
    def segments(path: str) -> list[str]:
        """The segments of the tlog ``path`` in order: the sealed ones, then ``path`` (whether or not it exists)."""
        import glob
        import re

        stem = path[:-5] if path.endswith(".tlog") else path
        sealed = [p for p in glob.glob(glob.escape(stem) + "-*.tlog") if re.fullmatch(r"-\d{6}\.tlog", p[len(stem):])]
        return sorted(sealed) + [path]

    def _open(self) -> None:
        self._f = open(self.path, "ab", buffering=1 << 16)
        self._size = self._f.tell()
        self._last_flush = time.monotonic()
        if self.budget is not None:
            self.budget.opened(self.path)

    def write(self, frame: bytes, t_usec: int | None = None) -> None:
        if self.halted:
            return
        if self._every is not None and len(frame) > 9 and frame[0] == 0xFD:
            mid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
            if mid in self.HOT_IDS:
                now = time.monotonic()
                if now < self._next.get(mid, 0.0):
                    return
                self._next[mid] = now + self._every
        if t_usec is None:
            t_usec = int(time.time() * 1e6)
        try:
            self._f.write(struct.pack(">Q", t_usec) + frame)
            self._size += 8 + len(frame)
            if self._size >= self._segment_bytes:
                self._seal()
            now = time.monotonic()
            if now - self._last_flush > 1.0:  # a crash loses at most the last second
                self._f.flush()
                self._last_flush = now
                if os.fstat(self._f.fileno()).st_nlink == 0:  # removed by the cap as a dead process's
                    self._f.close()
                    self._open()
                if self.budget is not None and self.budget.stopped:
                    self._halt(None)
        except OSError as e:  # the disk is full, or failing: stop this log, not the link
            self._halt(f"writing {self.path} failed: {e}")

    def _seal(self) -> None:
        self._f.close()
        os.replace(self.path, self._sealed_pattern.format(self._index))
        self._index += 1
        self._open()
        if self.budget is not None:
            self.budget.sealed()

    def _halt(self, reason: str | None) -> None:
        from protocols.logcap import stop_writer

        self.halted = True
        stop_writer(self._f, self.budget, reason, self.path)

    def close(self) -> None:
        if self._f.closed:
            return
        try:
            self._f.flush()
            os.fsync(self._f.fileno())
        except OSError:
            pass
        self._f.close()
        if self.budget is not None:
            self.budget.released(self.path)


def _check_signature(mav, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """pymavlink's ``MAVLink.check_signature`` with the order fixed: the signature is verified *before*
    the stream's timestamp is advanced, so one forged frame with a far-future timestamp cannot lock the
    real sender out (pymavlink 2.4 records the timestamp first). Timestamp rules are pymavlink's: a known
    stream must move forward; a new stream may be at most 60 s behind our own timestamp."""
    sig = mav.signing
    if len(msgbuf) < 13:
        return False
    h = hashlib.sha256()
    h.update(sig.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    link_id = msgbuf[-13]
    tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    timestamp = tlow + (thigh << 32)
    key = (link_id, src_system, src_component)
    last = sig.stream_timestamps.get(key)
    if last is not None:
        if timestamp <= last:
            return False  # replayed or reordered
    elif timestamp + 6000 * 1000 < sig.timestamp:
        return False  # a new stream more than a minute in the past
    sig.stream_timestamps[key] = timestamp
    sig.timestamp = max(sig.timestamp, timestamp)
    return True


class MavlinkLink:
    """One MAVLink 2 UDP link: pack, send, receive, decode, filter by system id, count what is dropped."""

    def __init__(
        self,
        url: str,
        source_system: int,
        source_component: int,
        *,
        accept_system: int | None = None,
        tlog: TlogWriter | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.url = url
        self.kind, host, port = parse_connection(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if self.kind == "udpin":
            self._bind_exclusive(host, port, tlog)
            self.peer: tuple[str, int] | None = None
        else:
            self.sock.bind(("0.0.0.0" if host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
            self.peer = (socket.gethostbyname(host), port)
        self.sock.setblocking(False)
        self.local_address = self.sock.getsockname()
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.mav.check_signature = types.MethodType(_check_signature, self.mav)
        self.accept_system = accept_system
        self.stats = LinkStats()
        self.tlog = tlog
        self.signing = False
        if signing_key is not None:
            self.enable_signing(signing_key)
        self.on_peer_change: Callable[[tuple[str, int]], None] | None = None
        self.skip_ids: frozenset[int] = frozenset()  # message ids not even decoded (see _fast_decode)

    def _bind_exclusive(self, host: str, port: int, tlog: TlogWriter | None) -> None:
        """Bind the listening socket without SO_REUSEADDR; on failure close the socket and the tlog (the
        link owns both) and raise PortInUse, or an OSError that names the address."""
        try:
            self.sock.bind((host, port))
        except OSError as e:
            self.sock.close()
            if tlog is not None:
                tlog.close()
            if e.errno == errno.EADDRINUSE:
                raise PortInUse(host, port) from None
            raise OSError(f"cannot listen on {self.url}: {e.strerror or e}") from None

    # --- signing -------------------------------------------------------------------------------
    def enable_signing(self, key: bytes, link_id: int = 0) -> None:
        """MAVLink 2 signing (pymavlink's): outgoing frames signed, unsigned or badly signed ones refused."""
        if len(key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
        self.mav.signing.secret_key = key
        self.mav.signing.link_id = link_id
        self.mav.signing.timestamp = int((time.time() - 1420070400) * 100 * 1000)
        self.mav.signing.sign_outgoing = True
        self.mav.signing.allow_unsigned_callback = None
        self.signing = True

    # --- sending -------------------------------------------------------------------------------
    def pack(self, msg) -> bytes:
        """One frame, with the next sequence number (``msg.pack`` alone would leave ``seq`` at 0)."""
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame

    _HDR = struct.Struct("<BBBBBBBHB")
    _CRC = struct.Struct("<H")

    def frame(self, msg_id: int, crc_extra: bytes, payload: bytes) -> bytes | None:
        """A MAVLink 2 frame from a payload already packed in wire order (the per-step messages, where
        building a pymavlink message object costs more than the rest); None on a signed link."""
        if self.signing or _mcrf4xx is None:
            return None
        payload = payload.rstrip(b"\x00") or b"\x00"  # MAVLink 2 truncates trailing zero bytes
        mav = self.mav
        hdr = self._HDR.pack(0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                             msg_id & 0xFFFF, msg_id >> 16)
        mav.seq = (mav.seq + 1) & 255
        body = hdr + payload
        return body + self._CRC.pack(_mcrf4xx(body[1:] + crc_extra))

    def send(self, *msgs) -> bytes:
        """Pack the messages into one datagram and send it to the peer; returns the datagram."""
        return self.send_frames([self.pack(m) for m in msgs])

    def send_frames(self, frames: list[bytes]) -> bytes:
        """Send the frames in one datagram, then record them (:meth:`log_sent`); returns the datagram."""
        data = b"".join(frames)
        self.send_bytes(data)
        self.log_sent(frames)
        return data

    def log_sent(self, frames: Iterable[bytes]) -> None:
        """Write frames sent to the tlog, one record each, when one is open. A caller that measures the send
        (the loop's answer, the simulator's sample) sends with :meth:`send_bytes` and records after its
        measure; :meth:`send_bytes` alone records nothing (resends, and what link faults delay)."""
        if self.tlog is not None:
            for f in frames:
                self.tlog.write(f)

    def send_bytes(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(data, self.peer)
        except (BlockingIOError, ConnectionRefusedError, OSError):
            # a peer that is gone is not our crash; lockstep resends, real time moves on
            return False
        self.stats.datagrams_out += 1
        return True

    # --- receiving -----------------------------------------------------------------------------
    def _decode(self, data: bytes, addr) -> list:
        st = self.stats
        st.datagrams_in += 1
        if not data:  # an empty datagram holds no frame: count it like any other bad input
            st.malformed += 1
            return []
        msgs = self._fast_decode(data)
        if msgs is None:  # not a clean sequence of whole frames: let pymavlink's parser sort it out
            try:
                msgs = self.mav.parse_buffer(data)
            except Exception:  # pymavlink raises on some malformed input even in robust mode
                st.malformed += 1
                self._reset_parser()
                return []
            # a datagram is a whole set of frames: never let a broken one bleed into the next datagram
            if self.mav.buf_len() != 0:
                st.malformed += 1
                self._reset_parser()
        if not msgs:
            return []
        out = []
        for m in msgs:
            mtype = m._type
            if mtype == "BAD_DATA":
                reason = getattr(m, "reason", "")
                if "CRC" in reason:
                    st.bad_crc += 1
                elif "unknown" in reason.lower():
                    st.unknown_message += 1
                elif "sign" in reason.lower():
                    st.unsigned_refused += 1
                else:
                    st.malformed += 1
                continue
            if mtype.startswith("UNKNOWN_"):
                # an id outside the dialect: its CRC and signature cannot be checked, so it is not used
                st.unknown_message += 1
                continue
            if self.accept_system is not None and m.get_srcSystem() != self.accept_system:
                st.wrong_system += 1
                continue
            out.append(m)
        if out:
            if self.kind == "udpin" and addr != self.peer:
                if self.peer is not None:
                    st.peer_changes += 1
                self.peer = addr
                if self.on_peer_change is not None:
                    self.on_peer_change(addr)
            st.messages_in += len(out)
            if self.tlog is not None:
                for m in out:
                    self.tlog.write(bytes(m.get_msgbuf()))
        return out

    def _fast_decode(self, data: bytes) -> list | None:
        """Split a datagram of whole MAVLink 2 frames and decode each (CRC and signature checked by
        pymavlink's ``decode``); None when it is not such a datagram. About half the cost of parse_buffer."""
        out = []
        n = len(data)
        i = 0
        decode = self.mav.decode
        hot = not self.signing
        skip = self.skip_ids
        while i < n:
            if data[i] != 0xFD or i + 10 > n:
                return None
            end = i + data[i + 1] + 12 + (13 if data[i + 2] & 1 else 0)
            if end > n:
                return None
            if hot and skip and (data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)) in skip:
                i = end  # a message this receiver never uses (unsigned link only: signed ones are all checked)
                continue
            if hot:
                m = decode_hot(data[i:end])
                if m is not None:
                    out.append(m)
                    i = end
                    continue
            try:
                out.append(decode(bytearray(data[i:end])))
            except Exception as e:  # pymavlink's MAVError and struct errors: classify like robust parsing
                out.append(mavlink.MAVLink_bad_data(bytearray(data[i:end]), str(e)))
            i = end
        return out

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def recv_nowait(self) -> list | None:
        """Decode one waiting datagram; None when nothing is waiting, [] when it held nothing usable."""
        try:
            data, addr = self.sock.recvfrom(UDP_MAX)
        except (BlockingIOError, InterruptedError):
            return None
        except ConnectionRefusedError:
            return None
        return self._decode(data, addr)

    def recv(self, timeout: float, spin: float = 0.001) -> list | None:
        """Wait up to ``timeout`` s for one datagram: busy-poll for ``spin`` s (a lockstep reply usually comes
        within it, and waking from a blocking call costs more than the round trip), yielding the core to
        anything else runnable between polls, then block in select."""
        r = self.recv_nowait()
        if r is not None:
            return r
        t0 = time.perf_counter()
        deadline = t0 + timeout
        spin_end = t0 + min(spin, timeout)
        yield_ = os.sched_yield
        while time.perf_counter() < spin_end:
            r = self.recv_nowait()
            if r is not None:
                return r
            yield_()
        while True:
            left = deadline - time.perf_counter()
            if left <= 0:
                return None
            ready, _, _ = select.select([self.sock], [], [], left)
            if ready:
                r = self.recv_nowait()
                if r is not None:
                    return r

    def drain(self) -> Iterable:
        """Every message waiting now."""
        while True:
            r = self.recv_nowait()
            if r is None:
                return
            yield from r

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()
        if self.tlog is not None:
            self.tlog.close()
            self.tlog = None
