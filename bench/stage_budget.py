"""`make bench`: what each stage of a lockstep step costs, in both processes, measured in process.

The stream is the real one: the golden core bench (``tests/golden/_closed_loop.py``) steps the simulator's
:class:`~simulator.world.World` and the autopilot's :class:`~autopilot.loop.ControlLoop` in one process, in
lockstep, through the frames the link carries (built by ``protocols.hil``, decoded as the link decodes
them), with real column logs (``protocols/columnlog.py``) behind both. Only the sockets are left out: what
they cost is the raw ping-pong of ``bench/lockstep.py``, measured here too with the pymavlink ceiling.

Each stage is timed by a wrapper (``time.perf_counter_ns``) put around the functions and methods that make
it up, on the objects of this bench (or, for slotted ones, their class, in this process only; no production
module is changed): a stage's time is exclusive (what its wrapped callees take is theirs), a wrapper's own
cost (seen by its caller, and inside its own measurement) is calibrated on an empty function and taken out,
and what no wrapper covers is the "own" row of the core's step, of the loop or of the simulator. The whole
step is measured again without any wrapper and the table gives both: on a loaded host the calibration (the
least of short batches) takes out less than the wrappers cost there, and the stages' sum is the larger.
Times are per sample in flight (the hold before release is left out), from the steps the host did not
interrupt (a step more than 3x the median is dropped: a preemption would land on whichever stage was
running)."""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from protocols import channels as ch
from protocols import hil

ns = time.perf_counter_ns

#: (process, stage) in the order of the table; the last of each process is what no wrapper covers
STAGES = [
    ("autopilot", "decode (frames -> messages)"),
    ("autopilot", "hil.read_* (SI units)"),
    ("autopilot", "estimator update_* and estimate()"),
    ("autopilot", "commands, commander"),
    ("autopilot", "flight state, land detector, outer loops"),
    ("autopilot", "attitude law"),
    ("autopilot", "mixer"),
    ("autopilot", "failsafes"),
    ("autopilot", "battery monitor"),
    ("autopilot", "step's own (frames, dt, branches)"),
    ("autopilot", "encode and send (controls, frame)"),
    ("autopilot", "after_reply: estimator post_step"),
    ("autopilot", "after_reply: gain bound"),
    ("autopilot", "after_reply: record (StepRecord)"),
    ("autopilot", "log row (row_values + write)"),
    ("autopilot", "loop's own (dispatch, stats, gaps)"),
    ("simulator", "fault boundary"),
    ("simulator", "sensors (readings)"),
    ("simulator", "link encode (frames)"),
    ("simulator", "decode reply"),
    ("simulator", "command"),
    ("simulator", "log row (snapshot + log_row)"),
    ("simulator", "integration"),
    ("simulator", "own (phase, bookkeeping)"),
]
INDEX = {s: i for i, s in enumerate(STAGES)}


