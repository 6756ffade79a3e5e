"""Unit tests of zenoh security: the secrets maker (files, permissions, certificate names), the configuration
builder (zenoh itself parses every section), the access-control rules with real zenoh sessions in-process on
loopback, and the start-up checks (endpoints that leave the machine, the MAVLink link unsigned)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import socket
import stat
import time
from pathlib import Path

import pytest

from plumbing import zenoh_security as sec
from plumbing import zenoh_session as zs
from protocols import zenoh_keys as zk

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def secrets_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("zsec") / "secrets"
    sec.make_secrets(d, ["autopilot", "10.1.2.3"])
    return d


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


# --- the secrets maker -----------------------------------------------------------------------------------

def test_every_secret_is_readable_by_its_owner_only(secrets_dir):
    files = [p for p in secrets_dir.rglob("*") if p.is_file()]
    assert {p.relative_to(secrets_dir).as_posix() for p in files} == {
        *sec.VEHICLE_FILES, *(f"{role}/{f}" for role in sec.CREDENTIALS for f in sec.ROLE_FILES),
        sec.MAVLINK_KEY, *(f"{role}/{sec.MAVLINK_KEY}" for role in sec.MAVLINK_KEY_ROLES)}
    assert all(_mode(p) == 0o600 for p in files), {str(p): oct(_mode(p)) for p in files}
    dirs = [secrets_dir, *(p for p in secrets_dir.rglob("*") if p.is_dir())]
    assert all(_mode(p) == 0o700 for p in dirs)
    assert not any(p.name.startswith(".") for p in files)  # no temporary file left behind


def test_certificates_name_the_hosts_and_the_roles(secrets_dir):
    for stem, cn in (("vehicle", sec.VEHICLE_COMMON_NAME), ("router", sec.ROUTER_COMMON_NAME)):
        v = sec.certificate_names(secrets_dir / f"{stem}.pem")
        assert v["common_name"] == cn and v["issuer"] == sec.CA_COMMON_NAME
        assert v["hosts"][:2] == ["127.0.0.1", "10.1.2.3"] and set(v["hosts"]) == {
            "127.0.0.1", "10.1.2.3", "localhost", "autopilot"}
    for role in sec.ROLES:
        c = sec.certificate_names(secrets_dir / role / "cert.pem")
        assert c["common_name"] == sec.ROLE_COMMON_NAMES[role] and c["issuer"] == sec.CA_COMMON_NAME
        assert (secrets_dir / role / "ca.pem").read_bytes() == (secrets_dir / "ca.pem").read_bytes()


def test_certificates_are_signed_by_the_ca_and_fit_their_use(secrets_dir):
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID

    ca = x509.load_pem_x509_certificate((secrets_dir / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca is True
    for path, server in ((secrets_dir / "vehicle.pem", True), (secrets_dir / "router.pem", True),
                         (secrets_dir / "operator" / "cert.pem", False)):
        cert = x509.load_pem_x509_certificate(path.read_bytes())
        cert.verify_directly_issued_by(ca)  # raises when another key signed it
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert (ExtendedKeyUsageOID.SERVER_AUTH in eku) is server and ExtendedKeyUsageOID.CLIENT_AUTH in eku


def test_the_dictionary_holds_each_role_and_its_password(secrets_dir):
    lines = (secrets_dir / sec.USERS_FILE).read_text().split()
    creds = {role: sec.load_credential(secrets_dir, role) for role in sec.CREDENTIALS}
    vs = sec.load_vehicle(secrets_dir)
    assert sorted(lines) == sorted([f"{c.user}:{c.password}" for c in creds.values()] + [f"vehicle:{vs.password}"])
    assert len({creds["observer"].password, creds["operator"].password, vs.password}) == 3
    assert all(len(p) >= 32 and ":" not in p for p in (vs.password, *(c.password for c in creds.values())))


def test_credentials_load_from_the_secrets_directory_or_a_copy_of_one_role(secrets_dir, tmp_path):
    assert sec.load_credential(secrets_dir).role == "operator"  # the default of the whole directory
    obs = sec.load_credential(secrets_dir / "observer")
    assert (obs.role, obs.user, obs.directory) == ("observer", "observer", secrets_dir / "observer")
    with pytest.raises(sec.SecretsError, match="for the observer role, not operator"):
        sec.load_credential(secrets_dir / "observer", "operator")
    with pytest.raises(sec.SecretsError, match="role 'admin' is not known"):
        sec.load_credential(secrets_dir, "admin")
    with pytest.raises(sec.SecretsError, match="holds no operator credential"):
        sec.load_credential(tmp_path)
    copy = tmp_path / "op"
    copy.mkdir()
    for f in sec.ROLE_FILES:
        (copy / f).write_bytes((secrets_dir / "operator" / f).read_bytes())
        os.chmod(copy / f, 0o600)
    assert sec.load_credential(copy).password == sec.load_credential(secrets_dir).password
    os.chmod(copy / "key.pem", 0o644)
    with pytest.raises(sec.SecretsError, match=r"readable by others \(mode 0644\).*chmod 600"):
        sec.load_credential(copy)


def test_existing_secrets_are_kept_and_a_new_host_is_added_by_the_same_ca(secrets_dir, tmp_path):
    d = tmp_path / "s"
    said = []
    sec.ensure_secrets(d, say=said.append)
    assert said and "made" in said[0]
    ca, password = (d / "ca.pem").read_bytes(), sec.load_credential(d).password
    with pytest.raises(sec.SecretsError, match="already holds secrets"):
        sec.make_secrets(d)
    sec.ensure_secrets(d, ["vehicle.lan"], say=said.append)
    assert "issued again to add vehicle.lan" in said[-1]
    assert "vehicle.lan" in sec.certificate_names(d / "vehicle.pem")["hosts"]
    assert (d / "ca.pem").read_bytes() == ca and sec.load_credential(d).password == password
    n = len(said)
    sec.ensure_secrets(d, ["vehicle.lan", "localhost"], say=said.append)
    assert len(said) == n  # nothing new: nothing said, nothing issued
    (d / "users.txt").unlink()
    with pytest.raises(sec.SecretsError, match=r"incomplete zenoh secrets \(missing users.txt\)"):
        sec.ensure_secrets(d)
    with pytest.raises(sec.SecretsError, match="host name 'a b' is not accepted"):
        sec.make_secrets(tmp_path / "t", ["a b"])
    (tmp_path / "busy").mkdir()
    os.chmod(tmp_path / "busy", 0o755)
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(sec.SecretsError, match="holds other files"):
        sec.ensure_secrets(tmp_path / "busy")
    assert _mode(tmp_path / "busy") == 0o755  # a directory of other uses is left as it was


def test_the_mavlink_signing_key_is_made_beside_the_credentials_for_the_operator_only(secrets_dir, tmp_path):
    import hashlib

    from protocols.mavlink_link import load_signing_key

    text = (secrets_dir / sec.MAVLINK_KEY).read_text()
    passphrase = text.strip()
    assert text == passphrase + "\n" and len(passphrase) == 43 and passphrase.isascii()  # 256 random bits
    assert (secrets_dir / "operator" / sec.MAVLINK_KEY).read_text() == text  # the operator commands: its copy
    assert not any((secrets_dir / r / sec.MAVLINK_KEY).exists() for r in ("observer", sec.SIMULATOR))
    key = load_signing_key(str(sec.mavlink_key_file(secrets_dir)))
    assert key == hashlib.sha256(passphrase.encode("ascii")).digest()  # MAVProxy's `signing key PASSPHRASE`
    other = tmp_path / "other"
    sec.make_secrets(other)
    assert load_signing_key(str(other / sec.MAVLINK_KEY)) != key  # one key per secrets directory
    # a directory made before the link was signed gets its key (and the operator its copy) on the next start
    for f in (other / sec.MAVLINK_KEY, other / "operator" / sec.MAVLINK_KEY):
        f.unlink()
    with pytest.raises(sec.SecretsError, match=r"holds no MAVLink signing key .*vtav.runner.secrets .*"
                                               r"--mavlink-unsigned"):
        sec.mavlink_key_file(other)
    said = []
    sec.ensure_secrets(other, say=said.append)
    assert any("the MAVLink signing key was added" in t for t in said), said
    assert (other / "operator" / sec.MAVLINK_KEY).read_bytes() == (other / sec.MAVLINK_KEY).read_bytes()
    (other / "operator" / sec.MAVLINK_KEY).unlink()
    sec.ensure_secrets(other, say=said.append)  # a copy lost: the vehicle's is copied again
    assert (other / "operator" / sec.MAVLINK_KEY).read_bytes() == (other / sec.MAVLINK_KEY).read_bytes()
    os.chmod(other / sec.MAVLINK_KEY, 0o644)
    with pytest.raises(sec.SecretsError, match="readable by others"):
        sec.mavlink_key_file(other)
    with pytest.raises(sec.SecretsError, match="does not exist"):
        sec.mavlink_key_file(tmp_path / "nowhere")


# --- the configuration builder ---------------------------------------------------------------------------

def test_the_vehicle_configuration_is_tls_with_client_certificates_passwords_and_access_control(secrets_dir):
    import zenoh

    vs = sec.load_vehicle(secrets_dir)
    d = zs.config_dict(listen="tls/127.0.0.1:7447", security=sec.vehicle_security(vs))
    tls = d["transport"]["link"]["tls"]
    assert d["transport"]["link"]["protocols"] == ["tls"] and tls["enable_mtls"] is True
    assert (tls["root_ca_certificate"], tls["listen_certificate"], tls["listen_private_key"]) == (
        str(secrets_dir / "ca.pem"), str(secrets_dir / "vehicle.pem"), str(secrets_dir / "vehicle-key.pem"))
    assert d["transport"]["auth"]["usrpwd"] == {"dictionary_file": str(secrets_dir / "users.txt"),
                                                "user": "vehicle", "password": vs.password}  # (to a router)
    acl = d["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {s["id"]: (s["cert_common_names"], s.get("usernames")) for s in acl["subjects"]} == {
        "observer": (["vtav-observer"], ["observer"]), "operator": (["vtav-operator"], ["operator"]),
        "router": (["vtav-router"], None),  # a router it connects to presents its certificate, no user
        "simulator": (["vtav-simulator"], ["simulator"])}
    router = sec.access_control(router=True)
    assert {s["id"]: (s["cert_common_names"], s.get("usernames")) for s in router["subjects"]}["vehicle"] == (
        ["vtav-vehicle"], ["vehicle"])
    zenoh.Config.from_json5(json.dumps(d))  # zenoh refuses an unknown key or a bad value


def test_the_roles_as_rules(secrets_dir):
    acl = sec.access_control()
    rules = {r["id"]: r for r in acl["rules"]}
    pol = {p["id"]: set(p["rules"]) for p in acl["policies"]}
    ingress_allowed = {role: {(m, k) for rid in pol[role] for m in rules[rid]["messages"]
                              for k in rules[rid]["key_exprs"]
                              if rules[rid]["permission"] == "allow" and rules[rid]["flows"] == ["ingress"]}
                       for role in sec.ROLES}
    writes = {(m, zk.any_vehicle_key(leaf)) for leaf in zk.WRITE_LEAVES for m in ("query",)}
    writes.add(("put", "vtav/*/setpoint"))
    assert writes <= ingress_allowed["operator"] and not writes & ingress_allowed["observer"]
    reads = {("query", "vtav/*/param"), ("query", "vtav/*/status"), ("declare_subscriber", "vtav/*/telemetry"),
             ("liveliness_query", "vtav/*/alive")}
    assert reads <= ingress_allowed["observer"] and reads <= ingress_allowed["operator"]
    for role in sec.ROLES:  # only the vehicle declares queryables and its token
        assert not {m for m, _ in ingress_allowed[role]} & {"declare_queryable", "liveliness_token", "delete"}
    denied = {(m, k) for rid in pol["observer"] if rules[rid]["permission"] == "deny"
              for m in rules[rid]["messages"] for k in rules[rid]["key_exprs"]}
    assert {("put", "vtav/**"), ("declare_queryable", "vtav/**"), ("liveliness_token", "vtav/**")} <= denied


def test_the_ground_station_configuration(secrets_dir):
    import zenoh

    cred = sec.load_credential(secrets_dir, "observer")
    d = zs.config_dict(connect="tls/127.0.0.1:7447", security=sec.gcs_security(cred))
    assert d["transport"]["auth"]["usrpwd"] == {"user": "observer", "password": cred.password}
    assert d["transport"]["link"]["tls"]["connect_certificate"] == str(secrets_dir / "observer" / "cert.pem")
    assert d["listen"] == {"endpoints": []}  # a secure ground station listens nowhere it was not told to
    zenoh.Config.from_json5(json.dumps(d))
    with pytest.raises(zs.EndpointError, match="tcp/127.0.0.1:7447 are not TLS"):
        zs.config_dict(connect="tcp/127.0.0.1:7447", security=sec.gcs_security(cred))
    assert "password" not in sec.describe(cred) and cred.password not in sec.describe(cred)


@pytest.mark.parametrize("endpoint, loopback", [
    ("tcp/127.0.0.1:7447", True), ("tls/127.0.0.5:1", True), ("tcp/localhost:7447", True), ("tcp/[::1]:7447", True),
    ("unixsock-stream//tmp/z.sock", True), ("tcp/0.0.0.0:7447", False), ("tcp/[::]:7447", False),
    ("tls/192.168.1.4:7447", False), ("tcp/autopilot:7447", False), ("tcp/127.0.0.1:7447#iface=eth0", True)])
def test_loopback_endpoints(endpoint, loopback):
    assert zs.is_loopback(endpoint) is loopback
    assert zs.not_loopback(f"tcp/127.0.0.1:1,{endpoint}", None) == ([] if loopback else [endpoint])


# --- the rules with real sessions (in-process, loopback) -------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _peers(session, wait: float = 3.0) -> int:
    end = time.monotonic() + wait
    while time.monotonic() < end:
        n = len(list(session.info.peers_zid()))
        if n:
            return n
        time.sleep(0.02)
    return 0


@pytest.mark.parametrize("with_acl", [True, False])
def test_no_role_declares_a_queryable_or_a_token_under_vtav(secrets_dir, with_acl):
    """A session with the vehicle's configuration does not see a ground station's queryable or liveliness token
    (a fake `alive` would stop a real autopilot from starting); without access control it does, so the check
    can fail."""
    import zenoh

    vs = sec.load_vehicle(secrets_dir)
    security = sec.vehicle_security(vs)
    if not with_acl:
        security = {k: v for k, v in security.items() if k != "access_control"}
    ep = f"tls/127.0.0.1:{_free_port()}"
    with zs.open_session(listen=ep, security=security) as vehicle:
        gcs = [zs.open_session(connect=ep, security=sec.gcs_security(sec.load_credential(secrets_dir, role)))
               for role in sec.ROLES]
        try:
            assert all(_peers(g) == 1 for g in gcs)
            decls = []
            for role, g in zip(sec.ROLES, gcs, strict=True):
                decls.append(g.liveliness().declare_token(f"vtav/fake-{role}/alive"))
                key = f"vtav/fake-{role}/param"
                decls.append(g.declare_queryable(key, lambda q, key=key: (q.reply(key, b"forged"), q.drop())))
            time.sleep(0.5)
            tokens = {str(r.ok.key_expr) for r in vehicle.liveliness().get("vtav/*/alive", timeout=1.0) if r.ok}
            answers = [r for r in vehicle.get("vtav/*/param", timeout=1.0, target=zenoh.QueryTarget.ALL)
                       if r.ok is not None]
            if with_acl:
                assert tokens == set() and answers == []
            else:
                assert tokens == {"vtav/fake-observer/alive", "vtav/fake-operator/alive"} and len(answers) == 2
        finally:
            for g in gcs:
                g.close()


def test_reads_for_both_roles_writes_for_the_operator_only(secrets_dir):
    vs = sec.load_vehicle(secrets_dir)
    ep = f"tls/127.0.0.1:{_free_port()}"
    with zs.open_session(listen=ep, security=sec.vehicle_security(vs)) as vehicle:
        served: list[str] = []

        def answer(q):
            served.append(str(q.key_expr))
            q.reply(q.key_expr, b"ok")
            q.drop()

        qs = [vehicle.declare_queryable(k, answer) for k in (zk.param_query_key("v0"), zk.param_set_key("v0"),
                                                             zk.command_key("v0"), zk.setpoint_key("v0"))]
        puts: list[bytes] = []
        sub = vehicle.declare_subscriber(zk.setpoint_key("v0"), lambda s: puts.append(s.payload.to_bytes()))
        got = {}
        for role in sec.ROLES:
            with zs.open_session(connect=ep, security=sec.gcs_security(sec.load_credential(secrets_dir, role))) as g:
                assert _peers(g) == 1
                time.sleep(0.2)
                got[role] = {leaf: len([r for r in g.get(f"vtav/v0/{leaf}", timeout=1.0) if r.ok is not None])
                             for leaf in (zk.PARAM, *zk.WRITE_LEAVES)}
                got[role]["**"] = len([r for r in g.get("vtav/**", timeout=1.0) if r.ok is not None])
                g.put(zk.setpoint_key("v0"), role.encode())
                time.sleep(0.3)
        assert got["operator"] == {"param": 1, "param/set": 1, "command": 1, "setpoint": 1, "**": 0}
        assert got["observer"] == {"param": 1, "param/set": 0, "command": 0, "setpoint": 0, "**": 0}
        assert puts == [b"operator"]
        assert sorted(served) == sorted(["vtav/v0/param"] * 2 + ["vtav/v0/param/set", "vtav/v0/command",
                                                                 "vtav/v0/setpoint"])
        sub.undeclare()
        for q in qs:
            q.undeclare()


@pytest.mark.parametrize("with_acl", [True, False])
def test_behind_a_router_its_rules_judge_the_ground_stations(secrets_dir, with_acl):
    """A router with ``router_security``, the vehicle its client with the vehicle's configuration (which trusts
    the router), ground stations as peers of the router: the observer's set is dropped by the router; without
    the router's access control it would reach the vehicle, so the check can fail."""
    security = sec.router_security(sec.load_router(secrets_dir))
    if not with_acl:
        security = {k: v for k, v in security.items() if k != "access_control"}
    ep = f"tls/127.0.0.1:{_free_port()}"
    with zs.open_session(listen=ep, mode="router", security=security):
        with zs.open_session(connect=ep, mode="client", security=sec.vehicle_security(sec.load_vehicle(secrets_dir))) \
                as vehicle:
            qs = [vehicle.declare_queryable(k, lambda q: (q.reply(q.key_expr, b"ok"), q.drop()))
                  for k in (zk.param_query_key("v0"), zk.param_set_key("v0"))]
            got = {}
            for role in sec.ROLES:
                cred = sec.load_credential(secrets_dir, role)
                with zs.open_session(connect=ep, security=sec.gcs_security(cred)) as g:
                    time.sleep(0.3)
                    got[role] = [len([r for r in g.get(k, timeout=1.0) if r.ok is not None])
                                 for k in (zk.param_query_key("v0"), zk.param_set_key("v0"))]
            for q in qs:
                q.undeclare()
    assert got == {"operator": [1, 1], "observer": [1, 0] if with_acl else [1, 1]}


