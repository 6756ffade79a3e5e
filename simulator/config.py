"""The simulator's section of a scenario file (``[simulator]``): parsed, validated, with named errors; and the
columns of the simulator's log (``simulator.parquet/``), which the scenario runner reads too."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from plumbing.run_settings import (
    DEFAULT_KINEMATICS,
    DEFAULT_RATE_HZ,
    HOME_KEYS,
    HOME_RANGES,
    RATE_RANGE_HZ,
    RunSettings,
)
from plumbing.run_settings import parse as parse_run_settings
from plumbing.schema import ConfigError, Section, read_section
from protocols.channels import PHASE_NAMES
from protocols.columnlog import BOOL, ENUM, INT, Field
from protocols.kinds import ControllerKind, Kinematics
from simulator.battery import BatteryConfig
from simulator.faults.catalogue import LINK_MAX_MS, NAMES
from simulator.faults.timeline import parse_events
from simulator.models import SensorConfig, VehicleParams

OMEGA_TRIM_NOMINAL = math.sqrt(4.5 * 9.81 / 1.5)

#: The columns of ``simulator.parquet/`` (``protocols/columnlog.py``), in order.
LOG_COLUMNS = (
    ["t_s", "phase", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy", "qz",
     "p_rad_s", "q_rad_s", "r_rad_s", "roll_rad", "pitch_rad", "yaw_rad", "rotor0_rad_s", "rotor1_rad_s",
     "rotor2_rad_s", "cmd0_rad_s", "cmd1_rad_s", "cmd2_rad_s", "tilt1_rad", "tilt2_rad", "saturated",
     "tilt_acos_r33", "battery_v", "battery_a", "battery_charge", "faults"]
)  # faults: the active faults, bit i for simulator.faults.catalogue.NAMES[i]

_M, _M_S, _RAD, _RATE = Field(unit="m"), Field(unit="m/s"), Field(unit="rad"), Field(unit="rad/s")
_LOG_FIELDS: dict[str, Field] = {
    "t_s": Field(unit="s", description="time from release: negative in the hold (the clock of the link's "
                                       "start_s and end_s), from 0 in flight"),
    "phase": Field(ENUM, labels=tuple(PHASE_NAMES[i] for i in range(len(PHASE_NAMES)))),
    "x_m": Field(unit="m", description="position, paper's frame (world z up)"), "y_m": _M, "z_m": _M,
    "vx_m_s": Field(unit="m/s", description="velocity, paper's frame"), "vy_m_s": _M_S, "vz_m_s": _M_S,
    "qw": Field(description="attitude quaternion (w, x, y, z), paper's frame"),
    "qx": Field(), "qy": Field(), "qz": Field(),
    "p_rad_s": Field(unit="rad/s", description="body rates, paper's frame"), "q_rad_s": _RATE, "r_rad_s": _RATE,
    "roll_rad": Field(unit="rad", description="paper-frame Euler angles (unwrapped under the paper's kinematics)"),
    "pitch_rad": _RAD, "yaw_rad": _RAD,
    **{f"rotor{i}_rad_s": Field(unit="rad/s", description=f"rotor speed, fan {i}") for i in range(3)},
    **{f"cmd{i}_rad_s": Field(unit="rad/s", description=f"rotor speed command applied, fan {i}") for i in range(3)},
    **{f"tilt{i}_rad": Field(unit="rad", description=f"tilt of fan {i}") for i in (1, 2)},
    "saturated": Field(BOOL, description="a rotor at 0 or at its largest speed"),
    "tilt_acos_r33": Field(unit="rad", description="the body z axis's angle from the vertical"),
    "battery_v": Field(unit="V", description="the pack's voltage under load"),
    "battery_a": Field(unit="A"),
    "battery_charge": Field(description="the pack's state of charge, 0 .. 1"),
}


def log_fields() -> dict[str, Field]:
    """What each of :data:`LOG_COLUMNS` is, as the sealed segments store it (protocols/columnlog.py): the
    phase as a dictionary of its labels, booleans, units and descriptions in the field metadata, and the
    ``faults`` bits with the name of each."""
    return {**_LOG_FIELDS, "faults": Field(INT, description="the active faults: bit i is fault bits[i]",
                                           bits=NAMES)}


@dataclass
class InitialState:
    roll_rad: float = 0.0  # paper's frame
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    velocity_m_s: tuple = (0.0, 0.0, 0.0)
    rates_rad_s: tuple = (0.0, 0.0, 0.0)
    rotor_rad_s: tuple = (OMEGA_TRIM_NOMINAL,) * 3  # the lag starts at the controller's trim


@dataclass
class LinkFaultConfig:
    """The ``[simulator.link]`` table: faults of the simulator's side of its link, for each direction
    (``simulator/faults/link.py`` applies them). Probabilities are per datagram; all 0 is a clean link.
    ``start_s``/``end_s`` (seconds from release, negative in the hold; None: from the start, to the end)
    bound when the faults apply."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    late: float = 0.0
    late_ms: float = 0.0
    corrupt: float = 0.0
    start_s: float | None = None
    end_s: float | None = None

    @property
    def active(self) -> bool:
        """Whether anything at all happens to a datagram (a clean link bypasses the faults entirely)."""
        return any((self.loss, self.duplicate, self.reorder, self.delay_ms, self.jitter_ms,
                    self.late and self.late_ms, self.corrupt))

    def covers(self, t_s: float | None) -> bool:
        """Whether the faults apply at run time ``t_s`` (None: before the run has a clock, while waiting)."""
        if t_s is None:
            return self.start_s is None
        return (self.start_s is None or t_s >= self.start_s) and (self.end_s is None or t_s < self.end_s)


