"""Zenoh security: the secrets of a vehicle and of its ground stations, and the zenoh configuration that uses
them: TLS with client certificates (mutual TLS), user/password authentication, and access control by role.

Everything is zenoh's own mechanism (``transport/link/tls``, ``transport/auth/usrpwd``, ``access_control``);
this module only makes the files and writes the configuration. The roles (docs/security.md):

* **observer**: liveliness, telemetry, status, the autopilot's events, parameter list and get;
* **operator**: also parameter set, setpoints and commands, and the simulator's faults (inject, clear);
* **simulator**: not a ground station: the simulator's session, which serves its keys (``vtav/<id>/sim/...``)
  and may do nothing else.

A ground station is one role: it proves it with a certificate whose common name is the role's, signed by the
vehicle's local CA, *and* with the role's user name and password. The vehicle's access control matches the
two together, so a stolen password without the certificate (or the other way round) is no role at all, and
whatever matches no role is denied (``default_permission: deny``).

Behind a zenoh router the rules are the router's: the vehicle connects to it with a credential of its own
(certificate ``vtav-vehicle``, user ``vehicle``), the ground stations connect to it with theirs, and the
vehicle lets through whatever comes from the router (certificate ``vtav-router``), whose rules have already
judged it.

The secrets directory (every private file readable by its owner only, 0600, in directories of mode 0700)::

    DIR/ca.pem            the local CA's certificate (public; every party trusts it)
    DIR/ca-key.pem        the CA's private key: signs new vehicle and router certificates when names are added
    DIR/vehicle.pem       the vehicle's certificate: 127.0.0.1, localhost and the extra names (--secrets-host)
    DIR/vehicle-key.pem   its private key
    DIR/vehicle.json      the vehicle's user and password, for a router (``vtav router``)
    DIR/router.pem        the router's certificate, for the same names, and router-key.pem its private key
    DIR/users.txt         zenoh's user/password dictionary (``user:password`` per line)
    DIR/mavlink-signing.txt  the MAVLink 2 signing key of the GCS link (a passphrase; its SHA-256 is the key)
    DIR/<role>/           one ground-station credential per role, self-contained (copy it to another machine):
        ca.pem, cert.pem, key.pem, credential.json (role, user, password); the operator's also
        mavlink-signing.txt
    DIR/simulator/        the simulator's credential, in the same form (made for older directories on start)
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets as pysecrets
import stat
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocols import zenoh_keys as zk

ROLES = ("observer", "operator")
SIMULATOR = "simulator"  # the simulator's own credential: it serves the vtav/<id>/sim/... keys, nothing more
CREDENTIALS = (*ROLES, SIMULATOR)  # every credential directory DIR/<name>/
ROLE_COMMON_NAMES = {"observer": "vtav-observer", "operator": "vtav-operator",
                     SIMULATOR: "vtav-simulator"}  # certificate CN = the role
VEHICLE_COMMON_NAME = "vtav-vehicle"
VEHICLE_USER = "vehicle"  # the vehicle's user name at a router
ROUTER_COMMON_NAME = "vtav-router"
CA_COMMON_NAME = "vtav local CA"
DEFAULT_HOSTS = ("127.0.0.1", "localhost")  # the vehicle's certificate is always valid for these
CA_DAYS = 3650
LEAF_DAYS = 825  # a leaf certificate's life: rotation is a restart (docs/security.md), so keep it finite
CREDENTIAL_FILE = "credential.json"
USERS_FILE = "users.txt"
VEHICLE_FILES = ("ca.pem", "ca-key.pem", "vehicle.pem", "vehicle-key.pem", "vehicle.json", "router.pem",
                 "router-key.pem", USERS_FILE)
PRIVATE_FILES = ("ca-key.pem", "vehicle-key.pem", "vehicle.json", "router-key.pem", USERS_FILE)
ROUTER_FILES = ("ca.pem", "router.pem", "router-key.pem", USERS_FILE)  # what a router's machine needs
ROLE_FILES = ("ca.pem", "cert.pem", "key.pem", CREDENTIAL_FILE)
#: The MAVLink 2 signing key of the GCS link: a random passphrase whose SHA-256 is the 32-byte key (MAVProxy's
#: ``signing key PASSPHRASE`` convention; ``protocols.mavlink_link.load_signing_key`` reads it), in DIR for the
#: vehicle and in DIR/<role>/ for the roles that command (MAVLink signing has no roles: whoever holds it commands)
MAVLINK_KEY = "mavlink-signing.txt"
MAVLINK_KEY_ROLES = ("operator",)
PRIVATE = 0o600
PRIVATE_DIR = 0o700

#: Every message kind zenoh's access control knows (zenoh 1.x ``access_control/rules/messages``).
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
                "liveliness_query", "declare_liveliness_subscriber")


class SecretsError(ValueError):
    """Secrets that are missing, incomplete, unreadable or not private; the message says what to do."""


@dataclass(frozen=True)
class VehicleSecrets:
    """The files the vehicle's (and the router's) zenoh session reads (all absolute paths), and the vehicle's
    user and password at a router."""

    directory: Path
    ca: Path
    certificate: Path
    private_key: Path
    users: Path
    user: str
    password: str


@dataclass(frozen=True)
class RouterSecrets:
    """The files a router's zenoh session reads (all absolute paths): the CA, its certificate, the dictionary."""

    directory: Path
    ca: Path
    certificate: Path
    private_key: Path
    users: Path


