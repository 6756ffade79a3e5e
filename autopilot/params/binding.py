"""The one binding from parameter values to what the control loop uses.

:func:`bind` is a pure function of the parameter values and the run's fixed settings (rate, delay,
kinematics), in the manner of PX4's ``parameters_updated()``: it returns a frozen :class:`Binding` with the
mixer, the trim, the loop gain, the bound of the adaptive gain, the gains of both laws, the estimator's
options and the settings of the outer loops and monitors, or raises :class:`BindError` with the parameter,
the derived quantity that failed and what would be accepted. It is used at start, on every parameter
change (before the change is acknowledged) and on loading saved parameters. The laws never read parameter
names; only this module does.

The bound of ``K``: with ``SAC_K_MAX > 0`` it is that value; with ``SAC_K_MAX = 0`` it is ``SAC_KMAX_MRG``
times the discrete stability limit at the rate and delay in use, and a limit that cannot be computed (no
frozen ``K`` stabilises the sampled loop) refuses the binding: it never becomes "unbounded". The limit is
cached (it takes milliseconds), so a binding whose gains were seen before costs microseconds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from autopilot.commander.battery import CRITICAL_ACTIONS, BatterySettings
from autopilot.commander.failsafe import ACTIONS, FailsafeSettings
from autopilot.commander.flight import FlightSettings
from autopilot.commander.land_detector import LandDetectorSettings, check_settings
from autopilot.control import AttitudeController, Mixer, PidAxis, SacAxis, VehicleModel
from autopilot.control.decoupling import reading_from_index
from autopilot.control.gain_bound import DELAY_GRID
from autopilot.control.holds import V_Z_MAX, HeightHold, VelocityHold
from autopilot.control.limits_process import IN_PROCESS
from autopilot.estimator import make_estimator
from protocols.kinds import ControllerKind, EstimatorMode, Kinematics

# What each derived quantity is computed from (named in refusals).
_MIXER_FEEDS = ("VEH_*", "CTL_TRIM0..2", "CTL_DECOUPLE", "CTL_CLAMP")
_LIMIT_FEEDS = ("SAC_KP", "SAC_KI", "SAC_KD", "SAC_PFC_Q", "SAC_PFC_P", "SAC_KMAX_MRG", "SAC_K_MAX", "VEH_*",
                "CTL_TRIM0..2", "CTL_DECOUPLE")


class BindingNotReady(Exception):
    """Real time: the binding a change needs is being made on another thread (``laws.py``); the change waits
    for a later step boundary, the loop does not wait for the binding."""


class BindError(ValueError):
    """A set of parameter values the loop cannot use; the message names the derived quantity, the
    parameters it comes from and what would be accepted."""

    def __init__(self, quantity: str, feeds: tuple[str, ...], problem: str, accepted: str) -> None:
        self.quantity = quantity
        self.feeds = feeds
        super().__init__(f"{quantity} (from {', '.join(feeds)}): {problem}; accepted: {accepted}")


@dataclass(frozen=True)
class Binding:
    """Everything the loop takes from the parameters, checked as a whole.

    Attributes
    ----------
    values : mapping
        The parameter values this binding was made from (read-only).
    controller, estimator : str
        The active law (``CTL_TYPE``) and attitude source (``EST_MODE``).
    mixer : Mixer
        Decoupling and trim of the believed vehicle.
    loop_gain : float
        Diagonal of the believed ``B D`` (> 0, finite).
    k_limit : float or None
        ``SAC_KMAX_MRG`` times the discrete stability limit of ``K``; None when it cannot be computed and
        is not needed (an explicit ``SAC_K_MAX``, or the PID flying).
    sac : dict or None
        The SAC gains (the keyword arguments of :class:`SacAxis`), with the bound in force as ``k_max``;
        None when the SAC cannot be bound (then ``sac_error`` says why and only the PID can fly).
    sac_error : str or None
    pid : dict
        The PID gains (keyword arguments of :class:`PidAxis`).
    estimator_options : dict
        Keyword arguments of the EKF (checked by building one).
    height_hold, velocity_hold : HeightHold or None, VelocityHold or None
        The outer loops, None when off (``HGT_HOLD_EN``, ``VEL_HOLD_EN``).
    failsafe : FailsafeSettings
    flight : FlightSettings
        The land detector's thresholds, the auto-disarm delay, takeoff and landing.
    battery : BatterySettings
        The low and critical levels of the battery and the critical action.
    auto_arm : bool
        ``COM_AUTO_ARM``.
    telemetry_hz, status_hz : float
        ``TEL_RATE_HZ``, ``TEL_STATUS_HZ``.
    delay_limits : tuple of (delay, bound)
        Real time, SAC bound: the bound of ``K`` at longer measured delays (``autopilot/control/gain_bound.py``).
    """

    values: Mapping[str, float | int]
    controller: str
    estimator: str
    mixer: Mixer
    loop_gain: float
    k_limit: float | None
    sac: dict | None
    sac_error: str | None
    pid: dict
    estimator_options: dict
    height_hold: HeightHold | None
    velocity_hold: VelocityHold | None
    failsafe: FailsafeSettings
    flight: FlightSettings
    battery: BatterySettings
    auto_arm: bool
    telemetry_hz: float
    status_hz: float
    delay_limits: tuple[tuple[int, float], ...] = ()

    @property
    def trim_rad_s(self) -> tuple[float, float, float]:
        return self.mixer.trim_rad_s

    @property
    def k_max(self) -> float | None:
        """The binding's bound of ``K`` (lowered in flight by ``control/gain_bound.py``); None: the SAC cannot bind."""
        return None if self.sac is None else self.sac["k_max"]

    def gains(self, kind: str) -> dict:
        """The gains of law ``kind``; :class:`BindError` when that law cannot be bound."""
        if kind == ControllerKind.PID:
            return dict(self.pid)
        if self.sac is None:
            raise BindError("the SAC law", _LIMIT_FEEDS, str(self.sac_error), "a set in which the SAC binds")
        return dict(self.sac)

    def make_controller(self, kind: str) -> AttitudeController:
        """A new controller of law ``kind`` (both axes) from these gains."""
        g = self.gains(kind)
        cls = SacAxis if kind == ControllerKind.SAC else PidAxis
        return AttitudeController(kind, (cls(**g), cls(**g)))