#: probability keys of [simulator.link] that cannot be 1 (nothing would get through)
LINK_BELOW_ONE = ("loss", "corrupt")


@dataclass
class SimConfig:
    kinematics: Kinematics = DEFAULT_KINEMATICS
    sensor_rate_hz: float = DEFAULT_RATE_HZ
    physics_rate_hz: float = 1000.0
    start_altitude_m: float = 50.0
    ground: bool = True
    hold_s: float = 2.0
    hold_on_new_session: bool = False
    truth: bool = True
    duration_s: dict = field(default_factory=lambda: {k: 10.0 for k in ControllerKind})
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    initial: InitialState = field(default_factory=InitialState)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    disturbance_rad_s: tuple = (0.0, 0.0, 0.0)
    disturbance_start_s: float = 0.0
    stale_timeout_s: float = 0.2
    stale_action: str = "zero"  # or "hold"
    link: LinkFaultConfig = field(default_factory=LinkFaultConfig)
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    lockstep_timeout_s: float = 0.05
    max_angle_rad: float = 1e4
    events: tuple = ()  # [[simulator.events]]: faults.timeline.Event, checked against faults/catalogue.py
    faults_at_run_time: bool = False  # a ground station may inject faults (the simulator is on zenoh)
    delay_steps: int = 0  # [simulator.actuators]: each command applied this many sensor steps late
    source: str = "<defaults>"

    @property
    def substeps(self) -> int:
        return int(round(self.physics_rate_hz / self.sensor_rate_hz))

    def duration_for(self, controller: str) -> float:
        return self.duration_s.get(controller, max(self.duration_s.values()))

    @property
    def run_settings(self) -> RunSettings:
        """The rate, the kinematics and the ground the autopilot must be given for this configuration."""
        home = (self.sensors.home_lat_deg, self.sensors.home_lon_deg, self.sensors.home_alt_amsl_m)
        return RunSettings(rate_hz=self.sensor_rate_hz, kinematics=self.kinematics, home=home, ground=self.ground)


