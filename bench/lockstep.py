"""`make bench`: lockstep throughput of the whole stack against the two ceilings, all measured in the same run.

- **raw**: a busy-polling UDP ping-pong on loopback of the stack's datagram sizes (HIL_SENSOR with the
  HIL_STATE_QUATERNION the truth estimator rides on, HIL_ACTUATOR_CONTROLS back), nothing packed or parsed:
  the physical limit of the link.
- **pymavlink**: two minimal processes that exchange and decode HIL_SENSOR / HIL_ACTUATOR_CONTROLS with
  pymavlink, busy-polling: the reference the targets use.
- **the stack**: the nominal scenario in lockstep through the real runner, for each estimator; its throughput
  is control cycles per wall second while stepping (from the autopilot's loop period).

One sample is not a measurement on a shared host: each figure is the median of ``--repeat`` runs (each a few
seconds at most), the rounds interleaved (raw, pymavlink, the stack) so that a change of load falls on all of
them, with the 1-minute load average (``os.getloadavg``) at each sample beside it. The target is a ratio of
the stack to the pymavlink ceiling (issue 27: 0.8)."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Wall seconds of one ceiling sample
CEILING_S = 1.5
#: The stack's stepping at least this fraction of the pymavlink ceiling (issue 27)
TARGET = 0.8


def datagram_sizes() -> tuple[int, int, int]:
    """(HIL_SENSOR, HIL_STATE_QUATERNION, HIL_ACTUATOR_CONTROLS) frame sizes in bytes, MAVLink 2 as the stack
    sends them (trailing zero bytes of a payload truncated), with values of a vehicle in flight."""
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sensor = mavlink.MAVLink_hil_sensor_message(1_000_000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.01, 0.4,
                                                1013.0, 0.0, 10.0, 20.0, 0x1FFF, 0).pack(mav)
    state = mavlink.MAVLink_hil_state_quaternion_message(
        1_000_000, [0.99, 0.01, 0.02, 0.1], 0.01, 0.02, 0.03, 473977444, 85455940, 488000, 12, -5, 3, 13, 13,
        10, -20, -981).pack(mav)
    reply = mavlink.MAVLink_hil_actuator_controls_message(1_000_000, [0.5] * 16, 129, 1).pack(mav)
    return len(sensor), len(state), len(reply)


def _peers(server: list[str], client: list[str]) -> float:
    from vtav.runner.run import free_udp_port

    port = str(free_udp_port())
    other = subprocess.Popen([sys.executable, "-m", "bench.ceiling_peer", *client, port])
    time.sleep(0.05)
    try:
        out = subprocess.run([sys.executable, "-m", "bench.ceiling_peer", server[0], port, *server[1:]],
                             capture_output=True, text=True, timeout=60, check=True)
    finally:
        try:
            other.wait(timeout=5)
        except subprocess.TimeoutExpired:
            other.kill()
            other.wait()
    return float(out.stdout.strip())


def ceiling(seconds: float = CEILING_S) -> float:
    """Round trips per second of the two minimal pymavlink peers."""
    return _peers(["sim", str(seconds)], ["autopilot"])


def raw_ceiling(up: int, down: int, seconds: float = CEILING_S) -> float:
    """Round trips per second of a raw ping-pong of ``up`` bytes out, ``down`` back."""
    return _peers(["raw-sim", str(seconds), str(up), str(down)], ["raw-ap"])


def stack(scenario: str, estimator: str, duration: float, tree: Path | None = None) -> dict:
    """One lockstep run of ``scenario``: in this process's tree, or (``tree``) the code of another tree through
    its own ``vtav scenario run`` (``--against``)."""
    with tempfile.TemporaryDirectory() as d:
        if tree is None:
            from vtav.runner.run import RunSpec, run

            m = run(RunSpec(scenario, "sac", estimator, None, duration, 1, Path(d), progress=False))
        else:
            p = subprocess.run([sys.executable, "-m", "vtav.cli", "scenario", "run", scenario, "--controller", "sac",
                                "--estimator", estimator, "--duration", repr(duration), "--out", d, "--quiet"],
                               cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)), capture_output=True, text=True,
                               timeout=600)
            if p.returncode != 0:
                raise SystemExit(f"bench lockstep: the run of {tree} failed:\n{p.stderr[-2000:]}")
            m = json.loads((Path(d) / "metrics.json").read_text())
        ap = json.loads((Path(d) / "autopilot.json").read_text())
    period = ap["loop"]["period_mean_s"]
    return {"cycles_per_s": 1.0 / period, "real_time_factor": 1.0 / period / m["control_rate_hz"],
            "compute_mean_us": ap["loop"]["compute_mean_us"], "outcome": m["outcome"]}


def host_note(load: float | None = None) -> str | None:
    """A warning when the host is (``load``: was) oversubscribed: busy-polling peers then wait on the
    scheduler, not the link."""
    load = os.getloadavg()[0] if load is None else load
    cores = os.cpu_count() or 1
    if load <= cores:
        return None
    return (f"the host was oversubscribed (load up to {load:.2f} on {cores} cores): busy-polling processes wait for a "
            f"core, and each figure is the scheduler's as much as the code's; the ratios of one run still compare "
            f"what ran under the same load")


class Series:
    """Samples of one figure, each with the 1-minute load average when it was taken."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.values: list[float] = []
        self.loads: list[float] = []
        self.extra: list[dict] = []

    def add(self, value: float, extra: dict | None = None) -> None:
        self.values.append(value)
        self.loads.append(os.getloadavg()[0])
        self.extra.append(extra or {})

    @property
    def median(self) -> float:
        return statistics.median(self.values)

    def median_extra(self, key: str) -> float:
        return statistics.median(e[key] for e in self.extra)

    def line(self, unit: str) -> str:
        return (f"{self.name:34s} {self.median:8.0f} {unit} (median of {len(self.values)}: "
                f"{min(self.values):.0f}..{max(self.values):.0f}; load "
                f"{', '.join(f'{v:.2f}' for v in self.loads)})")


