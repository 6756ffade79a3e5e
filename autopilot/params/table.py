"""The autopilot's parameter table, declared once as data (for the store, the MAVLink protocol, the docs)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocols import param_values

#: Group prefixes a parameter name may start with, and what each group is.
GROUPS: dict[str, str] = {
    "SAC_": "simple adaptive attitude controller (the paper's proposed law)",
    "PID_": "comparison PID attitude controller",
    "CTL_": "attitude control loop: law selection, decoupling, mixing, trim",
    "VEH_": "the controller's belief about the vehicle (never the simulator's truth)",
    "EST_": "attitude estimator",
    "HGT_": "height hold (off in the paper's scenarios)",
    "VEL_": "horizontal velocity hold (off in the paper's scenarios)",
    "FS_": "failsafes",
    "TEL_": "telemetry",
    "COM_": "commander: arming and modes",
    "LND_": "land detector (not in the paper)",
    "NAV_": "takeoff and landing (not in the paper)",
    "BAT_": "battery: the low-battery warning and failsafe (not in the paper)",
}

NAME_MAX_LEN = 16
TYPES = param_values.TYPES  # float, int: what protocols.param_values checks


@dataclass(frozen=True)
class ParamDef:
    """One declared parameter.

    Attributes
    ----------
    name : str
        At most 16 characters, upper case, with a group prefix from :data:`GROUPS`.
    type : {'float', 'int'}
        ``'int'`` values are whole numbers (flags and enumerations are ints).
    default, min, max : float or int
        Default and inclusive range.
    unit : str
        Unit of the value (``''`` when dimensionless).
    description : str
        One line; enumerations list their values.
    symbol : str, optional
        The paper's symbol, where it has one.
    """

    name: str
    type: str
    default: float | int
    min: float | int
    max: float | int
    unit: str
    description: str
    symbol: str | None = None

    @property
    def group(self) -> str:
        """The group prefix (for example ``'SAC_'``)."""
        return self.name.split("_", 1)[0] + "_"


_A_M = 0.2 / math.sqrt(3.0)
_TRIM_RAD_S = 5.4249
_G = 9.81

PARAMS: tuple[ParamDef, ...] = (
    # --- simple adaptive control (Table 2) ---
    ParamDef("SAC_KP", "float", 5.0, 0.0, 1000.0, "",
             "In-the-loop filter F(s) proportional gain", "K_P"),
    ParamDef("SAC_KI", "float", 0.5, 0.0, 1000.0, "1/s",
             "In-the-loop filter F(s) integral gain", "K_I"),
    ParamDef("SAC_KD", "float", 0.5, 0.0, 1000.0, "s",
             "In-the-loop filter F(s) derivative gain (on the measured rate)", "K_D"),
    ParamDef("SAC_GAMMA", "float", 1000.0, 0.0, 1e5, "",
             "Adaptation gain of dK/dt = gamma y_a^2 - sigma K", "gamma"),
    ParamDef("SAC_SIGMA", "float", 0.001, 0.0, 100.0, "1/s",
             "Leakage of the adaptive gain", "sigma"),
    ParamDef("SAC_K0", "float", 50.0, 0.0, 1e5, "",
             "Initial adaptive gain (clipped to the bound)", "K(0)"),
    ParamDef("SAC_PFC_Q", "float", 0.1, 0.0, 100.0, "1/s",
             "Parallel feedforward compensator gain, q/(s+p)", "q"),
    ParamDef("SAC_PFC_P", "float", 10.0, 0.0, 1e4, "1/s",
             "Parallel feedforward compensator pole, q/(s+p)", "p"),
    ParamDef("SAC_K_MAX", "float", 0.0, 0.0, 1e6, "",
             "Upper bound of the adaptive gain; 0 = automatic (SAC_KMAX_MRG x discrete stability limit)"),
    ParamDef("SAC_KMAX_MRG", "float", 0.7, 0.05, 1.0, "",
             "Fraction of the discrete stability limit of K used as the automatic bound"),
    ParamDef("SAC_DEADZONE", "float", 0.0, 0.0, 10.0, "",
             "No adaptation (gamma term) while |y_a| is below this; 0 = no dead zone"),
    ParamDef("SAC_K_DLY_EN", "int", 1, 0, 1, "",
             "1 = in real time the bound of K also follows the loop's measured delay (a host that holds the loop "
             "up): SAC_KMAX_MRG x the stability limit at the worst delay of the last 5 s"),
    # --- comparison PID ---
    ParamDef("PID_KP", "float", 5.0, 0.0, 1000.0, "1/s^2",
             "Comparison PID proportional gain", "K_P"),
    ParamDef("PID_KI", "float", 0.5, 0.0, 1000.0, "1/s^3",
             "Comparison PID integral gain", "K_I"),
    ParamDef("PID_KD", "float", 0.5, 0.0, 1000.0, "1/s",
             "Comparison PID derivative gain (on the measured rate)", "K_D"),
    # --- control loop ---
    ParamDef("CTL_TYPE", "int", 0, 0, 1, "",
             "Attitude law: 0 = simple adaptive control (SAC), 1 = PID"),
    ParamDef("CTL_DECOUPLE", "int", 0, 0, 1, "",
             "Decoupling matrix: 0 = printed inv(2 alpha M) (B D = omega_t I), 1 = inv(B) (B D = I)"),
    ParamDef("CTL_CLAMP", "int", 0, 0, 1, "",
             "1 = clamp fan speed commands to [0, VEH_OMEGA_MAX]; 0 = pass them unclamped"),
    ParamDef("CTL_TRIM0", "float", _TRIM_RAD_S, 0.0, 100.0, "rad/s",
             "Believed trim speed of fan 0", "omega_0t"),
    ParamDef("CTL_TRIM1", "float", _TRIM_RAD_S, 0.0, 100.0, "rad/s",
             "Believed trim speed of fan 1", "omega_1t"),
    ParamDef("CTL_TRIM2", "float", _TRIM_RAD_S, 0.0, 100.0, "rad/s",
             "Believed trim speed of fan 2", "omega_2t"),
    # --- vehicle belief (Table 1) ---
    ParamDef("VEH_MASS", "float", 4.5, 0.01, 1000.0, "kg",
             "Believed vehicle mass", "m"),
    ParamDef("VEH_IXX", "float", 1.0 / 25.0, 1e-5, 100.0, "kg m^2",
             "Believed roll inertia", "I_x"),
    ParamDef("VEH_IYY", "float", 1.0 / 25.0, 1e-5, 100.0, "kg m^2",
             "Believed pitch inertia", "I_y"),
    ParamDef("VEH_IZZ", "float", 3.0 / 25.0, 1e-5, 100.0, "kg m^2",
             "Believed yaw inertia", "I_z"),
    ParamDef("VEH_ARM_A", "float", _A_M, 0.001, 10.0, "m",
             "Distance of the rear fans behind the centre of mass", "a"),
    ParamDef("VEH_ARM_B", "float", 0.2, 0.001, 10.0, "m",
             "Lateral distance of the rear fans from the centre line", "b"),
    ParamDef("VEH_ARM_L0", "float", 2.0 * _A_M, 0.001, 10.0, "m",
             "Distance of the front fan ahead of the centre of mass", "l_0"),
    ParamDef("VEH_ALPHA0", "float", 0.5, 1e-4, 100.0, "N s^2/rad^2",
             "Believed thrust coefficient of fan 0", "alpha_0"),
    ParamDef("VEH_ALPHA1", "float", 0.5, 1e-4, 100.0, "N s^2/rad^2",
             "Believed thrust coefficient of fan 1", "alpha_1"),
    ParamDef("VEH_ALPHA2", "float", 0.5, 1e-4, 100.0, "N s^2/rad^2",
             "Believed thrust coefficient of fan 2", "alpha_2"),
    ParamDef("VEH_OMEGA_MAX", "float", 10.0, 0.1, 1e5, "rad/s",
             "Rotor speed upper bound", "Omega"),
    # --- height and velocity hold (not in the paper) ---
    ParamDef("HGT_HOLD_EN", "int", 0, 0, 1, "",
             "1 = hold height with v_z; 0 = v_z = 0 as in the paper"),
    ParamDef("HGT_KP", "float", 1.0, 0.0, 100.0, "1/s^2",
             "Height hold gain: height error (m) to v_z (m/s^2)"),
    ParamDef("HGT_KD", "float", 2.0, 0.0, 100.0, "1/s",
             "Height hold gain: vertical speed (m/s) to v_z (m/s^2)"),
    ParamDef("VEL_HOLD_EN", "int", 0, 0, 1, "",
             "1 = hold horizontal velocity with the attitude reference, while no roll/pitch setpoint is given"),
    ParamDef("VEL_KP", "float", 0.1, 0.0, 2.0, "rad s/m",
             "Velocity hold gain: velocity error to attitude reference"),
    ParamDef("VEL_MAX_TILT", "float", 0.3, 0.0, 1.0, "rad",
             "Largest attitude reference the velocity hold commands"),
    # --- estimator ---
    ParamDef("EST_MODE", "int", 0, 0, 1, "",
             "Attitude source: 0 = estimator from IMU/mag/GPS, 1 = ground truth"),
    ParamDef("EST_GPS_VEL_STD", "float", 0.1, 1e-4, 100.0, "m/s",
             "Assumed GPS velocity noise (1 sigma)"),
    ParamDef("EST_GPS_POS_STD", "float", 0.5, 1e-4, 1000.0, "m",
             "Assumed GPS position noise (1 sigma)"),
    ParamDef("EST_MAG_STD", "float", 0.0126, 1e-6, 1.0, "gauss",
             "Assumed magnetometer noise per sample (1 sigma; the simulator's 4e-4 G/sqrt(Hz) at 1 kHz)"),
    ParamDef("EST_GYR_NOISE", "float", 0.0003, 1e-7, 1.0, "rad/s/sqrt(Hz)",
             "Assumed gyro noise density"),
    ParamDef("EST_ACC_NOISE", "float", 0.004, 1e-6, 10.0, "m/s^2/sqrt(Hz)",
             "Assumed accelerometer noise density"),
    ParamDef("EST_GBIAS_RW", "float", 3.9e-5, 0.0, 1.0, "rad/s^2/sqrt(Hz)",
             "Assumed gyro bias random walk"),
    # --- failsafes ---
    ParamDef("FS_SENS_TO", "float", 0.1, 0.001, 10.0, "s",
             "Sensor timeout: the failsafe triggers when no new IMU data arrive for this long (sensor time; "
             "in real time also when no HIL_SENSOR arrives at all, wall time)"),
    ParamDef("FS_ACTION", "int", 3, 0, 3, "",
             "Failsafe action: 3 = land (level, then down; blind descent while the IMU is silent), "
             "0 = zero thrust, 1 = trim thrust, 2 = hold the last command"),
    ParamDef("FS_DESC_THR", "float", 0.9, 0.0, 1.0, "",
             "Collective thrust, as a fraction of hover, of a blind failsafe descent (no IMU, or no "
             "height hold to measure the descent)"),
    ParamDef("FS_ATT_EN", "int", 1, 0, 1, "",
             "1 = trigger the failsafe when |roll| or |pitch| exceeds FS_ATT_MAX"),
    ParamDef("FS_ATT_MAX", "float", 1.0, 0.01, 1000.0, "rad",
             "Attitude failsafe limit"),
    ParamDef("FS_EST_EN", "int", 1, 0, 1, "",
             "1 = trigger the failsafe when the estimator disagrees with itself"),
    ParamDef("FS_EST_MAX", "float", 8.0, 1.0, 1000.0, "sigma",
             "Estimator self-disagreement limit: the largest normalised innovation (standard deviations) "
             "before the failsafe; about 1-3 when healthy"),
    ParamDef("FS_SAT_EN", "int", 0, 0, 1, "",
             "1 = trigger the failsafe when the law's rotor commands have been saturated (a rotor at or below "
             "0, or one at or beyond VEH_OMEGA_MAX while another is not) in most of the last FS_SAT_TIME: a law "
             "in a limit cycle. Each trip also halves the "
             "adaptive gain's bound of both axes and starts the adaptation again, until the next arming. On in "
             "the interactive scenarios; off for the paper's runs and campaigns, which map the law itself"),
    ParamDef("FS_SAT_TIME", "float", 0.3, 0.05, 60.0, "s",
             "Time constant of the saturation monitor's running share of saturated steps"),
    # --- telemetry ---
    ParamDef("TEL_RATE_HZ", "float", 50.0, 1.0, 1000.0, "Hz",
             "Rate of the attitude/state telemetry stream"),
    ParamDef("TEL_STATUS_HZ", "float", 2.0, 0.1, 50.0, "Hz",
             "Rate of the status messages (system and controller status)"),
    # --- commander ---
    ParamDef("COM_AUTO_ARM", "int", 0, 0, 1, "",
             "1 = arm as soon as the pre-arm checks pass (scenario arm = \"auto\"; an operator's disarm "
             "holds until the next arm); 0 = arm at release or by command"),
    ParamDef("COM_DISARM_LAND", "float", 2.0, 0.0, 600.0, "s",
             "Disarm this long after landing (landed, after having been in the air since arming); 0 = never"),
    ParamDef("COM_DISARM_PRFLT", "float", 10.0, 0.0, 600.0, "s",
             "Disarm this long after arming on the ground when no takeoff has come (PX4's pre-flight disarm); "
             "0 = never"),
    ParamDef("COM_OF_LOSS_T", "float", 1.0, 0.1, 60.0, "s",
             "Offboard loss timeout: with no SET_ATTITUDE_TARGET for this long in offboard mode, the vehicle "
             "leaves offboard and flies level (as PX4's)"),
    # --- land detector ---
    ParamDef("LND_Z_VEL_MAX", "float", 0.25, 0.01, 10.0, "m/s",
             "Largest vertical speed, either way, for ground contact (widened 2.5x once maybe landed)"),
    ParamDef("LND_ROT_MAX", "float", 0.35, 0.01, 10.0, "rad/s",
             "Largest roll/pitch rate hypot(p, q) for maybe landed"),
    ParamDef("LND_THR_CONTACT", "float", 0.3, 0.0, 1.0, "",
             "Collective thrust over hover at or below which ground contact is possible (any thrust "
             "while landing)"),
    ParamDef("LND_THR_MIN", "float", 0.1, 0.0, 1.0, "",
             "Collective thrust over hover at or below which maybe landed is possible (<= LND_THR_CONTACT)"),
    ParamDef("LND_HGT_MAX", "float", 2.0, 0.0, 1000.0, "m",
             "Largest height above home at which the vehicle may be landed"),
    ParamDef("LND_GC_TIME", "float", 0.3, 0.0, 10.0, "s", "Ground contact held this long before it counts"),
    ParamDef("LND_ML_TIME", "float", 0.3, 0.0, 10.0, "s", "Maybe landed held this long before it counts"),
    ParamDef("LND_LAND_TIME", "float", 0.4, 0.0, 10.0, "s", "Landed held this long before it counts"),
    # --- takeoff and landing ---
    ParamDef("NAV_LAND_SPEED", "float", 0.7, 0.1, 5.0, "m/s", "Descent rate of a landing (vtav gcs land)"),
    ParamDef("NAV_TKO_SPEED", "float", 1.5, 0.1, 5.0, "m/s", "Climb rate of a takeoff (vtav gcs takeoff)"),
    ParamDef("NAV_TKO_HGT", "float", 2.5, 0.5, 1000.0, "m",
             "Height above home of a takeoff that names none (MAV_CMD_NAV_TAKEOFF with a NaN altitude)"),
    ParamDef("NAV_CUT_TIME", "float", 0.5, 0.0, 10.0, "s",
             "Time over which a landing cuts the rotors once ground contact is detected"),
    ParamDef("NAV_HGT_MAX", "float", 120.0, 1.0, 10000.0, "m",
             "Ceiling: the highest height above home a height setpoint or a takeoff may ask for (higher ones are "
             "refused, as are heights at or below the ground under home)"),
    # --- battery ---
    ParamDef("BAT_LOW_THR", "float", 0.15, 0.0, 0.5, "",
             "Low battery: a warning at or below this fraction of the capacity remaining (0.15 = 15 %; 0 = never)"),
    ParamDef("BAT_CRIT_THR", "float", 0.07, 0.0, 0.5, "",
             "Critical battery: the critical action at or below this fraction remaining (<= BAT_LOW_THR; 0 = never)"),
    ParamDef("BAT_CRIT_ACT", "int", 1, 0, 1, "",
             "Critical battery action: 0 = warn only, 1 = land where the vehicle is (needs HGT_HOLD_EN = 1); "
             "arming is refused at the critical level either way"),
)

#: Hover trim implied by the default belief, sqrt(m g / (3 alpha)); CTL_TRIM* defaults are its printed value.
NOMINAL_TRIM_RAD_S = math.sqrt(4.5 * _G / (3 * 0.5))

BY_NAME: dict[str, ParamDef] = {p.name: p for p in PARAMS}

#: Parameters that were declared once and are no more, with the reason; a saved file that names them
#: still loads (the entry is set aside with this reason).
RETIRED: dict[str, str] = {
    "CTL_RATE_HZ": "retired: the control rate is the sensor rate (scenario sensor_rate_hz, --rate)",
}
