"""``vtav router``: a zenoh router for secure vehicles and ground stations that do not reach each other
directly (separate networks, many ground stations): the rules of docs/security.md are enforced here.

Vehicles connect to it with ``vtav autopilot --zenoh-secrets DIR --zenoh-connect ENDPOINT`` (as its clients,
with the vehicle's credential), ground stations with ``vtav gcs --secrets DIR --connect ENDPOINT``. The router
listens on TLS only, asks every party for a certificate of the secrets' CA and a user and password of its
dictionary, and applies the roles (observer, operator, vehicle) with zenoh's access control. It runs until
Ctrl-C (or SIGTERM). It starts first, so a ``--secrets`` directory that holds none yet gets them
made, as ``vtav sitl --secure`` makes them (``--print-config`` only reads them); ``vtav sitl --secure --secrets
DIR --router ENDPOINT`` then connects a stack's vehicle to it. ``--print-config`` prints the same configuration
as JSON for zenoh's own router (``zenohd -c FILE``)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

DEFAULT_LISTEN = "tls/127.0.0.1:7446"  # one below the vehicles' 7447 + instance


def main(argv: list[str] | None = None) -> int:
    from plumbing import zenoh_session as zs
    from plumbing.zenoh_security import SecretsError, ensure_secrets, has_secrets, load_router, router_security

    ap = argparse.ArgumentParser(prog="vtav router", description=__doc__)
    ap.add_argument("--secrets", required=True, metavar="DIR",
                    help="the secrets of `vtav sitl --secure` (or a copy of ca.pem, router.pem, router-key.pem and "
                         "users.txt); made here when it holds none")
    ap.add_argument("--secrets-host", action="append", default=[], metavar="NAME",
                    help="a name or address the others connect to, besides 127.0.0.1 and localhost (repeatable; "
                         "the router's certificate must name it)")
    ap.add_argument("--listen", default=DEFAULT_LISTEN, metavar="ENDPOINT",
                    help=f"TLS endpoint(s) to listen on (default {DEFAULT_LISTEN}; the router's certificate must "
                         "name the host the others connect to: --secrets-host of `vtav sitl`)")
    ap.add_argument("--print-config", action="store_true", help="print the configuration (JSON) and exit")
    a = ap.parse_args(argv)
    try:
        # none yet, or a name to add (the whole directory); --print-config only reads what is there
        if not a.print_config and (not has_secrets(a.secrets) or a.secrets_host):
            ensure_secrets(a.secrets, a.secrets_host, say=lambda text: print(f"vtav router: {text}", flush=True))
        rs = load_router(a.secrets)
        cfg = zs.config_dict(listen=a.listen, mode="router", security=router_security(rs))
    except (SecretsError, zs.EndpointError) as e:
        print(f"vtav router: {e}", file=sys.stderr)
        return 2
    if a.print_config:
        print(json.dumps(cfg, indent=2))
        return 0
    try:
        session = zs.open_session(listen=a.listen, mode="router", security=router_security(rs))
    except zs.EndpointError as e:
        print(f"vtav router: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"vtav router: listening on {a.listen} (TLS, client certificates, user/password, access control by "
          f"role) with the secrets of {rs.directory}\n"
          f"  vehicles:        vtav autopilot --zenoh-secrets DIR --zenoh-connect {a.listen} ...\n"
          f"  ground stations: vtav gcs --secrets DIR/operator --connect {a.listen} ...   (or DIR/observer)\n"
          f"  Ctrl-C stops", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    print("vtav router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
