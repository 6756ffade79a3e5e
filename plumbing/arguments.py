"""The numbers of every command line, checked as the scenario files are: one argparse type per kind of quantity
(a duration, a rate, a count, a port, an instance, a seed, a share, a timeout, a height, a parameter value ...),
the parser that reads a negative number as a value, and the output folders of the commands.

A type takes the text as typed and returns its value, or raises ``argparse.ArgumentTypeError`` naming the text
as typed, why it is refused and what is accepted; argparse adds the flag and exits with status 2 (the
``ExitCode.REFUSED`` of the processes, the bad usage of ``vtav gcs``) before anything starts::

    vtav scenario run: error: argument --duration: 'nan' is not finite; accepted: seconds above 0 (at most 1e9)

NaN, the infinities (a literal beyond a float's range too: ``1e400`` is refused as ``'1e400'``) and values out
of a kind's range never reach a run. A zero that means something (a duration "until stopped", a cap "none") is
accepted only by the types that say so in what they accept.

:class:`ArgumentParser` reads ``-5``, ``-1e-3``, ``-inf`` and ``-nan`` as values wherever a value is expected
(argparse itself takes only ``-5`` and ``-0.5``, and ``vtav gcs param set SAC_GAMMA -inf`` would be an unknown
option), and so a list of numbers (``--home -33.9,151.2,10``); no option of ours looks like a number.
"""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass
from pathlib import Path

from plumbing.run_settings import RATE_RANGE_HZ

#: The longest time any flag takes, seconds (about 31 years): far beyond any run, and well within what the
#: clocks' arithmetic, the locks' timeouts (threading.TIMEOUT_MAX) and the zenoh library's timers take.
MAX_SECONDS = 1e9
#: The largest size any log flag takes, MB (a petabyte).
MAX_MB = 1e9
#: Seeds, as the sweep files take them: 0 .. 2^31 - 1.
SEED_MAX = 2**31 - 1
#: Instances: 0 .. 99 (protocols.addresses.Instance).
INSTANCE_MAX = 99
#: The longest delay of the simulator link, ms (as its [simulator.link] table).
LINK_DELAY_MAX_MS = 10000.0