def check_rates(physics_rate_hz: float, sensor_rate_hz: float, gps_rate_hz: float, source: str = "",
                battery_rate_hz: float | None = None) -> None:
    """The physics rate must be a whole multiple of the sensor rate, and the sensor rate of the GPS rate and of
    the battery's (BATTERY_STATUS rides in the datagram of a sensor step)."""
    ratio = physics_rate_hz / sensor_rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(source, "simulator.physics_rate_hz", physics_rate_hz,
                          f"a whole multiple of sensor_rate_hz = {sensor_rate_hz:g} (for example "
                          f"{sensor_rate_hz:g} or {2 * sensor_rate_hz:g})")
    for key, rate in (("sensors.gps_rate_hz", gps_rate_hz), ("battery.rate_hz", battery_rate_hz)):
        if rate is None:
            continue
        r = sensor_rate_hz / rate
        if abs(r - round(r)) > 1e-9 or round(r) < 1:
            raise ConfigError(source, f"simulator.{key}", rate,
                              f"a whole divisor of sensor_rate_hz = {sensor_rate_hz:g} (for example 10)")


def parse(data: dict | None, source: str) -> SimConfig:
    """Build a SimConfig from the ``[simulator]`` table; raises ConfigError naming file, key and what is accepted."""
    s = Section(data, source, "simulator")
    c = SimConfig(source=source)
    run = parse_run_settings(s)  # kinematics, sensor_rate_hz: what the autopilot is given too
    c.kinematics, c.sensor_rate_hz = run.kinematics, run.rate_hz
    c.physics_rate_hz = s.number("physics_rate_hz", c.sensor_rate_hz, 1.0, 100000.0)
    c.start_altitude_m = s.number("start_altitude_m", c.start_altitude_m, -400.0, 20000.0)
    c.ground = s.boolean("ground", c.ground)
    c.hold_s = s.number("hold_s", c.hold_s, 0.0, 3600.0)
    c.hold_on_new_session = s.boolean("hold_on_new_session", c.hold_on_new_session)
    c.truth = s.boolean("truth", c.truth)
    d = s.sub("duration_s")
    c.duration_s = {k: d.number(k.value, 10.0, 0.0, 1e6) for k in ControllerKind}
    d.finish()

    v = s.sub("vehicle")
    vp = VehicleParams()
    vp.mass_kg = v.number("mass_kg", vp.mass_kg, 0.0, 1e4, lo_open=True)
    vp.ixx = v.number("ixx", vp.ixx, 0.0, 1e4, lo_open=True)
    vp.iyy = v.number("iyy", vp.iyy, 0.0, 1e4, lo_open=True)
    vp.izz = v.number("izz", vp.izz, 0.0, 1e4, lo_open=True)
    vp.arm_a_m = v.number("arm_a_m", vp.arm_a_m, 0.0, 100.0, lo_open=True)
    vp.arm_b_m = v.number("arm_b_m", vp.arm_b_m, 0.0, 100.0, lo_open=True)
    vp.arm_l0_m = v.number("arm_l0_m", vp.arm_l0_m, 0.0, 100.0, lo_open=True)
    vp.alpha = v.vector("alpha", vp.alpha, 3, 0.0, 1e3)
    vp.omega_max_rad_s = v.number("omega_max_rad_s", vp.omega_max_rad_s, 0.0, 1e5, lo_open=True)
    vp.rotor_inertia = v.number("rotor_inertia", vp.rotor_inertia, 0.0, 10.0)
    vp.gravity_m_s2 = v.number("gravity_m_s2", vp.gravity_m_s2, 0.0, 100.0)
    vp.drag_kg_s = v.number("drag_kg_s", vp.drag_kg_s, 0.0, 1e3)
    v.finish()
    a = s.sub("actuators")
    vp.lag_rad_s = a.number("lag_rad_s", 0.0, 0.0, 1e4)
    vp.clip_command = a.boolean("clip_command", False)
    c.delay_steps = a.number("delay_steps", 0, 0, 1000, integer=True)
    a.finish()
    vp.kinematics = c.kinematics
    c.vehicle = vp

    i = s.sub("initial")
    c.initial = InitialState(
        roll_rad=i.number("roll_rad", 0.0, -math.pi, math.pi),
        pitch_rad=i.number("pitch_rad", 0.0, -math.pi / 2, math.pi / 2),
        yaw_rad=i.number("yaw_rad", 0.0, -math.pi, math.pi),
        velocity_m_s=i.vector("velocity_m_s", (0.0, 0.0, 0.0), 3, -1e3, 1e3),
        rates_rad_s=i.vector("rates_rad_s", (0.0, 0.0, 0.0), 3, -100.0, 100.0),
        rotor_rad_s=i.vector("rotor_rad_s", (OMEGA_TRIM_NOMINAL,) * 3, 3, -1e4, 1e4),
    )
    i.finish()

    n = s.sub("sensors")
    sc = SensorConfig()
    sc.noise = n.boolean("noise", sc.noise)
    for key in ("gyro_noise_density", "gyro_bias_rw", "gyro_turn_on_bias", "accel_noise_density",
                "accel_bias_rw", "accel_turn_on_bias", "mag_noise_density", "baro_noise_m",
                "gps_pos_noise_m", "gps_vel_noise_m_s"):
        setattr(sc, key, n.number(key, getattr(sc, key), 0.0, 100.0))
    sc.gyro_bias_tau_s = n.number("gyro_bias_tau_s", sc.gyro_bias_tau_s, 0.0, 1e9)
    sc.accel_bias_tau_s = n.number("accel_bias_tau_s", sc.accel_bias_tau_s, 0.0, 1e9)
    sc.gps_rate_hz = n.number("gps_rate_hz", sc.gps_rate_hz, 0.0, 1000.0, lo_open=True)
    sc.mag_field_ned_gauss = n.vector("mag_field_ned_gauss", sc.mag_field_ned_gauss, 3, -2.0, 2.0)
    for key, rng in zip(HOME_KEYS, HOME_RANGES, strict=True):
        setattr(sc, key, n.number(key, getattr(sc, key), *rng))
    n.finish()
    c.sensors = sc

    di = s.sub("disturbance")
    c.disturbance_rad_s = di.vector("rotor_offset_rad_s", (0.0, 0.0, 0.0), 3, -1e4, 1e4)
    c.disturbance_start_s = di.number("start_s", 0.0, 0.0, 1e6)
    di.finish()

    rt = s.sub("realtime")
    c.stale_timeout_s = rt.number("stale_timeout_s", c.stale_timeout_s, 0.0, 60.0, lo_open=True)
    c.stale_action = rt.choice("stale_action", c.stale_action, ("zero", "hold"))
    rt.finish()
    c.link = parse_link(s.sub("link"))
    c.battery = parse_battery(s.sub("battery"))
    c.lockstep_timeout_s = s.number("lockstep_timeout_s", c.lockstep_timeout_s, 0.001, 10.0)
    s.used.add("events")
    c.events = parse_events(s.data.get("events"), source)
    s.finish()
    check_rates(c.physics_rate_hz, c.sensor_rate_hz, c.sensors.gps_rate_hz, source, c.battery.rate_hz)
    return c