def test_the_router_needs_only_its_own_files(secrets_dir, tmp_path):
    for f in sec.ROUTER_FILES:
        (tmp_path / f).write_bytes((secrets_dir / f).read_bytes())
        os.chmod(tmp_path / f, 0o600)
    rs = sec.load_router(tmp_path)
    assert sec.certificate_names(rs.certificate)["common_name"] == sec.ROUTER_COMMON_NAME
    assert "vehicle:" in rs.users.read_text()  # the vehicle's user is in the dictionary the router reads
    with pytest.raises(sec.SecretsError, match="holds no router secrets"):
        sec.load_router(tmp_path / "none")


def test_a_wrong_password_or_another_ca_reaches_no_peer_and_the_client_says_so(secrets_dir, tmp_path):
    from gcs.client import Client, NotConnected

    vs = sec.load_vehicle(secrets_dir)
    other = tmp_path / "other"
    sec.make_secrets(other)
    ep = f"tls/127.0.0.1:{_free_port()}"
    good = sec.load_credential(secrets_dir, "operator")
    with zs.open_session(listen=ep, security=sec.vehicle_security(vs)):
        with Client(ep, secrets=good, timeout=2.0) as c:  # the control: this one gets in
            assert c.role == "operator"
        for cred in (dataclasses.replace(good, password="not-the-password"), sec.load_credential(other)):
            t0 = time.monotonic()
            with pytest.raises(NotConnected, match=f"authentication failed or no vehicle at {ep}"):
                Client(ep, secrets=cred, timeout=1.5)
            assert time.monotonic() - t0 < 1.5 + 0.5