@dataclass(frozen=True)
class Credential:
    """One ground station's credential: its role, its user and password, and its TLS files."""

    role: str
    user: str
    password: str
    directory: Path
    ca: Path
    certificate: Path
    private_key: Path


# --- files ---------------------------------------------------------------------------------------------

def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` created with mode 0600 (never briefly readable by others)."""
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, PRIVATE)
    try:
        os.fchmod(fd, PRIVATE)  # the umask cannot widen it, an existing file of another mode is narrowed
        os.write(fd, data)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def _private_dir(path: Path) -> None:
    path.mkdir(mode=PRIVATE_DIR, parents=True, exist_ok=True)
    os.chmod(path, PRIVATE_DIR)


def _check_private(path: Path) -> None:
    """Refuse a secret file that others can read or that is missing (as ssh refuses an open key file)."""
    try:
        mode = stat.S_IMODE(path.stat().st_mode)
    except FileNotFoundError:
        raise SecretsError(f"{path} is missing") from None
    if mode & 0o077:
        raise SecretsError(f"{path} is readable by others (mode {mode:04o}); make it private with "
                           f"`chmod 600 {path}`")


def _hosts(extra: Iterable[str]) -> list[str]:
    out: list[str] = []
    for h in (*DEFAULT_HOSTS, *extra):
        h = str(h).strip()
        if not h or any(c.isspace() for c in h) or "/" in h or ":" in h and not _is_ip(h):
            raise SecretsError(f"host name {h!r} is not accepted; accepted: a DNS name or an IP address")
        if h not in out:
            out.append(h)
    return out


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
        return True
    except ValueError:
        return False


# --- certificates (the cryptography package) -------------------------------------------------------------

def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())  # small and fast; rustls (zenoh's TLS) takes P-256


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "vtav-sitl"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _builder(subject: str, issuer, public_key, days: int):
    from cryptography import x509

    now = dt.datetime.now(dt.UTC)
    return (x509.CertificateBuilder().subject_name(_name(subject)).issuer_name(issuer)
            .public_key(public_key).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))  # a clock a little behind still accepts it
            .not_valid_after(now + dt.timedelta(days=days)))


def make_ca():
    """A new local CA: ``(certificate, private key)``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    key = _key()
    b = _builder(CA_COMMON_NAME, _name(CA_COMMON_NAME), key.public_key(), CA_DAYS)
    b = b.add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
    b = b.add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                      content_commitment=False, key_encipherment=False, data_encipherment=False,
                                      key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
    b = b.add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
    return b.sign(key, hashes.SHA256()), key


def issue(ca_cert, ca_key, common_name: str, *, hosts: Iterable[str] = (), server: bool = False):
    """A leaf certificate signed by the CA: ``(certificate, private key)``.

    ``server``: for the vehicle's listener (server and client use, the names in ``hosts`` as subject
    alternative names, which the connecting side checks); otherwise a ground station's client certificate,
    whose common name is what access control matches.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = _key()
    b = _builder(common_name, ca_cert.subject, key.public_key(), LEAF_DAYS)
    b = b.add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
    b = b.add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                      content_commitment=False, key_encipherment=False, data_encipherment=False,
                                      key_agreement=True, encipher_only=False, decipher_only=False), critical=True)
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if server else [])
    b = b.add_extension(x509.ExtendedKeyUsage(usages), critical=False)
    names = [x509.IPAddress(ipaddress.ip_address(h)) if _is_ip(h) else x509.DNSName(h) for h in hosts]
    if names:
        b = b.add_extension(x509.SubjectAlternativeName(names), critical=False)
    b = b.add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
    return b.sign(ca_key, hashes.SHA256()), key


def certificate_names(path: Path) -> dict[str, Any]:
    """The common name, subject alternative names, issuer and expiry of a PEM certificate file."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        hosts = [str(n) for n in san.get_values_for_type(x509.IPAddress)] + san.get_values_for_type(x509.DNSName)
    except x509.ExtensionNotFound:
        hosts = []
    issuer = cert.issuer.get_attributes_for_oid(NameOID.COMMON_NAME)
    return {"common_name": cn[0].value if cn else None, "hosts": hosts,
            "issuer": issuer[0].value if issuer else None, "not_after": cert.not_valid_after_utc}


# --- the secrets directory -------------------------------------------------------------------------------

def has_secrets(directory: str | os.PathLike) -> bool:
    """Whether ``directory`` holds any of the vehicle's secret files (complete or not)."""
    d = Path(directory)
    return any((d / f).exists() for f in VEHICLE_FILES)


def make_secrets(directory: str | os.PathLike, hosts: Iterable[str] = ()) -> VehicleSecrets:
    """Make every secret in ``directory`` (which must hold none): the CA, the vehicle's and the router's
    certificates valid for 127.0.0.1, localhost and ``hosts``, the vehicle's user and password, one credential
    per role, and the user/password dictionary of them all."""
    d = Path(directory).absolute()
    if has_secrets(d):
        raise SecretsError(f"{d} already holds secrets; use them, or move the directory away to make new ones")
    if d.is_dir() and any(d.iterdir()):  # its mode is made 0700: never that of a directory with other uses
        raise SecretsError(f"{d} holds other files; give a new or empty directory for the zenoh secrets")
    names = _hosts(hosts)
    _private_dir(d)
    ca_cert, ca_key = make_ca()
    _write_private(d / "ca-key.pem", _pem_key(ca_key))
    _write_private(d / "ca.pem", _pem_cert(ca_cert))
    _issue_servers(d, ca_cert, ca_key, names)
    vehicle_password = pysecrets.token_urlsafe(24)
    _write_private(d / "vehicle.json", json.dumps({"user": VEHICLE_USER, "password": vehicle_password}).encode())
    lines = [f"{VEHICLE_USER}:{vehicle_password}"]
    lines += [_make_credential(d, role, ca_cert, ca_key) for role in CREDENTIALS]
    _make_mavlink_key(d)
    _write_private(d / USERS_FILE, ("\n".join(lines) + "\n").encode())  # last: its presence means complete
    return load_vehicle(d)


def _make_credential(d: Path, role: str, ca_cert, ca_key) -> str:
    """The credential directory ``d/role``; returns its line of the user/password dictionary."""
    rd = d / role
    _private_dir(rd)
    cert, key = issue(ca_cert, ca_key, ROLE_COMMON_NAMES[role])
    password = pysecrets.token_urlsafe(24)  # 192 bits; no ':' (the dictionary's separator)
    _write_private(rd / "key.pem", _pem_key(key))
    _write_private(rd / "cert.pem", _pem_cert(cert))
    _write_private(rd / "ca.pem", _pem_cert(ca_cert))
    _write_private(rd / CREDENTIAL_FILE,
                   json.dumps({"role": role, "user": role, "password": password}, indent=2).encode())
    return f"{role}:{password}"


def _make_mavlink_key(d: Path) -> None:
    """The GCS link's MAVLink signing key (:data:`MAVLINK_KEY`), in ``d`` and in each credential of
    :data:`MAVLINK_KEY_ROLES`: 256 random bits as 43 URL-safe characters (no whitespace, never 32 or 64 long, so
    it is read as a passphrase)."""
    text = (pysecrets.token_urlsafe(32) + "\n").encode()
    for where in (d, *(d / role for role in MAVLINK_KEY_ROLES)):
        _write_private(where / MAVLINK_KEY, text)


def _ensure_mavlink_key(d: Path, say) -> None:
    """A secrets directory made before the MAVLink link was signed: make its key; a role credential copied
    without it gets the vehicle's."""
    if not (d / MAVLINK_KEY).exists():
        _make_mavlink_key(d)
        say(f"zenoh secrets in {d}: the MAVLink signing key was added ({d / MAVLINK_KEY}; the operator's copy "
            f"{d / 'operator' / MAVLINK_KEY})")
        return
    _check_private(d / MAVLINK_KEY)
    for role in MAVLINK_KEY_ROLES:
        if (d / role).is_dir() and not (d / role / MAVLINK_KEY).exists():
            _write_private(d / role / MAVLINK_KEY, (d / MAVLINK_KEY).read_bytes())


def mavlink_key_file(directory: str | os.PathLike) -> Path:
    """The vehicle's MAVLink signing key file in the secrets ``directory`` (checked private), or SecretsError
    saying how to make it."""
    d = Path(directory).absolute()
    if not d.is_dir():
        raise SecretsError(f"zenoh secrets directory {d} does not exist; `vtav sitl --secure --secrets {d}` "
                           "makes it")
    p = d / MAVLINK_KEY
    if not p.exists():
        raise SecretsError(f"{d} holds no MAVLink signing key ({MAVLINK_KEY}: the secure stack signs its MAVLink "
                           f"GCS link); add it with `python -m vtav.runner.secrets {d}` (or `vtav sitl --secure "
                           f"--secrets {d}`), or run the link unsigned with --mavlink-unsigned")
    _check_private(p)
    return p


