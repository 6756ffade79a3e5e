"""Every number on every command line, checked before anything starts (``plumbing/arguments.py``): the
findings of issue 25 one by one, then a property over every numeric flag of ``vtav``, ``vtav gcs``, the
simulator and the autopilot: any token gives a value in the flag's range, exit 2 with a message naming the flag
and the token, or (``-h``) the help with exit 0; never a traceback, never a value a run would not end with.

The parsers run in this process (no process is started, no socket opened). Property-based (hypothesis):
``VTAV_HYPOTHESIS_EXAMPLES`` sets the number of examples (default 40)."""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import math
import os
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plumbing import arguments

pytestmark = pytest.mark.unit
EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))


def parse(build, argv: list[str]) -> tuple[argparse.Namespace | None, int | None, str]:
    """(namespace, None, "") when ``argv`` parses, else (None, exit code, what was printed)."""
    err, out = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            return build().parse_args(argv), None, ""
    except SystemExit as e:
        return None, e.code, err.getvalue() + out.getvalue()


def refused(build, argv: list[str], *needles: str) -> str:
    ns, code, text = parse(build, argv)
    assert ns is None and code == 2, (argv, ns)
    for n in needles:
        assert n in text, (argv, n, text)
    return text


# one parser of each (parsing changes nothing in it) serves every example
@functools.cache
def scenario():
    from vtav.cli import scenario_parser

    return scenario_parser()


@functools.cache
def sitl():
    from vtav.runner.sitl import build_parser

    return build_parser()


@functools.cache
def gcs():
    from gcs.cli import build_parser

    return build_parser()


@functools.cache
def sim():
    from simulator.app import build_parser

    return build_parser()


@functools.cache
def autopilot():
    from autopilot.app import build_parser

    return build_parser()


@functools.cache
def sweep():
    from vtav.sweep.cli import build_parser

    return build_parser()


# --- the findings ---------------------------------------------------------------------------------------------

def test_a_scenario_run_of_nan_or_negative_seconds_is_refused_before_it_starts(monkeypatch):
    """`vtav scenario run nominal --duration nan` ran forever; `-5` said the scenario has no fixed duration."""
    import vtav.cli
    import vtav.runner.run

    def ran(spec):
        raise AssertionError(f"a run was started with {spec}")

    monkeypatch.setattr(vtav.runner.run, "run", ran)
    for value in ("nan", "-5", "0", "inf", "1e400"):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as e:
            vtav.cli.main(["scenario", "run", "nominal", "--estimator", "truth", "--duration", value])
        assert e.value.code == 2
        assert f"argument --duration: {value!r}" in err.getvalue() and "accepted: seconds above 0" in err.getvalue()


def test_the_library_refuses_a_duration_no_run_would_end_with(tmp_path):
    from vtav.runner.run import RunError, RunSpec, run

    for d in (math.nan, math.inf, -5.0):
        with pytest.raises(RunError, match="accepted: seconds above 0"):
            run(RunSpec("nominal", duration_s=d, out=tmp_path, progress=False, timeout_s=10.0))  # (bounded)
    assert not any(tmp_path.iterdir())  # refused before anything was written


def test_sitl_refuses_a_negative_or_nan_duration_and_says_what_0_means():
    for value in ("-5", "nan", "-inf"):
        refused(sitl, ["--duration", value], "--duration", repr(value), "or 0: until stopped")
    assert parse(sitl, ["--duration", "0"])[0].duration == 0.0


def test_a_negative_seed_a_zero_rate_and_a_bad_instance_are_refused():
    refused(scenario, ["run", "nominal", "--seed", "-1"], "--seed", "'-1'", "0 to 2147483647")
    refused(sim, ["--seed", "-1"], "--seed", "'-1'")
    refused(sim, ["--seed", "2147483648"], "--seed")
    for build, argv in ((scenario, ["run", "nominal"]), (sim, []), (autopilot, [])):
        refused(build, [*argv, "--rate", "0"], "--rate", "'0'", "a rate in Hz from 1 to 20000")
    refused(sitl, ["--instance", "100"], "--instance", "'100'", "from 0 to 99")
    assert parse(scenario, ["run", "nominal", "--rate", "250"])[0].rate == 250.0


