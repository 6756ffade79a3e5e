"""A run's folder read for the viewers: its column logs mapped onto the Scene's sample names (the one place where
the logs' columns meet the telemetry names), put on the simulated clock, and its events gathered.

A run is a folder with ``autopilot.parquet/`` or ``simulator.parquet/`` (protocols/columnlog.py): the ``--out`` of
``vtav scenario run``, a ``vtav sitl`` ``--log-dir``, one run of a sweep's kept logs (``DIR/logs/KEY/``, which holds
it in ``run/``: a folder holding one run names it), each side of ``vtav scenario compare --out DIR`` (``DIR/sac``,
``DIR/pid``). One of its logs (``RUN/NAME.parquet``) names the run too.

The clock: the autopilot's log has ``time_usec`` (the sensor sample's time, the simulated clock) and ``t_s`` (from
release); the simulator's has ``t_s`` alone, so its rows are put at ``release + t_s`` with the release's
``time_usec`` taken from the autopilot's log (without one: from the simulator's hold, whose first row is the
first step). Events come from the logs' state columns (arming, flight mode, failsafe, the law, the battery's
level, the phase, the bound of K), the processes' output (``autopilot.log``, ``simulator.log``: their lines, at
the run time they name), the commands the autopilot applied (``autopilot.json``) and the faults the simulator
started and ended (``simulator.json``).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from protocols.columnlog import SUFFIX, log_dir, read_log, read_schema

PROCESSES = ("autopilot", "simulator")
#: The autopilot log's columns that the Scene knows by another name (telemetry's); the others keep theirs.
AUTOPILOT_NAMES = {"est_roll_rad": "roll_rad", "est_pitch_rad": "pitch_rad", "est_yaw_rad": "yaw_rad",
                   "est_p_rad_s": "p_rad_s", "est_q_rad_s": "q_rad_s", "ref_roll_rad": "ctl_ref_roll_rad",
                   "ref_pitch_rad": "ctl_ref_pitch_rad", "ya_roll": "y_a_roll", "ya_pitch": "y_a_pitch"}
#: The simulator log's columns as the Scene's truth (gcs.view.scene.TRUTH_FIELDS); the others as truth_<name>.
SIMULATOR_NAMES = {"t_s": "t_s", "phase": "phase", "faults": "faults", "roll_rad": "truth_roll_rad",
                   "pitch_rad": "truth_pitch_rad", "yaw_rad": "truth_yaw_rad", "x_m": "truth_x_m",
                   "y_m": "truth_y_m", "z_m": "truth_z_m", "tilt1_rad": "truth_tilt1_rad",
                   "tilt2_rad": "truth_tilt2_rad",
                   **{f"rotor{i}_rad_s": f"truth_rotor{i}_rad_s" for i in range(3)}}
#: Columns whose changes are events (autopilot log): the column, the event's kind.
CHANGE_EVENTS = (("armed", "arming"), ("flight_mode", "mode"), ("failsafe", "failsafe"), ("controller", "controller"),
                 ("battery_level", "battery"), ("phase", "phase"), ("k_bound", "k_bound"))
#: At most this many events of one column's changes (a column that changes at every step is no event).
MAX_CHANGES = 500
_T_IN_LINE = re.compile(r"\bt=(-?\d+(?:\.\d+)?) s\b")
_STEP_IN_LINE = re.compile(r"\bstep (\d+)\b")
_WARNING_LINE = re.compile(r"refused|failed|warning|lost|not started|stopped|diverged|beyond", re.IGNORECASE)


def line_severity(text: str) -> str:
    """A process's output line as a text event's severity: critical for a failsafe entered, warning for
    refusals, failures and losses, info otherwise."""
    if re.search(r"failsafe.*entered", text, re.IGNORECASE):
        return "critical"
    return "warning" if _WARNING_LINE.search(text) else "info"


class NotARun(FileNotFoundError):
    """A path that is no run (or no such path); the message says what is there and what is accepted."""


@dataclass
class RunLog:
    """One run read: its name, folder, logs as the Scene's samples (columns), raw logs and events."""

    name: str
    folder: Path
    frames: dict[str, dict[str, np.ndarray | list]] = field(default_factory=dict)  # process -> Scene columns
    raw: dict[str, Any] = field(default_factory=dict)  # process -> DataFrame of the log as written (float64)
    labelled: dict[str, Any] = field(default_factory=dict)  # process -> DataFrame with labels (as sealed)
    time_usec: dict[str, np.ndarray] = field(default_factory=dict)  # process -> each row's simulated clock
    events: list[dict] = field(default_factory=list)  # autopilot events, Scene.event's shape
    sim_events: list[dict] = field(default_factory=list)  # simulator fault events, Scene.sim_event's shape
    release_usec: float | None = None

    @property
    def rows(self) -> dict[str, int]:
        return {p: len(df) for p, df in self.raw.items()}