def _add_simulator(d: Path, say) -> None:
    """A secrets directory made before the simulator had a credential: make it, with its dictionary line."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    _check_private(d / "ca-key.pem")
    ca_cert = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    ca_key = serialization.load_pem_private_key((d / "ca-key.pem").read_bytes(), password=None)
    line = _make_credential(d, SIMULATOR, ca_cert, ca_key)
    users = (d / USERS_FILE).read_text(encoding="utf-8")
    users = "".join(f"{u}\n" for u in users.splitlines() if u and not u.startswith(f"{SIMULATOR}:"))
    _write_private(d / USERS_FILE, (users + line + "\n").encode())
    say(f"zenoh secrets in {d}: the simulator's credential was added")


def _issue_servers(d: Path, ca_cert, ca_key, names: list[str]) -> None:
    """The vehicle's and the router's certificates, both for ``names``: either may be what a ground station
    connects to."""
    for stem, cn in (("vehicle", VEHICLE_COMMON_NAME), ("router", ROUTER_COMMON_NAME)):
        cert, key = issue(ca_cert, ca_key, cn, hosts=names, server=True)
        _write_private(d / f"{stem}-key.pem", _pem_key(key))
        _write_private(d / f"{stem}.pem", _pem_cert(cert))


def ensure_secrets(directory: str | os.PathLike, hosts: Iterable[str] = (), say=print) -> VehicleSecrets:
    """The vehicle's secrets in ``directory``: made when it holds none; when it does, checked, and the vehicle's
    and the router's certificates issued again (by the same CA, so every credential stays valid) if a name in
    ``hosts`` is new."""
    d = Path(directory).absolute()
    if not has_secrets(d):
        made = make_secrets(d, hosts)
        say(f"zenoh secrets made in {d} (CA, vehicle and router certificates for {', '.join(_hosts(hosts))}, "
            f"credentials {', '.join(ROLES)})")
        return made
    vs = load_vehicle(d)
    if not (d / SIMULATOR / CREDENTIAL_FILE).exists():
        _add_simulator(d, say)
    _ensure_mavlink_key(d, say)
    names = _hosts(hosts)
    have = certificate_names(vs.certificate)["hosts"]
    missing = [h for h in names if h not in have and str(_ip_or(h)) not in have]
    if missing:
        from cryptography import x509
        from cryptography.hazmat.primitives import serialization

        _check_private(d / "ca-key.pem")
        ca_cert = x509.load_pem_x509_certificate(vs.ca.read_bytes())
        ca_key = serialization.load_pem_private_key((d / "ca-key.pem").read_bytes(), password=None)
        _issue_servers(d, ca_cert, ca_key, list(dict.fromkeys([*have, *names])))
        say(f"zenoh secrets in {d}: the vehicle and router certificates were issued again to add "
            f"{', '.join(missing)}")
        vs = load_vehicle(d)
    return vs


def _ip_or(h: str):
    return ipaddress.ip_address(h) if _is_ip(h) else h


def load_vehicle(directory: str | os.PathLike) -> VehicleSecrets:
    """The vehicle's secrets in ``directory``, checked: complete, private, the certificate not expired."""
    d = Path(directory).absolute()
    if not d.is_dir():
        raise SecretsError(f"zenoh secrets directory {d} does not exist; `vtav sitl --secure --secrets {d}` "
                           "makes it")
    missing = [f for f in VEHICLE_FILES if not (d / f).exists()]
    if missing:
        raise SecretsError(f"{d} holds incomplete zenoh secrets (missing {', '.join(missing)}); move it away and "
                           "start again with --secure to make new ones")
    for f in PRIVATE_FILES:
        _check_private(d / f)
    _check_not_expired(d / "vehicle.pem", d)
    try:
        own = json.loads((d / "vehicle.json").read_text(encoding="utf-8"))
        user, password = own["user"], own["password"]
    except (ValueError, KeyError, TypeError):
        raise SecretsError(f"{d / 'vehicle.json'} is not the vehicle's user and password") from None
    return VehicleSecrets(d, d / "ca.pem", d / "vehicle.pem", d / "vehicle-key.pem", d / USERS_FILE, user, password)