def test_gcs_timeouts_are_seconds_above_0():
    """`vtav gcs --timeout -1 status` (and nan) was a traceback."""
    for value in ("-1", "nan", "0", "inf"):
        refused(gcs, ["--timeout", value, "status"], "--timeout", repr(value), "seconds above 0")
        refused(gcs, ["status", "--timeout", value], "--timeout", repr(value))
    assert parse(gcs, ["--timeout", "0.5", "status"])[0].timeout == 0.5


def test_the_client_refuses_a_timeout_it_could_not_wait():
    from gcs.client import Client

    for t in (-1.0, math.nan, 0.0, math.inf):
        with pytest.raises(ValueError, match="timeout"):
            Client("tcp/127.0.0.1:1", timeout=t)


def test_a_negative_parameter_value_is_a_value_and_an_unreadable_one_is_named_as_typed():
    """`param set SAC_GAMMA -inf` was taken as an option; `1e400` was refused as "inf is not finite"."""
    assert parse(gcs, ["param", "set", "SAC_GAMMA", "-1e-3"])[0].value == -1e-3
    one = parse(gcs, ["param", "set", "CTL_TYPE", "1"])[0].value
    assert one == 1 and isinstance(one, int)  # an int parameter's value, as typed
    refused(gcs, ["param", "set", "SAC_GAMMA", "-inf"], "'-inf' is not finite")
    refused(gcs, ["param", "set", "SAC_GAMMA", "1e400"], "'1e400' is not finite (beyond a float's range)")
    refused(gcs, ["param", "set", "SAC_GAMMA", "abc"], "'abc' is not a number")
    assert parse(gcs, ["setpoint", "--roll-deg", "-2.5e0"])[0].roll_deg == -2.5
    refused(autopilot, ["--param", "SAC_GAMMA=1e400"], "'SAC_GAMMA=1e400'", "not finite")


def test_watch_counts_are_whole_numbers_from_1():
    for value in ("0", "-1", "2.5", "nan"):
        refused(gcs, ["watch", "--count", value], "--count", repr(value), "a whole number from 1")
    assert parse(gcs, ["watch", "--count", "3"])[0].count == 3


class _Collector:
    """A vehicle whose telemetry came long before the table's first redraw (the count was reached at once)."""

    def __init__(self, client) -> None:
        self.telemetry = {"seq": 41, "t_s": 1.0, "roll_rad": 0.0}
        self.status = {"vehicle": "v0"}
        self.samples = 500

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass


def test_watch_count_n_draws_the_table_n_times(monkeypatch):
    """`vtav gcs watch --count 3` printed nothing and exited 0."""
    import gcs.watch

    monkeypatch.setattr(gcs.watch, "Collector", _Collector)
    client = type("C", (), {"timeout": 1.0, "vehicle": "v0"})()
    out = io.StringIO()
    gcs.watch.watch_table(client, 3, out, refresh_hz=1000.0)
    assert out.getvalue().count("seq 41") == 3


@pytest.mark.parametrize("kind, good, bad", [
    (arguments.port, {"1": 1, "65535": 65535}, ("0", "65536", "80.0", "-1")),
    (arguments.probability, {"0": 0.0, "1": 1.0, "0.25": 0.25}, ("1.0000001", "-0.1", "nan")),
    (arguments.loss_share, {"0": 0.0, "0.999": 0.999}, ("1", "1.0")),
    (arguments.count, {"3": 3, " 7 ": 7}, ("0", "3.0", "1e1", "-2")),
    (arguments.seed, {"0": 0, str(2**31 - 1): 2**31 - 1}, ("-1", str(2**31), "1.5")),
    (arguments.duration_or_until_stopped, {"0": 0.0, "1e9": 1e9}, ("-0.001", "1.1e9", "inf")),
    (arguments.climb_height_m, {"5": 5.0}, ("0", "-1")),
])
def test_each_kind_takes_its_range_and_names_what_it_refuses(kind, good, bad):
    for text, value in good.items():
        got = kind(text)
        assert got == value and type(got) is type(value), (text, got)
    for text in bad:
        with pytest.raises(argparse.ArgumentTypeError, match=f"^{re.escape(repr(text))} is .*; accepted: "):
            kind(text)


