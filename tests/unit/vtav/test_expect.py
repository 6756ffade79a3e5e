"""The [expect] table of a scenario file: read and checked at load (a bad key, a bound that is not a number, an
[expect] in a scenario flying until stopped refused with the file, the key and what is accepted), merged per
controller and estimator, and judged against a run's metrics; the metrics it added, on made-up logs."""

from __future__ import annotations

import math
import os
import tomllib

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plumbing.scenarios import scenario_dir
from plumbing.schema import ConfigError
from vtav.runner import metrics
from vtav.runner.run import load_scenario
from vtav.testing import expect

pytestmark = pytest.mark.unit
EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
DURATIONS = {"sac": 10.0, "pid": 10.0}


def parse(text: str, durations: dict = DURATIONS, controller: str = "sac", estimator: str = "truth"):
    return expect.parse(tomllib.loads(text).get("expect"), "user.toml", controller=controller,
                        estimator=estimator, durations=durations)


def refused(text: str, **kw) -> ConfigError:
    with pytest.raises(ConfigError) as e:
        parse(text, **kw)
    assert str(e.value).startswith("user.toml: ")
    return e.value


ISSUE_EXAMPLE = """
[expect]
outcome = "settled"
settling_time_s = { max = 10.0 }
max_abs_roll_rad = { max = 0.05 }
"gain_max.roll" = { max = 300.0 }
failsafe_trips = 0
[expect.pid]
outcome = ["not_settled", "diverged"]
"gain_max.roll" = { max = 300.0, absent = "pass" }
[expect.sac.imu]
settling_time_s = { max = 12.0 }
"""


def case(exp, c, e):
    return next(x for x in exp.cases if (x.controller, x.estimator) == (c, e))


def test_the_issues_example_makes_a_case_per_controller_and_estimator_with_the_overrides():
    exp = parse(ISSUE_EXAMPLE)
    assert {(c.controller, c.estimator) for c in exp.cases} == {("sac", "truth"), ("sac", "imu"), ("pid", "truth"),
                                                                 ("pid", "imu")}
    texts = {c: [x.text() for x in case(exp, *c).conditions] for c in (("sac", "imu"), ("sac", "truth"))}
    assert "settling_time_s <= 12" in texts[("sac", "imu")] and "settling_time_s <= 10" in texts[("sac", "truth")]
    pid = case(exp, "pid", "truth")
    m = {"outcome": "diverged", "settling_time_s": 3.0, "max_abs_roll_rad": 0.01, "gain_max": None,
         "failsafe_trips": 0}
    assert pid.unmet(m) == []  # gain_max of the PID is not measured, and may be absent there
    assert case(exp, "sac", "truth").unmet(m) == ["outcome = 'settled': measured 'diverged'",
                                                  "gain_max.roll <= 300: not measured"]


def test_flat_rows_and_nested_metrics_are_read_alike():
    c = parse('[expect]\n"gain_max.roll" = { min = 40.0 }\n"time_beyond_tilt_s.0.1" = { max = 1.0 }').cases[0]
    assert c.unmet({"gain_max": {"roll": 50.0}, "time_beyond_tilt_s": {"0.1": 0.5}}) == []
    assert c.unmet({"gain_max.roll": 30.0, "time_beyond_tilt_s.0.1": 2.0}) == [
        "gain_max.roll >= 40: measured 30", "time_beyond_tilt_s.0.1 <= 1: measured 2"]
    unquoted = parse("[expect]\ngain_max.roll = { min = 40.0 }").cases[0]  # TOML nests an unquoted dotted key
    assert [x.metric for x in unquoted.conditions] == ["gain_max.roll"]


def test_true_is_not_one():
    c = parse("[expect]\nfailsafe_trips = 1\nlanded = false").cases[0]
    assert c.unmet({"failsafe_trips": True, "landed": 0}) == ["failsafe_trips = 1: measured true",
                                                                "landed = false: measured 0"]


@pytest.mark.parametrize("text, key, accepted", [
    ("settling_tme_s = { max = 1.0 }", "expect.settling_tme_s", "did you mean 'settling_time_s'?"),
    ("gain_max = { max = 1.0 }", "expect.gain_max", "did you mean 'gain_max.roll'?"),
    ('"gain_max.roll" = { max = "high" }', 'expect."gain_max.roll".max', "a finite number"),
    ("settling_time_s = { max = nan }", "expect.settling_time_s.max", "a finite number"),
    ("settling_time_s = { mx = 1.0 }", "expect.settling_time_s.mx", "did you mean 'max'?"),
    ("settling_time_s = { min = 2.0, max = 1.0 }", "expect.settling_time_s.max", "at least min"),
    ("settling_time_s = { absent = 'pass' }", "expect.settling_time_s", "min, max, equals or one_of"),
    ("settling_time_s = { max = 1.0, absent = 'yes' }", "expect.settling_time_s.absent", "'pass'"),
    ("outcome = 'fine'", "expect.outcome", "'settled', 'not_settled', 'diverged'"),
    ("outcome = { max = 1.0 }", "expect.outcome.max", "no bound on outcome"),
    ("outcome = []", "expect.outcome", "a non-empty list"),
    ("landed = 1", "expect.landed", "true or false"),
    ("max_tilt_rad = true", "expect.max_tilt_rad", "a finite number"),
    ("pass_rate = { min = 1.5 }", "expect.pass_rate", "R in (0 .. 1]"),
    ("controllers = ['sac', 'lqr']", "expect.controllers", "out of sac, pid"),
    ("outcome = 'settled'\n[expect.pid]\ncontrollers = ['pid']", "expect.pid.controllers", "only in [expect]"),
    ("controllers = ['sac']\n[expect.pid]\noutcome = 'settled'", "expect.pid", "a controller or estimator"),
    ("[expect.pid]\nsetling_time_s = 1.0", "expect.pid.setling_time_s", "did you mean 'settling_time_s'?"),
])
def test_a_bad_expectation_is_refused_with_its_key_and_what_is_accepted(text, key, accepted):
    e = refused("[expect]\n" + text)
    assert e.key == key and accepted in e.accepted, str(e)


