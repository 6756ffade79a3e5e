"""The one value check of a parameter (protocols.param_values): the autopilot's store and the ground station's
check before it sends are the same function, so they accept the same values and refuse the rest in the same
words, each with its own error type."""

from __future__ import annotations

import math
import os
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.params import PARAMS, ParamError, check_value, format_number
from protocols import param_values
from protocols import zenoh_keys as zk

pytestmark = pytest.mark.unit

EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", 50))


def _near_bounds(p):
    lo, hi = float(p.min), float(p.max)
    return st.sampled_from([lo, hi, math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf), (lo + hi) / 2,
                            lo - 1, hi + 1, lo + 0.5, float(p.default), int(p.default)])


values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e6, max_value=1e6),
    st.integers(min_value=-10**7, max_value=10**7),
    st.booleans(),
    st.none(),
    st.text(max_size=4),
    st.lists(st.integers(), max_size=2),
)


def _outcome(check, error, *args):
    try:
        v = check(*args)
    except error as e:
        return "refused", str(e)
    return type(v).__name__, v


@settings(max_examples=EXAMPLES, deadline=None)
@given(p=st.sampled_from(PARAMS), data=st.data())
def test_the_autopilot_and_the_gcs_agree_on_every_value(p, data):
    value = data.draw(st.one_of(values, _near_bounds(p)))
    meta = zk.param_meta(p, p.default)
    ap = _outcome(check_value, ParamError, p, value)
    gcs = _outcome(zk.check_param_value, zk.PayloadError, meta, value)
    assert ap == gcs, (p.name, value)
    if ap[0] == "refused":
        accepted = param_values.accepted_text(p.type, p.min, p.max)
        assert ap[1].startswith(f"{p.name}: ") and ap[1].endswith(f"; accepted: {accepted}")
    else:
        assert ap[0] == ("int" if p.type == "int" else "float") and p.min <= ap[1] <= p.max


@pytest.mark.parametrize("value, why", [
    (1e9, "1e9 is out of range"), (math.nan, "nan is not finite"), ("7", "'7' is not a number"),
    (True, "True is not a number"), (None, "None is not a number"),
])
def test_the_same_words_on_both_sides(value, why):
    p = next(p for p in PARAMS if p.name == "SAC_GAMMA")
    text = f"SAC_GAMMA: {why}; accepted: 0 .. 1e5 (float)"
    with pytest.raises(ParamError) as ap:
        check_value(p, value)
    with pytest.raises(zk.PayloadError) as gcs:
        zk.check_param_value(zk.param_meta(p, p.default), value)
    assert str(ap.value) == str(gcs.value) == text
    with pytest.raises(param_values.ParamValueError, match="^" + re.escape(text) + "$"):
        param_values.check_param("SAC_GAMMA", "float", 0.0, 1e5, value)


def test_whole_numbers_for_int_parameters_and_one_number_format():
    assert param_values.check_param("CTL_TYPE", "int", 0, 1, 1.0) == 1
    with pytest.raises(param_values.ParamValueError, match=r"^CTL_TYPE: 0\.5 is not a whole number"):
        param_values.check_param("CTL_TYPE", "int", 0, 1, 0.5)
    assert format_number is param_values.format_number
    assert [format_number(x) for x in (1e5, 0.001, 5.4249, 3, 1e-5)] == ["1e5", "0.001", "5.4249", "3", "1e-5"]
