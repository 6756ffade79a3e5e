"""Faults of the simulator's side of its link: loss, duplication, reordering, delay with jitter, late datagrams
and corrupted bytes, for each direction, drawn from random streams of their own.

Every datagram given to a :class:`FaultPath` (one the simulator sends, or one it has read from its socket)
meets the faults in this order:

1. ``loss``: it is dropped.
2. ``corrupt``: one payload byte of every MAVLink frame in it is flipped. A CRC-16 detects every error within
   one byte, so every frame fails its CRC and the receiver refuses the whole datagram.
3. delay: it leaves ``delay_ms`` plus a uniform 0 .. ``jitter_ms`` later (datagrams overtake each other when
   the jitter exceeds their spacing); ``late``: ``late_ms`` later still, so that newer ones overtake it.
4. ``reorder``: it is held back and leaves right after the next datagram (or ``REORDER_HOLD_S`` later, when
   none follows).
5. ``duplicate``: a copy leaves too, with a delay and a jitter of its own.

Each datagram takes ``N_DRAWS`` uniforms whatever happens to it, so the fate of the n-th datagram depends on n
and the seed alone: turning duplication on does not change which datagrams are lost. The two directions have
their own streams, spawned from the run's seed (:func:`streams`), apart from the sensor noise's: a run's noise
is the same with the faults on or off. :class:`FaultyLink` is the simulator's MAVLink link with a path on each
side; a clean link (``LinkFaultConfig.active`` false) is the plain link, with nothing in the way.
"""

from __future__ import annotations

import heapq
import select
import time
from collections import deque

import numpy as np

from protocols.mavlink_link import UDP_MAX, MavlinkLink
from simulator.config import LinkFaultConfig

N_DRAWS = 9  # loss, corrupt, byte, xor, jitter, late, reorder, duplicate, jitter of the copy
REORDER_HOLD_S = 0.25  # a datagram held back behind the next one leaves at the latest this long after
STATS = ("datagrams", "dropped", "corrupted", "corrupted_frames", "delayed", "late", "reordered", "duplicated")


def streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The random streams of the two directions (send, receive), spawned from the run's seed; the sensor
    noise is drawn from ``PCG64(seed)`` directly, a stream neither of these is."""
    send, receive = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(send), np.random.default_rng(receive)


def frame_payloads(data: bytes) -> list[tuple[int, int]] | None:
    """(start, length) of the payload of every MAVLink frame in a datagram of whole frames (v2 or v1); None
    when it is not one."""
    spans = []
    i, n = 0, len(data)
    while i < n:
        if data[i] == 0xFD and i + 10 <= n:
            head, tail = 10, 2 + (13 if data[i + 2] & 1 else 0)
        elif data[i] == 0xFE and i + 6 <= n:
            head, tail = 6, 2
        else:
            return None
        plen = data[i + 1]
        end = i + head + plen + tail
        if end > n or plen == 0:
            return None
        spans.append((i + head, plen))
        i = end
    return spans


def corrupt(data: bytes, u_byte: float, u_xor: float) -> tuple[bytes, int]:
    """The datagram with one payload byte of every frame flipped (at the fraction ``u_byte`` of the payload,
    XOR 1 + ``u_xor`` * 255, never 0), and the number of frames hit. A datagram that is not whole frames has
    one byte flipped anywhere (it counts as one)."""
    if not data:
        return data, 0
    b = bytearray(data)
    x = 1 + int(u_xor * 255)
    spans = frame_payloads(data)
    if spans is None:
        b[int(u_byte * len(b))] ^= x
        return bytes(b), 1
    for start, n in spans:
        b[start + int(u_byte * n)] ^= x
    return bytes(b), len(spans)


class FaultPath:
    """One direction through the faults: datagrams in with :meth:`push`, out in the order of their time with
    :meth:`push` and :meth:`due`. Times are seconds of a monotonic clock the caller gives."""

    def __init__(self, cfg: LinkFaultConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.stats = dict.fromkeys(STATS, 0)
        self._queue: list = []  # heap of (due, seq, data, addr)
        self._seq = 0
        self._held = None  # (due, data, addr, since): held back behind the next datagram

    def push(self, data: bytes, now: float, addr=None, on: bool = True) -> list:
        """Give one datagram to the faults at ``now``; returns the (data, addr) to deliver now, in order (it,
        when nothing delays it, and whatever else is due). ``on`` false passes it through untouched."""
        self.stats["datagrams"] += 1
        held, self._held = self._held, None
        due = self._fault(data, now, addr) if on else self._schedule(now, data, addr)
        if held is not None:  # the next datagram has come: the one held back leaves after it
            self._schedule(max(held[0], now if due is None else due), held[1], held[2])
        return self.due(now)

    def _fault(self, data: bytes, now: float, addr) -> float | None:
        """Draw the datagram's fate and schedule it; its time, or None when it is lost."""
        c, st = self.cfg, self.stats
        u = self.rng.random(N_DRAWS).tolist()
        if u[0] < c.loss:
            st["dropped"] += 1
            return None
        if u[1] < c.corrupt:
            data, frames = corrupt(data, u[2], u[3])
            st["corrupted"] += 1
            st["corrupted_frames"] += frames
        delay_ms = c.delay_ms + u[4] * c.jitter_ms
        if u[5] < c.late and c.late_ms > 0:
            delay_ms += c.late_ms
            st["late"] += 1
        if delay_ms > 0:
            st["delayed"] += 1
        due = now + delay_ms * 1e-3
        if u[6] < c.reorder:
            st["reordered"] += 1
            self._held = (due, data, addr, now)
        else:
            self._schedule(due, data, addr)
        if u[7] < c.duplicate:
            st["duplicated"] += 1
            self._schedule(now + (c.delay_ms + u[8] * c.jitter_ms) * 1e-3, data, addr)
        return due

    def _schedule(self, due: float, data: bytes, addr) -> float:
        self._seq += 1
        heapq.heappush(self._queue, (due, self._seq, data, addr))
        return due

    def due(self, now: float) -> list:
        """The (data, addr) whose time has come, in order; removed from the path."""
        held = self._held
        if held is not None and now - held[3] >= REORDER_HOLD_S:  # nothing followed it: it leaves anyway
            self._held = None
            self._seq += 1
            heapq.heappush(self._queue, (max(held[0], now), self._seq, held[1], held[2]))
        out = []
        q = self._queue
        while q and q[0][0] <= now:
            _, _, data, addr = heapq.heappop(q)
            out.append((data, addr))
        return out

    def next_due(self) -> float | None:
        """When the next datagram waiting is due (None when none waits)."""
        t = self._queue[0][0] if self._queue else None
        if self._held is not None:
            release = self._held[3] + REORDER_HOLD_S
            t = release if t is None else min(t, release)
        return t

    def pending(self) -> int:
        return len(self._queue) + (self._held is not None)