class Timer:
    """Exclusive time per stage for the step under way (a stack of the wrapped calls in progress)."""

    def __init__(self) -> None:
        self.acc = [0] * len(STAGES)
        self.calls = [0] * len(STAGES)
        self.stack: list[list[int]] = []  # per call in progress: [its callees' inclusive ns, its callees' calls]
        self.overhead_ns = 0  # a wrapper's cost as its caller sees it, outside the callee's own measurement
        self.inner_ns = 0  # and inside it (the call through the wrapper, half a clock read): its own stage's
        self.missing: list[str] = []  # what could not be wrapped
        self.undone: list[tuple] = []  # (target, name, original or None) of every wrapper, for undo()

    def wrap(self, fn, stage: tuple[str, str]):
        i = INDEX[stage]
        acc, calls, stack = self.acc, self.calls, self.stack

        def timed(*args, **kw):
            frame = [0, 0]
            stack.append(frame)
            t0 = ns()
            try:
                return fn(*args, **kw)
            finally:
                dt = ns() - t0
                stack.pop()
                acc[i] += dt - frame[0] - frame[1] * self.overhead_ns - self.inner_ns
                calls[i] += 1
                if stack:
                    parent = stack[-1]
                    parent[0] += dt
                    parent[1] += 1

        timed.__wrapped__ = fn
        return timed

    def patch(self, obj, name: str, stage: tuple[str, str], optional: bool = False) -> bool:
        """``obj.name`` wrapped: on that object (an instance, or a module for its functions), or on its class when
        the instance takes no attribute (slots; this process only, undone by :meth:`undo`). False when there is
        no such attribute (a refactor moved it): its time goes to the caller's stage, and the table says so."""
        fn = getattr(obj, name, None)
        if fn is None:
            if not optional:
                self.missing.append(f"{type(obj).__name__}.{name}")
            return False
        own = getattr(obj, "__dict__", {}).get(name)  # a module's function, or an instance's own attribute
        try:
            setattr(obj, name, self.wrap(fn, stage))
            self.undone.append((obj, name, own))
        except (AttributeError, TypeError):  # slots, a frozen object: wrap the class's function
            cls = type(obj)
            original = cls.__dict__.get(name)
            if original is None or not callable(original):
                self.missing.append(f"{cls.__name__}.{name}")
                return False
            setattr(cls, name, self.wrap(original, stage))
            self.undone.append((cls, name, original))
        return True

    def undo(self) -> None:
        """Every wrapper taken off again, the last first."""
        while self.undone:
            target, name, original = self.undone.pop()
            if original is None:
                delattr(target, name)  # an instance's wrapper over its class's method: the method shows again
            else:
                setattr(target, name, original)

    def take(self) -> list[int]:
        out = self.acc[:]
        for i in range(len(self.acc)):
            self.acc[i] = 0
        return out

    def calibrate(self, n: int = 200, batches: int = 300) -> None:
        """The cost of one wrapped call to its caller, beyond what the callee measures of itself, and what the
        callee measures of an empty function (the wrapper's share inside its own measurement): the least of
        many short batches, those the host did not interrupt (a loaded host would otherwise have the wrappers
        cost more than they do, and the stages less)."""
        def noop():
            return None

        inner = self.wrap(noop, STAGES[0])
        best = best_inner = None
        self.inner_ns = 0
        for _ in range(batches):
            self.take()
            frame = [0, 0]
            self.stack.append(frame)
            t0 = ns()
            for _ in range(n):
                inner()
            total = ns() - t0
            self.stack.pop()
            own = self.take()[INDEX[STAGES[0]]]  # what the callee measured of itself
            per = (total - own) / n
            best = per if best is None else min(best, per)
            best_inner = own / n if best_inner is None else min(best_inner, own / n)
        self.overhead_ns, self.inner_ns = int(best), int(best_inner)
        self.take()
        self.calls = [0] * len(STAGES)


def bench_for(estimator: str, flight_s: float, directory: Path):
    """A golden core bench of the nominal scenario, with real column logs behind both processes."""
    from autopilot.flightlog import open_flight_log
    from protocols.columnlog import ColumnLog
    from simulator.app import EVENT_COLUMNS as SIM_EVENTS
    from simulator.config import LOG_COLUMNS, log_fields
    from tests.golden._closed_loop import Bench, Episode

    ep = Episode(f"budget-{estimator}", "nominal", flight_s, controller="sac", estimator=estimator)
    directory.mkdir(parents=True, exist_ok=True)
    b = Bench(ep, directory)
    b.world.log = ColumnLog(directory / estimator / "simulator", LOG_COLUMNS, flush_s=0.25, schema=log_fields(),
                            event_columns=SIM_EVENTS, say=b.said.append)
    b.loop.log = open_flight_log(directory / estimator, say=b.said.append)
    return b