def test_rotation_as_documented_refuses_the_old_credentials(tmp_path):
    """docs/security.md: move the directory away and start again; the vehicle's new session takes the new
    credentials and refuses the old ones (zenoh reads the files when a session opens)."""
    from gcs.client import Client, NotConnected

    d = tmp_path / "secrets"
    sec.ensure_secrets(d, say=lambda s: None)
    old = sec.load_credential(d)
    d.rename(tmp_path / "secrets.old")
    sec.ensure_secrets(d, say=lambda s: None)
    new = sec.load_credential(d)
    assert new.password != old.password
    ep = f"tls/127.0.0.1:{_free_port()}"
    with zs.open_session(listen=ep, security=sec.vehicle_security(sec.load_vehicle(d))):
        with Client(ep, secrets=new, timeout=2.0) as c:
            assert c.role == "operator"
        with pytest.raises(NotConnected):
            Client(ep, secrets=old, timeout=1.0)


# --- the start-up checks ----------------------------------------------------------------------------------

def _ap_args(**kw) -> argparse.Namespace:
    from autopilot.app import build_parser

    a = build_parser().parse_args([])
    for k, v in kw.items():
        setattr(a, k, v)
    return a


def test_the_autopilot_refuses_an_open_interface_unless_told(secrets_dir, capsys):
    from autopilot.app import zenoh_plan
    from protocols.addresses import Instance

    inst = Instance(3)
    assert zenoh_plan(_ap_args(), inst) == ("tcp/127.0.0.1:7450", None, "peer")
    with pytest.raises(SystemExit) as e:
        zenoh_plan(_ap_args(zenoh="tcp/0.0.0.0:7450"), inst)
    err = capsys.readouterr().err
    assert e.value.code == 2 and "tcp/0.0.0.0:7450 is not loopback" in err
    assert "--zenoh-secrets DIR" in err and "--insecure" in err
    with pytest.raises(SystemExit):
        zenoh_plan(_ap_args(zenoh_connect="tcp/10.0.0.1:7447"), inst)
    assert "tcp/10.0.0.1:7447 is not loopback" in capsys.readouterr().err
    assert zenoh_plan(_ap_args(zenoh="tcp/0.0.0.0:7450", insecure=True), inst) == ("tcp/0.0.0.0:7450", None, "peer")
    listen, security, mode = zenoh_plan(_ap_args(zenoh_secrets=str(secrets_dir)), inst)
    assert (listen, mode) == ("tls/127.0.0.1:7450", "peer") and security["access_control"]["enabled"] is True
    listen, _, _ = zenoh_plan(_ap_args(zenoh_secrets=str(secrets_dir), zenoh="tls/0.0.0.0:7450"), inst)
    assert listen == "tls/0.0.0.0:7450"  # secured: any interface
    listen, _, mode = zenoh_plan(_ap_args(zenoh_secrets=str(secrets_dir), zenoh_connect="tls/10.0.0.9:7446"), inst)
    assert (listen, mode) == (None, "client")  # behind a router: its client, listening nowhere
    for kw, needle in (({"zenoh": "tcp/127.0.0.1:7450"}, "are not TLS"),
                       ({"zenoh_connect": "tcp/127.0.0.1:7446"}, "are not TLS"),
                       ({"zenoh": "tls/127.0.0.1:7450", "zenoh_connect": "tls/127.0.0.1:7446"}, "not both")):
        with pytest.raises(SystemExit):
            zenoh_plan(_ap_args(zenoh_secrets=str(secrets_dir), **kw), inst)
        assert needle in capsys.readouterr().err
    with pytest.raises(SystemExit):
        zenoh_plan(_ap_args(zenoh_secrets=str(secrets_dir / "nowhere")), inst)
    assert "does not exist" in capsys.readouterr().err  # never started plain instead


