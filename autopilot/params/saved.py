"""Saved parameters: what an operator changed, over the scenario's values, as PX4 keeps airframe defaults
and saved parameters apart.

The values in force at start come in layers, each over the one before:

1. the declared defaults (:data:`~autopilot.params.table.PARAMS`);
2. the scenario's ``[autopilot.params]`` (and the scenario keys that are parameters:
   :data:`autopilot.config.SCENARIO_PARAMS`, ``controller`` for ``CTL_TYPE`` and the like);
3. the saved operator changes (this module's file);
4. the session's ``--param NAME=VALUE`` and ``VTAV_PARAMS``, never saved.

The file holds only operator changes, ``{"format": "vtav-param-changes/1", "changes": {NAME: value}}``,
written atomically off the control loop. A file of the earlier whole-table form (a flat ``{NAME: value}``
of every parameter) is read once as the operator changes of every value that differs from today's
declared default. A saved entry that is unknown (a retired parameter), out of range or that does not bind
with the rest is set aside, never silently dropped: it is kept with its reason in ``<file>.rejected``
(a JSON list of records), and the autopilot starts on the rest. A file that cannot be read as a whole is
moved aside the same way.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.params.store import ParamError, ParamStore, check_value
from autopilot.params.table import BY_NAME, PARAMS, RETIRED
from plumbing.files import write_atomic

FORMAT = "vtav-param-changes/1"


@dataclass
class Rejected:
    """A saved entry (or a whole file, ``name`` None) that was set aside, and why."""

    name: str | None
    value: Any
    reason: str

    def text(self) -> str:
        if self.name is None:
            return f"saved parameter file set aside: {self.reason}"
        return f"saved parameter {self.name} = {self.value!r} set aside: {self.reason}"


@dataclass
class StartValues:
    """The values to start with, the operator changes they include, and what was set aside."""

    values: dict[str, float | int]
    base: dict[str, float | int]
    changes: dict[str, float | int]
    rejected: list[Rejected] = field(default_factory=list)
    converted: bool = False  # the file was of the earlier whole-table form


def rejected_path(path: Path) -> Path:
    return path.with_name(path.name + ".rejected")


def set_aside(path: Path, rejected: list[Rejected]) -> Path:
    """Append the records of ``rejected`` to ``<path>.rejected``; returns that file."""
    out = rejected_path(path)
    records: list = []
    if out.exists():
        try:
            records = json.loads(out.read_text(encoding="utf-8"))
            if not isinstance(records, list):
                records = [{"unreadable earlier records": records}]
        except (OSError, json.JSONDecodeError) as e:
            records = [{"unreadable earlier records": str(e)}]
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    for r in rejected:
        rec = {"time": stamp, "source": str(path), "reason": r.reason}
        if r.name is None:
            rec["file"] = r.value  # the text of the file, when it could be read
        else:
            rec["name"], rec["value"] = r.name, r.value
        records.append(rec)
    write_atomic(out, json.dumps(records, indent=1, default=repr) + "\n")
    return out


def read_saved(path: Path) -> tuple[dict[str, Any], bool, Rejected | None]:
    """``(entries, converted, whole_file_rejection)`` of a saved file (entries unchecked)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        return {}, False, Rejected(None, None, f"cannot be read ({e})")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        return {}, False, Rejected(None, text, f"not valid JSON ({e}); accepted: "
                                   f'{{"format": "{FORMAT}", "changes": {{"NAME": value}}}}')
    if isinstance(data, dict) and data.get("format") == FORMAT:
        changes = data.get("changes")
        if not isinstance(changes, dict):
            return {}, False, Rejected(None, text, f"'changes' is a {type(changes).__name__}; accepted: an "
                                       "object {\"NAME\": value}")
        return dict(changes), False, None
    if isinstance(data, dict) and "format" not in data:  # the earlier whole-table form
        out = {}
        for name, value in data.items():
            d = BY_NAME.get(name)
            if d is not None and not isinstance(value, bool) and value == d.default:
                continue  # not a change
            out[name] = value
        return out, True, None
    what = f"format {data.get('format')!r}" if isinstance(data, dict) else f"a JSON {type(data).__name__}"
    return {}, False, Rejected(None, text, f"{what} is not accepted; accepted: "
                               f'{{"format": "{FORMAT}", "changes": {{"NAME": value}}}}')


