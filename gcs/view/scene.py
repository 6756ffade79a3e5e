"""The one layout of a flight in Rerun, used by the live view (``vtav gcs view``) and the offline one (``vtav log
view``) alike: the body in 3D with its three ducted fans, the path flown and the height; roll and pitch with their
references and the settling band, the rotor commands, v, K with its bound; the armed state, phase, flight mode,
failsafes and faults as state lanes, and every event as a line of a text log (a mark on the timeline).

Coordinates: the 3D view is in the paper's world frame, x forward (north), y left (west), z up: Rerun's ``FLU``
view coordinates, logged at ``/<vehicle>/world``. The body's attitude is the paper's roll, pitch and yaw (ZYX,
body x forward, y left, z up; docs/protocol.md: roll = NED roll, pitch = -NED pitch, yaw = -NED yaw), so the body
frame is drawn as it is: fan 0 ahead at (+l0, 0), fan 1 at (-a, -b) on the right, fan 2 at (-a, +b) on the left,
fans 1 and 2 turned about the body y axis by their tilt (a tilt of delta points the thrust at (sin delta, 0, cos
delta)). A position (north, east, height) is drawn at (north, -east, height).

Time: every sample is logged on the timeline :data:`TIMELINE`, the simulated clock (``time_usec``, as a duration
from the simulator's start). A field that a sample lacks (or has as null/NaN) is skipped, never an error: older
logs and telemetry without the newer fields draw what they have.

Entities are under ``/<vehicle id>/`` so that several vehicles go side by side (:func:`side_by_side`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from gcs.view.body import (  # the parts the MCAP export shares (no Rerun there)
    BODY_RGB,
    FAN0_RGB,
    FAN_RGB,
    PAPER_ARMS,
    TIMELINE,
    Arms,
    _number,
    body_geometry,
    event_text,
    pd_float,
    pose_rows,
    pose_table,
)
from protocols.frames import euler_to_quat
from protocols.zenoh_keys import check_vehicle_id

TRUTH_RGB = (40, 170, 60)
EST_RGB = (30, 100, 230)
REF_RGB = (140, 140, 140)
BAND_RGB = (200, 200, 120)
#: The settling band of the paper's runs (vtav/runner/metrics.py judges ``settled`` against it): |roll|, |pitch|.
SETTLE_BAND_RAD = 0.01
#: The truth a simulator log adds to a sample (beside the TELEMETRY_FIELDS of protocols/zenoh_keys.py): paper
#: frame, positions in the simulator's world (z up, from the ground under the start point).
TRUTH_FIELDS = ("truth_roll_rad", "truth_pitch_rad", "truth_yaw_rad", "truth_x_m", "truth_y_m", "truth_z_m",
                "truth_tilt1_rad", "truth_tilt2_rad", "truth_rotor0_rad_s", "truth_rotor1_rad_s",
                "truth_rotor2_rad_s", "phase", "faults")


class Series(NamedTuple):
    """One plotted line: the entity (under the vehicle), the sample's field, its name and colour."""

    entity: str
    field: str
    name: str
    rgb: tuple[int, int, int]