def test_an_unsigned_mavlink_link_beyond_the_machine_is_warned_about():
    from autopilot.app import gcs_link_warning

    assert gcs_link_warning("udpout:127.0.0.1:14550", signed=False) is None
    assert gcs_link_warning("udpout:localhost:14550", signed=False) is None
    w = gcs_link_warning("udpout:192.168.1.20:14550", signed=False)
    assert "sends to 192.168.1.20" in w and "--signing-key FILE" in w
    assert "listens on 0.0.0.0" in gcs_link_warning("udpin:0.0.0.0:14550", signed=False)
    assert gcs_link_warning("udpout:qgc.example:14550", signed=False) is not None
    assert gcs_link_warning("udpout:192.168.1.20:14550", signed=True) is None


def test_a_secure_autopilot_signs_its_mavlink_link_with_the_key_of_its_secrets(secrets_dir, tmp_path):
    from autopilot.app import gcs_signing_key
    from protocols.mavlink_link import load_signing_key

    own = load_signing_key(str(secrets_dir / sec.MAVLINK_KEY))
    assert gcs_signing_key(_ap_args(), None) is None  # not secure: unsigned, as before
    assert gcs_signing_key(_ap_args(zenoh_secrets=str(secrets_dir)), None) == own
    assert gcs_signing_key(_ap_args(zenoh_secrets=str(secrets_dir), gcs_link="off"), None) is None  # no link
    given = bytes(range(32))
    assert gcs_signing_key(_ap_args(zenoh_secrets=str(secrets_dir), signing_key="k.bin"), given) == given
    assert gcs_signing_key(_ap_args(zenoh_secrets=str(secrets_dir), mavlink_unsigned=True), None) is None
    for kw, needle in (({"mavlink_unsigned": True}, "is for a secure vehicle (--zenoh-secrets DIR)"),
                       ({"mavlink_unsigned": True, "zenoh_secrets": str(secrets_dir), "signing_key": "k.bin"},
                        "contradicts --signing-key"),
                       ({"zenoh_secrets": str(tmp_path / "nowhere")}, "does not exist")):
        with pytest.raises(ValueError, match=re.escape(needle)):
            gcs_signing_key(_ap_args(**kw), given if kw.get("signing_key") else None)