def load_router(directory: str | os.PathLike) -> RouterSecrets:
    """A router's secrets in ``directory``: the secrets directory, or a copy of only its ROUTER_FILES."""
    d = Path(directory).absolute()
    missing = [f for f in ROUTER_FILES if not (d / f).exists()]
    if missing:
        raise SecretsError(f"{d} holds no router secrets (missing {', '.join(missing)}); give the secrets directory "
                           "of `vtav sitl --secure`, or a copy of its " + ", ".join(ROUTER_FILES))
    for f in ("router-key.pem", USERS_FILE):
        _check_private(d / f)
    _check_not_expired(d / "router.pem", d)
    return RouterSecrets(d, d / "ca.pem", d / "router.pem", d / "router-key.pem", d / USERS_FILE)


def _check_not_expired(cert: Path, d: Path) -> None:
    left = certificate_names(cert)["not_after"] - dt.datetime.now(dt.UTC)
    if left.total_seconds() <= 0:
        raise SecretsError(f"{cert} has expired; rotate the secrets: move {d} away and start again with --secure "
                           "(docs/security.md)")


def load_credential(directory: str | os.PathLike, role: str | None = None) -> Credential:
    """A ground station's credential: ``directory`` is either one credential (a copied ``DIR/<role>``) or a
    whole secrets directory, whose ``role`` (default operator) is taken."""
    d = Path(directory).absolute()
    if role is not None and role not in CREDENTIALS:
        raise SecretsError(f"role {role!r} is not known; accepted: {', '.join(CREDENTIALS)}")
    if not (d / CREDENTIAL_FILE).exists():
        if not d.is_dir():
            raise SecretsError(f"zenoh secrets directory {d} does not exist")
        role = role or "operator"
        if not (d / role / CREDENTIAL_FILE).exists():
            raise SecretsError(f"{d} holds no {role} credential (neither {d / CREDENTIAL_FILE} nor "
                               f"{d / role / CREDENTIAL_FILE}); give the secrets directory of `vtav sitl --secure`, "
                               "or a copy of one of its role directories")
        d = d / role
    missing = [f for f in ROLE_FILES if not (d / f).exists()]
    if missing:
        raise SecretsError(f"the credential in {d} is incomplete (missing {', '.join(missing)})")
    for f in ("key.pem", CREDENTIAL_FILE):
        _check_private(d / f)
    try:
        body = json.loads((d / CREDENTIAL_FILE).read_text(encoding="utf-8"))
        held, user, password = body["role"], body["user"], body["password"]
    except (ValueError, KeyError, TypeError):
        raise SecretsError(f"{d / CREDENTIAL_FILE} is not a credential (a JSON object with role, user and "
                           "password)") from None
    if held not in CREDENTIALS or not isinstance(user, str) or not isinstance(password, str) \
            or not user or not password:
        raise SecretsError(f"{d / CREDENTIAL_FILE}: role, user or password is not accepted")
    if role is not None and role != held:
        raise SecretsError(f"the credential in {d} is for the {held} role, not {role}")
    _check_not_expired(d / "cert.pem", d)
    return Credential(held, user, password, d, d / "ca.pem", d / "cert.pem", d / "key.pem")


