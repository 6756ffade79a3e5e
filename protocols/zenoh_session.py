"""Zenoh session configuration: peer mode, explicit listen/connect endpoints, multicast scouting off."""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from typing import Any

from protocols.addresses import Instance

DEFAULT_CONNECT = Instance(0).zenoh_listen()  # where a local `vtav sitl` (instance 0) listens
ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


class EndpointError(ValueError):
    """An endpoint that is not accepted; the message says what is."""


def check_endpoint(endpoint: object) -> str:
    """``endpoint`` if it looks like ``proto/address`` (``tcp/127.0.0.1:7447``), else EndpointError."""
    if not isinstance(endpoint, str) or not ENDPOINT_RE.match(endpoint):
        raise EndpointError(f"zenoh endpoint {endpoint!r} is not accepted; accepted: PROTO/ADDRESS such as "
                            "tcp/127.0.0.1:7447 or tcp/0.0.0.0:7447 (all interfaces)")
    return endpoint


def _endpoints(value: str | Iterable[str] | None) -> list[str]:
    if value is None:
        return []
    items = [value] if isinstance(value, str) else list(value) if isinstance(value, list | tuple) else [value]
    out = []
    for item in items:
        if not isinstance(item, str):
            check_endpoint(item)
        out += [check_endpoint(e.strip()) for e in item.split(",")]
    return out


def config_dict(*, listen: str | Iterable[str] | None = None, connect: str | Iterable[str] | None = None,
                mode: str = "peer", multicast: bool = False) -> dict[str, Any]:
    """The JSON5 configuration of a session (plain data, for tests and for ``config_json``).

    ``listen``/``connect`` take one endpoint, a comma-separated list or an iterable. Multicast scouting
    is off unless asked for; gossip scouting stays on, so peers learn of each other through the ones
    they are connected to.
    """
    if mode not in ("peer", "client"):
        raise EndpointError(f"zenoh mode {mode!r} is not accepted; accepted: peer, client")
    cfg: dict[str, Any] = {"mode": mode, "scouting": {"multicast": {"enabled": bool(multicast)}}}
    lst, con = _endpoints(listen), _endpoints(connect)
    if lst:
        cfg["listen"] = {"endpoints": lst}
    if con:
        cfg["connect"] = {"endpoints": con}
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
