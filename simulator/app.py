"""The simulator process: the shell around its world (``simulator/world.py``): the MAVLink link to the
autopilot (with its faults, ``simulator/faults/link.py``), the lockstep and real-time clocks, the session
signalled in its HEARTBEAT, the run's report."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

from plumbing import arguments as types
from plumbing import logbudget, scheduling, thread_cpu
from plumbing.loop_gaps import LoopGaps, gaps_text
from protocols import channels as ch
from protocols import hil
from protocols.addresses import AUTOPILOT_COMPONENT_ID, SIM_PORT_BASE, SIMULATOR_COMPONENT_ID, Instance
from protocols.columnlog import ColumnLog
from protocols.kinds import ControllerKind, ExitCode, ExitReason, Kinematics, SimOutcome
from protocols.mavlink_link import MavlinkLink, PortInUse, TlogWriter, load_signing_key
from simulator import config as simconfig
from simulator.config import LOG_COLUMNS, LinkFaultConfig, log_fields
from simulator.faults import service as fault_node
from simulator.faults.link import REORDER_HOLD_S, FaultyLink
from simulator.faults.timeline import check_mode
from simulator.world import StopRun, World

__all__ = ["EVENT_COLUMNS", "LOG_COLUMNS", "Simulator", "StopRun", "main"]

#: the columns whose every change a thinned log keeps (real time, --log-rate-hz): the phase, and each fault's
#: start and end (the ``faults`` bits)
EVENT_COLUMNS = ("phase", "faults")

# real time: behind the wall clock by more than this, the simulator was held up by the host and slips its clock
REALTIME_MAX_LAG_S = 0.02
FINISH_COPIES = 3  # the end of a run is announced this often on a clean link (more through faults)


def _pack_msg(link, msg) -> bytes:
    return link.pack(msg)


def new_session_id() -> int:
    """A session id for this simulator process, never 0 (0 is a simulator that does not say). Drawn from the
    system, not from the run's seed: a restarted run with the same seed is still a new session."""
    return int.from_bytes(os.urandom(3), "little") % ch.SESSION_MAX + 1


def finish_copies(faults: LinkFaultConfig) -> int:
    """How often the end is announced: on a lossy link, until all copies lost is below one in a million."""
    fail = 1.0 - (1.0 - faults.loss) * (1.0 - faults.corrupt)
    if fail <= 0.0:
        return FINISH_COPIES
    return max(FINISH_COPIES, min(200, math.ceil(math.log(1e-6) / math.log(fail))))


