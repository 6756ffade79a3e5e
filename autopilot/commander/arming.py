"""The commander: pre-arm checks, arming and disarming, and the simulator's phases as the autopilot follows
them (waiting, hold, flight). It decides whether the vehicle is armed; the core does the rest (it resets
the attitude law when the commander arms). It calls nothing back: the core hands it the first failing pre-arm
check (``Autopilot.prearm_failure``) when it arms, and asks it on each sample which arming is due.

Arming rules (``docs/parameters.md``): the scenario's ``arm = "release"`` arms at release, on the first
flight sample; ``COM_AUTO_ARM = 1`` (``arm = "auto"``) arms as soon as the pre-arm checks pass, checked
every 100 samples; ``arm = "manual"`` waits for an arm command. An operator's disarm holds until the next
arm command.
"""

from __future__ import annotations

from autopilot.commander.commands import CommandError
from autopilot.record import when
from protocols import channels as ch
from protocols.kinds import EstimatorMode

AUTO_ARM_EVERY = 100  # samples between two automatic arming attempts
#: The one pre-arm check that no waiting passes: the run is configured so (a CommandError.VALUE refusal).
NO_TRUTH = "estimator: truth mode but the simulator sends no ground truth (started with --no-truth?)"


def prearm_checks(sensor_count: int, sensor_timeout: bool, estimator_mode: str, truth_seen: bool, gps_count: int,
                  est) -> str | None:
    """The first failing pre-arm check, named (sensors, then the estimator); None when all pass."""
    if sensor_count == 0:
        return "sensors: no HIL_SENSOR received"
    if sensor_timeout:
        return "sensors: sensor data timed out"
    if estimator_mode == EstimatorMode.TRUTH:
        if not truth_seen:
            return NO_TRUTH
    else:
        if gps_count == 0:
            return "estimator: no GPS fix yet"
        if not est.aligned:
            rep = est.alignment_report()
            return f"estimator: not aligned{' (' + str(rep) + ')' if rep else ''}"
    return None


def failsafe_refusal(failsafe) -> str | None:
    """The pre-arm check of the failsafe monitors: a vehicle is not armed while one is tripped (an estimator
    that disagrees with itself after a touchdown, say), as PX4's commander refuses; it says which."""
    names = failsafe.names()
    if not names:
        return None
    return f"failsafe: {', '.join(names)} active (wait until it clears; vtav gcs status shows it)"


class Commander:
    """Armed or not, and why.

    Parameters
    ----------
    arm_rule : {'release', 'auto', 'manual'}
        The scenario's ``arm``.
    """

    def __init__(self, arm_rule: str, say=print) -> None:
        self.arm_rule = arm_rule
        self.say = say
        self.armed = False
        self.phase = ch.PHASE_WAITING
        self.arm_refusal: str | None = None  # why the last automatic arming was refused
        self.operator_disarmed = False
        self._arm_pending = False

    # --- commands -----------------------------------------------------------------------------------
    def arm_command(self, reason: str | None) -> bool:
        """Arm now, ``reason`` being the first failing pre-arm check (None: all pass); :class:`CommandError`
        with it. Returns True when it newly armed."""
        if reason:
            raise CommandError(f"arming refused: {reason}",
                               CommandError.VALUE if reason == NO_TRUTH else CommandError.NOT_YET)
        self.operator_disarmed = False
        return self._arm()

    def disarm_command(self) -> None:
        self.armed = False
        self.operator_disarmed = True  # automatic arming stays off until an operator arms again

    def _arm(self) -> bool:
        if self.armed:
            return False
        self.armed = True
        return True

    def try_arm(self, why: str, t_s: float, reason: str | None) -> bool:
        """Arm if the pre-arm checks pass (``reason``: the first failing one, or None), else say why (once per
        reason). True when it newly armed."""
        if reason is None:
            new = self._arm()
            self.arm_refusal = None
            self.say(f"{when(t_s)} armed ({why})")
            return new
        if self.arm_refusal is None or reason.split(" (")[0] != self.arm_refusal.split(" (")[0]:
            self.arm_refusal = reason
            self.say(f"{when(t_s)} arming refused: {reason}")
        return False

    # --- the simulator's phases and the samples -----------------------------------------------------------
    def on_phase(self, phase: int, auto_arm: bool) -> int | None:
        """Follow a phase change; returns the previous phase, or None when it did not change."""
        if phase == self.phase:
            return None
        prev, self.phase = self.phase, phase
        if phase == ch.PHASE_HOLD and prev == ch.PHASE_FLIGHT:
            self.armed = self.armed and auto_arm  # held again by a new session: disarm unless auto-arming
        elif phase == ch.PHASE_FLIGHT:
            self._arm_pending = ((self.arm_rule == "release" or auto_arm) and not self.armed
                                 and not self.operator_disarmed)
        return prev

    def on_sample(self, sensor_count: int, auto_arm: bool) -> str | None:
        """The arming due on this sample, for :meth:`try_arm`: ``'release'`` (the first flight sample, once it
        has been taken in), ``'auto'`` (automatic arming, every AUTO_ARM_EVERY samples), or None. (A release
        refused is not tried again as automatic arming on the same sample: the checks would say the same.)"""
        if self._arm_pending:
            self._arm_pending = False
            return "release"
        if auto_arm and not self.armed and not self.operator_disarmed and sensor_count % AUTO_ARM_EVERY == 0:
            return "auto"
        return None