def fly(b, timer: Timer | None, warmup: int = 200):
    """Step the bench as ``Simulator.run_lockstep`` does; per flight step, (autopilot ns, simulator ns) without
    a timer, or the stages' exclusive ns with one."""
    from tests.golden._closed_loop import decode

    w, loop = b.world, b.loop
    w.timeline.lockstep = True
    w.start()
    b._announced = 0
    pending = None
    rows = []
    frames, handle = b.frames, loop.handle
    ap_mav, sim_mav, to_sim = b.ap_mav, b.sim_mav, b.to_sim

    def sim_before():
        nonlocal pending
        b._due()
        datagram = frames()
        if pending is not None:
            w.log_row(pending)
            pending = None
        return datagram

    def ap(datagram):
        to_sim.sent.clear()
        handle(decode_ap(ap_mav, datagram, to_sim.skip_ids))

    def decode_reply():
        return [m for data in to_sim.sent for m in decode(sim_mav, data) if m._type == "HIL_ACTUATOR_CONTROLS"]

    def sim_after():
        nonlocal pending
        m = decode_reply()[0]
        if hil.controls_finite(m.controls[0:5]):
            w.command(m.controls)
        pending = w.snapshot()
        w.integrate()
        more = w.advance_phase()
        w.k += 1
        return more

    decode_ap = decode
    if timer is not None:
        sim_before = timer.wrap(sim_before, ("simulator", "own (phase, bookkeeping)"))
        sim_after = timer.wrap(sim_after, ("simulator", "own (phase, bookkeeping)"))
        ap = timer.wrap(ap, ("autopilot", "loop's own (dispatch, stats, gaps)"))
        decode_ap = timer.wrap(decode, ("autopilot", "decode (frames -> messages)"))
        decode_reply = timer.wrap(decode_reply, ("simulator", "decode reply"))
        frames = timer.wrap(frames, ("simulator", "link encode (frames)"))
    step = 0
    while True:
        flight = w.phase == ch.PHASE_FLIGHT
        t0 = ns()
        datagram = sim_before()
        t1 = ns()
        ap(datagram)
        t2 = ns()
        more = sim_after()
        t3 = ns()
        step += 1
        if flight:
            rows.append(timer.take() if timer is not None else (t2 - t1, t1 - t0 + t3 - t2))
        elif timer is not None:
            timer.take()
        if not more:
            break
    if pending is not None:
        w.log_row(pending)
    w.finish()
    w.log.close()
    loop.log.close()
    return np.array(rows[warmup:], dtype=float)


