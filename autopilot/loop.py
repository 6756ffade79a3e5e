"""The fixed-rate loop: each HIL_SENSOR triggers one control step; lockstep replies once per step (a resend
of a step is answered with the previous reply); real time watches the rate and the sensor timeout.

A sample older than the step already taken (a late or duplicated datagram) is stale: counted and dropped,
never stepped on. A new simulator session (a new time base) is the one the simulator signals, a new session
id in its HEARTBEAT (``protocols.channels.sim_mode``); datagrams of a session that ended are dropped."""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink

from autopilot.core import Autopilot
from autopilot.flightlog import row_values
from plumbing.loop_gaps import LoopGaps
from plumbing.scheduling import lockstep_spin_s
from protocols import channels as ch
from protocols import hil
from protocols.addresses import SIMULATOR_COMPONENT_ID
from protocols.kinds import Kinematics

#: Real time: datagrams read at once when behind (a bound on the work of one catch-up)
BATCH_MAX = 1000


class LoopStats:
    """Period, jitter, compute time and late samples of the control loop (wall clock), for telemetry."""

    def __init__(self, rate_hz: float) -> None:
        self.nominal = 1.0 / rate_hz
        self.cycles = 0
        self.resends_answered = 0
        self.late_samples = 0
        self.stale_samples = 0  # HIL_SENSOR older than the step taken: dropped
        self.unanswered_samples = 0  # real time, behind: samples stepped on but not answered (not the newest)
        self.new_sessions = 0  # new session ids in the simulator's HEARTBEAT
        self.ended_session_datagrams = 0  # datagrams of a simulator session that had ended: dropped
        self._last = None
        self._n = 0
        self._sum = 0.0
        self._sum2 = 0.0
        self._csum = 0.0
        self.compute_max_us = 0.0

    def tick(self, now: float, compute_s: float) -> None:
        self.cycles += 1
        if self._last is not None:
            d = now - self._last
            self._n += 1
            self._sum += d
            self._sum2 += d * d
            if d > 1.5 * self.nominal:
                self.late_samples += 1
        self._last = now
        self._csum += compute_s
        self.compute_max_us = max(self.compute_max_us, compute_s * 1e6)

    def raw(self) -> tuple:
        """The counters telemetry reads, as they are now: a tuple the loop's thread hands over (a copy of seven
        numbers), turned into figures by :meth:`summary` on the reader's thread."""
        return (self.cycles, self._n, self._sum, self._sum2, self._csum, self.compute_max_us, self.late_samples)

    @staticmethod
    def summary(raw: tuple) -> tuple:
        """``(cycles, period mean s, jitter s, compute mean us, compute max us, late samples)`` of a :meth:`raw`."""
        cycles, n, total, total2, csum, cmax, late = raw
        n = max(n, 1)
        mean = total / n
        return (cycles, mean, math.sqrt(max(total2 / n - mean * mean, 0.0)), csum / max(cycles, 1) * 1e6, cmax,
                late)

    def snapshot(self) -> dict:
        cycles, mean, jitter, compute_mean_us, compute_max_us, late = self.summary(self.raw())
        return {"cycles": cycles, "period_mean_s": mean, "jitter_s": jitter,
                "compute_mean_us": compute_mean_us, "compute_max_us": compute_max_us,
                "late_samples": late, "resends_answered": self.resends_answered,
                "stale_samples": self.stale_samples, "unanswered_samples": self.unanswered_samples,
                "new_sessions": self.new_sessions,
                "ended_session_datagrams": self.ended_session_datagrams}


