"""The sweep file (TOML), parsed and checked: what to run and over which axes. Every error is a ConfigError naming
the file, the key, the value and what is accepted; nothing here starts a process.

An axis is a dotted key into the scenario (``simulator.actuators.lag_rad_s``, ``autopilot.params.SAC_GAMMA``)
or a run setting (``run.rate_hz``, ``run.duration_s``, ``run.kinematics``) with a list of values (a vector
such as ``alpha`` is one value), a ``linspace`` or ``logspace`` table, or, with Latin hypercube sampling, a
``range``. Several maps (``[maps.NAME.axes]``) each make their own grid; the file's points are their union.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plumbing.schema import ConfigError
from protocols.kinds import ControllerKind, EstimatorMode

TOP_KEYS = ("scenario", "description", "controllers", "estimator", "seeds", "sampling", "samples", "sample_seed",
            "timeout_s", "set", "axes", "maps")
SAMPLINGS = ("grid", "latin-hypercube")
SECTIONS = ("simulator", "autopilot", "run")
RUN_KEYS = ("rate_hz", "duration_s", "kinematics")
SPACINGS = ("linspace", "logspace")
MAX_POINTS = 1_000_000
DEFAULT_TIMEOUT_S = 600.0


@dataclass(frozen=True)
class Axis:
    """One axis: ``values`` on a grid; ``low``/``high`` (``log``: sampled in log space) for a sampled range."""

    key: str
    values: tuple = ()
    low: float | None = None
    high: float | None = None
    log: bool = False

    def sample(self, u: float) -> Any:
        """The value at ``u`` in [0, 1): a point of the range, or the value of the list that ``u`` falls in."""
        if self.low is None:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        if self.log:
            return math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)


@dataclass(frozen=True)
class Map:
    """A set of axes whose points are made together (their grid, or their sample); ``fixed``: its own settings."""

    name: str
    axes: tuple[Axis, ...]
    fixed: dict = field(default_factory=dict)


@dataclass
class Sweep:
    source: str
    scenario: str  # a scenario name, or the path of its file
    controllers: tuple[str, ...]
    estimator: str | None  # None: the scenario's
    seeds: tuple[int, ...]
    sampling: str
    samples: int
    sample_seed: int
    timeout_s: float
    fixed: dict  # dotted key -> value, for every point
    maps: tuple[Map, ...]
    description: str = ""

    def points(self) -> list[tuple[str, dict]]:
        """(map name, {axis key: value}) of every point, before controllers and seeds multiply them."""
        out = []
        for m in self.maps:
            if self.sampling == "grid":
                for combo in itertools.product(*(a.values for a in m.axes)):
                    out.append((m.name, dict(zip((a.key for a in m.axes), combo, strict=True))))
            else:
                from scipy.stats import qmc

                u = qmc.LatinHypercube(d=len(m.axes), seed=self.sample_seed).random(self.samples)
                for row in u:
                    out.append((m.name, {a.key: a.sample(float(x)) for a, x in zip(m.axes, row, strict=True)}))
        return out


def find(name: str | Path) -> Path:
    """A sweep file: a path, or the name of one shipped with the project (``vtav/sweeps/NAME.toml``)."""
    p = Path(name)
    if p.exists() or p.suffix == ".toml":
        return p
    from importlib import resources

    shipped = Path(str(resources.files("vtav") / "sweeps" / f"{name}.toml"))
    return shipped if shipped.exists() else p


def load(path: str | Path) -> Sweep:
    """Read and check a sweep file (a path or a shipped name); a relative scenario path is taken from the
    sweep file's folder."""
    path = find(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(str(path), "<file>", "", f"a readable sweep file ({e.strerror or e})") from None
    return parse_text(text, str(path), base=path.parent)


def parse_text(text: str, source: str, base: Path | None = None) -> Sweep:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(source, "<file>", "", f"valid TOML ({e})") from None
    return parse(data, source, base)


def parse(data: dict, source: str, base: Path | None = None) -> Sweep:
    def bad(key, value, accepted):
        return ConfigError(source, key, value, accepted)

    for k in data:
        if k not in TOP_KEYS:
            raise bad(k, data[k], "one of the keys " + ", ".join(TOP_KEYS))
    scenario = data.get("scenario")
    if not isinstance(scenario, str) or not scenario:
        raise bad("scenario", scenario, "a scenario name (vtav scenario list) or a .toml file")
    if base is not None and scenario.endswith(".toml") and not Path(scenario).is_absolute():
        scenario = str(base / scenario)
    controllers = data.get("controllers", [c.value for c in ControllerKind])
    names = ControllerKind.names()
    if (not isinstance(controllers, list) or not controllers or any(not isinstance(c, str) or c not in names
                                                                    for c in controllers)
            or len(set(controllers)) != len(controllers)):
        raise bad("controllers", controllers, "a list of distinct controllers out of " + ", ".join(names))
    estimator = data.get("estimator")
    if estimator is not None and estimator not in EstimatorMode.names():
        raise bad("estimator", estimator, "one of " + ", ".join(EstimatorMode.names()))
    seeds = data.get("seeds", [1])
    if (not isinstance(seeds, list) or not seeds or any(not _is_int(s) or not 0 <= s < 2**31 for s in seeds)
            or len(set(seeds)) != len(seeds)):
        raise bad("seeds", seeds, "a list of distinct integers in [0 .. 2^31)")
    sampling = data.get("sampling", "grid")
    if sampling not in SAMPLINGS:
        raise bad("sampling", sampling, "one of " + ", ".join(SAMPLINGS))
    samples = data.get("samples", 0 if sampling == "grid" else None)
    if sampling == "grid" and "samples" in data:
        raise bad("samples", samples, "no samples with sampling = \"grid\" (the grid has them all)")
    if sampling != "grid" and (not _is_int(samples) or not 1 <= samples <= MAX_POINTS):
        raise bad("samples", samples, f"the number of points to sample, an integer in [1 .. {MAX_POINTS}]")
    sample_seed = data.get("sample_seed", 0)
    if not _is_int(sample_seed) or sample_seed < 0:
        raise bad("sample_seed", sample_seed, "an integer >= 0 (the seed of the sampling)")
    timeout = data.get("timeout_s", DEFAULT_TIMEOUT_S)
    if not _is_num(timeout) or not 1.0 <= timeout <= 86400.0:
        raise bad("timeout_s", timeout, "seconds of wall clock per run, in [1 .. 86400]")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise bad("description", description, "a string")
    fixed = _fixed(data.get("set", {}), source, "set")
    if ("axes" in data) == ("maps" in data):
        raise bad("axes", data.get("axes"), "either an [axes] table or [maps.NAME.axes] tables (not both)")
    if "axes" in data:
        maps = (Map("", _axes(data["axes"], source, "axes", sampling)),)
    else:
        maps = _maps(data["maps"], source, sampling)
    for m in maps:
        both = set(fixed) & {a.key for a in m.axes}
        if both:
            k = sorted(both)[0]
            raise bad(f'set."{k}"', fixed[k], "a key that is not also an axis")
    sweep = Sweep(source, scenario, tuple(controllers), estimator, tuple(int(s) for s in seeds), sampling,
                  int(samples), int(sample_seed), float(timeout), fixed, maps, description)
    n = len(sweep.points()) if sampling == "grid" else samples * len(maps)
    if n * len(controllers) * len(seeds) > MAX_POINTS:
        raise bad("axes", n, f"at most {MAX_POINTS} runs (points x controllers x seeds)")
    return sweep


def _maps(raw: Any, source: str, sampling: str) -> tuple[Map, ...]:
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(source, "maps", raw, "tables [maps.NAME] each with an [maps.NAME.axes] table")
    out = []
    for name, t in raw.items():
        if not isinstance(t, dict) or "axes" not in t or any(k not in ("axes", "set") for k in t):
            raise ConfigError(source, f"maps.{name}", t, "a table with an axes table (and optionally a set table)")
        out.append(Map(name, _axes(t["axes"], source, f"maps.{name}.axes", sampling),
                       _fixed(t.get("set", {}), source, f"maps.{name}.set")))
    return tuple(out)


def check_key(key: Any, source: str, where: str, value: Any) -> str:
    """A dotted key of an axis or a setting: under simulator, autopilot or run (run: one of RUN_KEYS)."""
    parts = key.split(".") if isinstance(key, str) else []
    if len(parts) < 2 or parts[0] not in SECTIONS or not all(parts):
        raise ConfigError(source, f'{where}."{key}"', value,
                          "a dotted key under " + ", ".join(SECTIONS) + " (simulator.actuators.lag_rad_s, "
                          "autopilot.params.SAC_GAMMA, run.rate_hz)")
    if parts[0] == "run" and (len(parts) != 2 or parts[1] not in RUN_KEYS):
        raise ConfigError(source, f'{where}."{key}"', value, "a run setting: " +
                          ", ".join(f"run.{k}" for k in RUN_KEYS))
    return key


def _fixed(raw: Any, source: str, where: str) -> dict:
    if not isinstance(raw, dict):
        raise ConfigError(source, where, raw, 'a table of "dotted.key" = value')
    out = {}
    for k, v in raw.items():
        check_key(k, source, where, v)
        if isinstance(v, dict):
            raise ConfigError(source, f'{where}."{k}"', v, "a value (a number, a string, true/false or a vector)")
        out[k] = v
    return out


def _axes(raw: Any, source: str, where: str, sampling: str) -> tuple[Axis, ...]:
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(source, where, raw, 'a table of at least one "dotted.key" = values')
    return tuple(_axis(check_key(k, source, where, v), v, source, f'{where}."{k}"', sampling) for k, v in raw.items())


def _axis(key: str, v: Any, source: str, where: str, sampling: str) -> Axis:
    if isinstance(v, list):
        if not v or len(v) > MAX_POINTS:
            raise ConfigError(source, where, v, "a non-empty list of values")
        for x in v:
            if not (_is_num(x) or isinstance(x, (str, bool)) or (isinstance(x, list) and x and all(map(_is_num, x)))):
                raise ConfigError(source, where, x, "numbers, strings, true/false or vectors of numbers")
        if len({repr(x) for x in v}) != len(v):
            raise ConfigError(source, where, v, "distinct values")
        return Axis(key, tuple(tuple(x) if isinstance(x, list) else x for x in v))
    if not isinstance(v, dict) or len(v) not in (1, 2):
        raise ConfigError(source, where, v, "a list of values, {linspace = [a, b, n]}, {logspace = [a, b, n]} "
                          "or (latin-hypercube) {range = [low, high]}")
    if "range" in v:
        r, log = v["range"], v.get("log", False)
        if sampling == "grid":
            raise ConfigError(source, where, v, 'a list, linspace or logspace (a range needs sampling = '
                              '"latin-hypercube")')
        if (not isinstance(r, list) or len(r) != 2 or not all(map(_is_num, r)) or not r[0] < r[1]
                or not isinstance(log, bool) or set(v) - {"range", "log"} or (log and r[0] <= 0)):
            raise ConfigError(source, where, v, "{range = [low, high]} with low < high, optionally log = true "
                              "(then low > 0)")
        return Axis(key, low=float(r[0]), high=float(r[1]), log=log)
    kind, args = next(iter(v.items())) if len(v) == 1 else (None, None)
    if kind not in SPACINGS or not isinstance(args, list) or len(args) != 3 or not all(map(_is_num, args[:2])) \
            or not _is_int(args[2]) or not 1 <= args[2] <= 100000 or (kind == "logspace" and min(args[:2]) <= 0):
        raise ConfigError(source, where, v, "{linspace = [a, b, n]} or {logspace = [a, b, n]} (a, b > 0), "
                          "n an integer in [1 .. 100000]")
    a, b, n = float(args[0]), float(args[1]), int(args[2])
    if n == 1:
        return Axis(key, (a,))
    if kind == "linspace":
        vals = [a + (b - a) * i / (n - 1) for i in range(n)]
    else:
        la, lb = math.log(a), math.log(b)
        vals = [math.exp(la + (lb - la) * i / (n - 1)) for i in range(n)]
    vals[0], vals[-1] = a, b  # the ends exactly as written
    if len(set(vals)) != n:
        raise ConfigError(source, where, v, "distinct values (a != b when n > 1)")
    return Axis(key, tuple(vals))


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)