def parse_battery(t: Section) -> BatteryConfig:
    """The ``[simulator.battery]`` table (``simulator/battery.py``); every key optional, a bad one refused with
    what is accepted."""
    b = BatteryConfig()
    b.cells = t.number("cells", b.cells, 1, 30, integer=True)  # 30 x 4.2 V still fits BATTERY_STATUS's two cells
    b.capacity_ah = t.number("capacity_ah", b.capacity_ah, 0.0, 1e5, lo_open=True)
    b.resistance_ohm = t.number("resistance_ohm", b.resistance_ohm, 0.0, 100.0)
    b.initial_charge = t.number("initial_charge", b.initial_charge, 0.0, 1.0, lo_open=True)
    b.rate_hz = t.number("rate_hz", b.rate_hz, 0.0, 1000.0, lo_open=True)
    b.rotor_area_m2 = t.number("rotor_area_m2", b.rotor_area_m2, 1e-4, 100.0)  # from a 1 cm^2 disc
    b.figure_of_merit = t.number("figure_of_merit", b.figure_of_merit, 0.1, 1.0)  # 0.1: a very poor rotor
    b.drive_efficiency = t.number("drive_efficiency", b.drive_efficiency, 0.1, 1.0)
    b.avionics_w = t.number("avionics_w", b.avionics_w, 0.0, 1e5)
    t.finish()
    return b