FAN_LINE_RGB = ((30, 160, 220), (230, 120, 30), (160, 60, 200))  # commands of fans 0, 1, 2
FAN_TRUTH_RGB = ((110, 200, 240), (245, 180, 120), (200, 150, 230))  # what the fans did (truth)
#: Every line of the plots, drawn from the sample field of the same row.
SERIES: tuple[Series, ...] = (
    *(s for axis in ("roll", "pitch") for s in (
        Series(f"attitude/{axis}/estimate", f"{axis}_rad", f"{axis} (estimate)", EST_RGB),
        Series(f"attitude/{axis}/reference", f"ctl_ref_{axis}_rad", f"{axis} reference", REF_RGB),
        Series(f"attitude/{axis}/truth", f"truth_{axis}_rad", f"{axis} (truth)", TRUTH_RGB))),
    *(Series(f"rotors/cmd{i}", f"cmd{i}_rad_s", f"command fan {i}", FAN_LINE_RGB[i]) for i in range(3)),
    *(Series(f"rotors/speed{i}", f"truth_rotor{i}_rad_s", f"speed fan {i} (truth)", FAN_TRUTH_RGB[i])
      for i in range(3)),
    Series("control/v_roll", "v_roll", "v roll", EST_RGB),
    Series("control/v_pitch", "v_pitch", "v pitch", (230, 60, 60)),
    Series("gain/k_roll", "k_roll", "K roll", EST_RGB),
    Series("gain/k_pitch", "k_pitch", "K pitch", (230, 60, 60)),
    Series("gain/k_bound", "k_bound", "K bound", (90, 90, 90)),
    Series("height/estimate", "height_m", "height (estimate)", EST_RGB),
    Series("height/reference", "ref_height_m", "height reference", REF_RGB),
    Series("height/truth", "truth_z_m", "height (truth)", TRUTH_RGB),
    *(Series(f"tilt/cmd{i}", f"tilt{i}_cmd_rad", f"tilt command fan {i}", FAN_LINE_RGB[i]) for i in (1, 2)),
    *(Series(f"tilt/truth{i}", f"truth_tilt{i}_rad", f"tilt fan {i} (truth)", FAN_TRUTH_RGB[i]) for i in (1, 2)),
)
#: The settling band, drawn beside roll and pitch wherever they are drawn.
BAND = (("attitude/roll/band_hi", SETTLE_BAND_RAD), ("attitude/roll/band_lo", -SETTLE_BAND_RAD),
        ("attitude/pitch/band_hi", SETTLE_BAND_RAD), ("attitude/pitch/band_lo", -SETTLE_BAND_RAD))

#: The state lanes: the entity (under ``state/``) and the sample's field; a change of value is a new state.
STATES = (("armed", "armed"), ("phase", "phase"), ("flight_mode", "flight_mode"), ("controller", "controller"),
          ("landed", "landed_state"), ("failsafe", "failsafe"), ("faults", "faults"),
          ("battery", "battery_level"))
#: The kinds of an autopilot event (``vtav/<id>/events``, protocols/zenoh_keys.py EVENT_KINDS) that set a state
#: lane: the lane and the event's field that holds the new state (failsafe: the tripped monitors, kept here).
EVENT_STATES = {"arming": ("armed", "armed"), "mode": ("flight_mode", "new"), "phase": ("phase", "new"),
                "battery": ("battery", "new")}
_LEVELS = {"k_bound": rr.TextLogLevel.WARN}
#: MAVLink's severities (a text event's ``severity``) as Rerun's text log levels.
SEVERITY_LEVELS = {"emergency": rr.TextLogLevel.CRITICAL, "alert": rr.TextLogLevel.CRITICAL,
                   "critical": rr.TextLogLevel.CRITICAL, "error": rr.TextLogLevel.ERROR,
                   "warning": rr.TextLogLevel.WARN, "notice": rr.TextLogLevel.INFO, "info": rr.TextLogLevel.INFO,
                   "debug": rr.TextLogLevel.DEBUG}


def state_label(v: Any) -> str | None:
    """A state lane's label for a sample's value: booleans as ``yes``/``no``, a list as its items joined (none:
    ``none``), a number as written; None for a missing value."""
    if v is None:
        return None
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, list | tuple):
        return ", ".join(map(str, v)) if v else "none"
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v)


def _seconds(time_usec: Any) -> float | None:
    x = _number(time_usec)
    return None if x is None else x * 1e-6


