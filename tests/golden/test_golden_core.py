"""Golden: the autopilot's core, bit for bit, where short runs never go. The simulator's physics drives the
real control loop in one process (tests/golden/_closed_loop.py), with scripted commands (in process and over
the MAVLink ground-station link) and faults: the limit cycle and the failsafe landing, the battery's critical
landing, the land detector and the automatic disarm, a GPS loss, a refused and a forced disarm, parameter sets
(tests/golden/_core.py). Each episode's rows, replies, words and answers must be the ones in
tests/golden/core.json. A change meant to alter behaviour regenerates the file
(``python -m tests.golden.regenerate core``) and says why in its commit."""

from __future__ import annotations

import pytest

from tests.golden import _core, _golden

pytestmark = pytest.mark.unit

STORED = _golden.load(_core.FILE).get("entries", {})


def test_the_golden_file_holds_every_episode_and_no_other():
    names = [ep.name for ep in _core.EPISODES]
    assert sorted(STORED) == sorted(names), f"core.json holds {sorted(STORED)}; the episodes are {names}: " \
                                            f"`{_golden.REGENERATE} core`"


@pytest.mark.parametrize("episode", _core.EPISODES, ids=lambda ep: ep.name)
def test_an_episode_is_what_it_was(episode):
    diff = _golden.differences(episode.name, STORED.get(episode.name), _core.fly(episode))
    assert not diff, "\n".join(diff) + f"\n(a change meant to alter behaviour: `{_golden.REGENERATE} core`)"
