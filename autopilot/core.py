"""The autopilot's step: inputs in (a sensor sample, GPS, truth, battery, the simulator's phase), one record out.

:meth:`Autopilot.step` is the list of its stages, each taking messages and returning one (``messages.py``):
timing, commands, estimator input, sensor watch, arming, estimate -> flight step (``commander/flight.py``) ->
outer loops (``control/holds.py``) -> failsafe monitors -> attitude law -> mixer and limits -> controls
(``docs/architecture.md``, "One sample, stage by stage"). The rooms around it return decisions the step acts
on: the binding and laws in force (``params/binding.py``, ``laws.py``), and the commander's rooms
(``commander/``: the commands, arming, the flight mode and land detector, the failsafe monitors, the battery).
Consumers read :attr:`Autopilot.latest` (a :class:`~autopilot.record.StepRecord`) and :meth:`Autopilot.status`,
never the core's attributes. No sockets, no clocks of its own.
"""

from __future__ import annotations

import time

from autopilot.clock import StepClock
from autopilot.commander.arming import Commander, failsafe_refusal, prearm_checks
from autopilot.commander.battery import BatteryMonitor
from autopilot.commander.battery import describe as describe_battery
from autopilot.commander.commands import CommandBus, CommandError, Pending, validate
from autopilot.commander.failsafe import Failsafe
from autopilot.commander.flight import Flight
from autopilot.config import AutopilotConfig
from autopilot.control.gain_bound import OUTAGE_SETTLE_S
from autopilot.events import Events
from autopilot.laws import InForce
from autopilot.messages import (
    LAW_FLOWN,
    LAW_OFF,
    LAW_REFUSED,
    NO_LAW,
    STOPPED,
    FlightStep,
    LawOutput,
    PaperEstimate,
    References,
    RotorCommand,
    Sample,
    StepContext,
)
from autopilot.params import ParamStore, check_value
from autopilot.params.binding import BindError, Binding
from autopilot.record import CoreStatus, StepRecord, make_record, when
from protocols import channels as ch
from protocols.frames import euler_ned_to_paper, vec_ned_to_paper
from protocols.kinds import ControllerKind, EstimatorMode, FlightMode, Kinematics

#: Real-time delay of the binding's bound of K: 1 by design, 1 of margin (longer ones lower it: control/gain_bound.py)
REALTIME_DELAY_SAMPLES = 2
#: Rotor commands beyond this (rad/s), or NaN, are limited and counted: a law may diverge, never the reply
CMD_LIMIT_RAD_S = 1e9
#: What a change of the estimate's GPS aiding means (docs/estimator.md, "Without GPS")
GPS_NOTICES = {False: "lost: dead reckoning, the velocity hold waits, height from the barometer",
               True: "back: position and velocity reset to the fix"}
#: HIL_SENSOR fields_updated bits of a new IMU sample (a step without them repeats the last reading)
IMU_FIELDS = ch.SENSOR_ACCEL | ch.SENSOR_GYRO