def stability_limit(values: Mapping[str, float | int], rate_hz: float, delay_samples: int,
                    loop_gain: float, limits=IN_PROCESS) -> float:
    """The discrete stability limit of ``K`` for these values (cached), computed by ``limits``
    (``control/limits_process.py``); raises ValueError when the computation itself refuses its inputs."""
    return limits.gain_limit(float(rate_hz), int(delay_samples), float(loop_gain), *_loop_gains(values))


def delay_limits(values: Mapping[str, float | int], rate_hz: float, base: int,
                 loop_gain: float, limits=IN_PROCESS) -> tuple[tuple[int, float], ...]:
    """``((delay, bound), ...)`` for a real-time binding (``base`` > 0, ``SAC_K_DLY_EN`` on): the stability
    limit at each delay of ``gain_bound.DELAY_GRID`` from ``base`` on, times ``SAC_KMAX_MRG``, up to the last
    delay at which some K is stable; () otherwise. Raises ValueError when the computation refuses its inputs."""
    if base <= 0 or values["SAC_K_DLY_EN"] < 0.5:
        return ()
    grid = (base, *(d for d in DELAY_GRID if d > base))
    found = limits.delay_limits(float(rate_hz), grid, float(loop_gain), *_loop_gains(values))
    margin = float(values["SAC_KMAX_MRG"])  # a delay at which no K is stable keeps the last bound that has one
    return tuple((d, margin * k) for d, k in zip(grid, found, strict=True) if k > 0.0)


def _loop_gains(v: Mapping[str, float | int]) -> tuple[float, ...]:
    """The SAC gains the stability limits depend on: KP, KI, KD, PFC q and p."""
    return (float(v["SAC_KP"]), float(v["SAC_KI"]), float(v["SAC_KD"]), float(v["SAC_PFC_Q"]),
            float(v["SAC_PFC_P"]))


def vehicle_model(values: Mapping[str, float | int]) -> VehicleModel:
    """The controller's belief about the vehicle, from the ``VEH_*`` parameters."""
    v = values
    return VehicleModel(
        mass_kg=float(v["VEH_MASS"]), ixx_kg_m2=float(v["VEH_IXX"]), iyy_kg_m2=float(v["VEH_IYY"]),
        izz_kg_m2=float(v["VEH_IZZ"]), arm_a_m=float(v["VEH_ARM_A"]), arm_b_m=float(v["VEH_ARM_B"]),
        arm_l0_m=float(v["VEH_ARM_L0"]),
        alpha=(float(v["VEH_ALPHA0"]), float(v["VEH_ALPHA1"]), float(v["VEH_ALPHA2"])),
        omega_max_rad_s=float(v["VEH_OMEGA_MAX"]))


