"""The sweep file: parsed, expanded (grid, linspace, logspace, Latin hypercube) and resolved into validated
scenarios keyed by a hash; anything bad refused with the file, the sweep key and what is accepted."""

from __future__ import annotations

import json
import math
import os
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plumbing.schema import ConfigError
from vtav.sweep import points, spec

pytestmark = pytest.mark.unit
EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
LAG, GAMMA, ALPHA = "simulator.actuators.lag_rad_s", "autopilot.params.SAC_GAMMA", "simulator.vehicle.alpha"


def sweep_text(axes: dict, top: str = "", sampling: str = "") -> str:
    body = "\n".join(f'"{k}" = {v}' for k, v in axes.items())
    return f'scenario = "unmodeled"\nestimator = "truth"\n{sampling}\n{top}\n[axes]\n{body}\n'


def parse(text: str) -> spec.Sweep:
    return spec.parse_text(text, "s.toml")


def test_a_grid_is_the_product_of_its_axes_times_controllers_and_seeds():
    s = parse(sweep_text({LAG: "[2.0, 20.0]", GAMMA: "{linspace = [300.0, 1000.0, 3]}",
                          ALPHA: "[[0.6, 0.3, 0.5], [1.0, 1.0, 1.0]]"}, "seeds = [1, 2]"))
    assert len(s.points()) == 2 * 3 * 2
    runs = points.resolve(s)
    assert len(runs) == 12 * 2 * 2 and len({r.key for r in runs}) == len(runs)
    for r in runs[:6]:
        doc = tomllib.loads(r.scenario_text)  # the task's scenario: complete, with the point's values in it
        assert doc["simulator"]["actuators"]["lag_rad_s"] == r.inputs[LAG]
        assert doc["autopilot"]["params"]["SAC_GAMMA"] == r.inputs[GAMMA]
        assert tuple(doc["simulator"]["vehicle"]["alpha"]) == r.inputs[ALPHA]  # a vector is one value
        assert doc["simulator"]["initial"]["roll_rad"] == 0.2  # the rest of the scenario as it was


def test_spacings_keep_their_ends_exactly():
    s = parse(sweep_text({"run.rate_hz": "{logspace = [100.0, 1000.0, 4]}", LAG: "{linspace = [0.5, 2.5, 5]}"}))
    axes = {a.key: a.values for a in s.maps[0].axes}
    rates = axes["run.rate_hz"]
    assert rates[0] == 100.0 and rates[-1] == 1000.0
    assert all(math.isclose(b / a, 10 ** (1 / 3)) for a, b in zip(rates, rates[1:], strict=False))
    assert axes[LAG] == (0.5, 1.0, 1.5, 2.0, 2.5)


def test_the_key_hashes_everything_resolved_and_the_version(monkeypatch):
    base = points.resolve(parse(sweep_text({LAG: "[2.0]"})))
    assert [r.key for r in base] == [r.key for r in points.resolve(parse(sweep_text({LAG: "[2.0]"})))]
    other = points.resolve(parse(sweep_text({LAG: "[2.0]"}, '[set]\n"simulator.hold_s" = 0.5')))
    assert {r.key for r in other}.isdisjoint(r.key for r in base)  # a fixed setting is part of the key too
    monkeypatch.setattr(points, "project_version", lambda: "999")
    assert {r.key for r in points.resolve(parse(sweep_text({LAG: "[2.0]"})))}.isdisjoint(r.key for r in base)


@settings(max_examples=EXAMPLES, deadline=None)
@given(n=st.integers(1, 40), seed=st.integers(0, 2**31), lo=st.floats(0.1, 10.0), width=st.floats(0.1, 100.0))
def test_latin_hypercube_is_seeded_within_the_range_and_stratified(n, seed, lo, width):
    text = sweep_text({LAG: f"{{range = [{lo!r}, {lo + width!r}]}}", "run.rate_hz": "[500.0, 1000.0]"},
                      f"samples = {n}\nsample_seed = {seed}", 'sampling = "latin-hypercube"')
    pts = [p for _, p in parse(text).points()]
    assert pts == [p for _, p in parse(text).points()]  # the same seed, the same sample
    lags = sorted(p[LAG] for p in pts)
    assert all(lo <= v <= lo + width for v in lags)
    strata = sorted(min(int((v - lo) / width * n), n - 1) for v in lags)
    assert strata == list(range(n))  # one sample in each of the n strata


def test_several_maps_each_make_their_grid():
    text = ('scenario = "unmodeled"\ncontrollers = ["sac"]\n[maps.lag.axes]\n"simulator.actuators.lag_rad_s" = '
            '[2.0, 4.0]\n[maps.delay]\nset = { "run.rate_hz" = 500.0 }\naxes = { "simulator.actuators.delay_steps" '
            '= [0, 1, 2] }\n')
    runs = points.resolve(parse(text))
    assert sorted(r.map for r in runs) == ["delay"] * 3 + ["lag"] * 2
    assert {r.rate_hz for r in runs if r.map == "delay"} == {500.0}
    assert {r.rate_hz for r in runs if r.map == "lag"} == {None}