class ControlLoop:
    """Reads the simulator link, drives the core, answers with HIL_ACTUATOR_CONTROLS."""

    def __init__(self, core: Autopilot, link, log=None, say=print, give_up_s: float = 0.0) -> None:
        self.core = core
        self.link = link
        self.log = log
        self.say = say
        st = core.status()
        self.lockstep = st.lockstep
        self.stats = LoopStats(st.rate_hz)
        self.gaps = LoopGaps()  # wall clock: reply to reply, sample to its reply (plumbing/loop_gaps.py)
        self.paper_kinematics = st.kinematics == Kinematics.PAPER
        if self.paper_kinematics:
            # the unwrapped angles come in HIL_STATE; the quaternion form of the same truth is not needed
            link.skip_ids = frozenset({mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION})
        self.last_reply: bytes | None = None
        self.last_msg = None
        self.last_usec: int | None = None
        self.session: int | None = None  # the simulator's session id in force (None before its first HEARTBEAT)
        self._ended_sessions: set[int] = set()
        self.stop = False
        self.sim_finished = False
        self.give_up_s = give_up_s  # lockstep: end after this long without sensor data once it came (0: never)
        self.sim_lost = False
        self.on_step = None  # telemetry hook: called after each step with the core
        self._answer = True  # False while stepping through a real-time backlog: only the newest is answered
        self._last_sensor_wall = None
        self._stall_reported = False
        self._last_hb = 0.0

    def last_sensor_age_s(self) -> float | None:
        """Seconds since the last sensor sample (wall clock); None before the first."""
        seen = self._last_sensor_wall
        return None if seen is None else time.monotonic() - seen

    def _heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._last_hb >= 1.0:
            self._last_hb = now
            mode, _ = self.core.mode_flags()
            self.link.send(hil.autopilot_heartbeat(mode, bool(mode & ch.MODE_FLAG_SAFETY_ARMED)))

    def handle(self, msgs) -> None:
        """One datagram: its session first, then phase, GPS, truth and battery, then the step on its HIL_SENSOR.
        A resend of the step already taken is answered with the same reply, and nothing in it (a GPS fix, say)
        is taken in twice; an older datagram is stale: nothing in it is taken in or answered. What arrives is
        read into SI units by ``protocols.hil``'s readers."""
        core = self.core
        if not self._current(msgs):
            return
        sensor = None
        for m in msgs:
            t = m._type
            if t == "HIL_SENSOR":
                sensor = m
            elif t == "HIL_GPS":
                core.on_gps(*hil.read_gps(m))
            elif t == "HIL_STATE":
                core.on_truth(*hil.read_state(m))
            elif t == "HIL_STATE_QUATERNION":
                if not self.paper_kinematics:
                    core.on_truth(*hil.read_state_quaternion(m))
            elif t == "BATTERY_STATUS":
                core.on_battery(hil.read_battery(m))
            elif t == "HEARTBEAT" and m.get_srcComponent() == SIMULATOR_COMPONENT_ID:
                phase = m.custom_mode & ch.PHASE_MASK
                if phase == ch.PHASE_FINISHED:
                    self.sim_finished = True
                elif phase in (ch.PHASE_HOLD, ch.PHASE_FLIGHT):
                    core.on_phase(phase, 0.0)
        if sensor is not None:
            self._step(sensor)

    def _current(self, msgs) -> bool:
        """Whether a datagram is to be taken in: of the simulator's session in force (a new session starts
        here), with a sample newer than the step taken. A resend of that step is answered here."""
        sensor = None
        for m in msgs:
            t = m._type
            if t == "HIL_SENSOR":
                sensor = m
            elif t == "HEARTBEAT" and m.get_srcComponent() == SIMULATOR_COMPONENT_ID:
                if not self._session(ch.split_sim_mode(m.custom_mode)[1]):
                    self.stats.ended_session_datagrams += 1
                    return False
        if sensor is None or self.last_usec is None:
            return True
        t_us = sensor.time_usec
        if t_us == self.last_usec:
            self._answer_resend()
            return False
        if t_us < self.last_usec:
            self._stale(t_us)
            return False
        return True

    def _session(self, sid: int) -> bool:
        """Whether the simulator's HEARTBEAT session ``sid`` is the one in force. A new id starts a new session
        (a new time base: the next sample is stepped whatever its time); the id of one that ended is refused."""
        if sid == self.session:
            return True
        if sid in self._ended_sessions:
            return False
        if self.session is not None:
            self._ended_sessions.add(self.session)
            self.stats.new_sessions += 1
            self.say(f"a new simulator session (session {self.session} -> {sid}): a new time base")
            self.core.new_session()
            self.gaps.restart()
            self.last_usec = None
            self.last_reply = self.last_msg = None
        self.session = sid
        return True

    def _stale(self, t_us: int) -> None:
        """A sample older than the step taken: a late or duplicated datagram. Counted, never stepped on."""
        st = self.stats
        st.stale_samples += 1
        n = st.stale_samples
        if n in (1, 10, 100) or n % 1000 == 0:
            self.say(f"stale sensor sample dropped ({t_us} us, older than the step taken at {self.last_usec} us; "
                     f"stale so far: {n})")

    def _answer_resend(self) -> None:
        """A resend of the same step: answer again, never step twice (signed links sign afresh, or the
        simulator would refuse the copy as a replay)."""
        if self.link.signing:
            self.last_reply = hil.hil_actuator_controls_frame(self.link, *self.last_msg)
        self.link.send_bytes(self.last_reply)
        self.stats.resends_answered += 1

    def _step(self, m) -> None:
        t0 = time.perf_counter()
        s = hil.read_sensor(m)  # the sample (autopilot.messages.Sample), as the step takes it
        t_us = s.time_usec
        self._stall_reported = False
        controls = self.core.step(s)
        mode, flags = self.core.mode_flags()
        self.last_msg = (t_us, controls, mode, flags)
        reply = hil.hil_actuator_controls_frame(self.link, t_us, controls, mode, flags)
        if self._answer:
            self.link.send_bytes(reply)
            now = time.perf_counter()
            self.gaps.answered(now, t0, t_us * 1e-6)
            if self.link.tlog is not None:  # without a tlog, no call on the step's path
                self.link.log_sent((reply,))
        else:
            self.stats.unanswered_samples += 1
            now = time.perf_counter()
        self.last_reply = reply
        self.last_usec = t_us
        self.stats.tick(now, now - t0)
        self._last_sensor_wall = time.monotonic()
        rec = self.core.after_reply(self._answer)
        if self.log is not None:
            self.log.write(row_values(rec))
        if self.on_step is not None:
            self.on_step(self.core)

    def run(self, connect_every_s: float = 0.5) -> None:
        """Until stopped or the simulator finishes: wait for data, step, watch the sensor timeout."""
        link = self.link
        last_hello = 0.0
        # lockstep: busy-poll briefly, the reply chain is the bottleneck; real time: sleep until the sample
        spin = lockstep_spin_s() if self.lockstep else 0.0
        while not self.stop and not self.sim_finished:
            msgs = link.recv(0.02, spin=spin)
            now = time.monotonic()
            if msgs is None:
                if self._last_sensor_wall is None and now - last_hello > connect_every_s:
                    # say hello so the simulator learns our address
                    last_hello = now
                    self._last_hb = 0.0
                self._heartbeat()
                self._idle(now)
                continue
            if msgs:
                if self.lockstep:
                    self.handle(msgs)
                else:
                    self._handle_newest(msgs)
            if now - self._last_hb >= 1.0:
                self._heartbeat()

    def _handle_newest(self, msgs) -> None:
        """Real time: when more datagrams are already waiting, the loop is behind (the host held it up).
        Every sample is stepped on, in order (the estimator and the laws see the whole record), but only the
        newest is answered: a reply to an older one would reach the simulator after its time and fly the
        vehicle on old data. The samples not answered are counted (``unanswered_samples``)."""
        batch = [msgs]
        while len(batch) < BATCH_MAX:
            more = self.link.recv_nowait()
            if more is None:
                break
            if more:
                batch.append(more)
        last = max((i for i, d in enumerate(batch) if any(m._type == "HIL_SENSOR" for m in d)), default=-1)
        if len(batch) > 1 and last >= 0 and self.last_usec is not None:  # only a backlog can hide an outage
            newest = next(m.time_usec for m in batch[last] if m._type == "HIL_SENSOR")
            if newest > self.last_usec:  # held up beyond the grid of delays: the backlog is an outage
                self.core.loop_outage(self.last_usec, newest)
        for i, d in enumerate(batch):
            self._answer = i >= last
            self.handle(d)
        self._answer = True

    def _idle(self, now: float) -> None:
        """No data: apply commands anyway, and (real time) the sensor timeout failsafe."""
        core = self.core
        core.process_commands(-1.0)
        if self._last_sensor_wall is None:
            return
        waited = now - self._last_sensor_wall
        to = core.params.get("FS_SENS_TO")
        if waited > to:
            if self.lockstep:  # the simulator owns time: a wall-clock stall is reported, never flown on
                if not self._stall_reported:
                    self.say(f"no sensor data for {waited:.2f} s (lockstep: reported only)")
                    self._stall_reported = True
                if 0 < self.give_up_s < waited:  # a simulator killed without its FINISHED heartbeat
                    self.say(f"no sensor data for {waited:.1f} s: the simulator is gone (--give-up "
                             f"{self.give_up_s:g} s); stopping")
                    self.sim_lost = self.stop = True
            else:
                core.sensor_timeout(True, core.run_time_s(), waited)
                mode, flags = core.mode_flags()
                t_us = self.last_usec or 0
                self.link.send(hil.hil_actuator_controls(t_us, core.failsafe_controls(), mode, flags))