class Autopilot:
    """The core of one vehicle.

    Parameters
    ----------
    cfg : AutopilotConfig
        The scenario's ``[autopilot]`` table (the arming rule and the initial attitude reference).
    params : ParamStore
        The values in force at start; bound here (a set that does not bind raises BindError).
    rate_hz : float
        The control rate (each sensor sample is a step).
    lockstep : bool
        Lockstep (no command delay) or real time (REALTIME_DELAY_SAMPLES of delay, for the bound of K).
    kinematics : str
        The estimator's kinematics.
    home : (lat_deg, lon_deg, alt_m) or None
        The ground under the start point (``--home``); None: the first fix. ``ground``: False when there is
        none (never landed). Read :attr:`latest` (the last step's record; at start the state before the
        first) and :meth:`status`.
    """

    def __init__(self, cfg: AutopilotConfig, params: ParamStore, rate_hz: float, *, lockstep: bool,
                 kinematics: str = Kinematics.QUATERNION, home=None, ground: bool = True, say=print) -> None:
        self.cfg = cfg
        self.params = params
        self.rate_hz = rate_hz
        self.lockstep = lockstep
        self.delay_samples = 0 if lockstep else REALTIME_DELAY_SAMPLES
        self.kinematics = kinematics
        # what happens, for observers (events.py): each line said is a text event too
        self.events = Events()
        self.say = say = self.events.teller(say)
        self.bus = CommandBus(self._check, self._apply, self._prepare, say)
        self.commander = Commander(cfg.arm, say)
        self.failsafe = Failsafe(on_change=self._failsafe_event)
        self.battery = BatteryMonitor(say)  # its critical action lands through the command path (on_battery)
        self.notices: list[str] = []  # start-up warnings (saved parameters set aside), for the links
        self.truth = None  # (roll, pitch, yaw, p, q, r) NED/FRD, when the simulator sends it
        self.clock = StepClock(rate_hz)  # the step's first stage: sensor time, the time step, release
        self.sensor_count = self.gps_count = 0
        self.gps_ok = True  # whether the estimate is aided by GPS (reported on a change)
        self.gps_fix: tuple | None = None  # the last HIL_GPS: (lat_deg, lon_deg, alt_m, vel_ned), for the links
        self.cmd_limited = 0  # steps whose rotor commands were limited to CMD_LIMIT_RAD_S
        self.bumpless_switch: bool | None = None  # whether the last switch of law was bumpless
        # the binding in force and what is built from it: raises BindError at start when the values cannot fly
        # (real time: a boundary never binds itself, the binder's thread does: laws.py)
        self.laws = InForce(params, rate_hz=rate_hz, delay_samples=self.delay_samples, kinematics=kinematics,
                            say=say, defer=not lockstep)
        self.flight = Flight(self.laws.binding.flight, home, ground, say)
        self.flight.refs.roll, self.flight.refs.pitch = cfg.reference_roll_rad, cfg.reference_pitch_rad
        self.laws.bound.on_change = self._k_bound_event
        self._mode_seen = self.flight.mode  # the flight mode last told as an event
        params.subscribe(self._param_event)
        # what the last step left for its record (at start: the state before the first)
        self._ctx = StepContext(0, -1.0, PaperEstimate(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), 0.0, True,
                                                       self.laws.est.estimate()),
                                References(self.flight.refs.roll, self.flight.refs.pitch, 0.0, None), NO_LAW,
                                (0.0, 0.0, 0.0), 0.0)
        self.latest: StepRecord = self._record()

    # --- what the rest of the autopilot reads ---------------------------------------------------------
    @property
    def command_log(self):
        """The commands applied or refused, the newest 10,000 (a ``BoundedLog``: ``total`` counts them all):
        (t_s, source, kind, args, "ok" or the reason)."""
        return self.bus.log

    @property
    def controller_kind(self) -> str:
        """The attitude law in force, 'sac' or 'pid'."""
        return self.laws.controller_kind

    def tell(self, text: str) -> None:
        """Say a line of the autopilot's output (the loop's and the links' too): printed, and a text event."""
        self.say(text)

    def subscribe_events(self, sink) -> object:
        """Call ``sink(kind, fields)`` on every event from now on, on the thread where it happens (the loop's
        among them: the sink must only hand it over); returns the unsubscribe function (``events.py``)."""
        return self.events.subscribe(sink)

    def event_clock(self) -> tuple[int | None, float]:
        """``(time_usec, t_s)`` of the step now: its sensor time (None before the first sample) and the time
        since release (-1 before it), for an event's time stamps."""
        return self.clock.last_usec, self.clock.run_time_s()

    def add_notice(self, text: str) -> None:
        """A start-up warning for the links to pass on (saved parameters set aside)."""
        self.notices.append(text)

    def state(self) -> tuple[bool, tuple, int, str]:
        """``(armed, tripped monitors, phase, battery level)`` now: cheap, for links that watch for changes."""
        return self.commander.armed, tuple(self.failsafe.names()), self.commander.phase, self.battery.level

    def loop_outage(self, start_usec: int, end_usec: int) -> None:
        """Real time: the loop was held up from the sample of ``start_usec`` to that of ``end_usec`` (a
        backlog it is about to step through); counted as an outage when longer than the grid of delays."""
        delay = self.laws.bound.delay
        if end_usec - start_usec > delay.outage_hold * delay.period_us:
            delay.outage(start_usec, end_usec)

    @property
    def bound_notices(self):
        """What was said of the adaptive gain's bound (lowered, restored, outages): a ``BoundedLog`` whose
        ``total`` a link compares to what it has sent."""
        return self.laws.bound.notices

    def status(self) -> CoreStatus:
        """The slowly changing state, for status messages (any thread)."""
        laws, fs = self.laws, self.failsafe
        b = laws.binding
        return CoreStatus(
            armed=self.commander.armed, phase=self.commander.phase, controller=laws.controller_kind,
            estimator=laws.estimator_mode, aligned=bool(laws.est.aligned), prearm_failure=self.prearm_failure(),
            arm_refusal=self.commander.arm_refusal, failsafe=tuple(fs.names()), failsafe_trips=fs.trips,
            failsafe_trips_by=dict(fs.trips_by),
            sensor_timeout=fs.active["sensor_timeout"], estimator_fault=fs.active["estimator"],
            attitude_fault=fs.active["attitude"], sensor_count=self.sensor_count, gps_count=self.gps_count,
            height_hold=b.height_hold is not None, velocity_hold=b.velocity_hold is not None,
            lockstep=self.lockstep, rate_hz=self.rate_hz, kinematics=self.kinematics,
            commands_applied=self.bus.log.total,
            commands_refused=self.bus.refused, dt_bounded=self.clock.dt_bounded, cmd_limited=self.cmd_limited,
            notices=tuple(self.notices), k_max=b.k_max, k_limit=b.k_limit, trim_rad_s=b.trim_rad_s,
            run_time_s=self.run_time_s(), landed_state=self.flight.landed_state, flight_mode=self.flight.mode,
            home=self.flight.home, battery=self.battery.record, gain_bound=self.laws.bound.snapshot())

    # --- the parameter binding (params/binding.py) -----------------------------------------------------------
    def _set_param(self, name: str, value) -> float | int:
        """Check, bind and apply one parameter value; the store and the binding change together or not."""
        value = check_value(self.params.definition(name), value)
        laws = self.laws
        if name.startswith("EST_") and value != laws.binding.values[name] and self.commander.armed:
            raise CommandError(f"{name} can change only while disarmed (the estimator restarts)", CommandError.STATE)
        try:
            laws.set_param(name, value, armed=self.commander.armed, last_v=self._last_v(), held=self._held())
        except BindError as e:
            raise CommandError(f"{name} = {value!r} refused, the old value {laws.binding.values[name]!r} stays: "
                               f"{e}") from None
        return value

    def _held(self) -> bool:  # still, as the estimator takes it: held by the simulator, or at rest on the ground
        return self.commander.phase == ch.PHASE_HOLD or self.flight.resting

    # --- commands (commander/commands.py): validated on arrival, applied at a step boundary ----------------------
    def submit(self, kind: str, /, source: str = "local", **args) -> Pending:
        """Queue a command for the next step boundary, where it is checked in full, bound and applied
        (or refused with the reason); obviously bad input is refused here at once."""
        return self.bus.submit(kind, source, **args)

    def process_commands(self, t_s: float) -> None:
        """Apply every queued command at this step boundary (the loop's idle path calls it too)."""
        if self.laws.foreign_change:
            self.laws.bind_foreign_change(armed=self.commander.armed, last_v=self._last_v(), held=self._held())
        if not self.bus.empty():
            self.bus.process(t_s)

    def _check(self, kind: str, a: dict) -> None:
        validate(kind, a, self.params, self.laws.binding.height_hold is not None)

    def _prepare(self, kind: str, a: dict) -> None:
        """Make the binding a change will need on the caller's thread (the stability limit takes ms)."""
        if kind == "controller":
            self.laws.propose({"CTL_TYPE": ControllerKind(a["kind"]).code})
        elif kind == "param_set":
            self.laws.propose({a["name"]: check_value(self.params.definition(a["name"]), a["value"])})

    def _apply(self, kind: str, a: dict) -> object:
        if kind == "param_set":
            return self._set_param(a["name"], a["value"])
        if kind == "arm":
            if self.commander.arm_command(self.prearm_failure()):
                self._on_armed(f"{self.bus.source} command")
            return True
        if kind == "disarm":
            refusal = self.flight.disarm_refusal(bool(a.get("force"))) if self.commander.armed else None
            if refusal:
                raise CommandError(refusal, CommandError.STATE)
            was = self.commander.armed
            self.commander.disarm_command()
            self.flight.on_disarmed()
            if was:
                self._armed_event(False, f"{self.bus.source} command{' (forced)' if a.get('force') else ''}")
            return True
        if kind in ("land", "takeoff"):
            return self._nav_command(kind, a)
        if kind == "controller":
            self._set_param("CTL_TYPE", ControllerKind(a["kind"]).code)
            return self.laws.controller_kind
        if kind == "reset_adaptation":
            self.laws.controller.reset()
            return True
        if kind == "setpoint":
            refs = self.flight.refs
            if a.get("roll_rad") is not None:
                refs.roll = float(a["roll_rad"])
            if a.get("pitch_rad") is not None:
                refs.pitch = float(a["pitch_rad"])
            if a.get("height_m") is not None:
                if self.flight.mode == FlightMode.IDLE:
                    raise CommandError("setpoint height_m refused: on the ground (vtav gcs takeoff first)",
                                       CommandError.STATE)
                refs.height_m = float(a["height_m"])
                self.flight.hold()
            return {"roll_rad": refs.roll, "pitch_rad": refs.pitch, "height_m": refs.height_m}
        raise CommandError(f"command {kind!r} is not known")

    # --- arming (commander/arming.py) -------------------------------------------------------------------------
    def prearm_failure(self) -> str | None:
        """The first failing pre-arm check, named; None when all pass."""
        return (prearm_checks(self.sensor_count, self.failsafe.active["sensor_timeout"], self.laws.estimator_mode,
                              self.truth is not None, self.gps_count, self.laws.est)
                or failsafe_refusal(self.failsafe) or self.battery.arming_refusal())

    def _on_armed(self, why: str) -> None:
        self._armed_event(True, why)
        self.laws.start_from = None
        self.laws.reset_law()
        self.flight.on_armed(held=self.commander.phase == ch.PHASE_HOLD)

    def _nav_command(self, kind: str, a: dict) -> object:
        """Takeoff and landing (``commander/flight.py``): they move the height reference of the height hold."""
        refusal = self.flight.command(kind, a.get("height_m"), armed=self.commander.armed,
                                      height_hold=self.laws.binding.height_hold is not None,
                                      height_now=self.latest.height_m, ref_height_m=self.flight.refs.height_m)
        if refusal:
            raise CommandError(refusal, CommandError.STATE)
        if kind == "takeoff":
            self.laws.reset_law()
        return self.flight.mode.value

    # --- inputs ------------------------------------------------------------------------------------------
    def on_phase(self, phase: int, t_s: float) -> None:
        was_armed = self.commander.armed
        prev = self.commander.on_phase(phase, self.laws.binding.auto_arm)
        if prev is None:
            return
        self.events.emit("phase", old=ch.PHASE_NAMES.get(prev, str(prev)), new=ch.PHASE_NAMES.get(phase, str(phase)))
        if was_armed and not self.commander.armed:
            self._armed_event(False, "held again by the simulator (a new session)")
        if phase in (ch.PHASE_HOLD, ch.PHASE_FLIGHT):
            self.laws.est.set_held(phase == ch.PHASE_HOLD)
            self.flight.resting = False  # (flight: until the land detector and the rotors say so)
        if phase == ch.PHASE_FLIGHT:
            self.clock.release_usec = None  # set by the first flight sample
            self.laws.reset_law()

    def on_gps(self, t_s: float, lat_deg: float, lon_deg: float, alt_m: float, vel_ned) -> None:
        self.gps_count += 1
        self.gps_fix = (lat_deg, lon_deg, alt_m, tuple(vel_ned))
        self.laws.est.update_gps(t_s, self.flight.local_ned(lat_deg, lon_deg, alt_m), vel_ned)

    def on_truth(self, t_s: float, euler_ned, rates_frd, geodetic=None, vel_ned=(0.0, 0.0, 0.0)) -> None:
        """Ground truth (HIL_STATE[_QUATERNION]): attitude NED, rates FRD, position (lat, lon deg; alt m)."""
        self.truth = (*euler_ned, *rates_frd)
        pos = self.flight.local_ned(*geodetic) if geodetic is not None else (0.0, 0.0, 0.0)
        self.laws.est.update_truth(t_s, *euler_ned, *rates_frd, vel_ned=vel_ned, pos_ned=pos)

    def on_battery(self, reading) -> None:
        """A BATTERY_STATUS (``hil.BatteryReading``) judged by ``commander/battery.py``: the warning, and the critical
        action, a land submitted through the command path (applied at the next step boundary)."""
        before = self.battery.level
        action = self.battery.update(reading, self.laws.binding.battery, self.commander.armed, self.flight.mode,
                                     self.run_time_s())
        if self.battery.level != before:
            self.events.emit("battery", old=str(before), new=str(self.battery.level),
                             text=describe_battery(self.battery.record))
        if action == "land":
            self.submit("land", source="battery")

    def new_session(self) -> None:
        """A new simulator session (a new session id in its HEARTBEAT): the next sample starts a new time base."""
        self.clock.last_usec = self.clock.imu_usec = None

    def sensor_timeout(self, tripped: bool, t_s: float, waited_s: float) -> None:
        if msg := self.failsafe.check_sensors(tripped, t_s, waited_s):
            self.say(msg)

    # --- the step: one sample through the stages, in PX4's order (docs/architecture.md) ------------------
    def step(self, s: Sample) -> list[float]:
        """One control step on one sensor sample; returns the 16 controls (``after_reply`` does the rest).
        The stages in their order, each taking messages and returning one (``messages.py``)."""
        t0 = time.perf_counter()
        t_s, dt = self._timing(s)  # the step's time since release, its time step
        self.process_commands(t_s)  # the commands queued since the last step (commander/commands.py)
        b = self.laws.binding
        self._estimator_input(s)  # a new IMU sample into the estimator (estimator/)
        self._sensor_watch(s.time_usec, t_s, b)  # the sensor timeout, in sensor time (commander/failsafe.py)
        self._arming(t_s, b)  # arming at release and automatic arming (commander/arming.py)
        est = self._estimate(t_s)  # PaperEstimate (protocols/frames.py)
        nav = self._flight_step(t_s, dt, est, b)  # FlightStep: land detector, flight mode (commander/flight.py)
        ref = self._outer_loops(dt, est, nav, b)  # References: height and velocity holds (control/holds.py)
        self._failsafe_monitors(s.time_usec, t_s, dt, est, b)  # MonitorReport acted on (commander/failsafe.py)
        law = self._attitude_law(t_s, dt, est, ref, nav)  # LawOutput (control/sac.py, control/pid.py)
        rotors = self._mix_and_limit(law, nav, b)  # RotorCommand (control/decoupling.py, commander/failsafe.py)
        self._track_rest(rotors.cmd)  # standing on the ground after this command (commander/flight.py)
        controls = ch.rotor_controls(rotors.cmd)
        # the step's messages, for its record and for the next step (what it commanded: bumpless switching, the
        # land detector, the failsafes' hold of the last command)
        self._ctx = StepContext(s.time_usec, t_s, est, ref, law, rotors.cmd, time.perf_counter() - t0,
                                rotors.law_cmd)
        return controls

    def _timing(self, s: Sample) -> tuple[float, float]:
        """``(t_s, dt)``: the sample's time since release (-1 before it; release is the first flight sample)
        and the laws' time step, from the sample times (``clock.py``: bounded to DT_BOUNDS x the nominal period)."""
        self.sensor_count += 1
        return self.clock.tick(s.time_usec, self.commander.phase == ch.PHASE_FLIGHT)

    def _estimator_input(self, s: Sample) -> None:
        """The sample into the estimator when its IMU readings are new (a silent IMU repeats its last reading:
        not used); the magnetometer and the barometer when theirs are."""
        f = s.fields_updated
        if f & IMU_FIELDS == IMU_FIELDS:
            self.clock.imu_usec = s.time_usec
            self.laws.est.update_imu(s.time_usec * 1e-6, s.gyro, s.accel, s.mag if f & ch.SENSOR_MAG else None,
                                     s.pressure_alt_m if f & ch.SENSOR_PRESSURE_ALT else None)

    def _sensor_watch(self, time_usec: int, t_s: float, b: Binding) -> None:
        """The sensor timeout failsafe, in sensor time: no new IMU sample for ``FS_SENS_TO``."""
        imu = self.clock.imu_usec
        waited = (time_usec - imu) * 1e-6 if imu is not None else 0.0
        self.sensor_timeout(waited > b.failsafe.sensor_timeout_s, t_s, waited)

    def _arming(self, t_s: float, b: Binding) -> None:
        """Arming at release and automatic arming (``commander/arming.py``), once the sample has been taken in: the
        commander says which is due, the pre-arm checks are made then."""
        commander = self.commander
        why = commander.on_sample(self.sensor_count, b.auto_arm)
        if why is not None and commander.try_arm(why, t_s, self.prearm_failure()):
            self._on_armed(why)

    def _estimate(self, t_s: float) -> PaperEstimate:
        """The estimator's estimate (NED / body FRD) in the paper's frame, for the laws; a change of its GPS
        aiding is said."""
        e = self.laws.est.estimate()
        if e.gps_ok != self.gps_ok and self.gps_count:
            self.gps_ok = e.gps_ok
            self.say(f"{when(t_s)} GPS {GPS_NOTICES[e.gps_ok]}")
        roll, pitch, yaw = euler_ned_to_paper(e.roll, e.pitch, e.yaw)
        p_rate, q_rate, r_rate = vec_ned_to_paper(e.p, e.q, e.r)
        vel, z_up = vec_ned_to_paper(*e.vel_ned), -e.pos_ned[2] + 0.0  # (no negative zero in telemetry)
        return PaperEstimate(roll, pitch, yaw, p_rate, q_rate, r_rate, vel, z_up, e.gps_ok, e)

    def _flight_step(self, t_s: float, dt: float, est: PaperEstimate, b: Binding) -> FlightStep:
        """The land detector and the flight mode (``commander/flight.py``) on this step; an automatic disarm."""
        nav = self.flight.step(t_s, dt, b.flight, b.trim_rad_s, armed=self.commander.armed, height_m=est.z_up,
                               vz_up_m_s=est.vel[2], rates=(est.p, est.q, est.r), last_cmd=self._ctx.cmd,
                               v_z=self._ctx.law.v_z)
        if nav.ref_height_m is not None:
            self.flight.refs.height_m = nav.ref_height_m
        if nav.disarm:
            self.commander.disarm_command()  # automatic arming stays off, as after an operator's disarm
            self.flight.on_disarmed()
            self._armed_event(False, self.flight.disarm_reason)
        return nav

    def _outer_loops(self, dt: float, est: PaperEstimate, nav: FlightStep, b: Binding) -> References:
        """The attitude references: the operator's, or level while landing; then the height hold (``v_z``)
        and the velocity hold (the attitude references) where the binding has them (``control/holds.py``)."""
        refs = self.flight.refs
        ref_roll, ref_pitch, v_z = (0.0, 0.0, 0.0) if nav.level else (refs.roll, refs.pitch, 0.0)
        if b.height_hold is not None or b.velocity_hold is not None:
            commander = self.commander
            ref_roll, ref_pitch, v_z, refs.height_m = self.flight.outer_loops(
                dt, b, ref_roll, ref_pitch, refs.height_m, est.yaw, est.z_up, est.vel,
                commander.armed and commander.phase == ch.PHASE_FLIGHT, est.gps_ok)
        return References(ref_roll, ref_pitch, v_z, nav)

    def _failsafe_monitors(self, time_usec: int, t_s: float, dt: float, est: PaperEstimate, b: Binding) -> None:
        """In flight: the attitude, estimator and saturation monitors (``commander/failsafe.py``); a limit cycle
        halves the bound of K (``control/gain_bound.py``); a tripped monitor under ``FS_ACTION`` = land lands
        (``commander/flight.py``)."""
        if self.commander.phase != ch.PHASE_FLIGHT:
            return
        laws = self.laws
        innovation = None if laws.estimator_mode == EstimatorMode.TRUTH else laws.est.innovation_check
        # a law recovering from an outage (the loop held up beyond the grid of delays, the simulator's
        # stale-command action) saturates its rotors: that is no limit cycle
        law_cmd = None if laws.bound.delay.since_outage_s(time_usec) < OUTAGE_SETTLE_S else self._ctx.law_cmd
        report = self.failsafe.monitor(t_s, est.roll, est.pitch, b.failsafe, innovation, dt, law_cmd)
        if report.limit_cycle:  # the bound of K halved (said), before the monitors' messages
            laws.limit_cycle(t_s)
        for msg in report.said:
            self.say(msg)
        if self.failsafe.any and b.failsafe.action == "land" and self.commander.armed:
            self.flight.failsafe_land(height_hold=b.height_hold is not None, height_now=est.z_up,
                                      ref_height_m=self.flight.refs.height_m, descent_scale=b.failsafe.descent_scale)

    def _attitude_law(self, t_s: float, dt: float, est: PaperEstimate, ref: References,
                      nav: FlightStep) -> LawOutput:
        """The attitude law in force, per axis (Kumon et al., Section 3; ``control/sac.py``): the error
        ``e = y - r``, the in-the-loop filter ``F(s) = KP + KI/s + KD s``, the PFC ``G_PFC = q/(s + p)``, the
        augmented output ``y_a = F(s) e + G_PFC v``, the command ``v = -K y_a`` and the adaptive gain
        ``dK/dt = gamma y_a^2 - sigma K`` (or the comparison PID, ``control/pid.py``); a switch of law starts
        bumpless where the mathematics allows. Only armed and with thrust (not idle on the ground). A
        non-finite estimate is refused (the estimator failsafe; the law keeps its state)."""
        laws = self.laws
        if not (self.commander.armed and nav.thrust_scale > 0.0):
            return NO_LAW
        controller = laws.controller
        try:
            if laws.start_from is not None:  # a switch of law: bumpless where the mathematics allows
                self.bumpless_switch = controller.start_from(
                    *laws.start_from, est.roll, est.pitch, est.p, est.q, ref.ref_roll, ref.ref_pitch, dt=dt)
                laws.start_from = None
            v_roll, v_pitch = controller.update(dt, est.roll, est.pitch, est.p, est.q, ref.ref_roll, ref.ref_pitch)
        except ValueError as err:  # a non-finite estimate: the law refuses it and keeps its state
            if msg := self.failsafe.set("estimator", True, t_s, str(err)[:120]):
                self.say(msg)
            return LawOutput(0.0, 0.0, ref.v_z, LAW_REFUSED)
        return LawOutput(v_roll, v_pitch, ref.v_z, LAW_FLOWN)

    def _mix_and_limit(self, law: LawOutput, nav: FlightStep, b: Binding) -> RotorCommand:
        """The rotor speeds: the mixer's ``delta_omega = D v`` over trim (Section 2.2, Appendix A;
        ``control/decoupling.py``), the failsafe output while a monitor is tripped, the limit CMD_LIMIT_RAD_S
        (NaN to 0, counted), and a landing's cut of the thrust."""
        if law.outcome == LAW_OFF:  # disarmed, or idle on the ground (the laws wait for a takeoff)
            return STOPPED
        law_cmd, last_cmd = self._ctx.law_cmd, self._ctx.cmd  # the last step's
        if law.outcome == LAW_FLOWN:
            cmd = law_cmd = self.laws.mixer.mix(law.v_roll, law.v_pitch, law.v_z)
        else:  # the law refused the estimate: the last command holds
            cmd = last_cmd
        failsafe = self.failsafe
        if failsafe.any:
            cmd = failsafe.output(b.failsafe, cmd, b.trim_rad_s, last_cmd)
        if not (-CMD_LIMIT_RAD_S < cmd[0] < CMD_LIMIT_RAD_S and -CMD_LIMIT_RAD_S < cmd[1] < CMD_LIMIT_RAD_S
                and -CMD_LIMIT_RAD_S < cmd[2] < CMD_LIMIT_RAD_S):  # also false for NaN
            cmd = tuple(min(max(c, -CMD_LIMIT_RAD_S), CMD_LIMIT_RAD_S) if c == c else 0.0 for c in cmd)
            self.cmd_limited += 1
        if nav.thrust_scale < 1.0 and not failsafe.active["sensor_timeout"]:  # a landing's cut
            cmd = tuple(c * nav.thrust_scale for c in cmd)
        return RotorCommand(cmd, law_cmd)

    def _track_rest(self, cmd: tuple) -> None:
        """In flight, whether the vehicle stands on the ground with the rotors stopped after this command: a
        still vehicle the estimator may take as such (``commander/flight.py``)."""
        if self.commander.phase == ch.PHASE_FLIGHT and (rest := self.flight.track_rest(cmd)) is not None:
            self.laws.est.set_held(rest)

    def after_reply(self, answered: bool = True) -> StepRecord:
        """After the reply (or, ``answered`` False, none: real time, behind): the estimator's deferred covariance
        step, the delay the answers show (``control/gain_bound.py``), the record (:attr:`latest`, returned; its
        log row is ``flightlog.row_values``)."""
        self.laws.est.post_step()
        if answered:
            self.laws.answered(self._ctx.time_usec, self._ctx.t_s)
        rec = self._record()
        self.latest = rec
        if rec.flight_mode is not self._mode_seen:  # changed by a command, the flight step or a failsafe
            self.events.emit("mode", old=str(self._mode_seen), new=str(rec.flight_mode))
            self._mode_seen = rec.flight_mode
        return rec

    # --- events for observers (events.py): made only where something changed ---------------------------
    def _armed_event(self, armed: bool, why: str) -> None:
        self.events.emit("arming", armed=armed, why=why)

    def _param_event(self, name: str, old, new) -> None:
        self.events.emit("param", name=name, old=old, new=new, source=self.bus.source or "store")

    def _failsafe_event(self, name: str, entered: bool, t_s: float, message: str) -> None:
        self.events.emit("failsafe", monitor=name, entered=entered, action=self.laws.binding.failsafe.action,
                         detail=message)

    def _k_bound_event(self, old, new, lowered: bool, why: str) -> None:
        self.events.emit("k_bound", old=old, new=new, lowered=lowered, why=why)

    def _last_v(self) -> tuple[float, float, float]:
        """The law's output of the last step (``v`` of roll and pitch, the height hold's ``v_z``)."""
        law = self._ctx.law
        return law.v_roll, law.v_pitch, law.v_z

    def _record(self) -> StepRecord:
        laws, commander = self.laws, self.commander
        return make_record(self._ctx, laws.controller.record_fields(), self.truth, commander.phase,
                           commander.armed, self.failsafe.any, laws.controller_kind, laws.estimator_mode,
                           self.flight.refs, self.flight, self.battery.record, self.gps_fix, self.gps_count)

    # --- what the loop sends ---------------------------------------------------------------------------
    def run_time_s(self) -> float:
        """Time of the last sample since release (negative before it)."""
        return self.clock.run_time_s()

    def failsafe_controls(self) -> list[float]:
        """What to send unsolicited while sensor data is missing (real time)."""
        b = self.laws.binding
        last = self._ctx.cmd
        return ch.rotor_controls(self.failsafe.output(b.failsafe, last, b.trim_rad_s, last)
                                 if self.commander.armed else (0.0, 0.0, 0.0))

    def mode_flags(self) -> tuple[int, int]:
        mode = ch.MODE_FLAG_HIL_ENABLED | (ch.MODE_FLAG_SAFETY_ARMED if self.commander.armed else 0)
        return mode, (ch.FLAG_LOCKSTEP if self.lockstep else 0)
