"""From a checked sweep file to the runs of the campaign: each point's settings written into the scenario, the
result validated by the simulator's and the autopilot's own parsers (a bad key or value refused with the sweep
file, the sweep key and what is accepted), and keyed by a hash of everything resolved."""

from __future__ import annotations

import copy
import hashlib
import json
import math
import tomllib
from dataclasses import asdict, dataclass
from importlib import metadata
from typing import Any

import tomli_w

from autopilot import config as apconfig
from plumbing.scenarios import resolve_scenario
from plumbing.schema import ConfigError
from protocols.kinds import ControllerKind, EstimatorMode, Kinematics
from simulator import config as simconfig
from vtav.sweep.spec import Map, Sweep

MAX_DURATION_S = 1e6


def project_version() -> str:
    """The installed version of the project: part of every run's key (a new version runs its points again)."""
    try:
        return metadata.version("vtav-sitl")
    except metadata.PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class Point:
    """One run of the campaign: all a worker needs (the scenario's text, not its path) and its key."""

    key: str
    map: str
    inputs: dict  # axis key -> value, as the sweep file gave it
    controller: str
    estimator: str
    seed: int
    scenario_name: str
    scenario_text: str
    rate_hz: float | None
    duration_s: float
    kinematics: str | None
    timeout_s: float

    def task(self) -> dict:
        """What a Dask task carries: plain data only."""
        return asdict(self)


def resolve(sweep: Sweep) -> list[Point]:
    """Every run of the sweep (points x controllers x seeds), validated; ConfigError on the first bad one."""
    try:
        path = resolve_scenario(sweep.scenario)
        base = tomllib.loads(path.read_text())
        base.pop("expect", None)  # what the tests expect of a run does not change the run, nor its key
    except (FileNotFoundError, OSError) as e:
        raise ConfigError(sweep.source, "scenario", sweep.scenario, f"a scenario that exists ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(sweep.source, "scenario", sweep.scenario, f"a scenario file of valid TOML ({e})") from None
    maps = {m.name: m for m in sweep.maps}
    version = project_version()
    out = []
    for map_name, inputs in sweep.points():
        out.extend(_runs(sweep, maps[map_name], inputs, base, path.stem, version))
    return out


def _where(sweep: Sweep, m: Map, key: str) -> str:
    """The sweep file's name of a setting: the axis or the set table it came from."""
    if any(a.key == key for a in m.axes):
        return f'maps.{m.name}.axes."{key}"' if m.name else f'axes."{key}"'
    return f'maps.{m.name}.set."{key}"' if key in m.fixed else f'set."{key}"'


def _runs(sweep: Sweep, m: Map, inputs: dict, base: dict, name: str, version: str) -> list[Point]:
    settings = {**sweep.fixed, **m.fixed, **inputs}
    data = copy.deepcopy(base)
    run: dict[str, Any] = {}
    for k, v in settings.items():
        section, _, rest = k.partition(".")
        if section == "run":
            run[rest] = v
        else:
            _put(data, k, list(v) if isinstance(v, tuple) else v, sweep, m)
    label = f"{sweep.source} ({name} with " + ", ".join(f"{k} = {_text(v)}" for k, v in inputs.items()) + ")"
    try:
        sim_cfg = simconfig.parse(data.get("simulator"), label)
        ap_cfg = apconfig.parse(data.get("autopilot"), label)
    except ConfigError as e:
        ekey = _by_id(e.key, data)
        culprit = next((k for k in settings if ekey == k or ekey.startswith(k + ".") or k.startswith(ekey + ".")),
                       None)
        if culprit is None:
            raise ConfigError(sweep.source, "scenario", sweep.scenario, str(e)) from None
        raise ConfigError(sweep.source, _where(sweep, m, culprit), settings[culprit], e.accepted) from None
    rate = run.get("rate_hz")
    if rate is not None:
        try:
            simconfig.set_sensor_rate(copy.deepcopy(sim_cfg), rate)
        except (ConfigError, TypeError) as e:
            raise ConfigError(sweep.source, _where(sweep, m, "run.rate_hz"), rate,
                              getattr(e, "accepted", "a rate in Hz")) from None
        rate = float(rate)
    kin = run.get("kinematics")
    if kin is not None and kin not in Kinematics.names():
        raise ConfigError(sweep.source, _where(sweep, m, "run.kinematics"), kin,
                          "one of " + ", ".join(Kinematics.names()))
    text = tomli_w.dumps(data)
    estimator = EstimatorMode(sweep.estimator or ap_cfg.estimator).value
    out = []
    for c in sweep.controllers:
        duration = run.get("duration_s", sim_cfg.duration_for(ControllerKind(c)))
        if not (isinstance(duration, (int, float)) and not isinstance(duration, bool) and math.isfinite(duration)
                and 0 < duration <= MAX_DURATION_S):
            raise ConfigError(sweep.source, _where(sweep, m, "run.duration_s") if "duration_s" in run else "scenario",
                              duration, f"seconds of flight in (0 .. {MAX_DURATION_S:g}] (the scenario runs until "
                              "stopped: set run.duration_s)")
        for seed in sweep.seeds:
            resolved = {"scenario": text, "controller": c, "estimator": estimator, "seed": seed, "rate_hz": rate,
                        "duration_s": float(duration), "kinematics": kin, "version": version}
            key = hashlib.sha256(json.dumps(resolved, sort_keys=True).encode()).hexdigest()[:32]
            out.append(Point(key, m.name, dict(inputs), c, estimator, seed, name, text, rate, float(duration), kin,
                             sweep.timeout_s))
    return out


def _put(data: dict, key: str, value: Any, sweep: Sweep, m: Map) -> None:
    """Set ``a.b.c`` in the nested tables of a scenario, making the tables that are missing."""
    parts = key.split(".")
    t = data
    for i, p in enumerate(parts[:-1]):
        if isinstance(t, list):  # an array of tables ([[simulator.events]]): the one whose id is p
            nxt = next((x for x in t if isinstance(x, dict) and x.get("id") == p), None)
            if nxt is None:
                ids = [x["id"] for x in t if isinstance(x, dict) and "id" in x]
                raise ConfigError(sweep.source, _where(sweep, m, key), value,
                                  f"the id of one of {'.'.join(parts[:i])} (the scenario's: "
                                  f"{', '.join(ids) if ids else 'none has an id'})")
        else:
            nxt = t.setdefault(p, {})
        if isinstance(nxt, list) and i + 1 == len(parts) - 1:
            raise ConfigError(sweep.source, _where(sweep, m, key), value,
                              f"a key of one of {'.'.join(parts[:i + 1])}, by its id "
                              f"({'.'.join(parts[:i + 1])}.ID.{parts[-1]})")
        if not isinstance(nxt, dict | list):
            raise ConfigError(sweep.source, _where(sweep, m, key), value,
                              f"a key inside a table ({'.'.join(parts[:i + 1])} is a value in the scenario)")
        t = nxt
    t[parts[-1]] = value


def _by_id(key: str, data: dict) -> str:
    """``simulator.events[0].scale`` as a sweep names it when that event has an id: ``simulator.events.fan1.scale``."""
    head, sep, rest = key.partition("[")
    index, close, tail = rest.partition("]")
    t: object = data
    for p in head.split("."):
        t = t.get(p) if isinstance(t, dict) else None
    if not (sep and close and index.isdigit() and isinstance(t, list) and int(index) < len(t)):
        return key
    el = t[int(index)]
    return f"{head}.{el['id']}{tail}" if isinstance(el, dict) and "id" in el else key


def _text(v: Any) -> str:
    return json.dumps(list(v) if isinstance(v, tuple) else v)