def parse_link(t: Section) -> LinkFaultConfig:
    """The ``[simulator.link]`` table; every key optional, a bad one refused with what is accepted."""
    f = LinkFaultConfig()
    for key in ("loss", "duplicate", "reorder", "late", "corrupt"):
        setattr(f, key, _probability(t, key))
    for key in ("delay_ms", "jitter_ms", "late_ms"):
        setattr(f, key, t.number(key, 0.0, 0.0, LINK_MAX_MS))
    for key in ("start_s", "end_s"):  # optional: absent means from the start, to the end
        t.used.add(key)
        if t.has(key):
            setattr(f, key, t.number(key, 0.0, -3600.0, 1e6))
    if f.start_s is not None and f.end_s is not None and f.end_s <= f.start_s:
        raise ConfigError(t.source, f"{t.prefix}.end_s", f.end_s, f"a time after start_s = {f.start_s:g}")
    t.finish()
    return f


def _probability(t: Section, key: str) -> float:
    v = t.number(key, 0.0, 0.0, 1.0)
    if key in LINK_BELOW_ONE and v >= 1.0:  # nothing would ever get through: no run could happen
        raise ConfigError(t.source, f"{t.prefix}.{key}", v, "a probability in [0 .. 1) (1 would let nothing through)")
    return v


def set_link_faults(c: SimConfig, loss: float | None = None, delay_ms: float | None = None) -> None:
    """The command line's ``--link-loss`` and ``--link-delay-ms`` over the scenario's ``[simulator.link]``;
    ConfigError naming the option and what is accepted."""
    if loss is not None:
        if not (math.isfinite(loss) and 0.0 <= loss < 1.0):
            raise ConfigError(c.source, "--link-loss", loss, "a probability in [0 .. 1)")
        c.link.loss = float(loss)
    if delay_ms is not None:
        if not (math.isfinite(delay_ms) and 0.0 <= delay_ms <= LINK_MAX_MS):
            raise ConfigError(c.source, "--link-delay-ms", delay_ms, f"milliseconds in [0 .. {LINK_MAX_MS:g}]")
        c.link.delay_ms = float(delay_ms)


def load(path: str | Path) -> SimConfig:
    """Read the ``[simulator]`` table of a scenario file."""
    return parse(*read_section(path, "simulator"))


def set_sensor_rate(c: SimConfig, rate_hz: float) -> None:
    """Change the sensor (and control) rate; the physics rate follows when it was equal to it."""
    lo, hi = RATE_RANGE_HZ
    if not (math.isfinite(rate_hz) and lo <= rate_hz <= hi):
        raise ConfigError(c.source, "--rate", rate_hz, f"a rate in [{lo:g} .. {hi:g}] Hz")
    if c.physics_rate_hz == c.sensor_rate_hz or c.physics_rate_hz < rate_hz:
        c.physics_rate_hz = rate_hz
    c.sensor_rate_hz = rate_hz
    check_rates(c.physics_rate_hz, c.sensor_rate_hz, c.sensors.gps_rate_hz, c.source, c.battery.rate_hz)
