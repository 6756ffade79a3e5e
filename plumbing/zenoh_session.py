"""Zenoh session configuration: peer mode, explicit listen/connect endpoints, multicast scouting off; with the
security sections of plumbing.zenoh_security when the session is a secure one. And :class:`RequestQueue`, how a
node that serves queries (the autopilot's, the simulator's) hands them from zenoh's threads to its own."""

from __future__ import annotations

import ipaddress
import json
import queue
import re
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

from protocols.addresses import Instance

DEFAULT_CONNECT = Instance(0).zenoh_listen()  # where a local `vtav sitl` (instance 0) listens
DEFAULT_TLS_CONNECT = Instance(0).zenoh_listen(tls=True)  # ... and where it listens under --secure
ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
LOCAL_PROTOCOLS = ("unixsock-stream",)  # endpoints that never leave the machine


class EndpointError(ValueError):
    """An endpoint that is not accepted; the message says what is."""


def check_endpoint(endpoint: object) -> str:
    """``endpoint`` if it looks like ``proto/address`` (``tcp/127.0.0.1:7447``), else EndpointError."""
    if not isinstance(endpoint, str) or not ENDPOINT_RE.match(endpoint):
        raise EndpointError(f"zenoh endpoint {endpoint!r} is not accepted; accepted: PROTO/ADDRESS such as "
                            "tcp/127.0.0.1:7447 or tcp/0.0.0.0:7447 (all interfaces)")
    return endpoint


def endpoints_of(value: str | Iterable[str] | None) -> list[str]:
    """The checked endpoints of an option's value: one, a comma-separated list, or a list of either (None: none);
    EndpointError names the one that is not accepted."""
    if value is None:
        return []
    items = [value] if isinstance(value, str) else list(value) if isinstance(value, list | tuple) else [value]
    out = []
    for item in items:
        if not isinstance(item, str):
            check_endpoint(item)
        out += [check_endpoint(e.strip()) for e in item.split(",")]
    return out


def endpoint_host(endpoint: str) -> str | None:
    """The host of ``proto/HOST:PORT`` (``[::1]`` without brackets), or None when it has none (a socket file)."""
    proto, _, address = check_endpoint(endpoint).partition("/")
    if proto in LOCAL_PROTOCOLS:
        return None
    address = address.split("#", 1)[0].split("?", 1)[0]  # zenoh's endpoint metadata and configuration
    if address.startswith("["):
        return address[1:].partition("]")[0]
    return address.rpartition(":")[0] or address


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` stays on this machine: 127.0.0.0/8, ::1, ``localhost``, or a socket file."""
    host = endpoint_host(endpoint)
    if host is None or host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a DNS name: it may resolve to any interface


def not_loopback(*endpoints: str | Iterable[str] | None) -> list[str]:
    """The endpoints among ``endpoints`` (each one, a comma-separated list or an iterable) that leave the machine."""
    return [e for group in endpoints for e in endpoints_of(group) if not is_loopback(e)]


def config_dict(*, listen: str | Iterable[str] | None = None, connect: str | Iterable[str] | None = None,
                mode: str = "peer", multicast: bool = False,
                security: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The JSON5 configuration of a session (plain data, for tests and for ``config_json``).

    ``listen``/``connect`` take one endpoint, a comma-separated list or an iterable. Multicast scouting
    is off unless asked for; gossip scouting stays on, so peers learn of each other through the ones
    they are connected to. ``security``: the sections of ``plumbing.zenoh_security`` (TLS, authentication,
    access control), merged in; then every endpoint must be a ``tls/`` one.
    """
    if mode not in ("peer", "client", "router"):
        raise EndpointError(f"zenoh mode {mode!r} is not accepted; accepted: peer, client, router")
    cfg: dict[str, Any] = {"mode": mode, "scouting": {"multicast": {"enabled": bool(multicast)}}}
    lst, con = endpoints_of(listen), endpoints_of(connect)
    if lst:
        cfg["listen"] = {"endpoints": lst}
    if con:
        cfg["connect"] = {"endpoints": con}
    if security:
        plain = [e for e in lst + con if not e.startswith("tls/")]
        if plain:
            raise EndpointError(f"zenoh endpoint(s) {', '.join(plain)} are not TLS; a secure session accepts "
                                "tls/HOST:PORT only (e.g. tls/127.0.0.1:7447)")
        from plumbing.zenoh_security import merge

        # a peer listens on tcp/[::]:0 unless told otherwise: a secure one listens only where it is told
        cfg.setdefault("listen", {"endpoints": []})
        cfg = merge(cfg, security)
    return cfg


def make_config(**kw: Any):
    """A ``zenoh.Config`` built from :func:`config_dict` (same keywords)."""
    import zenoh

    return zenoh.Config.from_json5(json.dumps(config_dict(**kw)))


def open_session(**kw: Any):
    """``zenoh.open`` on :func:`make_config` (same keywords); raises EndpointError on a bad endpoint."""
    import zenoh

    cfg = make_config(**kw)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as e:
        d = config_dict(**kw)
        where = ", ".join(f"{k} {' '.join(d[k]['endpoints'])}" for k in ("listen", "connect") if k in d)
        why = re.sub(r" at \S+\.rs:\d+\.?", "", str(e)).strip()
        hint = " (another vehicle with the same --instance? choose --instance or --zenoh)" \
            if "in use" in why else ""
        raise EndpointError(f"could not open a zenoh session ({where}): {why}{hint}") from None


class RequestQueue:
    """Queries handed over from zenoh's callback threads to one serving thread of the node's own.

    Zenoh's threads only enqueue (a full queue is answered at once with ``busy``, a refusal payload, so a flood
    of requests never blocks zenoh nor waits in line unbounded); the serving thread takes ``(kind, query, data)``
    items in order from :meth:`serve` until the node closes.
    """

    def __init__(self, maxsize: int, busy: bytes) -> None:
        import zenoh

        self._q: queue.Queue = queue.Queue(maxsize=maxsize)
        self._busy, self._json = busy, zenoh.Encoding.APPLICATION_JSON

    def callback(self, kind: str) -> Callable:
        """The queryable's callback for requests of ``kind``: hand the query over, nothing else."""
        def on_query(query) -> None:
            if not self.put((kind, query, None)):
                query.reply_err(self._busy, encoding=self._json)
                query.drop()
        return on_query

    def put(self, item: tuple | None) -> bool:
        """Enqueue ``item`` (None: wake the serving thread to stop); False when the queue is full."""
        try:
            self._q.put_nowait(item)
            return True
        except queue.Full:
            return False

    def serve(self, closing: Callable[[], bool]) -> Iterator[tuple]:
        """The items in order, until ``closing()`` (looked at least every 0.2 s) or a None item."""
        while not closing():
            try:
                item = self._q.get(timeout=0.2)
            except queue.Empty:
                continue
            if item is None:
                return
            yield item
