"""The command lines of the viewers (``vtav log view``, ``vtav log export --rrd/--mcap/--parquet``, ``vtav
scenario compare --view``): every port is a whole number 1024..65535 or a refusal naming the flag; any path that
is not a run is one line on stderr and exit 2, never a traceback. Property-based (hypothesis, bounded as
tests/unit/plumbing/test_command_lines.py: ``VTAV_HYPOTHESIS_EXAMPLES``); in this process, in an empty folder,
nothing started."""

from __future__ import annotations

import contextlib
import functools
import io
import socket

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.unit.plumbing.test_command_lines import EXAMPLES, SPECIAL, TOKENS, _check, parse, refused

pytestmark = pytest.mark.unit
PORT = (1024, 65535, False, True)


@functools.cache
def log():
    from vtav.cli import log_parser

    return log_parser()


@functools.cache
def scenario():
    from vtav.cli import scenario_parser

    return scenario_parser()


FLAGS = [(log, ["view", "r"], flag, attr, PORT) for flag, attr in (("--web-port", "web_port"), ("--port", "port"))]
FLAGS += [(scenario, ["compare", "nominal", "--view"], flag, attr, PORT)
          for flag, attr in (("--web-port", "web_port"), ("--port", "port"))]


@settings(max_examples=EXAMPLES * 4, deadline=None)
@given(st.sampled_from(FLAGS), TOKENS, st.booleans())
def test_any_token_in_a_port_is_a_port_or_a_refusal_naming_the_flag(flag, token, joined):
    _check(*flag, token, joined)


def test_ports_below_1024_or_beyond_65535_are_refused_with_what_is_accepted():
    for bad in ("80", "65536", "0", "-1", "9090.5", "nan"):
        refused(log, ["view", "r", "--web-port", bad], "--web-port", repr(bad), "a TCP port")
    assert parse(log, ["view", "r", "s", "--port", "9999"])[0].runs == ["r", "s"]


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    from vtav.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


PATHS = st.one_of(st.sampled_from(SPECIAL + [".", "..", "/", "nothing/here", "a\x00b", "x" * 5000, "~"]),
                  st.text(max_size=40))
COMMANDS = [["log", "view", "--save", "out.rrd", "--"], ["log", "export", "--rrd", "--"],
            ["log", "export", "--mcap", "--parquet", "--"], ["log", "view", "--web", "--"]]


@settings(max_examples=EXAMPLES * 2, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(COMMANDS), PATHS)
def test_any_path_that_is_no_run_is_one_line_and_exit_2(tmp_path, monkeypatch, words, path):
    monkeypatch.chdir(tmp_path)  # an empty folder: no run can be named
    code, out, err = run_cli([*words, path])
    assert code == 2, (path, code, out, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, (path, err)
    assert err.startswith("vtav log: "), err
    assert not (tmp_path / "out.rrd").exists()


def test_each_refusal_says_what_was_wrong_and_what_is_accepted(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "a" / "run"
    for r in (run, tmp_path / "a" / "other"):
        (r / "simulator.parquet").mkdir(parents=True)
        (r / "simulator.parquet" / "_columns.json").write_text('["t_s"]')
    (tmp_path / "file").write_text("x")
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    cases = [
        (["log", "view", "nothing"], "nothing: no such run folder or log; accepted: a run's folder"),
        (["log", "view", "a"], "a: a folder of runs, not a run; give one of them: a/other, a/run"),
        (["log", "view", str(run), "--save", "x.png"], "x.png: not an .rrd file name; accepted: a file name ending "
                                                       "in .rrd"),
        (["log", "view", str(run), "--save", "file/x.rrd"], "file/x.rrd: cannot write there"),
        (["log", "export", str(run), "--mcap", "--out", "file/sub"], "file/sub: cannot create the folder"),
        (["log", "view", str(run)], "no display here for the native viewer"),
        (["log", "view", str(run), "--web", "--web-port", str(taken.getsockname()[1])], "is taken"),
    ]
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    for argv, needle in cases:
        code, _, err = run_cli(argv)
        assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, (argv, err)
    taken.close()


def test_without_the_extra_the_viewers_say_how_to_install_it(tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rerun" else real(name, *a))
    run = tmp_path / "run"
    (run / "autopilot.parquet").mkdir(parents=True)
    (run / "autopilot.parquet" / "_columns.json").write_text('["t_s"]')
    for argv in (["log", "view", str(run)], ["log", "export", str(run), "--rrd"],
                 ["scenario", "compare", "nominal", "--view"]):
        code, _, err = run_cli(argv)
        assert code == 2 and "pip install '.[view]'" in err and "rerun-sdk" in err, (argv, err)
    assert not list(run.glob("*.rrd"))