def mixer(values: Mapping[str, float | int]) -> Mixer:
    """The mixer from ``VEH_*``, ``CTL_TRIM0..2``, ``CTL_DECOUPLE`` and ``CTL_CLAMP``."""
    trim = (float(values["CTL_TRIM0"]), float(values["CTL_TRIM1"]), float(values["CTL_TRIM2"]))
    return Mixer.from_model(vehicle_model(values), trim, reading=reading_from_index(int(values["CTL_DECOUPLE"])),
                            clamp=bool(values["CTL_CLAMP"]))


def _kind(values: Mapping, name: str, kinds):
    try:
        return kinds.from_code(values[name])
    except ValueError:
        raise BindError(name, (name,), f"{values[name]!r} is not a choice",
                        ", ".join(f"{k.code} = {k.value}" for k in kinds)) from None


def bind(values: Mapping[str, float | int], *, rate_hz: float, delay_samples: int = 0,
         kinematics: str = Kinematics.QUATERNION, limits=IN_PROCESS) -> Binding:
    """Bind a complete set of (individually checked) parameter values, or raise :class:`BindError`.

    Parameters
    ----------
    values : mapping
        Every declared parameter, name -> value (``ParamStore.as_dict()``).
    rate_hz : float
        The control rate (each sensor sample is a step).
    delay_samples : int
        Whole samples of command delay (0 in lockstep, 1 in real time).
    kinematics : {'quaternion', 'paper'}
        The estimator's kinematics.
    limits
        What computes the stability limits of ``K``: this thread (``IN_PROCESS``) or a child process
        (``control/limits_process.ProcessLimits``: the same values, without holding the interpreter's lock).
    """
    v = MappingProxyType(dict(values))
    controller = _kind(v, "CTL_TYPE", ControllerKind)
    estimator = _kind(v, "EST_MODE", EstimatorMode)
    try:
        mix = mixer(v)
    except (ValueError, ArithmeticError, KeyError) as e:
        raise BindError("the mixer (decoupling inverse and trim)", _MIXER_FEEDS, str(e),
                        "a believed vehicle whose decoupling matrix exists, with trim speeds > 0") from None
    try:
        loop_gain = float(mix.loop_gain())
    except (ValueError, ArithmeticError) as e:
        loop_gain = math.nan
        err = str(e)
    else:
        err = f"{loop_gain!r}"
    if not (math.isfinite(loop_gain) and loop_gain > 0.0):
        raise BindError("the loop gain of B D", _MIXER_FEEDS, f"{err} is not a finite number > 0",
                        "a believed vehicle with trim speeds and thrust coefficients > 0")
    pid = {"kp": float(v["PID_KP"]), "ki": float(v["PID_KI"]), "kd": float(v["PID_KD"])}
    try:
        PidAxis(**pid)
    except ValueError as e:
        raise BindError("the PID law", ("PID_KP", "PID_KI", "PID_KD"), str(e), "finite gains >= 0") from None
    sac, sac_error, k_limit = _bind_sac(v, rate_hz, delay_samples, loop_gain, limits)
    try:
        by_delay = delay_limits(v, rate_hz, delay_samples, loop_gain, limits) if sac is not None else ()
    except (ValueError, ArithmeticError) as e:
        raise BindError("the bound of K at longer delays", _LIMIT_FEEDS, str(e), "SAC_K_DLY_EN = 0") from None
    if controller == ControllerKind.SAC and sac is None:
        raise BindError("the bound of the adaptive gain K", _LIMIT_FEEDS, str(sac_error),
                        "SAC gains with which some frozen K stabilises the sampled loop, an explicit "
                        "SAC_K_MAX > 0, or CTL_TYPE = 1 (PID)")
    opts = {"kinematics": kinematics, "gps_vel_std": float(v["EST_GPS_VEL_STD"]),
            "gps_pos_std": float(v["EST_GPS_POS_STD"]), "mag_std": float(v["EST_MAG_STD"]),
            "gyro_noise": float(v["EST_GYR_NOISE"]), "accel_noise": float(v["EST_ACC_NOISE"]),
            "gyro_bias_rw": float(v["EST_GBIAS_RW"])}
    try:
        make_estimator("ekf", **opts)
    except ValueError as e:
        raise BindError("the estimator", ("EST_*",), str(e), "noise figures > 0") from None
    fs = FailsafeSettings(sensor_timeout_s=float(v["FS_SENS_TO"]), action=ACTIONS[int(v["FS_ACTION"])],
                          attitude=v["FS_ATT_EN"] > 0.5, attitude_max_rad=float(v["FS_ATT_MAX"]),
                          estimator=v["FS_EST_EN"] > 0.5, estimator_max=float(v["FS_EST_MAX"]),
                          descent_scale=math.sqrt(float(v["FS_DESC_THR"])), saturation=v["FS_SAT_EN"] > 0.5,
                          saturation_time_s=float(v["FS_SAT_TIME"]), omega_max_rad_s=float(v["VEH_OMEGA_MAX"]))
    detector = LandDetectorSettings(
        vz_max_m_s=float(v["LND_Z_VEL_MAX"]), rot_max_rad_s=float(v["LND_ROT_MAX"]),
        contact_thrust_ratio=float(v["LND_THR_CONTACT"]), min_thrust_ratio=float(v["LND_THR_MIN"]),
        height_max_m=float(v["LND_HGT_MAX"]), ground_contact_s=float(v["LND_GC_TIME"]),
        maybe_landed_s=float(v["LND_ML_TIME"]), landed_s=float(v["LND_LAND_TIME"]),
        disarm_delay_s=float(v["COM_DISARM_LAND"]))
    try:
        check_settings(detector)
    except ValueError as e:
        raise BindError("the land detector", ("LND_THR_MIN", "LND_THR_CONTACT"), str(e),
                        "LND_THR_MIN <= LND_THR_CONTACT") from None
    flight = FlightSettings(detector, land_speed_m_s=float(v["NAV_LAND_SPEED"]),
                            takeoff_speed_m_s=float(v["NAV_TKO_SPEED"]), takeoff_height_m=float(v["NAV_TKO_HGT"]),
                            cut_time_s=float(v["NAV_CUT_TIME"]), preflight_disarm_s=float(v["COM_DISARM_PRFLT"]),
                            press_v_z=-0.5 * V_Z_MAX / loop_gain if v["HGT_HOLD_EN"] > 0.5 else None)
    battery = BatterySettings(low=float(v["BAT_LOW_THR"]), critical=float(v["BAT_CRIT_THR"]),
                              action=CRITICAL_ACTIONS[int(v["BAT_CRIT_ACT"])])
    if battery.critical > battery.low:
        raise BindError("the battery levels", ("BAT_LOW_THR", "BAT_CRIT_THR"),
                        f"the critical level {battery.critical:g} is above the low one {battery.low:g}",
                        "BAT_CRIT_THR <= BAT_LOW_THR")
    return Binding(values=v, controller=controller, estimator=estimator, mixer=mix, loop_gain=loop_gain,
                   k_limit=k_limit, sac=sac, sac_error=sac_error, pid=pid, estimator_options=opts,
                   height_hold=HeightHold(v["HGT_KP"], v["HGT_KD"], loop_gain) if v["HGT_HOLD_EN"] > 0.5 else None,
                   velocity_hold=VelocityHold(v["VEL_KP"], v["VEL_MAX_TILT"]) if v["VEL_HOLD_EN"] > 0.5 else None,
                   failsafe=fs, flight=flight, battery=battery, auto_arm=v["COM_AUTO_ARM"] > 0.5,
                   telemetry_hz=float(v["TEL_RATE_HZ"]),
                   status_hz=float(v["TEL_STATUS_HZ"]), delay_limits=by_delay)


