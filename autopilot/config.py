"""The autopilot's section of a scenario file (``[autopilot]``): controller, estimator, arming, parameter
overrides, failsafes; validated with errors that name the file, the key and what is accepted."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from protocols.schema import ConfigError, Section, read_section


@dataclass
class AutopilotConfig:
    controller: str = "sac"
    estimator: str = "imu"
    arm: str = "release"  # arm at release; "auto": as soon as the pre-arm checks pass; "manual"
    params: dict = field(default_factory=dict)
    reference_roll_rad: float = 0.0  # the paper's frame
    reference_pitch_rad: float = 0.0
    attitude_failsafe: bool = True
    estimator_failsafe: bool = True
    source: str = "<defaults>"


def parse(data: dict | None, source: str) -> AutopilotConfig:
    from autopilot.params import PARAMS, ParamError, ParamStore

    s = Section(data, source, "autopilot")
    c = AutopilotConfig(source=source)
    c.controller = s.choice("controller", c.controller, ("sac", "pid"))
    c.estimator = s.choice("estimator", c.estimator, ("imu", "truth"))
    c.arm = s.choice("arm", c.arm, ("release", "auto", "manual"))
    r = s.sub("reference")
    c.reference_roll_rad = r.number("roll_rad", 0.0, -0.8, 0.8)
    c.reference_pitch_rad = r.number("pitch_rad", 0.0, -0.8, 0.8)
    r.finish()
    f = s.sub("failsafe")
    c.attitude_failsafe = f.boolean("attitude", c.attitude_failsafe)
    c.estimator_failsafe = f.boolean("estimator", c.estimator_failsafe)
    f.finish()
    s.used.add("params")
    raw = s.data.get("params", {})
    if not isinstance(raw, dict):
        raise ConfigError(source, "autopilot.params", raw, "a table of PARAMETER = value")
    probe = ParamStore(PARAMS)
    names = {d.name for d in PARAMS}
    for k, v in raw.items():
        if k not in names:
            raise ConfigError(source, f"autopilot.params.{k}", v, "a declared parameter (see docs/parameters.md)")
        try:
            probe.set(k, v)
        except ParamError as e:
            raise ConfigError(source, f"autopilot.params.{k}", v, str(e)) from None
    c.params = dict(raw)
    # the scenario keys that choose a parameter's value: one value, whichever way it is written
    for key, pname, value in (("controller", "CTL_TYPE", ("sac", "pid").index(c.controller)),
                              ("estimator", "EST_MODE", ("imu", "truth").index(c.estimator)),
                              ("arm", "COM_AUTO_ARM", 1 if c.arm == "auto" else 0)):
        if pname in raw and raw[pname] != value and key in s.data:
            raise ConfigError(source, f"autopilot.params.{pname}", raw[pname],
                              f"{value} (autopilot.{key} = {getattr(c, key)!r} says so; set one of the two)")
        if pname in raw and key not in s.data:  # the parameter alone chose it
            names = {"controller": ("sac", "pid"), "estimator": ("imu", "truth"), "arm": ("release", "auto")}[key]
            setattr(c, key, names[int(raw[pname])])
        c.params.setdefault(pname, value)
    s.finish()
    return c


def load(path: str | Path) -> AutopilotConfig:
    """Read the ``[autopilot]`` table of a scenario file."""
    return parse(*read_section(path, "autopilot"))
