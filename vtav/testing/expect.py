"""The ``[expect]`` table of a scenario file: conditions on the metrics of its runs (``metrics.json``), read and
checked when the scenario is loaded, and judged against a run's metrics.

A condition names a metric (dotted for a nested one: ``gain_max.roll``, ``time_beyond_tilt_s.0.1``) and is
a value (equality), a list of accepted values, or a table of ``min``, ``max``, ``equals``, ``one_of`` and
``absent`` (``"pass"``: a run that did not measure the metric meets it; default ``"fail"``). ``[expect.CONTROLLER]``,
``[expect.ESTIMATOR]`` and ``[expect.CONTROLLER.ESTIMATOR]`` replace the conditions of the same metrics for
those runs, in that order. ``controllers``, ``estimators`` (which runs the scenario's tests make), ``claim``
(the paper's claim a case checks) and ``pass_rate = { min = R }`` (the share of its seeds that must pass) are
keys of their own. Every error is a ConfigError naming the file, the key, the value and what is accepted."""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from typing import Any

from plumbing.schema import ConfigError
from protocols.kinds import ControllerKind, EstimatorMode
from vtav.runner.metrics import METRIC_FIELDS, NESTED

TABLE = "expect"
OUTCOMES = ("settled", "not_settled", "diverged")
#: metrics whose values are text, with the values they can have (None: any text)
TEXT_METRICS = {"outcome": OUTCOMES, "controller": ControllerKind.names(), "estimator": EstimatorMode.names(),
                "scenario": None}
BOOL_METRICS = ("landed",)
COND_KEYS = ("min", "max", "equals", "one_of", "absent")
ABSENT = ("pass", "fail")
#: keys of an [expect] table that are not metrics
OWN_KEYS = ("controllers", "estimators", "claim", "pass_rate")


@dataclass(frozen=True)
class Condition:
    """One metric's condition; ``where`` is its key in the file (``expect.pid.outcome``)."""

    metric: str
    where: str
    low: float | None = None
    high: float | None = None
    one_of: tuple | None = None
    absent_passes: bool = False

    def text(self) -> str:
        """What is expected, as a reader would write it: ``settling_time_s <= 10``."""
        parts = []
        if self.one_of is not None:
            parts.append(f"= {_show(self.one_of[0])}" if len(self.one_of) == 1
                         else "in [" + ", ".join(_show(v) for v in self.one_of) + "]")
        if self.low is not None and self.high is not None:
            parts.append(f"in [{self.low:g}, {self.high:g}]")
        elif self.low is not None:
            parts.append(f">= {self.low:g}")
        elif self.high is not None:
            parts.append(f"<= {self.high:g}")
        return f"{self.metric} {' and '.join(parts)}" + (" (or not measured)" if self.absent_passes else "")

    def unmet(self, metrics: dict) -> str | None:
        """None when ``metrics`` (a flat or nested metrics dict) meets the condition, else what was measured."""
        v = measured(metrics, self.metric)
        if v is None:
            return None if self.absent_passes else f"{self.text()}: not measured"
        ok = True
        if self.one_of is not None:
            ok = any(_same(v, w) for w in self.one_of)
        if ok and self.low is not None:
            ok = isinstance(v, (int, float)) and v >= self.low
        if ok and self.high is not None:
            ok = isinstance(v, (int, float)) and v <= self.high
        return None if ok else f"{self.text()}: measured {_show(v)}"


@dataclass(frozen=True)
class Case:
    """What one controller with one estimator is expected to do."""

    controller: str
    estimator: str
    conditions: tuple[Condition, ...]
    claim: str = ""
    pass_rate: float | None = None  # the share of the runs (seeds) that must meet the conditions; None: all

    def unmet(self, metrics: dict) -> list[str]:
        return [u for c in self.conditions if (u := c.unmet(metrics)) is not None]


@dataclass(frozen=True)
class Expectations:
    source: str
    cases: tuple[Case, ...] = field(default_factory=tuple)


def measured(metrics: dict, name: str) -> Any:
    """A metric by its dotted name from a flat row (``gain_max.roll`` as a key) or from ``metrics.json``."""
    if name in metrics:
        return metrics[name]
    top, _, sub = name.partition(".")
    v = metrics.get(top)
    return v.get(sub) if isinstance(v, dict) else None


def _same(a: Any, b: Any) -> bool:
    """Equality where true is not 1 and false is not 0."""
    return a is b if isinstance(a, bool) or isinstance(b, bool) else a == b