# --- zenoh configuration ----------------------------------------------------------------------------------

def access_control(router: bool = False) -> dict[str, Any]:
    """The ``access_control`` section of the vehicle (or, with ``router``, of the router): the roles as zenoh
    rules, subjects and policies.

    Zenoh applies a rule when one of its key expressions *includes* the message's, so a wildcard wider than
    what a role may use (``vtav/**``) is denied, and a deny rule wins over an allow rule. Every id chunk is
    ``*``: a query to all vehicles (``vtav/*/status``, as ``vtav gcs list`` makes) is included. Besides the
    ground stations' roles, the vehicle trusts the router (what comes from it was judged by the same rules
    there), and the router gives the vehicle what only a vehicle does: queryables, its token, telemetry.
    """
    any_v = zk.any_vehicle_key
    reads_sub = [any_v(zk.TELEMETRY), any_v(zk.STATUS), any_v(zk.EVENTS), any_v(zk.SIM_EVENTS)]
    reads_query = [any_v(zk.STATUS), any_v(zk.PARAM), any_v(zk.SIM_FAULTS)]
    writes = [any_v(leaf) for leaf in (*zk.WRITE_LEAVES, *zk.SIM_WRITE_LEAVES)]
    sim_keys = [any_v(leaf) for leaf in (*zk.SIM_READ_LEAVES, *zk.SIM_WRITE_LEAVES)]
    everything = [f"{zk.PREFIX}/**"]

    def rule(rid, flow, permission, messages, keys):
        return {"id": rid, "flows": [flow], "permission": permission, "messages": list(messages),
                "key_exprs": list(keys)}

    rules = [
        # what the vehicle says (telemetry, status, its declarations, replies, its token) reaches every role
        rule("vehicle-says", "egress", "allow", ALL_MESSAGES, everything),
        rule("read-subscribe", "ingress", "allow", ["declare_subscriber"], reads_sub),
        rule("read-query", "ingress", "allow", ["query"], reads_query),
        rule("read-liveliness", "ingress", "allow", ["liveliness_query", "declare_liveliness_subscriber"],
             [any_v(zk.ALIVE)]),
        rule("write-query", "ingress", "allow", ["query"], writes),
        rule("write-put", "ingress", "allow", ["put"], [any_v(zk.SETPOINT)]),
        # an observer can neither write, nor pose as a vehicle (a queryable, or a fake `alive` token that would
        # stop the real autopilot from starting), nor learn where the vehicle takes writes
        rule("observer-no-writes", "ingress", "deny", ["put", "delete", "declare_queryable", "liveliness_token"],
             everything),
        rule("observer-no-write-queries", "ingress", "deny", ["query"], writes),
        rule("observer-no-write-routes", "egress", "deny", ["declare_queryable", "declare_subscriber"], writes),
    ]
    rules.append(rule("relayed", "ingress", "allow", ALL_MESSAGES, everything))  # the router's, or the vehicle's
    # the simulator serves its own keys (the queryables, their replies, its event stream) and nothing else
    rules.append(rule("simulator-serves", "ingress", "allow", ["declare_queryable", "reply", "put"], sim_keys))
    subjects = [{"id": role, "cert_common_names": [ROLE_COMMON_NAMES[role]], "usernames": [role]}
                for role in ROLES]
    # on the vehicle, the router's certificate alone (a router opens no user/password towards the vehicle that
    # connects to it); on the router, the vehicle's certificate and its user
    subjects.append({"id": "vehicle", "cert_common_names": [VEHICLE_COMMON_NAME], "usernames": [VEHICLE_USER]}
                    if router else {"id": "router", "cert_common_names": [ROUTER_COMMON_NAME]})
    reads = ["vehicle-says", "read-subscribe", "read-query", "read-liveliness"]
    policies = [
        {"id": "observer", "subjects": ["observer"],
         "rules": reads + ["observer-no-writes", "observer-no-write-queries", "observer-no-write-routes"]},
        {"id": "operator", "subjects": ["operator"], "rules": reads + ["write-query", "write-put"]},
        {"id": subjects[-1]["id"], "subjects": [subjects[-1]["id"]], "rules": ["vehicle-says", "relayed"]},
    ]
    if not router:  # the simulator connects to the vehicle's listener (docs/security.md)
        subjects.append({"id": SIMULATOR, "cert_common_names": [ROLE_COMMON_NAMES[SIMULATOR]],
                         "usernames": [SIMULATOR]})
        policies.append({"id": SIMULATOR, "subjects": [SIMULATOR], "rules": ["vehicle-says", "simulator-serves"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def vehicle_security(vs: VehicleSecrets) -> dict[str, Any]:
    """The sections of the vehicle's session configuration: a TLS listener that asks every ground station for a
    certificate of the CA, the user/password dictionary, and access control; towards a router (``--zenoh-connect``)
    the vehicle's certificate, user and password."""
    return {
        "transport": {
            "link": {
                "protocols": ["tls"],  # no plain link can be opened, whatever the endpoints say
                "tls": {"root_ca_certificate": str(vs.ca), "listen_certificate": str(vs.certificate),
                        "listen_private_key": str(vs.private_key), "enable_mtls": True,
                        "connect_certificate": str(vs.certificate), "connect_private_key": str(vs.private_key),
                        "close_link_on_expiration": True},
            },
            "auth": {"usrpwd": {"dictionary_file": str(vs.users), "user": vs.user, "password": vs.password}},
        },
        "access_control": access_control(),
    }


def router_security(rs: RouterSecrets) -> dict[str, Any]:
    """The sections of the router's configuration: a TLS listener with the router's certificate, asking every
    vehicle and ground station for a certificate of the CA, the dictionary, and the same roles as the
    vehicle's plus the vehicle's own (:func:`access_control` with ``router``)."""
    return {
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {"root_ca_certificate": str(rs.ca), "listen_certificate": str(rs.certificate),
                        "listen_private_key": str(rs.private_key), "enable_mtls": True,
                        "close_link_on_expiration": True},
            },
            "auth": {"usrpwd": {"dictionary_file": str(rs.users)}},
        },
        "access_control": access_control(router=True),
    }


def gcs_security(cred: Credential) -> dict[str, Any]:
    """The sections of a ground station's session configuration: TLS to a vehicle of the credential's CA (whose
    certificate must name the host connected to), its client certificate, its user and password."""
    return {
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {"root_ca_certificate": str(cred.ca), "connect_certificate": str(cred.certificate),
                        "connect_private_key": str(cred.private_key), "enable_mtls": True},
            },
            "auth": {"usrpwd": {"user": cred.user, "password": cred.password}},
        },
    }


def describe(cred: Credential) -> str:
    """A line saying which credential is used (never the password)."""
    return f"role {cred.role} (user {cred.user}, certificate {ROLE_COMMON_NAMES[cred.role]}) from {cred.directory}"


def merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``extra`` merged in, section by section (``extra`` wins on a leaf)."""
    out = dict(base)
    for k, v in extra.items():
        out[k] = merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else v
    return out
