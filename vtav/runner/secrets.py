"""``python -m vtav.runner.secrets DIR [--host NAME]... [--rotate]``: the zenoh secrets of a secure stack in DIR,
made when it holds none, checked (and the vehicle's and router's certificates issued again for a new name, the
MAVLink signing key of the GCS link added to a directory made before it) when it does; ``--rotate`` replaces them
all with new ones (a new CA and a new MAVLink key: every old credential is refused from the next session on).

The docker compose stack runs it as its one-shot ``secrets`` service before the autopilots start
(docs/docker.md); ``vtav sitl --secure`` does the same in-process. Zenoh reads the secrets when a session
opens, so a rotation takes effect when the autopilot restarts (docs/security.md)."""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path


def remove_secrets(directory: Path) -> list[str]:
    """Delete the secret files and credential directories this project makes in ``directory`` (nothing else):
    what was removed, by name."""
    from plumbing import zenoh_security as sec

    gone = []
    for name in (*sec.VEHICLE_FILES, sec.MAVLINK_KEY):
        p = directory / name
        if p.exists():
            p.unlink()
            gone.append(name)
    for name in sec.CREDENTIALS:
        p = directory / name
        if p.is_dir():
            shutil.rmtree(p)
            gone.append(f"{name}/")
    for tmp in directory.glob(".*.tmp"):  # debris of a write that was interrupted
        tmp.unlink()
    return gone


def rotate(directory: Path, hosts: list[str], say) -> None:
    """Replace the secrets of ``directory`` with new ones (a new CA), for the names of the old vehicle
    certificate and ``hosts``. The new set is made aside first, so a failure leaves the old one whole."""
    from plumbing import zenoh_security as sec

    if (directory / "vehicle.pem").exists():
        hosts = [*sec.certificate_names(directory / "vehicle.pem")["hosts"], *hosts]
    aside = directory / ".rotating"
    if aside.exists():  # a rotation that was interrupted before it moved anything in
        shutil.rmtree(aside)
    sec.make_secrets(aside, dict.fromkeys(h for h in hosts if h not in sec.DEFAULT_HOSTS))
    gone = remove_secrets(directory)
    for entry in sorted(aside.iterdir()):
        os.replace(entry, directory / entry.name)
    aside.rmdir()
    say(f"rotating: removed {', '.join(gone) or 'nothing (there were none)'} from {directory}; zenoh secrets made "
        f"in {directory} (a new CA: every earlier credential is refused from the next session on)")


def main(argv: list[str] | None = None) -> int:
    from plumbing import zenoh_security as sec
    from plumbing.zenoh_security import SecretsError, ensure_secrets

    ap = argparse.ArgumentParser(prog="python -m vtav.runner.secrets", description=__doc__)
    ap.add_argument("directory", metavar="DIR", help="the secrets directory (made when missing, mode 0700)")
    ap.add_argument("--host", action="append", default=[], metavar="NAME",
                    help="a name or address ground stations connect to, besides 127.0.0.1 and localhost "
                         "(repeatable; for compose, the autopilots' service names)")
    ap.add_argument("--rotate", action="store_true", help="replace every secret with new ones (a new CA)")
    a = ap.parse_args(argv)
    d = Path(a.directory).absolute()

    def say(text: str) -> None:
        print(f"secrets: {text}", flush=True)

    try:
        if a.rotate and d.is_dir():
            rotate(d, a.host, say)
        vs = ensure_secrets(d, a.host, say=say)
    except (SecretsError, OSError) as e:
        print(f"secrets: {e}", file=sys.stderr)
        return 2
    say(f"ready in {vs.directory}: the operator credential is {d / 'operator'} (with the MAVLink signing key "
        f"{sec.MAVLINK_KEY}), the observer's {d / 'observer'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
