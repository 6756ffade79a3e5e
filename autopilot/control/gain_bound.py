"""The bound of the adaptive gain K in force on both SAC axes: the lowest of three ceilings.

- **The binding's**: ``SAC_K_MAX``, or ``SAC_KMAX_MRG`` times the discrete stability limit at the design
  delay (``autopilot/params/binding.py``).
- **A limit cycle's**: each trip of the saturation monitor (``FS_SAT_EN``, ``autopilot/commander/failsafe.py``)
  halves the bound in force, never below 1, until the next arming, takeoff or release (:meth:`reset`). A
  ceiling set while the measured delay's bound was in force expires with that bound.
- **The loop's measured delay** (real time, ``SAC_K_DLY_EN``). A loop the host holds up steps on every
  sample but answers only the newest, and the simulator flies each answer until the next one: a command
  held for ``h`` samples acts with a delay of up to ``base + h - 1`` samples. The bound follows a delay the
  loop keeps living with: the longest delay of :data:`DELAY_GRID` that at least :data:`MIN_HOLDS` answers of
  the last :data:`WINDOW_BLOCKS` seconds of sensor time were held for, times ``SAC_KMAX_MRG``
  (``binding.delay_limits``); one hold, however long, is not a delay the law lives with. A host that stops
  holding the loop up gives the bound back a window later.
- A hold beyond the grid, or longer than the sensor timeout, is an **outage** (the failsafes' business: the
  sensor timeout, the simulator's stale-command action), counted and said, never a delay for the bound.

Lowering the bound clips ``K`` on both axes and changes nothing else of the law's state: its integral and
PFC go on flying the vehicle (a reset there would be a bump of its own). The axes keep the adapted ``K``
aside while it is clipped and return to it, ramped, when the bound rises (``control/sac.py``). Every
lowering and every recovery of the bound is said, and kept as a notice for the ground-station links.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from autopilot.record import when
from plumbing.bounded_log import BoundedLog
from protocols.kinds import ControllerKind

#: The delays (samples) at which a real-time binding knows the stability limit of K: a measured delay
#: between two of them takes the limit of the longer; beyond the last, an outage
DELAY_GRID = (2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)
#: Blocks of one second of sensor time over which the holds are counted
WINDOW_BLOCKS = 5
#: Answers of the window held at least as long as a delay that make it a delay the loop lives with (five a
#: second: a host that holds the loop up 10 to 20 times a second is one; a hold now and then is not)
MIN_HOLDS = 25
#: Answers of the window at the delay in force that keep it in force (fewer give the bound back): without
#: the margin the bound would go down and up at each second's boundary of a host near the mark
KEEP_HOLDS = 8
#: A limit cycle never lowers the bound below this
CYCLE_FLOOR = 1.0
#: Seconds after an outage in which the saturation monitor does not judge the law (a recovery saturates)
OUTAGE_SETTLE_S = 2.0
#: Notices of the bound (lowered, restored, outages) kept for the links
NOTICES_KEPT = 256


class LoopDelay:
    """The command delay the loop keeps living with, in samples, from the holds between its answers."""

    def __init__(self, rate_hz: float, base: int, outage_s: float = math.inf) -> None:
        self.rate_hz, self.base = rate_hz, base
        self.period_us = 1e6 / rate_hz
        self.levels = tuple(d for d in DELAY_GRID if d > base)  # the delays counted, above the design one
        # holds beyond the grid or the sensor timeout are outages
        self.outage_hold = min(DELAY_GRID[-1] - base + 1, max(2, int(min(outage_s * rate_hz, 1e9))))
        self._last_usec: int | None = None
        self._blocks = [[0] * len(self.levels) for _ in range(WINDOW_BLOCKS)]  # per second, per level
        self._block_end: int | None = None
        self._samples = base
        self.worst_hold = 1  # over the whole run, outages left out
        self.outages = 0
        self.longest_outage_s = 0.0
        self.last_outage: tuple[int, int] | None = None  # (time_usec of its start, of its end), the newest

    def answered(self, time_usec: int) -> None:
        """The loop answered the sample of ``time_usec``: the answer before it was held until now."""
        last, self._last_usec = self._last_usec, time_usec
        if last is None or time_usec <= last:  # the first answer, or a new session
            self._block_end = time_usec + 1_000_000
            if last is not None:
                self.last_outage = None
            return
        if time_usec >= self._block_end:  # into a later second: the blocks passed are dropped (any jump, at once)
            n = min((time_usec - self._block_end) // 1_000_000 + 1, WINDOW_BLOCKS)
            self._blocks = [*self._blocks[n:], *([0] * len(self.levels) for _ in range(n))]
            self._block_end += ((time_usec - self._block_end) // 1_000_000 + 1) * 1_000_000
            self._count()
        hold = round((time_usec - last) / self.period_us)
        if hold <= 1:  # on time: nothing to count
            return
        if hold > self.outage_hold:  # an outage, not a delay
            self.outage(last, time_usec)
            return
        self.worst_hold = max(self.worst_hold, hold)
        delay = self.base + hold - 1
        if delay <= self.base or not self.levels:
            return
        i = next(i for i, d in enumerate(self.levels) if d >= delay)
        self._blocks[-1][i] += 1
        self._count()

    def _count(self) -> None:
        """The delay of the window: the longest level at least MIN_HOLDS answers were held for, or the one in
        force while at least KEEP_HOLDS still are."""
        seen, rise, keep = 0, self.base, self.base
        for i in range(len(self.levels) - 1, -1, -1):
            seen += sum(b[i] for b in self._blocks)
            if keep == self.base and self.levels[i] <= self._samples and seen >= KEEP_HOLDS:
                keep = self.levels[i]
            if seen >= MIN_HOLDS:
                rise = self.levels[i]
                break
        self._samples = max(rise, keep)

    def outage(self, start_usec: int, end_usec: int) -> None:
        """No answer from the sample of ``start_usec`` to that of ``end_usec``: an outage (one that goes on,
        seen by the loop in several backlogs, is one outage)."""
        o = self.last_outage
        if o is not None and o[0] <= start_usec < o[1]:  # the same one, seen again (loop, then answer)
            start_usec, end_usec = o[0], max(o[1], end_usec)
        else:
            self.outages += 1
        self.last_outage = (start_usec, end_usec)
        self.longest_outage_s = max(self.longest_outage_s, (end_usec - start_usec) * 1e-6)

    def since_outage_s(self, time_usec: int) -> float:
        """Seconds of sensor time since the newest outage ended (0 within it, inf when there was none)."""
        last = self.last_outage
        return math.inf if last is None else max(0.0, (time_usec - last[1]) * 1e-6)

    @property
    def samples(self) -> int:
        """The delay the loop lives with over the window (the design delay when it is on time)."""
        return self._samples


class GainBound:
    """The bound of K in force (module docstring); ``apply`` puts it on a controller when it changed."""

    def __init__(self, rate_hz: float, base: int, say: Callable[[str], None] = print,
                 outage_s: float = math.inf) -> None:
        self.say = say
        self.delay = LoopDelay(rate_hz, base, outage_s)
        self.cycle: float | None = None  # a limit cycle's ceiling (None: none since the last reset)
        self._cycle_delay: int | None = None  # the measured delay under which that ceiling was set
        self.in_force: float | None = None
        self.by_delay = math.inf  # the measured delay's ceiling in force
        self.delay_limited = 0  # times the measured delay lowered the bound
        self.delay_restored = 0  # times it raised it again
        self.lowest = math.inf
        self.notices = BoundedLog(NOTICES_KEPT)  # what was said of the bound, for the ground-station links
        self._outages_said = 0
        # called when the bound is lowered or restored, ``on_change(old, new, lowered, why)`` (the core's
        # event for observers)
        self.on_change: Callable[[float | None, float | None, bool, str], None] | None = None

    def _changed(self, old: float | None, new: float | None, lowered: bool, why: str) -> None:
        if self.on_change is not None:
            self.on_change(old, new, lowered, why)

    def _notice(self, text: str) -> None:
        self.notices.append(text)
        self.say(text)

    def reset(self) -> None:
        """Arming, takeoff, release: a limit cycle's ceiling is lifted (the measured delay stays)."""
        self.cycle = self._cycle_delay = None

    def limit_cycle(self, t_s: float, controller) -> None:
        """The saturation monitor saw a limit cycle: halve the bound in force (never below 1), said. Set while
        the measured delay's bound is in force, the ceiling expires with that bound."""
        if self.in_force is None or controller.kind != ControllerKind.SAC:
            return
        old, ks = self.in_force, (controller.roll.k, controller.pitch.k)
        self.cycle = max(CYCLE_FLOOR, 0.5 * old)
        under_delay = not math.isinf(self.by_delay) and self.by_delay <= old
        self._cycle_delay = self.delay.samples if under_delay else None
        self._notice(f"{when(t_s)} limit cycle: the adaptive gain's bound halved, {old:.4g} -> {self.cycle:.4g} "
                     f"(K roll {ks[0]:.4g}, pitch {ks[1]:.4g})"
                     + (f"; it expires with the delay's bound ({self.delay.samples} samples)" if under_delay else ""))
        self._changed(old, self.cycle, True, "limit cycle")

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
        if self.delay.outages != self._outages_said:
            self._outages_said = self.delay.outages
            start_us, end_us = self.delay.last_outage
            gap = (end_us - start_us) * 1e-6
            self._notice(f"{when(t_s)} the loop was held up {gap:.3f} s: an outage (the failsafes' business), "
                         f"not a delay for the adaptive gain's bound (outages so far: {self.delay.outages})")
        if binding.k_max is None or controller.kind != ControllerKind.SAC:
            self.in_force = None
            return
        by_delay = self.delay_ceiling(binding.delay_limits)
        expired = False
        if self._cycle_delay is not None and self.delay.samples < self._cycle_delay:
            expired = True
            self._notice(f"{when(t_s)} the limit cycle's ceiling {self.cycle:.4g}, set under a delay of "
                         f"{self._cycle_delay} samples, expires with it (delay now {self.delay.samples})")
            self.cycle = self._cycle_delay = None
        bound = min(binding.k_max, by_delay, math.inf if self.cycle is None else self.cycle)
        old_delay, self.by_delay = self.by_delay, by_delay
        if bound == self.in_force:
            return
        old, self.in_force = self.in_force, bound
        controller.set_k_bound(bound)
        if expired and old is not None and bound > old and by_delay == old_delay:
            self._changed(old, bound, False, "the limit cycle's ceiling expired with its delay")
        if old is None or by_delay == old_delay:
            return
        if by_delay < old_delay and bound < old:
            self.delay_limited += 1
            self.lowest = min(self.lowest, bound)
            self._notice(f"{when(t_s)} the host holds the loop up: a delay of {self.delay.samples} samples, the "
                         f"adaptive gain's bound {old:.4g} -> {bound:.4g}")
            self._changed(old, bound, True, f"the loop's measured delay, {self.delay.samples} samples")
        elif by_delay > old_delay and bound > old:
            self.delay_restored += 1
            self._notice(f"{when(t_s)} the loop's delay is down to {self.delay.samples} samples: the adaptive "
                         f"gain's bound {old:.4g} -> {bound:.4g} (K returns to its adapted value, ramped)")
            self._changed(old, bound, False, f"the loop's measured delay down to {self.delay.samples} samples")

    def snapshot(self) -> dict:
        """For the result file and the status: the bound in force, the delay, how often it moved, outages."""
        return {"k_bound": self.in_force, "delay_samples": self.delay.samples,
                "worst_hold_samples": self.delay.worst_hold, "delay_lowered": self.delay_limited,
                "delay_restored": self.delay_restored,
                "lowest_delay_bound": None if math.isinf(self.lowest) else self.lowest,
                "cycle_bound": self.cycle, "outages": self.delay.outages,
                "longest_outage_s": round(self.delay.longest_outage_s, 4),
                "last_notice": self.notices[-1] if len(self.notices) else None}
