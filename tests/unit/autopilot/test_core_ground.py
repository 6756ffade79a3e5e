"""The core on the ground, in process (the ``ground-start`` scenario, the real estimator): arming is refused
while a failsafe monitor is tripped, with the monitor named, and allowed once it clears; landed with the
rotors stopped, the estimator is told the vehicle stands still, and no longer once a takeoff spins them up."""

from __future__ import annotations

import pytest

from autopilot import config as apconfig
from autopilot.commander.commands import CommandError
from autopilot.core import Autopilot, Sample
from autopilot.params import PARAMS, ParamStore
from plumbing.scenarios import resolve_scenario
from protocols import channels as ch

pytestmark = pytest.mark.unit

CFG = apconfig.load(resolve_scenario("ground-start"))
HOME = (47.0, 8.0, 400.0)


class Grounded:
    """A core standing level on the ground at home, one sensor sample per call (1 kHz, GPS at 10 Hz)."""

    def __init__(self) -> None:
        store = ParamStore(PARAMS)
        store.apply_overrides(CFG.params)
        self.core = Autopilot(CFG, store, 1000.0, lockstep=True, home=HOME, say=lambda s: None)
        self.t_us = 1_000_000
        self.core.on_phase(ch.PHASE_HOLD, 0.0)
        self.run(2.0)  # aligned while held, as the simulator's hold phase does
        self.core.on_phase(ch.PHASE_FLIGHT, 0.0)
        self.run(0.5)

    def run(self, seconds: float) -> tuple:
        out = None
        for _ in range(int(seconds * 1000)):
            self.t_us += 1000
            c = self.core
            if self.t_us % 100_000 == 0:
                c.on_gps(self.t_us * 1e-6, *HOME, (0.0, 0.0, 0.0))
            out = c.step(Sample(self.t_us, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665), (0.2, 0.0, 0.4), HOME[2]))
            c.after_reply()
        return out


def test_arming_is_refused_while_a_failsafe_is_active_and_allowed_once_it_clears():
    v = Grounded()
    core = v.core
    assert core.flight.landed and core.prearm_failure() is None
    core.failsafe.set("estimator", True, 0.0, "test")
    why = core.prearm_failure()
    assert why is not None and why.startswith("failsafe: estimator active")
    with pytest.raises(CommandError) as e:
        core.commander.arm_command(core.prearm_failure())
    assert "arming refused: failsafe: estimator active" in str(e.value) and e.value.kind == CommandError.NOT_YET
    assert not core.commander.armed
    core.failsafe.set("estimator", False, 1.0)
    assert core.prearm_failure() is None and core.commander.arm_command(core.prearm_failure())


def test_the_estimator_is_told_the_vehicle_stands_still_while_landed_with_the_rotors_stopped():
    v = Grounded()
    core, est = v.core, v.core.laws.est
    assert core.flight.resting and est.held  # disarmed on the ground
    done = core.submit("arm", source="test")
    v.run(0.05)
    assert done.result is not None and core.commander.armed
    assert core.flight.resting and est.held  # armed, idle on the ground: the rotors are still stopped
    done = core.submit("takeoff", source="test", height_m=2.0)
    v.run(0.3)
    assert done.result is not None
    assert not core.flight.resting and not est.held  # spun up for the takeoff