def measure(repeat: int, stack_repeat: int, duration: float, estimators=("truth", "imu"),
            against: tuple[str, Path] | None = None) -> dict:
    """The interleaved rounds; a Series per figure (with ``against``, ``(rev, tree)``: the stack of that tree
    too, in the same rounds)."""
    s_sensor, s_state, s_reply = datagram_sizes()
    raw = Series(f"raw UDP ping-pong {s_sensor + s_state}/{s_reply} B")
    pym = Series("pymavlink peers")
    stacks = {est: Series(f"stack, nominal sac/{est}") for est in estimators}
    others = {est: Series(f"stack at {against[0]}, sac/{est}") for est in estimators} if against else {}
    if against:  # each tree's kernels compiled (a cache of their own) before anything is timed
        for est in estimators:
            stack("nominal", est, 0.5, against[1])
    for i in range(max(repeat, stack_repeat)):
        if i < repeat:
            raw.add(raw_ceiling(s_sensor + s_state, s_reply))
            pym.add(ceiling())
        if i < stack_repeat:
            for est in estimators:
                r = stack("nominal", est, duration)
                stacks[est].add(r["cycles_per_s"], r)
                if against:
                    r = stack("nominal", est, duration, against[1])
                    others[est].add(r["cycles_per_s"], r)
    return {"raw": raw, "pymavlink": pym, "stacks": stacks, "others": others, "sizes": (s_sensor, s_state, s_reply)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds of each stack run")
    ap.add_argument("--repeat", type=int, default=5, help="samples of each ceiling")
    ap.add_argument("--stack-repeat", type=int, default=3, help="samples of each stack figure")
    ap.add_argument("--against", metavar="REV", default=None,
                    help="also the stack of git revision REV (its tree exported to a temporary folder), in the same "
                         "rounds: is this tree's stepping slower than REV's, as ratios to the same ceilings?")
    a = ap.parse_args()
    print(f"lockstep on loopback, {os.cpu_count()} cores; load average at start "
          f"{', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as d:
        against = (a.against, _export(a.against, Path(d))) if a.against else None
        r = measure(a.repeat, a.stack_repeat, a.duration, against=against)
    return report(r)


def _export(rev: str, into: Path) -> Path:
    """The tree of git revision ``rev`` of this repository, written under ``into``."""
    repo = Path(__file__).resolve().parents[1]
    tree = into / "tree"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", rev], capture_output=True)
    if archive.returncode != 0:
        raise SystemExit(f"bench lockstep: no revision {rev!r}: {archive.stderr.decode(errors='replace').strip()}")
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True)
    return tree


def report(r: dict) -> int:
    raw, pym = r["raw"], r["pymavlink"]
    s_sensor, s_state, s_reply = r["sizes"]
    print(f"datagrams: HIL_SENSOR {s_sensor} B + HIL_STATE_QUATERNION {s_state} B out, "
          f"HIL_ACTUATOR_CONTROLS {s_reply} B back")
    print(raw.line("round trips/s") + f"  = {1e6 / raw.median:.1f} us each")
    print(pym.line("round trips/s") + f"  = {1e6 / pym.median:.1f} us each, "
          f"{pym.median / raw.median:.2f} of raw")
    ok = True
    for s in r["stacks"].values():
        c = s.median
        ratio = c / pym.median
        ok &= ratio >= TARGET
        short = "" if ratio >= TARGET else f", short by {TARGET - ratio:.2f}"
        print(s.line("cycles/s") + f"\n{'':34s} = {c / 1000.0:5.2f}x real time at 1 kHz; "
              f"{ratio:4.2f} of pymavlink (target >= {TARGET:.2f}{short}), {c / raw.median:4.2f} of raw; "
              f"autopilot compute {s.median_extra('compute_mean_us'):.1f} us/step (without after_reply)")
    for est, o in r["others"].items():
        this = r["stacks"][est].median
        print(o.line("cycles/s") + f"\n{'':34s} = {o.median / pym.median:4.2f} of pymavlink; this tree "
              f"{this / pym.median:4.2f}: {this / o.median:4.2f}x its stepping; autopilot compute "
              f"{o.median_extra('compute_mean_us'):.1f} us/step")
    loads = [v for s in (raw, pym, *r["stacks"].values(), *r["others"].values()) for v in s.loads]
    if note := host_note(max(loads)):
        print(note)
        print("target not judged: the ceilings were measured on an oversubscribed host")
    else:
        print("target met" if ok else "target NOT met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