# --- every numeric flag ---------------------------------------------------------------------------------------

SECONDS = (0.0, arguments.MAX_SECONDS, True, False)  # (lo, hi, lo refused, whole)
SECONDS_OR_0 = (0.0, arguments.MAX_SECONDS, False, False)
RATE = (1.0, 20000.0, False, False)
SEED = (0, 2**31 - 1, False, True)
COUNT = (1, math.inf, False, True)
LOSS = (0.0, math.nextafter(1.0, 0.0), False, False)
DELAY = (0.0, 10000.0, False, False)
FINITE = (-math.inf, math.inf, False, False)
PRIORITY = (0, 99, False, True)
SPEED = (0.0, 1e6, False, False)
INSTANCE = (0, 99, False, True)
MB = (0.0, arguments.MAX_MB, True, False)
MB_OR_0 = (0.0, arguments.MAX_MB, False, False)
LOG_RATE = (0.0, 1e6, True, False)
LOGS = [("--log-max-mb", "log_max_mb", MB_OR_0), ("--log-min-free-mb", "log_min_free_mb", MB_OR_0),
        ("--log-segment-mb", "log_segment_mb", MB), ("--log-rate-hz", "log_rate_hz", LOG_RATE),
        ("--rt-priority", "rt_priority", PRIORITY)]

# (parser, the words before the flag, the flag (None: the token is the last positional), attribute, range)
FLAGS = [
    *[(scenario, [cmd, "nominal"], flag, attr, rng) for cmd in ("run", "compare") for flag, attr, rng in (
        ("--rate", "rate", RATE), ("--duration", "duration", SECONDS), ("--seed", "seed", SEED),
        ("--link-loss", "link_loss", LOSS), ("--link-delay-ms", "link_delay_ms", DELAY))],
    (sweep, ["run", "robustness", "--out", "x"], "--workers", "workers", COUNT),
    *[(sitl, [], flag, attr, rng) for flag, attr, rng in (
        ("--duration", "duration", SECONDS_OR_0), ("--instance", "instance", INSTANCE),
        ("--link-loss", "link_loss", LOSS), ("--link-delay-ms", "link_delay_ms", DELAY),
        ("--speed", "speed", SPEED), *[f for f in LOGS if f[0] != "--log-min-free-mb"])],
    (gcs, [], "--timeout", "timeout", SECONDS),
    (gcs, ["status"], "--timeout", "timeout", SECONDS),
    (gcs, ["watch"], "--count", "count", COUNT),
    (gcs, ["setpoint"], "--roll-deg", "roll_deg", FINITE),
    (gcs, ["setpoint"], "--pitch-deg", "pitch_deg", FINITE),
    (gcs, ["setpoint"], "--height-m", "height_m", FINITE),
    (gcs, ["takeoff"], "--height-m", "height_m", (0.0, math.inf, True, False)),
    (gcs, ["fault", "inject", "fan_thrust"], "--duration", "duration", SECONDS),
    (gcs, ["record", "x.csv"], "--duration", "duration", SECONDS),
    (gcs, ["record", "x.csv"], "--count", "count", COUNT),
    (gcs, ["param", "set", "SAC_KP"], None, "value", FINITE),
    *[(sim, [], flag, attr, rng) for flag, attr, rng in (
        ("--duration", "duration", SECONDS_OR_0), ("--seed", "seed", SEED), ("--instance", "instance", INSTANCE),
        ("--rate", "rate", RATE), ("--wait", "wait", SECONDS_OR_0), ("--give-up", "give_up", SECONDS),
        ("--speed", "speed", SPEED), ("--link-loss", "link_loss", LOSS), ("--link-delay-ms", "link_delay_ms", DELAY),
        ("--zenoh-wait", "zenoh_wait", SECONDS_OR_0), *LOGS)],
    *[(autopilot, [], flag, attr, rng) for flag, attr, rng in (
        ("--give-up", "give_up", SECONDS_OR_0), ("--rate", "rate", RATE), ("--instance", "instance", INSTANCE),
        *LOGS)],
]