def instrument(b, timer: Timer) -> None:
    """The wrappers on this bench's objects (and on the module functions the loop and the core call by their
    module): each stage's functions and methods."""
    from autopilot import loop as loop_module
    from protocols import channels

    A = "autopilot"
    core, loop, laws = b.core, b.loop, b.core.laws
    est = laws.est
    for name in ("read_sensor", "read_gps", "read_state", "read_state_quaternion", "read_battery"):
        timer.patch(hil, name, (A, "hil.read_* (SI units)"))
    for name in ("update_imu", "update_gps", "update_truth", "estimate"):
        timer.patch(est, name, (A, "estimator update_* and estimate()"))
    timer.patch(est, "post_step", (A, "after_reply: estimator post_step"))
    timer.patch(core, "process_commands", (A, "commands, commander"))
    timer.patch(core.commander, "on_sample", (A, "commands, commander"))
    timer.patch(core, "_flight_step", (A, "flight state, land detector, outer loops"))
    timer.patch(core.flight, "outer_loops", (A, "flight state, land detector, outer loops"))
    timer.patch(core.flight, "track_rest", (A, "flight state, land detector, outer loops"))
    timer.patch(laws.controller, "update", (A, "attitude law"))
    timer.patch(laws.controller, "start_from", (A, "attitude law"))
    timer.patch(laws.mixer, "mix", (A, "mixer"))
    timer.patch(core, "sensor_timeout", (A, "failsafes"))
    timer.patch(core.failsafe, "monitor", (A, "failsafes"))
    timer.patch(core.failsafe, "output", (A, "failsafes"))
    timer.patch(core, "on_battery", (A, "battery monitor"))
    # the core's step as stages of its own (the pipeline of core.py, where the tree has it)
    for name, stage in (("_timing", "step's own (frames, dt, branches)"),
                        ("_estimator_input", "estimator update_* and estimate()"),
                        ("_sensor_watch", "failsafes"), ("_failsafe_monitors", "failsafes"),
                        ("_arming", "commands, commander"),
                        ("_estimate", "step's own (frames, dt, branches)"),
                        ("_outer_loops", "flight state, land detector, outer loops"),
                        ("_track_rest", "flight state, land detector, outer loops"),
                        ("_attitude_law", "attitude law"), ("_mix_and_limit", "mixer")):
        timer.patch(core, name, (A, stage), optional=True)
    for name in ("step", "on_gps", "on_truth"):
        timer.patch(core, name, (A, "step's own (frames, dt, branches)"))
    timer.patch(channels, "rotor_controls", (A, "encode and send (controls, frame)"))
    timer.patch(hil, "hil_actuator_controls_frame", (A, "encode and send (controls, frame)"))
    timer.patch(loop.link, "send_bytes", (A, "encode and send (controls, frame)"))
    timer.patch(core, "mode_flags", (A, "encode and send (controls, frame)"))
    timer.patch(laws, "answered", (A, "after_reply: gain bound"))
    timer.patch(core, "_record", (A, "after_reply: record (StepRecord)"))
    timer.patch(core, "after_reply", (A, "after_reply: record (StepRecord)"))  # its own lines: the record's
    timer.patch(loop_module, "row_values", (A, "log row (row_values + write)"))
    timer.patch(loop.log, "write", (A, "log row (row_values + write)"))
    w, S = b.world, "simulator"
    timer.patch(w, "fault_boundary", (S, "fault boundary"))
    timer.patch(w, "readings", (S, "sensors (readings)"))
    timer.patch(w, "command", (S, "command"))
    timer.patch(w, "snapshot", (S, "log row (snapshot + log_row)"))
    timer.patch(w, "log_row", (S, "log row (snapshot + log_row)"))
    timer.patch(w, "integrate", (S, "integration"))


def kept(totals: np.ndarray) -> np.ndarray:
    """The steps the host did not interrupt: at most 3x the median of the step."""
    return totals <= 3.0 * np.median(totals)


def one_round(estimator: str, flight_s: float, directory: Path) -> dict:
    """A pass without wrappers (the whole step of each process), then one with them (the stages)."""
    plain = fly(bench_for(estimator, flight_s, directory / "plain"), None)
    ok = kept(plain.sum(axis=1))
    timer = Timer()
    timer.calibrate()
    b = bench_for(estimator, flight_s, directory / "timed")
    instrument(b, timer)
    try:
        stages = fly(b, timer)
    finally:
        timer.undo()
    ok_t = kept(stages.sum(axis=1))
    return {"ap_us": plain[ok, 0].mean() / 1e3, "sim_us": plain[ok, 1].mean() / 1e3,
            "stage_us": stages[ok_t].mean(axis=0) / 1e3, "steps": int(ok.sum()), "dropped": int((~ok).sum()),
            "dropped_timed": int((~ok_t).sum()), "overhead_ns": timer.overhead_ns, "inner_ns": timer.inner_ns,
            "missing": timer.missing, "load": os.getloadavg()[0]}