def _show(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return repr(v) if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else str(v)


def _key(where: str, k: str) -> str:
    return f'{where}."{k}"' if "." in k else f"{where}.{k}"


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _accepted_value(metric: str) -> str:
    if metric in TEXT_METRICS:
        vals = TEXT_METRICS[metric]
        return "text" if vals is None else "one of " + ", ".join(repr(v) for v in vals)
    return "true or false" if metric in BOOL_METRICS else "a finite number"


def _value(source: str, where: str, metric: str, v: Any) -> Any:
    """One accepted value of ``metric`` (equality), checked against the metric's kind."""
    if metric in TEXT_METRICS:
        vals = TEXT_METRICS[metric]
        ok = isinstance(v, str) and (vals is None or v in vals)
    elif metric in BOOL_METRICS:
        ok = isinstance(v, bool)
    else:
        ok = _number(v)
    if not ok:
        raise ConfigError(source, where, v, _accepted_value(metric))
    return v


def condition(source: str, where: str, metric: str, v: Any) -> Condition:
    """The condition written as ``v`` for ``metric`` at ``where``."""
    if isinstance(v, list):
        if not v:
            raise ConfigError(source, where, v, f"a non-empty list of accepted values ({_accepted_value(metric)})")
        return Condition(metric, where, one_of=tuple(_value(source, where, metric, x) for x in v))
    if not isinstance(v, dict):
        return Condition(metric, where, one_of=(_value(source, where, metric, v),))
    for k in v:
        if k not in COND_KEYS:
            close = difflib.get_close_matches(k, COND_KEYS, n=1)
            raise ConfigError(source, _key(where, k), v[k], (f"did you mean {close[0]!r}? " if close else "")
                              + "the keys of a condition: " + ", ".join(COND_KEYS))
    if not any(k in v for k in ("min", "max", "equals", "one_of")):
        raise ConfigError(source, where, v, "a condition with min, max, equals or one_of")
    numeric = metric not in TEXT_METRICS and metric not in BOOL_METRICS
    bounds = {}
    for k in ("min", "max"):
        if k in v:
            if not numeric:
                raise ConfigError(source, _key(where, k), v[k], f"no bound on {metric} ({_accepted_value(metric)}): "
                                  "equals or one_of")
            if not _number(v[k]):
                raise ConfigError(source, _key(where, k), v[k], "a finite number")
            bounds[k] = float(v[k])
    if "min" in bounds and "max" in bounds and bounds["min"] > bounds["max"]:
        raise ConfigError(source, _key(where, "max"), v["max"], f"a number at least min ({v['min']})")
    one_of = None
    if "equals" in v and "one_of" in v:
        raise ConfigError(source, _key(where, "one_of"), v["one_of"], "equals or one_of, not both")
    if "equals" in v:
        one_of = (_value(source, _key(where, "equals"), metric, v["equals"]),)
    if "one_of" in v:
        one_of = condition(source, _key(where, "one_of"), metric, v["one_of"]).one_of \
            if isinstance(v["one_of"], list) else None
        if one_of is None:
            raise ConfigError(source, _key(where, "one_of"), v["one_of"],
                              f"a non-empty list of accepted values ({_accepted_value(metric)})")
    absent = v.get("absent", "fail")
    if absent not in ABSENT:
        raise ConfigError(source, _key(where, "absent"), absent,
                          "'pass' (a run that did not measure it meets the condition) or 'fail' (the default)")
    return Condition(metric, where, bounds.get("min"), bounds.get("max"), one_of, absent == "pass")


def _level(source: str, where: str, data: Any, subs: tuple[str, ...]) -> tuple[dict, dict, dict]:
    """One [expect...] table: its conditions (metric -> Condition), its own keys, and its sub-tables (name ->
    data) of the names in ``subs``."""
    if not isinstance(data, dict):
        raise ConfigError(source, where, data, "a table of conditions on the run's metrics")
    conds: dict[str, Condition] = {}
    own: dict[str, Any] = {}
    tables: dict[str, Any] = {}
    for k, v in data.items():
        if k in OWN_KEYS:
            own[k] = v
        elif k in subs:
            tables[k] = v
        else:
            for metric, cv in _metrics(source, where, k, v, subs):
                conds[metric] = condition(source, _key(where, metric), metric, cv)
    return conds, own, tables


def _metrics(source: str, where: str, k: str, v: Any, subs: tuple[str, ...]) -> list[tuple[str, Any]]:
    """``(metric, condition)`` of a key: a metric's name, or a nested metric written as a table of its keys
    (``gain_max.roll = { max = 300 }`` unquoted is ``gain_max = { roll = { max = 300 } }`` in TOML)."""
    if k in METRIC_FIELDS:
        return [(k, v)]
    if k in NESTED and isinstance(v, dict) and v and all(s in NESTED[k] for s in v):
        return [(f"{k}.{s}", sv) for s, sv in v.items()]
    known = list(METRIC_FIELDS) + list(OWN_KEYS) + list(subs)
    close = difflib.get_close_matches(k, known, n=1)
    if k in NESTED:
        close = [f"{k}.{NESTED[k][0]}"]
    hint = f"did you mean {close[0]!r}? " if close else ""
    raise ConfigError(source, _key(where, k), v, f"{hint}a metric of metrics.json (dotted for a nested one, quoted: "
                      f'"gain_max.roll"): {", ".join(METRIC_FIELDS)}; or one of {", ".join(OWN_KEYS)}; '
                      f"or a table per controller ({', '.join(ControllerKind.names())}) or estimator "
                      f"({', '.join(EstimatorMode.names())})")


def _names(source: str, where: str, v: Any, names: tuple[str, ...]) -> tuple[str, ...]:
    if not (isinstance(v, list) and v and all(x in names for x in v) and len(set(v)) == len(v)):
        raise ConfigError(source, where, v, "a non-empty list of distinct names out of " + ", ".join(names))
    return tuple(v)


def _own(source: str, where: str, own: dict, claim: str, rate: float | None) -> tuple[str, float | None]:
    """The claim and the pass rate of a level, over those it inherits."""
    if "claim" in own:
        if not isinstance(own["claim"], str) or not own["claim"].strip():
            raise ConfigError(source, f"{where}.claim", own["claim"], "text: the claim the case checks")
        claim = own["claim"].strip()
    if "pass_rate" in own:
        v = own["pass_rate"]
        if not (isinstance(v, dict) and set(v) == {"min"} and _number(v["min"]) and 0 < v["min"] <= 1):
            raise ConfigError(source, f"{where}.pass_rate", v, "{ min = R }, R in (0 .. 1]: the share of the seeds "
                              "that must meet the conditions")
        rate = float(v["min"])
    return claim, rate


def parse(data: Any, source: str, *, controller: str, estimator: str,
          durations: dict[str, float]) -> Expectations | None:
    """The ``[expect]`` table (None when the file has none). ``controller``/``estimator``: the scenario's own;
    ``durations``: its flight time per controller (0 or less: until stopped, which an [expect] cannot judge)."""
    if data is None:
        return None
    controllers, estimators = ControllerKind.names(), EstimatorMode.names()
    conds, own, tables = _level(source, TABLE, data, controllers + estimators)
    for k in ("controllers", "estimators"):
        if k in own and not isinstance(own[k], list):
            raise ConfigError(source, f"{TABLE}.{k}", own[k], "a list of names")
    run_c = _names(source, f"{TABLE}.controllers", own["controllers"], controllers) if "controllers" in own else \
        tuple(c for c in controllers if c == controller or c in tables)
    sub: dict[str, tuple] = {}
    for name, t in tables.items():
        sub_names = estimators if name in controllers else ()
        sub[name] = _level(source, f"{TABLE}.{name}", t, sub_names)
        for k in ("controllers", "estimators"):
            if k in sub[name][1]:
                raise ConfigError(source, f"{TABLE}.{name}.{k}", sub[name][1][k], f"{k} only in [{TABLE}] itself")
    named_e = {e for e in estimators if e in tables} | {e for c in controllers if c in sub for e in sub[c][2]}
    run_e = _names(source, f"{TABLE}.estimators", own["estimators"], estimators) if "estimators" in own else \
        tuple(e for e in estimators if e == estimator or e in named_e)
    for name in tables:
        if name not in (run_c if name in controllers else run_e):
            raise ConfigError(source, f"{TABLE}.{name}", tables[name],
                              f"a table of a controller or estimator the tests run ({', '.join(run_c + run_e)}; "
                              f"set {TABLE}.controllers / {TABLE}.estimators)")
    for c in run_c:
        if not durations.get(c, 0) > 0 or not math.isfinite(durations[c]):
            raise ConfigError(source, TABLE, "{...}", f"an [{TABLE}] only in a scenario with a finite duration_s for "
                              f"each controller it runs ({c} flies until stopped here: set simulator.duration_s)")
    claim0, rate0 = _own(source, TABLE, own, "", None)
    cases = []
    for c in run_c:
        for e in run_e:
            merged, claim, rate = dict(conds), claim0, rate0
            for name, where in ((e, f"{TABLE}.{e}"), (c, f"{TABLE}.{c}")):
                if name in sub:
                    merged.update(sub[name][0])
                    claim, rate = _own(source, where, sub[name][1], claim, rate)
            if c in sub and e in sub[c][2]:
                lc, lo, _ = _level(source, f"{TABLE}.{c}.{e}", sub[c][2][e], ())
                for k in ("controllers", "estimators"):
                    if k in lo:
                        raise ConfigError(source, f"{TABLE}.{c}.{e}.{k}", lo[k], f"{k} only in [{TABLE}] itself")
                merged.update(lc)
                claim, rate = _own(source, f"{TABLE}.{c}.{e}", lo, claim, rate)
            if not merged:
                raise ConfigError(source, f"{TABLE}.{c}", {}, f"at least one condition for {c} with {e}")
            cases.append(Case(c, e, tuple(merged.values()), claim, rate))
    return Expectations(source, tuple(cases))