def test_vtav_sitl_passes_mavlink_unsigned_only_with_secure(tmp_path, capsys):
    from types import SimpleNamespace

    from plumbing.scenarios import resolve_scenario
    from simulator import config as simconfig
    from vtav.runner.sitl import commands, main, mavlink_note

    assert main(["--instance", "28", "--log-dir", str(tmp_path / "logs"), "--mavlink-unsigned"]) == 2
    assert "--mavlink-unsigned is for a secure stack" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()
    base = dict(scenario="hover", duration=0.0, instance=3, controller=None, gcs_link=None, zenoh=None,
                secure=True, insecure=False, secrets=None, secrets_host=[], router=None)
    cfg = simconfig.load(resolve_scenario("hover"))
    _, ap = commands(SimpleNamespace(**base, mavlink_unsigned=True), tmp_path, cfg)
    assert "--mavlink-unsigned" in ap and "--zenoh-secrets" in ap
    _, ap = commands(SimpleNamespace(**base), tmp_path, cfg)
    assert "--mavlink-unsigned" not in ap  # signed: the autopilot takes the key of its secrets
    key = tmp_path / "secrets" / "operator" / sec.MAVLINK_KEY
    assert mavlink_note(SimpleNamespace(**base), tmp_path).startswith(f"(signed, MAVLink 2 signing: the key is {key};")
    assert mavlink_note(SimpleNamespace(**base, mavlink_unsigned=True), tmp_path).startswith(
        "(UNSIGNED, --mavlink-unsigned:")
    assert mavlink_note(SimpleNamespace(**{**base, "secure": False}), tmp_path) == "(QGroundControl, MAVProxy)"