BAD = [
    ({LAG: "[-1.0]"}, 'axes."simulator.actuators.lag_rad_s"', "a number in [0 .. 10000]"),
    ({"autopilot.params.SAC_NOPE": "[1.0]"}, 'axes."autopilot.params.SAC_NOPE"', "a declared parameter"),
    ({"simulator.actuators.lag": "[1.0]"}, 'axes."simulator.actuators.lag"', "known keys: clip_command"),
    ({"simulator.actuators.delay_steps": "[0.5]"}, 'axes."simulator.actuators.delay_steps"', "an integer"),
    ({"run.rate_hz": "[0.0]"}, 'axes."run.rate_hz"', "a rate in"),
    ({"run.speed": "[1.0]"}, 'axes."run.speed"', "run.rate_hz"),
    ({"vehicle.alpha": "[1.0]"}, 'axes."vehicle.alpha"', "a dotted key under simulator, autopilot, run"),
    ({ALPHA: "[[1.0, 1.0]]"}, f'axes."{ALPHA}"', "3 numbers"),
    ({LAG: "[]"}, f'axes."{LAG}"', "a non-empty list"),
    ({LAG: "{linspace = [1.0, 2.0]}"}, f'axes."{LAG}"', "n an integer"),
    ({LAG: "{range = [1.0, 2.0]}"}, f'axes."{LAG}"', "latin-hypercube"),
    ({"simulator.hold_s.x": "[1.0]"}, 'axes."simulator.hold_s.x"', "a key inside a table"),
]


@pytest.mark.parametrize(("axes", "key", "accepted"), BAD)
def test_a_bad_axis_is_refused_naming_the_file_the_key_and_what_is_accepted(axes, key, accepted):
    with pytest.raises(ConfigError) as e:
        points.resolve(parse(sweep_text(axes)))
    assert e.value.source == "s.toml" and e.value.key == key, str(e.value)
    assert accepted in e.value.accepted, e.value.accepted


@pytest.mark.parametrize(("top", "key"), [
    ('controllers = ["sac", "lqr"]', "controllers"), ("seeds = []", "seeds"), ("timeout_s = 0", "timeout_s"),
    ('sampling = "sobol"', "sampling"), ("samples = 3", "samples"), ("colour = 1", "colour"),
    ('description = 3', "description"), ('[set]\n"simulator.actuators.lag_rad_s" = 3.0', 'set."simulator.'
                                                                                          'actuators.lag_rad_s"'),
])
def test_a_bad_setting_is_refused_naming_it(top, key):
    with pytest.raises(ConfigError) as e:
        points.resolve(parse(sweep_text({LAG: "[2.0]"}, top)))
    assert e.value.key == key and "s.toml" in str(e.value)


def test_an_unknown_scenario_is_refused_with_the_available_ones():
    with pytest.raises(ConfigError) as e:
        points.resolve(parse(sweep_text({LAG: "[2.0]"}).replace("unmodeled", "nowhere")))
    assert e.value.key == "scenario" and "parametric" in e.value.accepted


TOML_VALUE = st.recursive(st.one_of(st.integers(-10**9, 10**9), st.floats(allow_nan=False), st.booleans(),
                                    st.text(max_size=8)),
                          lambda kids: st.one_of(st.lists(kids, max_size=4),
                                                 st.dictionaries(st.text(min_size=1, max_size=6), kids, max_size=3)),
                          max_leaves=8)


@settings(max_examples=EXAMPLES * 3, deadline=None)
@given(st.dictionaries(st.sampled_from(spec.TOP_KEYS + ("other",)), TOML_VALUE, max_size=6),
       st.dictionaries(st.sampled_from([LAG, GAMMA, ALPHA, "run.rate_hz", "run.duration_s", "nope", "run.x"]),
                       TOML_VALUE, min_size=1, max_size=3))
def test_any_document_is_either_a_sweep_or_a_config_error(top, axes):
    data = {"scenario": "unmodeled", **top, "axes": axes}
    data.pop("maps", None)
    try:
        runs = points.resolve(spec.parse(data, "fuzz.toml"))
    except ConfigError as e:
        assert e.source == "fuzz.toml" and e.accepted
        return
    for r in runs:
        json.dumps(r.task())  # a task is plain data
        tomllib.loads(r.scenario_text)


def test_an_axis_names_an_event_by_its_id_on_a_grid_and_sampled():
    runs = points.resolve(spec.load("fan-failure"))
    doc = [tomllib.loads(r.scenario_text)["simulator"]["events"][0] for r in runs]
    assert {(d["scale"], d["fan"], d["at_s"]) for d in doc} >= {(0.3, 0, 5.0), (1.0, 2, 5.0), (0.5, 1, 0.5)}
    assert all(d["id"] == "fan1" and d["fault"] == "fan_thrust" for d in doc)
    assert len(runs) == (8 * 3 + 8 * 4) * 2 and len({r.key for r in runs}) == len(runs) - 8 * 2  # fan 1 at 5 s twice
    lhs = parse('scenario = "fan-failure"\nsampling = "latin-hypercube"\nsamples = 4\n'
                '[axes]\n"simulator.events.fan1.at_s" = { range = [1.0, 9.0] }\n')
    at = [tomllib.loads(r.scenario_text)["simulator"]["events"][0]["at_s"] for r in points.resolve(lhs)]
    assert len(at) == 4 * 2 and all(1.0 <= t <= 9.0 for t in at)


@pytest.mark.parametrize("axis, value, accepted", [
    ("simulator.events.fan2.scale", "0.5", "the id of one of simulator.events (the scenario's: fan1)"),
    ("simulator.events.scale", "0.5", "by its id (simulator.events.ID.scale)"),
    ("simulator.events.fan1.scale", "2.5", "a number in [0 .. 2]"),
    ("simulator.events.fan1.fan", "3", "an integer in [0 .. 2]"),
])
def test_an_event_axis_that_names_no_event_or_a_bad_value_is_refused(axis, value, accepted):
    with pytest.raises(ConfigError) as e:
        points.resolve(parse(f'scenario = "fan-failure"\n[axes]\n"{axis}" = [{value}]\n'))
    assert e.value.key == f'axes."{axis}"' and accepted in e.value.accepted, str(e.value)