def _float_text(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


class _NegativeNumber:
    """argparse's test of whether a dash-led word is a number (a value) rather than an option: any text that
    Python reads as a float, ``-1e-3``, ``-inf`` and ``-nan`` included, and a list of them (``--home
    -33.9,151.2,10``)."""

    @staticmethod
    def match(text: str) -> bool:
        return text.startswith("-") and all(_float_text(part) for part in text.split(","))


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser, reading every negative number as a value (its sub-parsers are of this class too)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NegativeNumber()

    def _get_values(self, action, arg_strings):
        if action.option_strings and arg_strings == ["--"] and action.nargs is None:  # `--rate=--`: argparse
            raise argparse.ArgumentError(action, "expected one argument, got '--'")  # would give [] as its value
        return super()._get_values(action, arg_strings)


def refused(text: str, why: str, accepted: str) -> argparse.ArgumentTypeError:
    """The refusal of one value: the text as typed, why, and what is accepted."""
    return argparse.ArgumentTypeError(f"{text!r} {why}; accepted: {accepted}")


@dataclass(frozen=True)
class Number:
    """An argparse type: a finite number from ``lo`` to ``hi`` (``lo`` itself refused when ``above``), a whole
    one when ``whole``; ``accepted`` says so in words (and what a zero means, where it means something)."""

    accepted: str
    lo: float = -math.inf
    hi: float = math.inf
    above: bool = False
    whole: bool = False

    def __call__(self, text: str) -> float | int:
        value = read_number(text, self.accepted)
        if self.whole:
            value = _whole(text, self.accepted)
        if value < self.lo or (self.above and value == self.lo) or value > self.hi:
            raise refused(text, "is out of range", self.accepted)
        return value

    @property
    def __name__(self) -> str:  # argparse names a type by it in some messages
        return "number"


def read_number(text: str, accepted: str) -> float:
    """``text`` as a finite float, or the refusal saying why it is not one."""
    x, why = _reading(text)
    if why:
        raise refused(text, why, accepted)
    return x


def _reading(text: str) -> tuple[float, str | None]:
    """(the float ``text`` reads as, None) or (nan, why it is not a finite number)."""
    try:
        x = float(text)
    except (TypeError, ValueError):
        return math.nan, "is not a number"
    if math.isfinite(x):
        return x, None
    literal = str(text).strip().lstrip("+-").lower() in ("inf", "infinity", "nan")
    return math.nan, "is not finite" if literal else "is not finite (beyond a float's range)"


def _whole(text: str, accepted: str) -> int:
    """A whole number written as one (``12``, not ``12.0`` or ``1.2e1``)."""
    try:
        return int(text)
    except ValueError:
        raise refused(text, "is not a whole number", accepted) from None


def _g(x: float) -> str:
    """A bound as the messages write it: ``1e9``, not ``1e+09``."""
    return f"{x:g}".replace("e+0", "e").replace("e+", "e")


def seconds(zero: str | None = None, hi: float = MAX_SECONDS) -> Number:
    """A time in seconds above 0, or also 0 with the meaning ``zero`` says (e.g. "until stopped")."""
    text = f"seconds above 0 (at most {_g(hi)})" + (f", or 0: {zero}" if zero else "")
    return Number(text, lo=0.0, hi=hi, above=zero is None)


#: A finite time that must pass: a run's length, a recording's, a fault's.
duration = seconds()
#: A run's length where 0 means that it runs until stopped (Ctrl-C, SIGTERM).
duration_or_until_stopped = seconds(zero="until stopped")
#: How long to wait for a reply.
timeout = seconds()
#: A control (= sensor) rate, as a scenario's sensor_rate_hz.
control_rate_hz = Number(f"a rate in Hz from {RATE_RANGE_HZ[0]:g} to {RATE_RANGE_HZ[1]:g}", *RATE_RANGE_HZ)
#: Any other rate (how often to log).
rate_hz = Number("a rate in Hz above 0 (at most 1e6)", lo=0.0, hi=1e6, above=True)
#: How many of something (samples, frames, workers).
count = Number("a whole number from 1", lo=1, whole=True)
#: A TCP or UDP port.
port = Number("a port from 1 to 65535", lo=1, hi=65535, whole=True)
#: A stack's instance (its ports and system id follow from it).
instance = Number(f"an instance from 0 to {INSTANCE_MAX}", lo=0, hi=INSTANCE_MAX, whole=True)
#: The noise seed of a run (numpy's generators take any whole number from 0; the sweep files take these).
seed = Number(f"a whole number from 0 to {SEED_MAX} (2^31 - 1)", lo=0, hi=SEED_MAX, whole=True)
#: A probability, 0 and 1 included.
#: The most seeds a seed list may name (``--seeds``).
SEEDS_MAX = 10000
SEEDS_ACCEPTED = (f"seeds from 0 to {SEED_MAX} as N, A-B (A to B, both included) or a comma list of those "
                  f"(1-5,9), at most {SEEDS_MAX} in all")


def seeds(text: str) -> tuple[int, ...]:
    """A list of seeds: ``7``, ``1-20`` or ``1-5,9,12``; each seed once, in the order written."""
    out: dict[int, None] = {}
    for part in str(text).split(","):
        lo_text, dash, hi_text = part.strip().partition("-")
        lo = _seed_in(lo_text, text)
        hi = _seed_in(hi_text, text) if dash else lo
        if hi < lo:
            raise refused(text, f"has a range {part.strip()!r} that runs backwards", SEEDS_ACCEPTED)
        if hi - lo + 1 + len(out) > SEEDS_MAX:
            raise refused(text, "names too many seeds", SEEDS_ACCEPTED)
        out.update(dict.fromkeys(range(lo, hi + 1)))
    return tuple(out)


def _seed_in(part: str, text: str) -> int:
    part = part.strip()
    if not part.isdigit():
        raise refused(text, f"has {part!r}, not a seed", SEEDS_ACCEPTED)
    v = int(part)
    if v > SEED_MAX:
        raise refused(text, "is out of range", SEEDS_ACCEPTED)
    return v


probability = Number("a probability from 0 to 1", lo=0.0, hi=1.0)
#: The share of datagrams a link loses: all of them would be no link, so below 1.
loss_share = Number("a share from 0 to below 1 (each datagram is lost with this probability)", lo=0.0,
                    hi=math.nextafter(1.0, 0.0))
#: The delay of every datagram of the simulator link.
delay_ms = Number(f"milliseconds from 0 to {LINK_DELAY_MAX_MS:g}", lo=0.0, hi=LINK_DELAY_MAX_MS)
#: A height in metres (above home): finite; the vehicle judges it against the ground and its envelope.
height_m = Number("metres, a finite number (the vehicle checks it against its envelope)")
#: A height to climb to: above 0.
climb_height_m = Number("metres above 0", lo=0.0, above=True)
#: An attitude angle in degrees: finite; the vehicle checks it against its limit.
angle_deg = Number("degrees, a finite number (the vehicle checks it against its limit)")
#: A size of logs in MB: above 0.
megabytes = Number(f"megabytes above 0 (at most {_g(MAX_MB)})", lo=0.0, hi=MAX_MB, above=True)
#: A cap in MB where 0 means none.
megabytes_or_none = Number(f"megabytes above 0 (at most {_g(MAX_MB)}), or 0: none", lo=0.0, hi=MAX_MB)
#: A reserve in MB, 0 or more.
megabytes_or_zero = Number(f"megabytes from 0 (at most {_g(MAX_MB)})", lo=0.0, hi=MAX_MB)
#: A lockstep run's pace against the wall clock (PX4's PX4_SIM_SPEED_FACTOR).
speed = Number("a speed factor from 0 to 1e6 (1: real time, 0: as fast as it goes)", lo=0.0, hi=1e6)
#: The SCHED_FIFO priority of a real-time loop.
rt_priority = Number("a whole number 1..99 (SCHED_FIFO), 0 for the normal scheduler", lo=0, hi=99, whole=True)
#: A TCP port a server of ours listens on (the viewers'): not a privileged one.
tcp_port = Number("a TCP port, a whole number 1024 to 65535", lo=1024, hi=65535, whole=True)

PARAM_ACCEPTED = "a finite number (a whole one for an int parameter; the vehicle checks its range)"


def param_value(text: str) -> float | int:
    """A parameter's value: a finite number, an int when written as one (``3``), else a float (``2.5``, ``1e3``)."""
    x = read_number(text, PARAM_ACCEPTED)
    try:
        return int(text)  # (a whole number as typed, which a float could not hold exactly)
    except ValueError:
        return x


param_value.__name__ = "number"


def assignment(text: str) -> tuple[str, float | int]:
    """``NAME=VALUE`` with a finite number as the value (``--param SAC_GAMMA=500``)."""
    name, eq, value = text.partition("=")
    accepted = f"NAME=VALUE with {PARAM_ACCEPTED}"
    if not eq or not name.strip():
        raise refused(text, "is not NAME=VALUE", accepted)
    why = _reading(value)[1]
    if why:
        raise refused(text, f"has a value that {why}", accepted)
    return name.strip(), param_value(value)


class PathRefused(ValueError):
    """An output path that cannot be used; the message is one line: the path and why."""


def output_dir(path: str | os.PathLike) -> Path:
    """The folder ``path``, made with its parents where it is not there; PathRefused (the path and why) where it
    cannot be made or written to."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise PathRefused(f"{p}: not a folder (a file is there)")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        where = f" ({e.filename})" if e.filename and str(e.filename) != str(p) else ""
        raise PathRefused(f"{p}: cannot create the folder: {e.strerror or e}{where}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise PathRefused(f"{p}: the folder is not writable")
    return p


def output_file(path: str | os.PathLike) -> Path:
    """The file ``path`` to be written: its folder made where it is not there; PathRefused (the path and why)
    where the folder cannot be made or written to, or a folder is in the file's place."""
    p = Path(path)
    if p.is_dir():
        raise PathRefused(f"{p}: a folder, not a file")
    try:
        output_dir(p.parent)
    except PathRefused as e:
        raise PathRefused(f"{p}: cannot write there: {e}") from None
    return p