def test_vtav_sitl_refuses_an_open_or_contradictory_zenoh_before_anything_starts(tmp_path, capsys):
    from vtav.runner.sitl import main

    for argv, needle in ((["--zenoh", "tcp/0.0.0.0:7475"], "is not loopback"),
                         (["--secure", "--zenoh", "tcp/127.0.0.1:7475"], "not a tls/ endpoint"),
                         (["--secure", "--insecure"], "--secure contradicts --insecure"),
                         (["--secure", "--zenoh", "off"], "--secure contradicts --zenoh off"),
                         (["--secrets", str(tmp_path / "s")], "add --secure")):
        assert main(["--instance", "28", "--log-dir", str(tmp_path / "logs"), *argv]) == 2
        assert needle in capsys.readouterr().err
    assert not (tmp_path / "logs").exists() and not (tmp_path / "s").exists()  # nothing was written


def test_vtav_router_prints_its_configuration_for_zenohd(secrets_dir, tmp_path, capsys):
    import zenoh

    from vtav.runner.router import main

    assert main(["--secrets", str(secrets_dir), "--listen", "tls/0.0.0.0:7446", "--print-config"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["mode"] == "router" and cfg["listen"]["endpoints"] == ["tls/0.0.0.0:7446"]
    assert cfg["transport"]["link"]["tls"]["listen_certificate"] == str(secrets_dir / "router.pem")
    assert cfg["access_control"] == sec.access_control(router=True)
    zenoh.Config.from_json5(json.dumps(cfg))
    assert main(["--secrets", str(tmp_path), "--print-config"]) == 2
    assert "holds no router secrets" in capsys.readouterr().err
    assert main(["--secrets", str(secrets_dir), "--listen", "tcp/127.0.0.1:7446", "--print-config"]) == 2
    assert "are not TLS" in capsys.readouterr().err
