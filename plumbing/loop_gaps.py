"""The wall-clock gaps of a loop, as a histogram: what the tail of a real-time loop looks like.

A loop is judged by its tail, never by its mean: a loop whose mean period is 1 ms may still stop for half a
second once a minute. Both processes keep two :class:`GapHistogram` of their loop, ``period`` (from one
answered sample to the next: the autopilot's replies, the simulator's sensor datagrams) and ``reply`` (from
a sample to its reply: the autopilot's step, the simulator's round trip), and report them (the zenoh status,
``vtav gcs watch``, the JSON summaries, the exit line) as p50, p99, p99.9 and the longest, with the
simulated time at which the longest came. Adding a gap costs a bisection of the bins' edges and an
increment: the loop's thread pays nothing else.
"""

from __future__ import annotations

from bisect import bisect_right

#: Bins per decade: a percentile is known to within 10**(1/BINS_PER_DECADE) (12 %)
BINS_PER_DECADE = 20
#: The shortest gap binned (1 us) and the decades above it (up to 1000 s)
FLOOR_S = 1e-6
DECADES = 9
_NBINS = BINS_PER_DECADE * DECADES + 1
#: The lower edge of bin i (1 ..), FLOOR_S * 10 ** ((i - 1) / BINS_PER_DECADE): bin 0 holds what is not above
#: FLOOR_S, the last bin everything from its edge up
_EDGES = tuple(FLOOR_S * 10 ** (k / BINS_PER_DECADE) for k in range(_NBINS - 1))


class GapHistogram:
    """Gaps in seconds in logarithmic bins; the longest kept exactly, with when it came."""

    __slots__ = ("counts", "n", "longest_s", "longest_at_s", "total_s")

    def __init__(self) -> None:
        self.counts = [0] * _NBINS
        self.n = 0
        self.longest_s = 0.0
        self.longest_at_s: float | None = None
        self.total_s = 0.0

    def add(self, gap_s: float, at_s: float | None = None) -> None:
        """One gap of ``gap_s`` seconds, ending at simulated time ``at_s``."""
        self.counts[bisect_right(_EDGES, gap_s) if gap_s > FLOOR_S else 0] += 1
        self.n += 1
        self.total_s += gap_s
        if gap_s > self.longest_s:
            self.longest_s, self.longest_at_s = gap_s, at_s

    def quantile(self, q: float) -> float | None:
        """The gap that ``q`` (0..1) of the gaps do not exceed, as its bin's upper edge (None before any)."""
        if self.n == 0:
            return None
        need = q * self.n
        seen = 0
        for i, c in enumerate(self.counts):
            seen += c
            if seen >= need and c:
                return min(FLOOR_S * 10 ** (i / BINS_PER_DECADE), self.longest_s)
        return self.longest_s

    def snapshot(self) -> dict:
        """The mean, p50, p99, p99.9, the longest (milliseconds) and when it came (simulated seconds), the count."""
        def ms(x: float | None) -> float | None:
            return None if x is None else round(x * 1e3, 4)

        return {"n": self.n, "mean_ms": ms(self.total_s / self.n if self.n else None),
                "p50_ms": ms(self.quantile(0.5)), "p99_ms": ms(self.quantile(0.99)),
                "p999_ms": ms(self.quantile(0.999)), "max_ms": ms(self.longest_s if self.n else None),
                "max_at_s": None if self.longest_at_s is None else round(self.longest_at_s, 4)}


class LoopGaps:
    """A loop's two histograms: ``period`` (answered sample to the next) and ``reply`` (sample to reply)."""

    __slots__ = ("period", "reply", "_last")

    def __init__(self) -> None:
        self.period = GapHistogram()
        self.reply = GapHistogram()
        self._last: float | None = None

    def tick(self, now: float, at_s: float | None) -> None:
        """The loop answered (or sent) a sample at wall time ``now`` (``time.perf_counter``)."""
        if self._last is not None:
            self.period.add(now - self._last, at_s)
        self._last = now

    def answered(self, now: float, started: float, at_s: float | None) -> None:
        """A sample taken in at wall time ``started`` was answered at ``now`` (both ``time.perf_counter``)."""
        self.tick(now, at_s)
        self.reply.add(now - started, at_s)

    def restart(self) -> None:
        """A pause the loop took on purpose (waiting for a peer, a new session): not a gap."""
        self._last = None

    def snapshot(self) -> dict:
        return {"period": self.period.snapshot(), "reply": self.reply.snapshot()}


def gaps_text(snap: dict) -> str:
    """One line of a :meth:`LoopGaps.snapshot` for an exit line: ``period mean 1.00 p50 1.00 p99 1.12 ... ms``."""
    def part(name: str, h: dict) -> str:
        if not h.get("n"):
            return f"{name} -"
        at = f" at sensor time {h['max_at_s']:.3f} s" if h.get("max_at_s") is not None else ""
        mean = f"mean {h['mean_ms']:.3g} " if h.get("mean_ms") is not None else ""
        return (f"{name} {mean}p50 {h['p50_ms']:.3g} p99 {h['p99_ms']:.3g} p99.9 {h['p999_ms']:.3g} "
                f"max {h['max_ms']:.4g} ms{at}")

    return f"{part('period', snap['period'])}; {part('reply', snap['reply'])}"