def _bind_sac(v: Mapping, rate_hz: float, delay: int, loop_gain: float, limits):
    """``(gains, error, k_limit)``: the SAC gains with the bound in force, or None and the reason."""
    try:
        limit = stability_limit(v, rate_hz, delay, loop_gain, limits)
    except (ValueError, ArithmeticError, OverflowError) as e:
        limit, why = 0.0, f"the stability limit could not be computed ({e})"
    else:
        why = (f"no frozen K stabilises the sampled loop at {rate_hz:g} Hz with {delay} sample(s) of delay "
               f"and loop gain {loop_gain:.4g}")
    k_limit = float(v["SAC_KMAX_MRG"]) * limit if (math.isfinite(limit) and limit > 0.0) else None
    explicit = float(v["SAC_K_MAX"])
    if explicit > 0.0:
        k_max = explicit
    elif k_limit is not None:
        k_max = k_limit
    else:
        return None, f"SAC_K_MAX = 0 asks for the automatic bound, but {why}", None
    gains = {"kp": float(v["SAC_KP"]), "ki": float(v["SAC_KI"]), "kd": float(v["SAC_KD"]),
             "gamma": float(v["SAC_GAMMA"]), "sigma": float(v["SAC_SIGMA"]), "k0": float(v["SAC_K0"]),
             "pfc_q": float(v["SAC_PFC_Q"]), "pfc_p": float(v["SAC_PFC_P"]), "k_max": k_max,
             "dead_zone": float(v["SAC_DEADZONE"])}
    try:
        SacAxis(**gains)
    except ValueError as e:
        return None, f"the SAC law refuses its gains ({e})", k_limit
    return gains, None, k_limit
