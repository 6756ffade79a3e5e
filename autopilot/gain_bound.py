"""The bound of the adaptive gain K in force on both SAC axes: the lowest of three ceilings.

- **The binding's**: ``SAC_K_MAX``, or ``SAC_KMAX_MRG`` times the discrete stability limit at the design
  delay (``autopilot/binding.py``).
- **A limit cycle's**: each trip of the saturation monitor (``FS_SAT_EN``, ``autopilot/failsafe.py``)
  halves the bound in force, never below 1, until the next arming, takeoff or release (:meth:`reset`).
- **The loop's measured delay** (real time, ``SAC_K_DLY_EN``). A loop the host holds up steps on every
  sample but answers only the newest, and the simulator flies each answer until the next one: a command
  held for ``h`` samples acts with a delay of up to ``base + h - 1`` samples. The worst hold of the last
  :data:`WINDOW_BLOCKS` seconds of sensor time, rounded up to a delay of :data:`DELAY_GRID`, gives the
  stability limit the loop can live with (times ``SAC_KMAX_MRG``; ``binding.delay_limits``). A host that
  stops holding the loop up gives the bound back a window later.

Lowering the bound clips ``K`` on both axes and changes nothing else of the law's state: its integral and
PFC go on flying the vehicle (a reset there would be a bump of its own).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from autopilot.record import when
from protocols.kinds import ControllerKind

#: The delays (samples) at which a real-time binding knows the stability limit of K: a measured delay
#: between two of them takes the limit of the longer; beyond the last, the last one's
DELAY_GRID = (2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)
#: Blocks of one second of sensor time over which the worst hold is kept
WINDOW_BLOCKS = 5
#: A limit cycle never lowers the bound below this
CYCLE_FLOOR = 1.0


class LoopDelay:
    """The command delay the loop has been living with, in samples, from the holds between its answers."""

    def __init__(self, rate_hz: float, base: int) -> None:
        self.rate_hz, self.base = rate_hz, base
        self.period_us = 1e6 / rate_hz
        self._last_usec: int | None = None
        self._blocks = [1] * WINDOW_BLOCKS  # the worst hold of each of the last seconds (the newest last)
        self._block_end: int | None = None
        self.worst_hold = 1  # over the whole run

    def answered(self, time_usec: int) -> None:
        """The loop answered the sample of ``time_usec``: the answer before it was held until now."""
        last, self._last_usec = self._last_usec, time_usec
        if last is None or time_usec <= last:  # the first answer, or a new session
            self._block_end = time_usec + 1_000_000
            return
        if time_usec >= self._block_end:  # into a later second: the blocks passed are dropped (any jump, at once)
            n = min((time_usec - self._block_end) // 1_000_000 + 1, WINDOW_BLOCKS)
            self._blocks = [*self._blocks[n:], *([1] * n)]
            self._block_end += ((time_usec - self._block_end) // 1_000_000 + 1) * 1_000_000
        hold = max(1, round((time_usec - last) / self.period_us))
        if hold > self._blocks[-1]:
            self._blocks[-1] = hold
            self.worst_hold = max(self.worst_hold, hold)

    @property
    def samples(self) -> int:
        """The delay of the window: ``base + worst hold - 1``."""
        return self.base + max(self._blocks) - 1


class GainBound:
    """The bound of K in force (module docstring); ``apply`` puts it on a controller when it changed."""

    def __init__(self, rate_hz: float, base: int, say: Callable[[str], None] = print) -> None:
        self.say = say
        self.delay = LoopDelay(rate_hz, base)
        self.cycle: float | None = None  # a limit cycle's ceiling (None: none since the last reset)
        self.in_force: float | None = None
        self.delay_limited = 0  # times the measured delay lowered the bound
        self.lowest = math.inf

    def reset(self) -> None:
        """Arming, takeoff, release: a limit cycle's ceiling is lifted (the measured delay stays)."""
        self.cycle = None

    def limit_cycle(self, t_s: float, controller) -> None:
        """The saturation monitor saw a limit cycle: halve the bound in force (never below 1), said."""
        if self.in_force is None or controller.kind != ControllerKind.SAC:
            return
        old, ks = self.in_force, (controller.roll.k, controller.pitch.k)
        self.cycle = max(CYCLE_FLOOR, 0.5 * old)
        self.say(f"{when(t_s)} limit cycle: the adaptive gain's bound halved, {old:.4g} -> {self.cycle:.4g} "
                 f"(K roll {ks[0]:.4g}, pitch {ks[1]:.4g})")

    def delay_ceiling(self, limits: tuple[tuple[int, float], ...]) -> float:
        """The bound the measured delay allows under ``limits`` (inf when there are none)."""
        if not limits:
            return math.inf
        d = self.delay.samples
        if d <= limits[0][0]:  # the delay the binding's bound is for: it stands (an explicit SAC_K_MAX too)
            return math.inf
        for delay, bound in limits:
            if delay >= d:
                return bound
        return limits[-1][1]

    def apply(self, binding, controller, t_s: float) -> None:
        """Put the bound in force on ``controller`` (the SAC; nothing for the PID) when it changed."""
        if binding.k_max is None or controller.kind != ControllerKind.SAC:
            self.in_force = None
            return
        by_delay = self.delay_ceiling(binding.delay_limits)
        bound = min(binding.k_max, by_delay, math.inf if self.cycle is None else self.cycle)
        if bound == self.in_force:
            return
        old, self.in_force = self.in_force, bound
        controller.set_k_bound(bound)
        if bound == by_delay and old is not None and bound < old:
            self.delay_limited += 1
            if bound < self.lowest:
                self.lowest = bound
                self.say(f"{when(t_s)} the host holds the loop up: delay up to {self.delay.samples} samples, the "
                         f"adaptive gain's bound {old:.4g} -> {bound:.4g}")

    def snapshot(self) -> dict:
        """For the result file: the bound in force, the worst delay, how often the delay lowered it."""
        return {"k_bound": self.in_force, "delay_samples": self.delay.samples,
                "worst_hold_samples": self.delay.worst_hold, "delay_lowered": self.delay_limited,
                "lowest_delay_bound": None if math.isinf(self.lowest) else self.lowest}