class Scene:
    """One vehicle's part of a Rerun recording: :meth:`telemetry`, :meth:`event` and :meth:`sim_event` log what
    comes (live or from a log), :meth:`columns` a whole log at once; :meth:`blueprint` lays it out."""

    def __init__(self, rec: rr.RecordingStream, vehicle_id: str, arms: Arms = PAPER_ARMS) -> None:
        self.rec = rec
        self.vid = check_vehicle_id(vehicle_id)
        self.root = f"/{self.vid}"
        self.arms = Arms(*arms)
        self._states: dict[str, str] = {}
        self._tripped: set[str] = set()  # the failsafe monitors tripped, as the events said
        self._release_usec: float | None = None  # time_usec - t_s * 1e6 once a sample after release came
        self._last_usec: float | None = None
        self._followed: str | None = None  # what world/follow (the 3D view's origin) follows: estimate or truth
        self._static()

    # --- paths ----------------------------------------------------------------------------------------------------
    def path(self, entity: str) -> str:
        return f"{self.root}/{entity}"

    # --- the static parts -----------------------------------------------------------------------------------------
    def fan_positions(self) -> np.ndarray:
        """Fans 0, 1, 2 in the paper's body frame (simulator/vehicle.py's fan_positions_flu)."""
        return body_geometry(self.arms).fans

    def _static(self) -> None:
        log, p = self.rec.log, self.path
        log(p("world"), rr.ViewCoordinates.FLU, static=True)
        g = body_geometry(self.arms)
        fans, duct_r, hub = g.fans, g.duct_radius, g.hub_half_size
        for body, rgb, radius in (("vehicle", BODY_RGB, g.arm_radius), ("truth", TRUTH_RGB, g.arm_radius / 3)):
            fill = "solid" if body == "vehicle" else "majorwireframe"
            log(p(f"world/{body}/hub"), rr.Boxes3D(half_sizes=[hub], colors=[rgb], fill_mode=fill), static=True)
            log(p(f"world/{body}/arms"), rr.LineStrips3D([[[0.0, 0.0, 0.0], list(f)] for f in fans],
                                                         radii=radius, colors=[rgb]), static=True)
        for i, f in enumerate(fans):  # each fan at its place; fans 1 and 2 turn in fan<i>/tilt
            log(p(f"world/vehicle/fan{i}"), rr.Transform3D(translation=f), static=True)
            log(p(f"world/vehicle/fan{i}/tilt/duct"),
                rr.Cylinders3D(lengths=[g.duct_length], radii=[duct_r], centers=[[0.0, 0.0, 0.0]],
                               colors=[FAN0_RGB if i == 0 else FAN_RGB], labels=[f"fan {i}"]), static=True)
            log(p(f"world/vehicle/fan{i}/tilt/thrust"),
                rr.Arrows3D(vectors=[[0.0, 0.0, 1.2 * duct_r]], colors=[FAN0_RGB if i == 0 else FAN_RGB]),
                static=True)
        for entity, _, name, rgb in SERIES:
            log(p(entity), rr.SeriesLines(colors=[rgb], names=[name], widths=[1.5]), static=True)
        for entity, _ in BAND:
            log(p(entity), rr.SeriesLines(colors=[BAND_RGB], names=["settling band"], widths=[1.0]), static=True)
        log(p("world/path"), rr.Points3D.from_fields(colors=[EST_RGB], radii=[-2.0]), static=True)
        log(p("world/truth_path"), rr.Points3D.from_fields(colors=[TRUTH_RGB], radii=[-1.5]), static=True)

    # --- the layout -----------------------------------------------------------------------------------------------
    def layout(self) -> rrb.Container:
        """This vehicle's views, one container (:func:`side_by_side` puts several next to each other)."""
        return layout(self.vid)

    def blueprint(self) -> rrb.Blueprint:
        """The layout of this one vehicle as a blueprint (send it, or give it to ``save``/``spawn``)."""
        return side_by_side([self])

    # --- the clock ------------------------------------------------------------------------------------------------
    def _clock(self, sample: Mapping[str, Any]) -> float | None:
        """Set the timeline to the sample's time_usec (seconds), learning the release offset from t_s."""
        usec = _number(sample.get("time_usec"))
        t_s = _number(sample.get("t_s"))
        if usec is None:
            if t_s is None or self._release_usec is None:
                return None
            usec = self._release_usec + t_s * 1e6
        elif t_s is not None and t_s >= 0.0:
            self._release_usec = usec - t_s * 1e6
        self._last_usec = usec
        self.rec.set_time(TIMELINE, duration=usec * 1e-6)
        return usec

    def _event_clock(self, event: Mapping[str, Any], t_key: str = "t_s") -> bool:
        """The timeline at an event: its time_usec, else its run time (``t_key``) on the learnt release offset,
        else the latest sample's time; False when none of them is known."""
        usec = _number(event.get("time_usec"))
        t_s = _number(event.get(t_key))
        if usec is None and t_s is not None and self._release_usec is not None:
            usec = self._release_usec + t_s * 1e6
        if usec is None:
            usec = self._last_usec
        if usec is None:
            return False
        self.rec.set_time(TIMELINE, duration=usec * 1e-6)
        return True

    # --- samples --------------------------------------------------------------------------------------------------
    def telemetry(self, sample: Mapping[str, Any]) -> None:
        """One decoded telemetry payload (TELEMETRY_FIELDS names, and any of :data:`TRUTH_FIELDS`), at its
        time_usec; what it lacks is skipped."""
        if self._clock(sample) is None:
            return
        log, p = self.rec.log, self.path
        for entity, field, _, _ in SERIES:
            x = _number(sample.get(field))
            if x is not None:
                log(p(entity), rr.Scalars(x))
        for axis in ("roll", "pitch"):
            if _number(sample.get(f"{axis}_rad")) is not None:
                for entity, value in BAND:
                    if f"/{axis}/" in entity:
                        log(p(entity), rr.Scalars(value))
        for lane, field in STATES:
            self._state(lane, sample.get(field))
        pose = self._pose(sample, "")
        if pose is not None:
            log(p("world/vehicle"), rr.Transform3D(translation=pose[0], quaternion=rr.Quaternion(xyzw=pose[1])))
            log(p("world/follow"), rr.Transform3D(translation=pose[0]))
            self._followed = "estimate"
            log(p("world/path"), rr.Points3D([pose[0]]))
        truth = self._pose(sample, "truth_")
        if truth is not None:
            log(p("world/truth"), rr.Transform3D(translation=truth[0], quaternion=rr.Quaternion(xyzw=truth[1])))
            log(p("world/truth_path"), rr.Points3D([truth[0]]))
        for i in (1, 2):
            tilt = _number(sample.get(f"tilt{i}_cmd_rad"))
            if tilt is None:
                tilt = _number(sample.get(f"truth_tilt{i}_rad"))
            if tilt is not None:
                log(p(f"world/vehicle/fan{i}/tilt"),
                    rr.Transform3D(rotation_axis_angle=rr.RotationAxisAngle(axis=[0.0, 1.0, 0.0], radians=tilt)))

    @staticmethod
    def _pose(sample: Mapping[str, Any], prefix: str) -> tuple[list[float], list[float]] | None:
        """(position in the paper's world, quaternion x y z w) of the estimate (``""``) or the truth
        (``"truth_"``); None without roll and pitch."""
        roll, pitch = _number(sample.get(f"{prefix}roll_rad")), _number(sample.get(f"{prefix}pitch_rad"))
        if roll is None or pitch is None:
            return None
        yaw = _number(sample.get(f"{prefix}yaw_rad")) or 0.0
        w, x, y, z = euler_to_quat(roll, pitch, yaw)
        if prefix:
            pos = [_number(sample.get(f"truth_{k}_m")) or 0.0 for k in "xyz"]
        else:
            pos = [_number(sample.get("north_m")) or 0.0, -(_number(sample.get("east_m")) or 0.0),
                   _number(sample.get("height_m")) or 0.0]
        return pos, [x, y, z, w]

    def _state(self, lane: str, value: Any) -> None:
        label = state_label(value)
        if label is None or self._states.get(lane) == label:
            return
        self._states[lane] = label
        self.rec.log(self.path(f"state/{lane}"), rr.StateChange(state=label))

    # --- events ---------------------------------------------------------------------------------------------------
    def event(self, event: Mapping[str, Any]) -> None:
        """An autopilot event ``{kind: text|param|arming|mode|failsafe|k_bound, t_s, time_usec, ...}``: a line of
        the text log, and for arming, mode and failsafe the state lane's new value."""
        if not self._event_clock(event):
            return
        kind = str(event.get("kind", "text"))
        text = event_text(event)
        self.rec.log(self.path(f"events/autopilot/{_safe(kind)}"),
                     rr.TextLog(text, level=_level(event, kind)))
        lane = EVENT_STATES.get(kind)
        if lane is not None and lane[1] in event:
            self._state(lane[0], event[lane[1]])
        if kind == "failsafe" and isinstance(event.get("monitor"), str):
            (self._tripped.add if event.get("entered") else self._tripped.discard)(event["monitor"])
            self._state("failsafe", sorted(self._tripped))

    def sim_event(self, event: Mapping[str, Any]) -> None:
        """A simulator fault event (``vtav/<id>/sim/events``: ``event`` start or end, ``fault``, ``args``,
        ``start_s``/``end_s`` in run time): a line of the text log at its time."""
        what = str(event.get("event", ""))
        if not self._event_clock(event, "end_s" if what == "end" else "start_s"):
            return
        args = event.get("args") or {}
        words = " ".join(f"{k}={v}" for k, v in args.items()) if isinstance(args, Mapping) else str(args)
        verb = {"start": "injected", "end": "cleared"}.get(what, what)
        ended = f" ({event['ended_by']})" if what == "end" and event.get("ended_by") else ""
        src = f" [{event['source']}]" if event.get("source") else ""
        text = f"fault {event.get('fault', '?')}{' ' + words if words else ''} {verb}{ended}{src}"
        self.rec.log(self.path("events/simulator/fault"), rr.TextLog(text, level=rr.TextLogLevel.WARN))

    # --- a whole log at once --------------------------------------------------------------------------------------
    def columns(self, frame: Mapping[str, Sequence | np.ndarray]) -> int:
        """Log a whole table at once (a run's log, mapped onto the sample names): ``time_usec`` (required) and any
        of the fields :meth:`telemetry` draws, as equal-length columns (NaN or None: no value). Every row goes
        into the plots, at most :data:`POSE_RATE_HZ` poses a second into the 3D view. Returns the rows."""
        usec = np.asarray(frame["time_usec"], dtype=np.float64)
        n = len(usec)
        if n == 0:
            return 0
        ok_t = np.isfinite(usec)
        secs = usec * 1e-6
        if "t_s" in frame:
            t_s = np.asarray(frame["t_s"], dtype=np.float64)
            after = ok_t & np.isfinite(t_s) & (t_s >= 0)
            if after.any():
                self._release_usec = float(np.median(usec[after] - t_s[after] * 1e6))
        self._last_usec = float(usec[ok_t][-1]) if ok_t.any() else self._last_usec
        send = self.rec.send_columns

        def numbers(field: str) -> np.ndarray | None:
            if field not in frame:
                return None
            return np.asarray(pd_float(frame[field]), dtype=np.float64)

        for entity, field, _, _ in SERIES:
            x = numbers(field)
            if x is None:
                continue
            keep = ok_t & np.isfinite(x)
            if keep.any():
                send(self.path(entity), indexes=[rr.TimeColumn(TIMELINE, duration=secs[keep])],
                     columns=rr.Scalars.columns(scalars=x[keep]))
        for axis in ("roll", "pitch"):
            x = numbers(f"{axis}_rad")
            if x is None:
                continue
            keep = ok_t & np.isfinite(x)
            if keep.any():
                for entity, value in BAND:
                    if f"/{axis}/" in entity:
                        send(self.path(entity), indexes=[rr.TimeColumn(TIMELINE, duration=secs[keep])],
                             columns=rr.Scalars.columns(scalars=np.full(int(keep.sum()), value)))
        for lane, field in STATES:
            if field in frame:
                self._state_column(lane, list(frame[field]), secs, ok_t)
        rows = pose_rows(usec)
        self._pose_columns(frame, "", "world/vehicle", "world/path", rows)
        self._pose_columns(frame, "truth_", "world/truth", "world/truth_path", rows)
        for i in (1, 2):
            tilt = numbers(f"tilt{i}_cmd_rad")
            truth = numbers(f"truth_tilt{i}_rad")
            if tilt is None or not np.isfinite(tilt).any():
                tilt = truth
            if tilt is None:
                continue
            r = rows[np.isfinite(tilt[rows])]
            if len(r):
                send(self.path(f"world/vehicle/fan{i}/tilt"), indexes=[rr.TimeColumn(TIMELINE, duration=secs[r])],
                     columns=rr.Transform3D.columns(
                         rotation_axis_angle=[rr.RotationAxisAngle(axis=[0.0, 1.0, 0.0], radians=float(a))
                                              for a in tilt[r]]))
        return n

    def _state_column(self, lane: str, values: Sequence, secs: np.ndarray, ok_t: np.ndarray) -> None:
        """A state lane's changes in a column: a row whose label differs from the one before (or from the lane's
        state so far) is a new state."""
        import pandas as pd

        codes, uniques = pd.factorize(pd.Series(list(values) if not isinstance(values, np.ndarray) else values,
                                                dtype=object))
        labels = np.array([state_label(u) for u in uniques] + [None], dtype=object)
        codes = np.where(codes < 0, len(uniques), codes)
        rows = np.flatnonzero(ok_t & np.array([x is not None for x in labels])[codes])
        if not len(rows):
            return
        lab = labels[codes[rows]]
        new = np.ones(len(rows), dtype=bool)
        new[1:] = lab[1:] != lab[:-1]
        new[0] = lab[0] != self._states.get(lane)
        if new.any():
            self._states[lane] = str(lab[-1])
            self.rec.send_columns(self.path(f"state/{lane}"),
                                  indexes=[rr.TimeColumn(TIMELINE, duration=secs[rows[new]])],
                                  columns=rr.StateChange.columns(state=[str(x) for x in lab[new]]))

    def _pose_columns(self, frame, prefix: str, body: str, trail: str, rows: np.ndarray) -> None:
        found = pose_table(frame, prefix, rows)
        if found is None:
            return
        usec, pos, wxyz = found
        t = [rr.TimeColumn(TIMELINE, duration=usec * 1e-6)]
        self.rec.send_columns(self.path(body), indexes=t,
                              columns=rr.Transform3D.columns(translation=pos, quaternion=wxyz[:, [1, 2, 3, 0]]))
        self.rec.send_columns(self.path(trail), indexes=t, columns=rr.Points3D.columns(positions=pos))
        if self._followed in (None, prefix or "estimate"):  # the 3D view follows the estimate, else the truth
            self._followed = prefix or "estimate"
            self.rec.send_columns(self.path("world/follow"), indexes=t, columns=rr.Transform3D.columns(translation=pos))