def _is_log(d: Path) -> bool:
    return d.is_dir() and (d / "_columns.json").exists()


def find_run(path: str | Path) -> Path:
    """The run's folder that ``path`` names (a run's folder, one of its logs, a log's stem), or NotARun saying
    what is there: no such path, a folder of runs (naming some), a folder without logs."""
    try:
        return _find_run(Path(path))
    except (OSError, ValueError) as e:  # a name the system refuses: too long, a NUL in it, no permission
        if isinstance(e, NotARun):
            raise
        raise NotARun(f"{shown(path)}: not a path to a run ({getattr(e, 'strerror', None) or e}); accepted: a "
                      "run's folder or one of its logs, RUN/NAME.parquet") from None


def shown(path: str | Path, limit: int = 80) -> str:
    """A path as a message shows it: as typed if printable, else quoted; a long one cut."""
    text = str(path)
    text = text if text.isprintable() and text.strip() == text and text else repr(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _find_run(p: Path) -> Path:
    one = log_dir(p) if p.name else p
    if _is_log(one):
        return one.parent
    if not p.exists():
        raise NotARun(f"{shown(p)}: no such run folder or log; accepted: a run's folder (with autopilot.parquet/ or "
                      f"simulator.parquet/) or one of its logs, RUN/NAME.parquet")
    if not p.is_dir():
        raise NotARun(f"{shown(p)}: not a run's folder or log; accepted: a run's folder (with autopilot.parquet/ or "
                      f"simulator.parquet/) or one of its logs, RUN/NAME.parquet")
    if any(_is_log(p / f"{proc}{SUFFIX}") for proc in PROCESSES):
        return p
    inner = sorted({d.parent.relative_to(p).as_posix() for proc in PROCESSES
                    for d in p.glob(f"*/{proc}{SUFFIX}") if _is_log(d)}
                   | {d.parent.relative_to(p).as_posix() for proc in PROCESSES
                      for d in p.glob(f"*/*/{proc}{SUFFIX}") if _is_log(d)})
    if len(inner) == 1 and "/" not in inner[0]:  # a sweep's kept run: DIR/logs/KEY/run/
        return p / inner[0]
    if inner:
        more = f" and {len(inner) - 4} more" if len(inner) > 4 else ""
        raise NotARun(f"{shown(p)}: a folder of runs, not a run; give one of them: "
                      f"{', '.join(str(p / i) for i in inner[:4])}{more}")
    raise NotARun(f"{shown(p)}: no run's logs here (no autopilot.parquet/ or simulator.parquet/); accepted: the "
                  "--out of `vtav scenario run`, a `vtav sitl` --log-dir, a sweep's kept run (DIR/logs/KEY)")


def run_name(folder: Path, taken: set[str] | None = None) -> str:
    """A vehicle id for the run (the Scene's entity root): its folder's name made of letters, digits, ``_``
    and ``-`` (at most 32), numbered when ``taken`` has it already."""
    folder = folder.resolve()
    named = folder.parent if folder.name == "run" and folder.parent.name else folder  # a sweep's KEY/run
    base = re.sub(r"[^A-Za-z0-9_-]+", "-", named.name).strip("-")[:28] or "run"
    name, i = base, 2
    while taken is not None and name in taken:
        name, i = f"{base}-{i}", i + 1
    if taken is not None:
        taken.add(name)
    return name


def _labels(series) -> list:
    """A labelled column as Python values (None for a missing one)."""
    return [None if (isinstance(v, float) and math.isnan(v)) else v for v in series.astype(object).tolist()]


def _fault_names(bits: np.ndarray, names: tuple[str, ...] | None) -> list:
    """The ``faults`` column (bit i: fault i active) as the active faults' names (``none``: no fault)."""
    out: dict[int, str] = {}
    result = []
    for b in bits.tolist():
        if b is None or (isinstance(b, float) and math.isnan(b)):
            result.append(None)
            continue
        b = int(b)
        if b not in out:
            out[b] = ", ".join(names[i] if names and i < len(names) else f"fault{i}"
                               for i in range(64) if b >> i & 1) or "none"
        result.append(out[b])
    return result


def load(path: str | Path, name: str | None = None, say=None) -> RunLog:
    """Read the run that ``path`` names (NotARun if none); ``say`` is told what is read (progress)."""
    folder = find_run(path)
    run = RunLog(name or run_name(folder), folder)
    for proc in PROCESSES:
        d = folder / f"{proc}{SUFFIX}"
        if not _is_log(d):
            continue
        if say:
            say(f"reading {d} ...")
        try:
            raw, labelled = read_log(d), read_log(d, labels=True)
        except (OSError, ValueError) as e:
            raise NotARun(f"{d}: not a readable column log ({e})") from None
        n = min(len(raw), len(labelled))  # a log still being written grew between the two reads: its first n rows
        run.raw[proc] = raw.iloc[:n].reset_index(drop=True)
        run.labelled[proc] = labelled.iloc[:n].reset_index(drop=True)
        if say:
            grows = " (still being written: the rows so far)" if len(raw) != len(labelled) else ""
            say(f"  {n} rows, {len(raw.columns)} columns{grows}")
    for proc, need in (("autopilot", ("time_usec", "t_s")), ("simulator", ("t_s",))):
        missing = [c for c in need if proc in run.raw and c not in run.raw[proc].columns]
        if missing:
            raise NotARun(f"{folder / (proc + SUFFIX)}: not a log of the {proc} (no {', '.join(missing)} column)")
        if proc in run.raw:
            run.time_usec[proc] = np.zeros(0)
    ap, sim = run.raw.get("autopilot"), run.raw.get("simulator")
    if ap is not None and len(ap):
        usec, t_s = ap["time_usec"].to_numpy(float), ap["t_s"].to_numpy(float)
        after = np.isfinite(usec) & np.isfinite(t_s) & (t_s >= 0)
        if after.any():
            run.release_usec = float(np.median(usec[after] - t_s[after] * 1e6))
        run.time_usec["autopilot"] = usec
    if sim is not None and len(sim):
        t_s = sim["t_s"].to_numpy(float)
        if run.release_usec is None:
            ok = np.flatnonzero(np.isfinite(t_s))
            dt = float(np.median(np.diff(t_s[ok]))) if len(ok) > 1 else 0.0
            run.release_usec = (-float(t_s[ok[0]]) + dt) * 1e6 if len(ok) else 0.0
        run.time_usec["simulator"] = np.round(run.release_usec + t_s * 1e6)
    _frames(run)
    _events(run)
    return run


def _frames(run: RunLog) -> None:
    """The logs as the Scene's columns (the truth from the simulator's log where there is one)."""
    for proc, df in run.labelled.items():
        names = AUTOPILOT_NAMES if proc == "autopilot" else SIMULATOR_NAMES
        frame: dict[str, np.ndarray | list] = {"time_usec": run.time_usec[proc]}
        schema = read_schema(run.folder / f"{proc}{SUFFIX}")
        for col in df.columns:
            if col == "time_usec":
                continue
            key = names.get(col, col) if proc == "autopilot" else names.get(col, f"truth_{col}")
            if proc == "autopilot" and "simulator" in run.labelled and (key.startswith("truth_") or key == "phase"):
                continue  # the simulator's log has the truth and the phase itself
            s = df[col]
            if col == "faults":
                frame[key] = _fault_names(s.to_numpy(), schema.get(col).bits if col in schema else None)
            elif s.dtype.kind in "fiu":
                frame[key] = s.to_numpy(dtype=float, na_value=np.nan)
            else:
                frame[key] = _labels(s)
        run.frames[proc] = frame


def _at(run: RunLog, t_s: float | None, default: float) -> float:
    if t_s is None or t_s < 0 or run.release_usec is None:
        return default
    return run.release_usec + t_s * 1e6


def _events(run: RunLog) -> None:
    ap = run.frames.get("autopilot")
    first = last = 0.0
    clocks = [u[np.isfinite(u)] for u in run.time_usec.values() if np.isfinite(u).any()]
    if clocks:
        first, last = min(float(c[0]) for c in clocks), max(float(c[-1]) for c in clocks)
    for frame in (ap, run.frames.get("simulator")):
        if frame is None:
            continue
        usec = frame["time_usec"]
        t_all = frame.get("t_s")
        for col, kind in CHANGE_EVENTS:  # the phase from one log only (_frames)
            if col in frame:
                run.events.extend(_changes(frame[col], usec, t_all, kind)[:MAX_CHANGES])
    for proc in PROCESSES:
        run.events.extend(_output_lines(run, proc, first, last))
    try:
        res = json.loads((run.folder / "autopilot.json").read_text())
    except (OSError, ValueError):
        res = {}
    for c in res.get("commands") or []:
        if not isinstance(c, list) or len(c) < 5:
            continue
        t_s, source, kind, args, result = c[:5]
        t = t_s if isinstance(t_s, int | float) else None
        words = " ".join(f"{k}={v}" for k, v in args.items()) if isinstance(args, dict) else str(args or "")
        run.events.append({"kind": "text", "severity": "info" if result == "ok" else "warning",
                           "text": f"command {kind}{' ' + words if words else ''} from {source}: {result}",
                           "t_s": t if t is not None else -1.0, "time_usec": _at(run, t, first)})
    try:
        faults = json.loads((run.folder / "simulator.json").read_text()).get("faults") or []
    except (OSError, ValueError, AttributeError):
        faults = []
    for rec in faults:
        if not isinstance(rec, dict):
            continue
        run.sim_events.append({"event": "start", **rec, "time_usec": _at(run, rec.get("start_s"), first)})
        if rec.get("end_s") is not None:
            run.sim_events.append({"event": "end", **rec, "time_usec": _at(run, rec.get("end_s"), last)})
    run.events.sort(key=lambda e: e["time_usec"])
    run.sim_events.sort(key=lambda e: e["time_usec"])


def _changes(values, usec: np.ndarray, t_s, kind: str) -> list[dict]:
    """An event at every change of a state column (its first value is no change)."""
    import pandas as pd

    vals = values if isinstance(values, np.ndarray) else np.array(values, dtype=object)
    codes, uniques = pd.factorize(pd.Series(vals), use_na_sentinel=True)
    ok = np.flatnonzero(codes >= 0)
    if len(ok) < 2:
        return []
    c = codes[ok]
    at = ok[1:][c[1:] != c[:-1]]
    prev = ok[:-1][c[1:] != c[:-1]]
    out = []
    for i, j in zip(at.tolist(), prev.tolist(), strict=True):
        new, old = uniques[codes[i]], uniques[codes[j]]
        e: dict[str, Any] = {"kind": kind, "time_usec": float(usec[i]),
                             "t_s": float(t_s[i]) if t_s is not None and np.isfinite(t_s[i]) else -1.0}
        if kind == "arming":
            e["armed"] = bool(new)
        elif kind == "failsafe":
            e["entered"] = bool(new)
        elif kind == "controller":
            e.update(kind="text", severity="info", text=f"controller {old} -> {new}")
        else:
            e.update(old=_plain(old), new=_plain(new))
            if kind == "k_bound":
                e["lowered"] = bool(new < old)
        out.append(e)
    return out


def _plain(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


def _output_lines(run: RunLog, proc: str, first: float, last: float) -> list[dict]:
    """The lines of ``PROC.log`` as text events, at the time a line names: its run time (``t=1.234 s``) or its
    step (``step 2001``: the step's sample time); a line that names none is at the time of the line before it,
    the first ones at the run's start and those after the last timed line at its end. The simulator's fault
    lines are left to its fault events."""
    try:
        lines = (run.folder / f"{proc}.log").read_text(errors="replace").splitlines()
    except OSError:
        return []
    usec = run.time_usec.get("autopilot")
    ok = usec[np.isfinite(usec)] if usec is not None else np.zeros(0)
    dt_us = float(np.median(np.diff(ok))) if len(ok) > 1 else None
    timed: list[tuple[str, float | None, float | None]] = []  # (text, t_s, time_usec)
    for raw in lines:
        text = raw.strip()
        if not text or (proc == "simulator" and re.search(r"\bfault \S+.* (started|ended) at t=", text)):
            continue
        m, k = _T_IN_LINE.search(text), _STEP_IN_LINE.search(text)
        t_s = float(m.group(1)) if m else None
        at = _at(run, t_s, first) if t_s is not None else (int(k.group(1)) * dt_us if k and dt_us else None)
        timed.append((text, t_s, at))
    last_timed = max((i for i, x in enumerate(timed) if x[2] is not None), default=-1)
    out, at = [], first
    for i, (text, t_s, when) in enumerate(timed):
        at = when if when is not None else (last if i > last_timed >= 0 else at)
        out.append({"kind": "text", "severity": line_severity(text), "text": text, "process": proc,
                    "t_s": t_s if t_s is not None else -1.0, "time_usec": float(min(max(at, first), last))})
    return out
