"""Golden: the stack through its processes, bit for bit. Every scenario with a finite duration (its own
controller and estimator) and the hover with both controllers and both estimators, a few seconds each in
lockstep through the real simulator and autopilot (tests/golden/_runs.py says what is kept and what is left
out as wall clock); each run's digest must be the one in tests/golden/runs.json. A change meant to alter
behaviour regenerates the file (``python -m tests.golden.regenerate runs``) and says why in its commit."""

from __future__ import annotations

import pytest

from tests.golden import _golden, _runs

pytestmark = pytest.mark.sitl

SPECS = _runs.specs()
STORED = _golden.load(_runs.FILE).get("entries", {})


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """Every golden run, two at a time (about a minute and a half here)."""
    return _runs.fly_all(tmp_path_factory.mktemp("golden-runs"))


def test_the_golden_file_holds_every_run_and_no_other():
    names = [s[0] for s in SPECS]
    assert sorted(STORED) == sorted(names), f"runs.json holds {sorted(STORED)}; the runs are {names}: " \
                                            f"`{_golden.REGENERATE} runs`"


@pytest.mark.parametrize("name", [s[0] for s in SPECS])
def test_a_run_is_what_it_was(flown, name):
    diff = _golden.differences(name, STORED.get(name), flown[name])
    assert not diff, "\n".join(diff) + f"\n(a change meant to alter behaviour: `{_golden.REGENERATE} runs`)"