def start_values(scenario: Mapping[str, Any], saved_path: Path | None, session: Mapping[str, Any],
                 check: Callable[[dict], None]) -> StartValues:
    """Assemble the values to start with (layers in the module docstring) and check them as a whole.

    ``scenario`` and ``session`` are name -> value (checked here; a bad one raises :class:`ParamError`);
    ``check(values)`` raises (a ``ValueError``) when a complete set of values does not bind. The scenario
    with the session must bind (else :class:`ParamError`: the start is refused); each saved entry is taken
    in file order if it binds with what was taken before it, and set aside with the reason if not.
    """
    base = {p.name: p.default for p in PARAMS}
    probe = ParamStore()
    sess: dict[str, float | int] = {}
    for layer, where, into in ((scenario, "the scenario", base), (session, "--param / VTAV_PARAMS", sess)):
        for name, value in layer.items():
            try:
                into[name] = check_value(probe.definition(name), value)  # unknown: close matches named
            except ParamError as e:
                raise ParamError(f"{where}: {e}") from None
    try:
        check({**base, **sess})
    except ValueError as e:
        raise ParamError(f"the scenario's parameters with the session's do not bind: {e}") from None
    out = StartValues(values={**base, **sess}, base=dict(base), changes={})
    if saved_path is None or not saved_path.exists():
        return out
    entries, out.converted, whole = read_saved(saved_path)
    if whole is not None:
        out.rejected.append(whole)
        return out
    taken: dict[str, float | int] = {}
    for name, value in entries.items():
        if not isinstance(name, str) or name not in BY_NAME:
            reason = RETIRED.get(name, f"unknown parameter {name!r} (not declared today)")
            out.rejected.append(Rejected(str(name), value, reason))
            continue
        try:
            v = check_value(BY_NAME[name], value)
            check({**base, **taken, name: v, **sess})
        except ValueError as e:  # ParamError and BindError are ValueErrors
            out.rejected.append(Rejected(name, value, str(e)))
            continue
        if v != base[name]:
            taken[name] = v
    out.changes = taken
    out.values = {**base, **taken, **sess}
    return out


def changes_text(changes: Mapping[str, Any]) -> str:
    ordered = {p.name: changes[p.name] for p in PARAMS if p.name in changes}
    return json.dumps({"format": FORMAT, "changes": ordered}, indent=1) + "\n"


class ParamSaver:
    """Keeps the operator changes and writes them when one arrives, on its own thread: the control loop
    never waits for the disk.

    Every change the store makes after start is an operator change (only commands change it then):
    ``attach(store)`` subscribes to them. A change back to the scenario's value is no change.
    """

    def __init__(self, path: Path | None, start: StartValues, say=print) -> None:
        self.path, self.say = path, say
        self.base = dict(start.base)
        self.changes = dict(start.changes)
        self.saves = 0
        self.errors = 0
        self._lock = threading.Lock()
        self._dirty = threading.Event()
        self._stop = False
        self._thread = None
        if path is not None and (start.converted or start.rejected):
            self._dirty.set()  # rewrite in today's form, without what was set aside
        if path is not None:
            self._thread = threading.Thread(target=self._run, name="param-saver", daemon=True)
            self._thread.start()

    def attach(self, store) -> None:
        store.subscribe(self.on_change)

    def on_change(self, name: str, old, new) -> None:  # in the thread that changed it (the loop's)
        with self._lock:
            if new == self.base.get(name):
                self.changes.pop(name, None)
            else:
                self.changes[name] = new
        self._dirty.set()

    def save(self) -> None:
        if self.path is None:
            return
        with self._lock:
            text = changes_text(self.changes)
        try:
            write_atomic(self.path, text)
            self.saves += 1
        except OSError as e:
            self.errors += 1
            self.say(f"parameters not saved to {self.path}: {e} (the values stay in force)")

    def _run(self) -> None:
        while not self._stop:
            if self._dirty.wait(0.5):
                self._dirty.clear()
                self.save()

    def close(self) -> None:
        self._stop = True
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self._dirty.is_set():
            self._dirty.clear()
            self.save()