SPECIAL = ["nan", "-nan", "NaN", "inf", "-inf", "+inf", "Infinity", "1e400", "-1e400", "0", "-0", "0.0", "-5", "5",
           "1e-320", "0x10", "1_000", " 3 ", "", "-", "--", "-h", "--help", "2.5", "2147483648", "99", "100", "1e9",
           "1e10", "-1e-3", "1e3", "١٢", "3\x00", "9" * 5000]
TOKENS = st.one_of(st.sampled_from(SPECIAL), st.floats().map(repr), st.floats(width=32).map(str),
                   st.integers().map(str), st.text(max_size=12))


def _check(build, words, flag, attr, rng, token, joined: bool) -> None:
    if flag is None:
        argv = [*words, token]
    else:
        argv = [*words, f"{flag}={token}"] if joined else [*words, flag, token]
    ns, code, text = parse(build, argv)
    if ns is None:
        assert code in (0, 2), (argv, code)
        assert text.strip(), (argv, "exit without a message")
        if code == 2 and flag is not None and token.strip() not in ("-h", "--help"):
            assert flag in text, (argv, text)
        return
    value = getattr(ns, attr)
    lo, hi, lo_refused, whole = rng
    assert isinstance(value, int | float) and not isinstance(value, bool), (argv, value)
    assert math.isfinite(value) and lo <= value <= hi and not (lo_refused and value == lo), (argv, value)
    if whole:
        assert isinstance(value, int), (argv, value)


@settings(max_examples=EXAMPLES * 10, deadline=None)
@given(st.sampled_from(FLAGS), TOKENS, st.booleans())
def test_any_token_in_any_numeric_flag_is_a_value_in_range_or_a_refusal_with_a_message(flag, token, joined):
    _check(*flag, token, joined)


@pytest.mark.parametrize("flag", FLAGS, ids=lambda f: f"{f[0].__name__} {' '.join(f[1])} {f[2]}")
def test_every_numeric_flag_refuses_the_tokens_that_mean_nothing(flag):
    build, words, name, attr, rng = flag
    for token in SPECIAL:
        for joined in (False, True):
            _check(build, words, name, attr, rng, token, joined)
    for token in ("nan", "-inf", "1e400"):
        argv = [*words, token] if name is None else [*words, name, token]
        refused(build, argv, repr(token))


@settings(max_examples=EXAMPLES, deadline=None)
@given(TOKENS)
def test_any_parameter_value_of_the_autopilot_is_a_finite_number_or_refused(token):
    ns, code, text = parse(autopilot, ["--param", f"SAC_KP={token}"])
    if ns is None:
        assert code == 2 and "--param" in text and "accepted: NAME=VALUE" in text
    else:
        (name, value), = ns.param
        assert name == "SAC_KP" and isinstance(value, int | float) and math.isfinite(value)


@settings(max_examples=EXAMPLES, deadline=None)
@given(TOKENS)
def test_a_scenario_run_starts_only_with_a_duration_it_ends_with(token):
    import vtav.runner.run

    started = []

    def run(spec):
        started.append(spec)
        raise KeyboardInterrupt  # ends the command at once, as Ctrl-C would

    orig = vtav.runner.run.run
    vtav.runner.run.run = run
    try:
        import vtav.cli

        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = vtav.cli.main(["scenario", "run", "nominal", "--quiet", "--duration", token])
            except SystemExit as e:
                code = e.code
    finally:
        vtav.runner.run.run = orig
    if started:
        d = started[0].duration_s
        assert code == 130 and math.isfinite(d) and 0 < d <= arguments.MAX_SECONDS
    else:
        assert code in (0, 2) and err.getvalue().strip()


def test_every_parser_reads_negative_numbers_as_values():
    for build in (scenario, sitl, gcs, sim, autopilot, sweep):
        assert isinstance(build(), arguments.ArgumentParser), build.__name__