def median_round(rounds: list[dict]) -> dict:
    """The rounds' medians: of each process's whole step, and the stages of the round whose wrapped sum is the
    median one (its shares stay those of one pass)."""
    mid = sorted(rounds, key=lambda r: r["stage_us"].sum())[len(rounds) // 2]
    out = dict(mid)
    out["ap_us"] = statistics.median(r["ap_us"] for r in rounds)
    out["sim_us"] = statistics.median(r["sim_us"] for r in rounds)
    out["rounds"] = [(r["ap_us"], r["sim_us"], r["load"]) for r in rounds]
    return out


def table(estimator: str, r: dict, rt_us: float, raw_us: float) -> str:
    """Per stage: its time (the wrappers' own cost taken out), its share of its process's step, and its time
    against the pymavlink round trip; then each process's step, wrapped and without wrappers."""
    per = r["stage_us"]
    lines = [f"--- nominal sac/{estimator}: {r['steps']} steps in flight a pass ({r['dropped']} dropped, "
             f"{r['dropped_timed']} wrapped); a wrapper costs its caller {r['overhead_ns']} ns and its own stage "
             f"{r['inner_ns']} ns a call, taken out",
             "rounds (autopilot us, simulator us without wrappers; load): "
             + "; ".join(f"{a:.1f}, {b:.1f}; {ld:.2f}" for a, b, ld in r["rounds"]),
             f"round trips (medians of this run): pymavlink peers {rt_us:.1f} us, raw UDP {raw_us:.1f} us",
             *([f"not wrapped (their time is their caller's): {', '.join(r['missing'])}"] if r["missing"] else []),
             f"    {'stage':42s} {'us':>7s} {'share':>6s} {'/rt':>6s}"]
    for proc, whole in (("autopilot", r["ap_us"]), ("simulator", r["sim_us"])):
        idx = [i for i, s in enumerate(STAGES) if s[0] == proc]
        wrapped = sum(per[i] for i in idx)
        for i in sorted(idx, key=lambda i: -per[i]):
            lines.append(f"{proc[:3]} {STAGES[i][1]:42s} {per[i]:7.2f} {per[i] / wrapped:6.1%} {per[i] / rt_us:6.3f}")
        lines.append(f"{proc[:3]} {'the step, the stages summed':42s} {wrapped:7.2f} {1:6.1%} {wrapped / rt_us:6.3f}")
        lines.append(f"{proc[:3]} {'the step without wrappers (median round)':42s} {whole:7.2f} {'':6s} "
                     f"{whole / rt_us:6.3f}  <- CPU per sample / round trip, target <= 0.4")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--flight-s", type=float, default=2.0, help="simulated seconds of flight per pass")
    ap.add_argument("--rounds", type=int, default=3, help="passes of each estimator (the median is shown)")
    ap.add_argument("--repeat", type=int, default=5, help="samples of each ceiling")
    ap.add_argument("--estimator", action="append", choices=("truth", "imu"))
    ap.add_argument("--no-ceiling", action="store_true", help="skip the ceilings (a quick look at the stages)")
    a = ap.parse_args()
    estimators = a.estimator or ["truth", "imu"]
    print(f"stage budget, in process; {os.cpu_count()} cores; load average "
          f"{', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    from bench.lockstep import Series, ceiling, datagram_sizes, host_note, raw_ceiling

    s_sensor, s_state, s_reply = datagram_sizes()
    raw, pym = Series(f"raw UDP ping-pong {s_sensor + s_state}/{s_reply} B"), Series("pymavlink peers")
    rounds: dict[str, list[dict]] = {est: [] for est in estimators}
    with tempfile.TemporaryDirectory() as d:
        for i in range(max(a.repeat, a.rounds)):  # interleaved: a change of load falls on all of them
            if i < a.repeat and not a.no_ceiling:
                raw.add(raw_ceiling(s_sensor + s_state, s_reply))
                pym.add(ceiling())
            if i < a.rounds:
                for est in estimators:
                    rounds[est].append(one_round(est, a.flight_s, Path(d) / f"{est}{i}"))
    if a.no_ceiling:
        rt_us = raw_us = float("nan")
    else:
        print(raw.line("round trips/s"))
        print(pym.line("round trips/s"))
        rt_us, raw_us = 1e6 / pym.median, 1e6 / raw.median
    for est in estimators:
        print(table(est, median_round(rounds[est]), rt_us, raw_us))
    print(f"load average at the end {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    if note := host_note():
        print(note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