def test_an_expectation_on_a_run_flying_until_stopped_is_refused():
    e = refused("[expect]\noutcome = 'settled'", durations={"sac": 0.0, "pid": 0.0})
    assert e.key == "expect" and "finite duration_s" in e.accepted


def test_a_scenario_with_a_bad_expect_is_refused_at_load(tmp_path):
    text = (scenario_dir() / "nominal.toml").read_text().split("\n[expect]")[0]
    bad = tmp_path / "bad.toml"
    bad.write_text(text + '\n[expect]\n"gain_max.rol" = { max = 3.0 }\n')
    with pytest.raises(ConfigError) as e:
        load_scenario(str(bad))
    assert e.value.source == str(bad) and e.value.key == 'expect."gain_max.rol"'
    assert "did you mean 'gain_max.roll'?" in str(e.value)
    hover = tmp_path / "hover.toml"
    hover.write_text((scenario_dir() / "hover.toml").read_text() + "\n[expect]\noutcome = 'settled'\n")
    with pytest.raises(ConfigError, match="flies until stopped"):
        load_scenario(str(hover))


metric_names = st.sampled_from([m for m in metrics.METRIC_FIELDS if m not in expect.TEXT_METRICS
                                and m not in expect.BOOL_METRICS])
finite = st.floats(allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=EXAMPLES, deadline=None)
@given(metric=metric_names, lo=finite, width=st.floats(0, 1e6, allow_nan=False), v=finite,
       absent=st.sampled_from(["pass", "fail", None]))
def test_a_bound_is_judged_as_written(metric, lo, width, v, absent):
    hi = lo + width
    a = "" if absent is None else f', absent = "{absent}"'
    c = parse(f'[expect]\n"{metric}" = {{ min = {lo!r}, max = {hi!r}{a} }}').cases[0]
    assert (c.unmet({metric: v}) == []) == (lo <= v <= hi)
    assert (c.unmet({}) == []) == (absent == "pass")


@settings(max_examples=EXAMPLES, deadline=None)
@given(key=st.text(st.characters(min_codepoint=97, max_codepoint=122) | st.just("_"), min_size=1, max_size=20))
def test_any_key_that_is_not_a_metric_is_refused(key):
    if key in metrics.METRIC_FIELDS or key in expect.OWN_KEYS or key in ("sac", "pid", "imu", "truth") \
            or key in metrics.NESTED:
        return
    e = refused(f"[expect]\n{key} = 1.0")
    assert e.key == f"expect.{key}"


@settings(max_examples=EXAMPLES, deadline=None)
@given(bound=st.one_of(st.text(max_size=5), st.booleans(), st.lists(st.integers(), max_size=2),
                       st.just(float("inf")), st.just(float("-inf"))))
def test_a_bound_that_is_not_a_finite_number_is_refused(bound):
    with pytest.raises(ConfigError) as e:
        expect.parse({"settling_time_s": {"max": bound}}, "user.toml", controller="sac", estimator="truth",
                     durations=DURATIONS)
    assert e.value.key == "expect.settling_time_s.max" and e.value.accepted == "a finite number"


def flight(n: int = 1001, tilt=None) -> pd.DataFrame:
    t = np.arange(n) / 1000.0
    tilt = np.zeros(n) if tilt is None else tilt
    return pd.DataFrame({"t_s": t, "phase": 2, "tilt_acos_r33": tilt, "z_m": 10.0 + 0.5 * np.sin(t)})


def test_the_added_metrics_on_made_up_logs():
    tilt = np.where(np.arange(1001) < 200, 0.5, 0.02)  # 0.2 s beyond 0.3 rad, then 0.02 rad
    fl = flight(tilt=tilt)
    ap = pd.DataFrame({"t_s": fl["t_s"], "landed_state": 2.0, "ref_height_m": 10.0})
    ap.loc[ap.index[-1], "landed_state"] = 1.0
    m = metrics.added_metrics(fl, ap, {"failsafe_trips": 2})
    assert m["failsafe_trips"] == 2 and m["landed"] is True and m["max_tilt_rad"] == 0.5
    assert m["time_beyond_tilt_s"]["0.3"] == pytest.approx(0.2) and m["time_beyond_tilt_s"]["0.01"] == 1.0
    assert m["time_beyond_tilt_s"]["1.0"] == 0.0
    assert m["max_abs_height_error_m"] == pytest.approx(0.5 * math.sin(1.0))
    none = metrics.added_metrics(fl, pd.DataFrame({"t_s": fl["t_s"], "landed_state": "in_air",
                                                   "ref_height_m": np.nan}), {})
    assert none["failsafe_trips"] is None and none["max_abs_height_error_m"] is None and none["landed"] is False


def test_every_metric_field_can_be_expected():
    assert set(metrics.METRIC_FIELDS) >= {"failsafe_trips", "max_tilt_rad", "time_beyond_tilt_s.0.1",
                                          "max_abs_height_error_m", "landed", "gain_max.roll"}
    for m in metrics.METRIC_FIELDS:
        value = {"outcome": "'settled'", "controller": "'pid'", "estimator": "'imu'", "scenario": "'x'",
                 "landed": "true"}.get(m, "1.0")
        parse(f'[expect]\n"{m}" = {value}')