class FaultyLink(MavlinkLink):
    """The simulator's link with faults on both sides: what it sends passes the send path on its way to the
    socket, what the socket receives passes the receive path before it is decoded. Datagrams that wait go out
    from :meth:`recv`, which wakes for them, so they leave within the simulator's step work of their time (in
    lockstep a delay is a delay in wall time: the step waits). ``faults_on`` is set by the simulator when the
    table has a ``start_s``/``end_s`` window."""

    def __init__(self, url: str, source_system: int, source_component: int, *, faults: LinkFaultConfig,
                 seed: int, **kw) -> None:
        super().__init__(url, source_system, source_component, **kw)
        send, receive = streams(seed)
        self.faults = faults
        self.out = FaultPath(faults, send)
        self.into = FaultPath(faults, receive)
        self.faults_on = faults.covers(None)
        self._ready: deque = deque()

    def send_bytes(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        for d, _ in self.out.push(data, time.monotonic(), on=self.faults_on):
            MavlinkLink.send_bytes(self, d)
        return True

    def _pump(self, now: float) -> None:
        """Send what is due, and take everything the socket holds into the receive path."""
        for d, _ in self.out.due(now):
            MavlinkLink.send_bytes(self, d)
        while True:
            try:
                data, addr = self.sock.recvfrom(UDP_MAX)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break
            self._ready.extend(self.into.push(data, now, addr, on=self.faults_on))
        self._ready.extend(self.into.due(now))

    def recv_nowait(self) -> list | None:
        self._pump(time.monotonic())
        if not self._ready:
            return None
        data, addr = self._ready.popleft()
        return self._decode(data, addr)

    def recv(self, timeout: float, spin: float = 0.0) -> list | None:
        """Wait up to ``timeout`` s for one datagram through the receive path, sending what falls due meanwhile."""
        deadline = time.monotonic() + timeout
        while True:
            r = self.recv_nowait()
            if r is not None:
                return r
            now = time.monotonic()
            wake = deadline
            for t in (self.out.next_due(), self.into.next_due()):
                if t is not None and t < wake:
                    wake = t
            if now >= deadline:
                return None
            select.select([self.sock], [], [], max(wake - now, 0.0))

    def flush(self, timeout_s: float) -> None:
        """Send what still waits on the send path at its time (at most ``timeout_s`` from now): the end of a run
        is announced through the faults too."""
        end = time.monotonic() + timeout_s
        while self.out.pending():
            now = time.monotonic()
            if now >= end:
                return
            nd = self.out.next_due()
            if nd is not None and nd > now:
                time.sleep(min(nd, end) - now)
            for d, _ in self.out.due(time.monotonic()):
                MavlinkLink.send_bytes(self, d)

    def fault_stats(self) -> dict:
        """What the faults did, per direction, with what was still in flight."""
        return {"send": {**self.out.stats, "in_flight": self.out.pending()},
                "receive": {**self.into.stats, "in_flight": self.into.pending() + len(self._ready)}}
