"""The autopilot's section of a scenario file (``[autopilot]``): controller, estimator, arming, parameter
overrides, failsafes; validated with errors that name the file, the key and what is accepted.

Some scenario keys choose the value of a parameter (:data:`SCENARIO_PARAMS`): they are that parameter's
value in the scenario's layer, whichever way the file writes it, and a file that writes both with different
values is refused."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plumbing.schema import ConfigError, Section, read_section
from protocols.kinds import ControllerKind, EstimatorMode


@dataclass
class AutopilotConfig:
    controller: ControllerKind = ControllerKind.SAC
    estimator: EstimatorMode = EstimatorMode.IMU
    arm: str = "release"  # arm at release; "auto": as soon as the pre-arm checks pass; "manual"
    params: dict = field(default_factory=dict)
    reference_roll_rad: float = 0.0  # the paper's frame
    reference_pitch_rad: float = 0.0
    attitude_failsafe: bool = True
    estimator_failsafe: bool = True
    source: str = "<defaults>"


ARM_MODES: tuple[str, ...] = ("release", "auto", "manual")


@dataclass(frozen=True)
class ScenarioParam:
    """A scenario key that chooses a parameter's value.

    ``key`` is dotted under ``[autopilot]``, ``attr`` the :class:`AutopilotConfig` field it fills, ``values``
    maps each value of the key to the parameter's value; a parameter value written alone chooses the first
    key value that maps to it.
    """

    key: str
    attr: str
    param: str
    values: dict[Any, int]

    def key_value(self, param_value: float | int) -> Any:
        """The scenario value a parameter value stands for (the first that maps to it)."""
        return next(k for k, v in self.values.items() if v == int(param_value))


#: The scenario keys that choose a parameter's value (docs/parameters.md has them as a table).
SCENARIO_PARAMS: tuple[ScenarioParam, ...] = (
    ScenarioParam("controller", "controller", "CTL_TYPE", {k: k.code for k in ControllerKind}),
    ScenarioParam("estimator", "estimator", "EST_MODE", {m: m.code for m in EstimatorMode}),
    ScenarioParam("arm", "arm", "COM_AUTO_ARM", {"release": 0, "auto": 1, "manual": 0}),
    ScenarioParam("failsafe.attitude", "attitude_failsafe", "FS_ATT_EN", {False: 0, True: 1}),
    ScenarioParam("failsafe.estimator", "estimator_failsafe", "FS_EST_EN", {False: 0, True: 1}),
)


def toml_text(value: Any) -> str:
    """A scenario value as the file would write it (``"pid"``, ``true``), for messages and docs."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return f'"{value}"' if isinstance(value, str) else repr(value)


def parse(data: dict | None, source: str) -> AutopilotConfig:
    from autopilot.params import PARAMS, ParamError, ParamStore

    s = Section(data, source, "autopilot")
    c = AutopilotConfig(source=source)
    c.controller = ControllerKind(s.choice("controller", c.controller.value, ControllerKind.names()))
    c.estimator = EstimatorMode(s.choice("estimator", c.estimator.value, EstimatorMode.names()))
    c.arm = s.choice("arm", c.arm, ARM_MODES)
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
    tables = {"": s, "failsafe": f}
    for sp in SCENARIO_PARAMS:
        table, _, leaf = sp.key.rpartition(".")
        written = leaf in tables[table].data
        value = sp.values[getattr(c, sp.attr)]
        if sp.param in raw and raw[sp.param] != value and written:
            raise ConfigError(source, f"autopilot.params.{sp.param}", raw[sp.param],
                              f"{value} (autopilot.{sp.key} = {_quoted(getattr(c, sp.attr))} says so; "
                              "set one of the two)")
        if sp.param in raw and not written:  # the parameter alone chose it
            setattr(c, sp.attr, sp.key_value(raw[sp.param]))
        c.params.setdefault(sp.param, value)
    s.finish()
    return c


def _quoted(value: Any) -> str:
    """A key's value in a refusal: a name as Python quotes it (``'pid'``), a boolean as TOML writes it."""
    return toml_text(value) if isinstance(value, bool) else repr(str(value))


def load(path: str | Path) -> AutopilotConfig:
    """Read the ``[autopilot]`` table of a scenario file."""
    return parse(*read_section(path, "autopilot"))
