"""`vtav sitl --router` and `vtav router` making the secrets: the option checks, before anything starts, and the
autopilot's command line behind a router (no listener, the router as its zenoh connect endpoint)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from plumbing import zenoh_security as sec

pytestmark = pytest.mark.unit


def test_vtav_sitl_router_needs_secure_one_tls_endpoint_and_no_listener(tmp_path, capsys):
    from vtav.runner.sitl import main

    for argv, needle in ((["--router", "tls/127.0.0.1:7446"], "--router is for a secure stack"),
                         (["--secure", "--router", "tls/127.0.0.1:7446", "--zenoh", "tls/127.0.0.1:7475"],
                          "without --zenoh"),
                         (["--secure", "--router", "tcp/127.0.0.1:7446"], "one tls/HOST:PORT endpoint"),
                         (["--secure", "--router", "tls/a:1,tls/b:2"], "one tls/HOST:PORT endpoint")):
        assert main(["--instance", "28", "--log-dir", str(tmp_path / "logs"), *argv]) == 2
        assert needle in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()  # nothing was written


def test_the_autopilot_behind_a_router_connects_to_it_and_listens_nowhere(tmp_path):
    from plumbing.scenarios import resolve_scenario
    from simulator import config as simconfig
    from vtav.runner.sitl import commands, zenoh_refusal

    a = SimpleNamespace(scenario="hover", duration=0.0, instance=3, controller=None, gcs_link=None, zenoh=None,
                        secure=True, insecure=False, secrets=str(tmp_path / "s"), secrets_host=[],
                        router="tls/router.lan:7446")
    assert zenoh_refusal(a) is None
    _, ap = commands(a, tmp_path, simconfig.load(resolve_scenario("hover")))
    assert ap[ap.index("--zenoh-connect") + 1] == "tls/router.lan:7446"
    assert "--zenoh" not in ap and ap[ap.index("--zenoh-secrets") + 1] == str(tmp_path / "s")


def test_vtav_router_makes_the_secrets_when_there_are_none(tmp_path, monkeypatch, capsys):
    """The router starts first in a routed setup: an empty directory gets the secrets (the session itself is
    not kept open here: its port is taken, so it is refused, after the secrets were made)."""
    import socket

    from vtav.runner import router

    d = tmp_path / "secrets"
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code = router.main(["--secrets", str(d), "--secrets-host", "router.lan", "--listen", f"tls/127.0.0.1:{port}"])
    out = capsys.readouterr()
    assert f"zenoh secrets made in {d}" in out.out, out
    assert "router.lan" in sec.certificate_names(d / "router.pem")["hosts"]
    assert sec.load_credential(d).role == "operator"
    assert code == 2 and "vtav router:" in out.err, out  # the taken port: refused with the reason


def test_vtav_sitl_lockstep_runs_both_processes_in_lockstep_paced_at_its_speed(tmp_path, capsys):
    from plumbing.scenarios import resolve_scenario
    from simulator import config as simconfig
    from vtav.runner.sitl import commands, main

    base = dict(scenario="hover", duration=0.0, instance=3, controller=None, gcs_link=None, zenoh=None)
    cfg = simconfig.load(resolve_scenario("hover"))
    for speed, pace in ((None, "1.0"), (0.0, "0.0"), (4.0, "4.0")):
        sim, ap = commands(SimpleNamespace(**base, lockstep=True, speed=speed), tmp_path, cfg)
        assert sim[sim.index("--mode") + 1] == "lockstep" and ap[ap.index("--mode") + 1] == "lockstep"
        assert sim[sim.index("--speed") + 1] == pace
    sim, ap = commands(SimpleNamespace(**base), tmp_path, cfg)  # the default: real time, no pace
    assert sim[sim.index("--mode") + 1] == "realtime" and ap[ap.index("--mode") + 1] == "realtime"
    assert "--speed" not in sim
    with pytest.raises(SystemExit):  # a pace without lockstep is refused, with the reason
        main(["--instance", "28", "--log-dir", str(tmp_path / "logs"), "--speed", "2"])
    assert "a pace is for --lockstep" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()