def _safe(word: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in word) or "event"


def _level(event: Mapping[str, Any], kind: str) -> str:
    sev = event.get("severity")
    if isinstance(sev, str) and sev.lower() in SEVERITY_LEVELS:
        return SEVERITY_LEVELS[sev.lower()]
    if kind == "failsafe":
        return rr.TextLogLevel.CRITICAL if event.get("entered", True) else rr.TextLogLevel.INFO
    return _LEVELS.get(kind, rr.TextLogLevel.INFO)


#: Where the 3D view's eye starts, from the vehicle (m, the paper's world axes): behind, to the right, above.
EYE_OFFSET_M = (-0.8, -0.65, 0.45)


def layout(vehicle_id: str) -> rrb.Container:
    """The views of one vehicle's Scene (its entities under ``/<vehicle_id>``), one container. The 3D view's origin
    is ``world/follow``, which moves with the vehicle without turning: the body stays in sight, turned by its
    attitude, the world and the path flown moving past; its eye starts at :data:`EYE_OFFSET_M` from the body."""
    v = check_vehicle_id(vehicle_id)
    eye = rrb.EyeControls3D(look_target=[0.0, 0.0, 0.0], position=list(EYE_OFFSET_M))

    def p(entity: str) -> str:
        return f"/{v}/{entity}"

    def plot(name: str, entity: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=p(entity), name=f"{v}: {name}")

    trail = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    return rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=p("world/follow"), contents=f"/{v}/world/**",
                              name=f"{v}: body and path (paper frame, z up)", time_ranges=trail, eye_controls=eye),
            rrb.Vertical(plot("roll (rad)", "attitude/roll"), plot("pitch (rad)", "attitude/pitch")),
            column_shares=[1.2, 1.0]),
        rrb.Horizontal(plot("rotor commands (rad/s)", "rotors"), plot("v (rad/s^2)", "control"),
                       plot("K and its bound", "gain"), plot("height (m)", "height")),
        rrb.Horizontal(rrb.StateTimelineView(origin=p("state"), name=f"{v}: state"),
                       rrb.TextLogView(origin=p("events"), name=f"{v}: events"), column_shares=[1.0, 1.2]),
        row_shares=[3.0, 2.0, 1.6], name=v)


def side_by_side(scenes: Sequence[Scene | str]) -> rrb.Blueprint:
    """The layouts of several vehicles (or runs: Scenes, or their vehicle ids) next to each other, one blueprint.
    The views get the room: the blueprint and selection panels start folded, the time panel as its bar."""
    parts = [layout(s if isinstance(s, str) else s.vid) for s in scenes]
    body = parts[0] if len(parts) == 1 else rrb.Horizontal(*parts)
    return rrb.Blueprint(body, rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))