class Simulator:
    """The process shell around one :class:`World`: its link to the autopilot and the bookkeeping of both
    clocks. Each step's datagram announces the phase from the step a phase starts until a reply answers that
    step or a later one, so that a lost datagram cannot hide a phase change (in lockstep: that one step)."""

    def __init__(self, cfg: simconfig.SimConfig, *, controller: str, duration_s: float | None, seed: int,
                 listen: str, system_id: int, log_dir: Path | None, quiet: bool = False,
                 progress: bool = False, signing_key: bytes | None = None, port_file: str | None = None,
                 log_settings: logbudget.LogSettings | None = None) -> None:
        self.cfg = cfg
        self.system_id = system_id
        self.quiet, self.progress = quiet, progress
        self.session = new_session_id()
        tlog = TlogWriter(str(log_dir / "simulator.tlog")) if log_dir else None
        kw = {"accept_system": system_id, "tlog": tlog, "signing_key": signing_key}
        # a link fault may come (a scenario event, a ground station): the link that can have faults
        if cfg.link.active or cfg.faults_at_run_time or any(e.fault == "link" for e in cfg.events):
            self.link = FaultyLink(listen, system_id, SIMULATOR_COMPONENT_ID, faults=cfg.link, seed=seed, **kw)
        else:  # a clean link: nothing in the way of the datagrams
            self.link = MavlinkLink(listen, system_id, SIMULATOR_COMPONENT_ID, **kw)
        if port_file:  # bound: say where, before the kernels load, so the autopilot can start meanwhile
            write_port_file(port_file, self.link.local_address[1])
        self._fault_window = cfg.link.active and (cfg.link.start_s is not None or cfg.link.end_s is not None)
        self.link.on_peer_change = self._on_peer_change
        # flushed often: the scenario runner reads the run's progress from it
        ls = log_settings or logbudget.LogSettings()  # thinned in real time by --log-rate-hz, EVENT_COLUMNS kept
        log = ColumnLog(log_dir / "simulator", LOG_COLUMNS, flush_s=0.25, rate_hz=ls.rate_hz, schema=log_fields(),
                        event_columns=EVENT_COLUMNS, keep_every_row=ls.keep_every_row, say=self.say,
                        segment_rows=ls.segment_bytes // (8 * len(LOG_COLUMNS))) if log_dir else None
        self.world = World(cfg, duration_s=cfg.duration_for(controller) if duration_s is None else duration_s,
                           seed=seed, log=log, say=self.say)
        self.duration_s = self.world.duration_s
        self.world.timeline.on_change = self._fault_changed
        self.fault_node = None  # simulator/faults/service.py, when the simulator is on zenoh
        self._link_fault: LinkFaultConfig | None = None
        self.clamp = hil.ClampCounter()
        self.counters = {"resends": 0, "late_replies": 0, "nonfinite_controls": 0, "stale_events": 0,
                         "steps": 0, "new_sessions": 0, "realtime_slips": 0, "slipped_s": 0.0,
                         "longest_slip_s": 0.0}
        self._cmd_usec = -1  # real time: the step the command in force answers
        self._announced_epoch = 0
        self._announce_usec: int | None = None  # announcing the phase from this step until a reply answers it
        self._last_hb = 0.0
        self._stop = False
        self._new_session = False
        self.gaps = LoopGaps()  # the loop's wall-clock gaps: sensor datagram to the next, and to its reply
        self._sent_usec, self._sent_at = -1, 0.0
        # the system-wide monotonic clock (comparable between processes) when the first sensor datagram went out
        # and when the loop ended: a runner tells its fixed cost (start, stop) from the stepping by them
        self.first_step_at: float | None = None
        self.loop_end_at: float | None = None

    def _on_peer_change(self, addr) -> None:
        self.counters["new_sessions"] += 1
        if self.world.k > 0:
            self.say(f"new autopilot session from {addr[0]}:{addr[1]}")
            if self.cfg.hold_on_new_session:
                self._new_session = True

    def say(self, text: str) -> None:
        if not self.quiet:
            print(f"[sim] {text}", flush=True)

    def run_time_s(self) -> float:
        return self.world.run_time_s()

    # --- messages ------------------------------------------------------------------------------------
    def _heartbeat(self, phase: int):
        return hil.simulator_heartbeat(ch.sim_mode(phase, self.session))  # the phase and the session

    def _frames(self) -> list[bytes]:
        """The frames of sensor step k: [HEARTBEAT], HIL_SENSOR, [HIL_GPS], [HIL_STATE_QUATERNION, HIL_STATE],
        [BATTERY_STATUS].
        What each frame was built from stays in ``self.last_build`` so that a signed link can sign a resend
        afresh (the same bytes again would be refused as a replay)."""
        w, link = self.world, self.link
        w.fault_boundary()  # the faults' starts and ends at this step (simulator/faults/timeline.py)
        if self._link_fault is not None:
            link.faults_on = True
        elif self._fault_window:
            link.faults_on = self.cfg.link.covers(w.clock_s())
        t_us, acc, gyro, mag, pressure, pressure_alt, temperature, gps, truth, battery, fields = w.readings()
        if w.phase_epoch != self._announced_epoch:
            self._announced_epoch = w.phase_epoch
            self._announce_usec = t_us
        build = []
        now = time.monotonic()
        if self._announce_usec is not None or now - self._last_hb >= 1.0:
            build.append((_pack_msg, (self._heartbeat(w.phase),)))
            self._last_hb = now
        build.append((hil.hil_sensor_frame, (t_us, acc, gyro, mag, pressure, pressure_alt, temperature, fields)))
        if gps is not None:
            lat, lon, alt, vel = gps
            build.append((_pack_msg, (hil.hil_gps(t_us, lat, lon, alt, vel, self.clamp),)))
        if truth is not None:
            quat, rates, lat, lon, alt, vel, euler = truth  # (Truth)
            build.append((hil.hil_state_quaternion_frame, (t_us, quat, rates, lat, lon, alt, vel, acc, self.clamp)))
            if euler is not None:
                build.append((hil.hil_state_frame, (t_us, euler, rates, lat, lon, alt, vel, acc, self.clamp)))
        if battery is not None:  # (simulator.battery.BatteryState)
            msg = hil.battery_status(battery.voltage_v, battery.current_a, battery.consumed_ah, battery.energy_j,
                                     battery.charge, self.clamp, empty=battery.empty)
            build.append((_pack_msg, (msg,)))
        self.last_build = build
        return [fn(link, *args) for fn, args in build]

    def _fault_changed(self, what: str, e) -> None:
        """A fault started or ended (simulator/faults/timeline.py): said and logged by the world; here what the shell
        owns: the link's faults, a pause of the process, the zenoh event."""
        self.world._fault_changed(what, e)
        if e.fault == "link":
            link_cfg = self.cfg.link
            if what == "start":
                link_cfg = LinkFaultConfig(**e.args)
                self._link_fault = link_cfg
            else:
                self._link_fault = None
                self.link.faults_on = link_cfg.covers(self.world.clock_s())
            self.link.out.cfg = self.link.into.cfg = link_cfg
        elif e.fault == "pause" and what == "start":
            time.sleep(e.args["ms"] * 1e-3)  # a stalled host: the next deadline finds the clock behind and slips
            e.until_s = e.start_s  # over: it ends at the next step boundary
        if self.fault_node is not None:
            self.fault_node.publish(what, e)

    def _sent(self, t_us: int) -> None:
        """The sensor datagram of step ``t_us`` went out: a gap of the loop's period ends."""
        now = time.perf_counter()
        self.gaps.tick(now, t_us * 1e-6)
        self._sent_usec, self._sent_at = t_us, now
        if self.first_step_at is None:
            self.first_step_at = time.monotonic()

    def _answered(self, t_us: int) -> None:
        """A reply to step ``t_us``: the autopilot took a datagram from the announcing one on (each carries the
        HEARTBEAT), so it knows the phase and the session; the announcement can stop."""
        if t_us == self._sent_usec:  # the round trip of the newest step
            self.gaps.reply.add(time.perf_counter() - self._sent_at, t_us * 1e-6)
        if self._announce_usec is not None and t_us >= self._announce_usec:
            self._announce_usec = None

    def _accept_controls(self, m) -> bool:
        """Take a HIL_ACTUATOR_CONTROLS; non-finite ones are dropped, counted, and the last command kept."""
        c = m.controls
        if not hil.controls_finite(c[0:5]):
            self.counters["nonfinite_controls"] += 1
            return False
        self.world.command(c)
        return True

    # --- stepping ------------------------------------------------------------------------------------
    def _advance_phase(self) -> bool:
        """Phase bookkeeping after a step (a new autopilot session first); returns False when the run is over."""
        if self._new_session:
            self._new_session = False
            self.world.back_to_hold()
            self.say("back in the hold phase for the new session")
            return True
        return self.world.advance_phase()

    def _wait_for_autopilot(self, timeout_s: float) -> None:
        self.say(f"waiting for an autopilot (system {self.system_id}) on {self.link.url} ...")
        t0 = time.monotonic()
        last_say = t0
        while not self._stop:
            msgs = self.link.recv(0.2)
            for m in msgs or ():
                if m.get_srcComponent() == AUTOPILOT_COMPONENT_ID:
                    self.say(f"autopilot connected from {self.link.peer[0]}:{self.link.peer[1]}")
                    return
            now = time.monotonic()
            if now - last_say > 5.0:
                self.say(f"still waiting for an autopilot on {self.link.url} ({now - t0:.0f} s)")
                last_say = now
            if timeout_s > 0 and now - t0 > timeout_s:
                raise StopRun(f"no autopilot appeared within {timeout_s:g} s", ExitCode.NO_AUTOPILOT)
        raise StopRun("stopped while waiting for an autopilot", ExitCode.OK)

    def run_lockstep(self, wait_s: float = 0.0, give_up_s: float = 10.0, speed: float = 0.0) -> None:
        """Each step waits for the autopilot's reply to it (deterministic). ``speed`` > 0 paces the steps to
        at most that many times the wall clock (PX4's ``PX4_SIM_SPEED_FACTOR``): a ground station sees a
        vehicle in real time, while a host that holds a process up only slows the run down, never changes it.
        Behind its pace by more than ``REALTIME_MAX_LAG_S`` it does not hurry: the pace starts again from
        there (counted as ``realtime_slips`` and ``slipped_s``, as in real time)."""
        self._wait_for_autopilot(wait_s)
        w = self.world
        w.timeline.lockstep = True
        w.start()
        resend_after = self.cfg.lockstep_timeout_s
        spin = scheduling.lockstep_spin_s()
        t_print = time.monotonic()
        step_s = w.dt / speed if speed > 0.0 else 0.0
        pace_t0, pace_k0 = t_print, w.k
        link = self.link
        pending = None
        while not self._stop:
            frames = self._frames()
            datagram = b"".join(frames)
            t_us = w.k * w.dt_us
            link.send_bytes(datagram)
            self._sent(t_us)
            link.log_sent(frames)  # off the critical path: the autopilot is computing now
            if pending is not None:
                w.log_row(pending)
                pending = None
            waited = 0.0
            got = False
            while not got:
                msgs = link.recv(resend_after, spin=spin)
                if msgs is None:
                    waited += resend_after
                    if self._stop:
                        return
                    if waited >= give_up_s:
                        raise StopRun(f"the autopilot stopped answering (no reply for {give_up_s:g} s)",
                                      ExitCode.AUTOPILOT_LOST)
                    self.counters["resends"] += 1
                    if self.counters["resends"] <= 5 or self.counters["resends"] % 100 == 0:
                        self.say(f"no reply to step {w.k} after {waited:.2f} s, resending "
                                 f"(resends so far: {self.counters['resends']})")
                    if self._new_session:  # a restarted autopilot: re-announce the phase
                        break
                    if link.signing:  # the same bytes again would be refused as a replay
                        datagram = b"".join(fn(link, *args) for fn, args in self.last_build)
                    link.send_bytes(datagram)
                    continue
                for m in msgs:
                    if m._type == "HIL_ACTUATOR_CONTROLS":
                        if m.time_usec == t_us and not got:
                            self._accept_controls(m)
                            self._answered(t_us)
                            got = True
                        else:  # a reply to an earlier step, or a second copy of this one
                            self.counters["late_replies"] += 1
            if not got and self._new_session:
                self._advance_phase()
                continue
            pending = w.snapshot()
            w.integrate()
            self.counters["steps"] += 1
            if not self._advance_phase():
                break
            w.k += 1
            if step_s:
                ahead = pace_t0 + (w.k - pace_k0) * step_s - time.monotonic()
                if ahead > 0.0:
                    time.sleep(ahead)
                elif ahead < -REALTIME_MAX_LAG_S:
                    pace_t0, pace_k0 = time.monotonic(), w.k
                    self.counters["realtime_slips"] += 1
                    self.counters["slipped_s"] -= ahead
            if self.progress and (w.k & 1023) == 0:
                now = time.monotonic()
                if now - t_print > 1.0:
                    t_print = now
                    self._print_progress()
        if pending is not None:
            w.log_row(pending)
        self._finish()

    def run_realtime(self, wait_s: float = 0.0) -> None:
        """Sensor messages paced to the wall clock with absolute deadlines; the newest valid command held.

        Every reply waiting is read before each step, also when the simulator is behind its deadlines. When
        the simulator itself was held up (by the host) for more than ``REALTIME_MAX_LAG_S``, it does not
        catch up in a burst of steps that no autopilot could answer: it slips its clock by the lag (counted
        as ``realtime_slips`` and ``slipped_s``), as a simulator with a real-time factor below one does. The
        stale-command timeout is measured in simulated time, so a simulator that was held up does not take
        its own pause for a silent autopilot."""
        self._wait_for_autopilot(wait_s)
        w = self.world
        w.timeline.lockstep = False
        w.start()
        link = self.link
        link.send_bytes(b"".join(self._frames()))
        self._sent(w.k * w.dt_us)
        t0 = time.monotonic()
        last_cmd_k = w.k
        stale_steps = self.cfg.stale_timeout_s / w.dt
        stale = False
        t_print = t0
        while not self._stop:
            deadline = t0 + w.k * w.dt
            lag = time.monotonic() - deadline
            if lag > REALTIME_MAX_LAG_S:
                t0 += lag
                deadline += lag
                self.counters["realtime_slips"] += 1
                self.counters["slipped_s"] += lag
                self.counters["longest_slip_s"] = max(self.counters["longest_slip_s"], lag)
                n = self.counters["realtime_slips"]
                if n <= 5 or n % 100 == 0:
                    self.say(f"held up for {lag:.3f} s by the host: the simulated clock slips (slips so far: {n})")
            while True:
                left = deadline - time.monotonic()
                msgs = link.recv(left, spin=0.0) if left > 0 else link.recv_nowait()
                if msgs is None:
                    if left <= 0:
                        break
                    continue
                for m in msgs:
                    if m._type == "HIL_ACTUATOR_CONTROLS" and self._accept_newer(m):
                        last_cmd_k = w.k
                        if stale:
                            stale = False
                            self.say("commands are back")
            if w.k - last_cmd_k > stale_steps and w.phase == ch.PHASE_FLIGHT:
                if not stale:
                    stale = True
                    self.counters["stale_events"] += 1
                    self.say(f"no command for {(w.k - last_cmd_k) * w.dt:.2f} s: "
                             f"stale action '{self.cfg.stale_action}'")
                if self.cfg.stale_action == "zero":
                    w.cut_thrust()
            w.log_row()
            w.integrate()
            self.counters["steps"] += 1
            if not self._advance_phase():
                break
            w.k += 1
            link.send_bytes(b"".join(self._frames()))
            self._sent(w.k * w.dt_us)
            now = time.monotonic()
            if self.progress and now - t_print > 1.0:
                t_print = now
                self._print_progress()
        self._finish()

    def _accept_newer(self, m) -> bool:
        """Real time: take a reply only if it answers a newer step than the command in force (a late reply
        to an older step, delivered after a newer one, is counted and dropped)."""
        if m.time_usec <= self._cmd_usec:
            self.counters["late_replies"] += 1
            return False
        self._answered(m.time_usec)
        if not self._accept_controls(m):
            return False
        self._cmd_usec = m.time_usec
        return True

    def _print_progress(self) -> None:
        print(f"[sim] {self.world.progress()}", flush=True)

    def _finish(self) -> None:
        self.world.finish()
        link = self.link
        for _ in range(finish_copies(self.cfg.link) if self.cfg.link.active else FINISH_COPIES):
            link.send_bytes(link.pack(self._heartbeat(ch.PHASE_FINISHED)))
        if isinstance(link, FaultyLink):  # what the faults still hold leaves at its time
            f = self.cfg.link
            link.flush((f.delay_ms + f.jitter_ms + f.late_ms) * 1e-3 + REORDER_HOLD_S + 0.05)

    def result(self, outcome: str, reason: str) -> dict:
        link = self.link
        return {"outcome": outcome, "reason": reason, "sim_time_s": self.run_time_s(), "steps": self.world.k,
                "session": self.session, "clamped_fields": self.clamp.fields, "clamped_messages": self.clamp.messages,
                **self.counters, "loop_gaps": self.gaps.snapshot(), "link": link.stats.as_dict(),
                "log_rows_dropped": self.world.log.rows_dropped if self.world.log is not None else 0,
                "battery": self.world.battery.summary(),
                "link_faults": link.fault_stats() if isinstance(link, FaultyLink) else None,
                "faults": self.world.timeline.records(),
                "monotonic_s": {"first_step": self.first_step_at, "loop_end": self.loop_end_at}}

    def close(self) -> None:
        if self.fault_node is not None:
            self.fault_node.close()
        if self.world.log is not None:
            self.world.log.close()
        self.link.close()


def faults_text(faults: dict | None) -> str:
    """The summary of what the link's faults did, for the last line of the run ("" on a clean link)."""
    if not faults:
        return ""
    parts = []
    for side, verb in (("send", "sent"), ("receive", "received")):
        st = faults[side]
        done = ", ".join(f"{k} {st[k]}" for k in ("dropped", "duplicated", "reordered", "delayed", "late",
                                                  "corrupted") if st[k])
        parts.append(f"{verb} {st['datagrams']}" + (f" ({done})" if done else ""))
    return "; link faults: " + ", ".join(parts)


def write_port_file(path: str, port: int) -> None:
    """The UDP port listened on (``--listen ...:0`` takes a free one), written whole and then renamed, so a
    reader never sees half a number."""
    tmp = Path(path + ".tmp")
    tmp.write_text(f"{port}\n")
    tmp.replace(path)


def port_in_use_hint(port: int) -> str:
    """What to say when the simulator's UDP port is taken: the port, whose it probably is, what to do."""
    index = port - SIM_PORT_BASE
    if 0 <= index <= 99:
        return (f"UDP port {port} is in use (another stack on instance {index}?); choose a free instance "
                f"with --instance N, or another port with --listen udpin:HOST:PORT")
    return f"UDP port {port} is in use (another simulator?); choose a free port with --listen udpin:HOST:PORT"


def build_parser() -> argparse.ArgumentParser:
    ap = types.ArgumentParser(prog="vtav sim", description="The vehicle's physics process (MAVLink over UDP).")
    ap.add_argument("--scenario", default="hover", help="scenario name or TOML file (its [simulator] table)")
    ap.add_argument("--controller", choices=ControllerKind.names(), default=ControllerKind.SAC.value,
                    help="which of the scenario's durations to run")
    ap.add_argument("--duration", type=types.duration_or_until_stopped, default=None,
                    help="seconds of flight after release, above 0; 0: until stopped (default: the scenario's)")
    ap.add_argument("--seed", type=types.seed, default=1, help="sensor noise seed, 0 to 2^31 - 1")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--instance", type=types.instance, default=0,
                    help="instance index, 0 to 99 (ports and system id offset)")
    ap.add_argument("--listen", default=None, help="connection string (default udpin:127.0.0.1:4560+instance; "
                    "port 0: a free port, see --port-file)")
    ap.add_argument("--port-file", default=None, help="write the UDP port listened on here once bound (for port 0)")
    ap.add_argument("--rate", type=types.control_rate_hz, default=None,
                    help="sensor rate in Hz, 1 to 20000 (the control rate); the physics rate follows when it "
                         "equalled it")
    ap.add_argument("--kinematics", choices=Kinematics.names(), default=None,
                    help="override the scenario's attitude kinematics")
    ap.add_argument("--print-run-settings", action="store_true",
                    help="print the autopilot's options for this run (--rate R --kinematics K) and exit")
    ap.add_argument("--no-truth", action="store_true", help="send no ground truth, only sensors")
    ap.add_argument("--hold-on-new-session", action="store_true",
                    help="go back into the hold phase when a new autopilot session appears")
    ap.add_argument("--log-dir", default=None, help="write simulator.parquet/, simulator.tlog, simulator.json here")
    logbudget.add_arguments(ap)
    ap.add_argument("--wait", type=types.duration_or_until_stopped, default=0.0, metavar="S",
                    help=f"give up (exit code {int(ExitCode.NO_AUTOPILOT)}) after S seconds without an autopilot; "
                         "0 (the default): wait until stopped")
    ap.add_argument("--give-up", type=types.duration, default=10.0, metavar="S",
                    help=f"lockstep: stop (exit code {int(ExitCode.AUTOPILOT_LOST)}) after S seconds without a "
                         "reply, above 0 (default 10)")
    ap.add_argument("--speed", type=types.speed, default=0.0, metavar="F",
                    help="lockstep: at most F times real time (1: a ground station sees real time; "
                         "default 0: as fast as the autopilot answers)")
    scheduling.add_argument(ap)
    ap.add_argument("--link-loss", type=types.loss_share, default=None, metavar="P",
                    help="lose this share of the datagrams (0 to below 1), each direction (over the scenario's "
                         "[simulator.link])")
    ap.add_argument("--link-delay-ms", type=types.delay_ms, default=None, metavar="D",
                    help="delay every datagram this long (0 to 10000 ms), each direction (over the scenario's "
                         "[simulator.link])")
    ap.add_argument("--signing-key", default=None,
                    help="file with the MAVLink 2 signing key (32 bytes, 64 hex digits or a passphrase)")
    fault_node.add_arguments(ap)  # --zenoh, --vehicle-id, --zenoh-secrets: faults at run time
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from plumbing.scenarios import resolve_scenario

    try:
        path = resolve_scenario(args.scenario)
        cfg = simconfig.load(path)
        if args.rate is not None:
            simconfig.set_sensor_rate(cfg, args.rate)
        if args.kinematics is not None:
            cfg.kinematics = cfg.vehicle.kinematics = Kinematics(args.kinematics)
        simconfig.set_link_faults(cfg, loss=args.link_loss, delay_ms=args.link_delay_ms)
        check_mode(cfg.events, args.mode == "lockstep", cfg.source)  # pause is real time only
        if args.speed and args.mode != "lockstep":
            raise ValueError(f"--speed {args.speed:g}: a pace is for --mode lockstep (real time runs at 1)")
        zenoh_plan = fault_node.plan(args, Instance(args.instance))
        cfg.faults_at_run_time = zenoh_plan is not None
        log_settings = logbudget.settings_from(args, lockstep=args.mode == "lockstep")
    except (ValueError, FileNotFoundError) as e:
        print(f"vtav sim: {e}", file=sys.stderr)
        return ExitCode.REFUSED
    if args.print_run_settings:  # what an autopilot started on its own must be given (docker/entrypoint.sh)
        print(" ".join(cfg.run_settings.as_args()))
        return ExitCode.OK
    if args.no_truth:
        cfg.truth = False
    if args.hold_on_new_session:
        cfg.hold_on_new_session = True
    inst = Instance(args.instance)
    try:
        key = load_signing_key(args.signing_key) if args.signing_key else None
    except (OSError, ValueError) as e:
        print(f"vtav sim: {e}", file=sys.stderr)
        return ExitCode.REFUSED
    try:
        log_dir = types.output_dir(args.log_dir) if args.log_dir else None
    except types.PathRefused as e:
        print(f"vtav sim: {e}", file=sys.stderr)
        return ExitCode.REFUSED
    budget = logbudget.LogBudget(log_dir, log_settings, lambda text: None if args.quiet else print(
        f"[sim] {text}", flush=True)) if log_dir else None
    listen = args.listen or inst.sim_listen()
    try:
        sim = Simulator(cfg, controller=args.controller, duration_s=args.duration, seed=args.seed,
                        listen=listen, system_id=inst.system_id, log_dir=log_dir,
                        quiet=args.quiet, progress=args.progress, signing_key=key, port_file=args.port_file,
                        log_settings=log_settings)
    except PortInUse as e:  # the port is another simulator's: sharing it would steal that one's autopilot
        print(f"vtav sim: {port_in_use_hint(e.port)}", file=sys.stderr)
        return ExitCode.REFUSED
    except OSError as e:
        print(f"vtav sim: {e}", file=sys.stderr)
        return ExitCode.REFUSED

    if zenoh_plan is not None:
        fault_node.start(sim, zenoh_plan, args.zenoh_wait)

    def _stop(signum, frame):
        sim._stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    outcome, reason, code = SimOutcome.COMPLETED, f"ran {sim.duration_s:g} s", ExitCode.OK
    sched = scheduling.for_mode(args.mode, args.rt_priority)  # this thread only: the zenoh node's stays normal
    cpu_before = thread_cpu.snapshot()  # each thread's CPU over the loop's run: what the helpers cost it
    try:
        if args.mode == "lockstep":
            sim.run_lockstep(args.wait, args.give_up, args.speed)
        else:
            sim.say(f"real time: the loop runs under {sched}")
            sim.run_realtime(args.wait)
        if sim._stop:
            outcome, reason = SimOutcome.STOPPED, ExitReason.STOPPED_BY_SIGNAL
    except StopRun as e:
        outcome = SimOutcome.STOPPED if e.code == ExitCode.OK else SimOutcome.ABORTED
        reason, code = e.reason, e.code
        sim.say(f"run ended: {e.reason}")
    finally:
        sim.loop_end_at = time.monotonic()
        cpu_after = thread_cpu.snapshot()
        res = dict(sim.result(outcome, reason), scheduling=sched)
        res["threads"] = thread_cpu.usage(cpu_before, cpu_after, res["steps"])
        sim.close()
        if budget is not None:
            budget.close()
            res["log"] = budget.snapshot()
        if log_dir:
            (log_dir / "simulator.json").write_text(json.dumps(res, indent=2))
    sim.say(f"{outcome}: {reason}; steps {res['steps']}, resends {res['resends']}, "
            f"dropped {res['link']['dropped']}, clamped fields {res['clamped_fields']}"
            + (f", clock slips {res['realtime_slips']} ({res['slipped_s']:.2f} s)" if res["realtime_slips"] else "")
            + (f", stale-command actions {res['stale_events']}" if res["stale_events"] else "")
            + (f", log rows dropped {res['log_rows_dropped']}" if res["log_rows_dropped"] else "")
            + faults_text(res["link_faults"]) + f"\n[sim] loop gaps: {gaps_text(res['loop_gaps'])}")
    return code
