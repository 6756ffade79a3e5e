"""What a viewer draws of the vehicle and says of its events, without Rerun: the body's colours and geometry,
its poses in the paper's world frame from a log, and an event as one line of text. The Rerun layout
(``scene.py``) and the MCAP export (``export.py``) both take them from here, so that an MCAP or Parquet export
needs no Rerun installed."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from protocols.frames import euler_to_quat

#: The body's colour (saturated orange): what a screenshot of the 3D view is searched for.
BODY_RGB = (255, 96, 0)
FAN_RGB = (60, 90, 140)
FAN0_RGB = (30, 160, 220)  # the front fan
#: The timeline every sample is logged on: the simulated clock (time_usec as a duration).
TIMELINE = "sim_time"
#: At most this many poses a second go into the 3D view from a log (the plots keep every row).
POSE_RATE_HZ = 50.0


class Arms(NamedTuple):
    """The vehicle's arms (m): rear fans ``a`` behind and ``b`` to each side, the front fan ``l0`` ahead."""

    a: float
    b: float
    l0: float


#: The paper's vehicle (Table 1; simulator/vehicle.py's VehicleParams and the VEH_ARM_* defaults).
PAPER_ARMS = Arms(0.2 / math.sqrt(3.0), 0.2, 2.0 * 0.2 / math.sqrt(3.0))


class BodyGeometry(NamedTuple):
    """What the body is drawn as, in the paper's body frame (m): the fans' centres (rows: fan 0, 1, 2), a duct's
    radius and length, the hub's half sizes and an arm's radius."""

    fans: np.ndarray
    duct_radius: float
    duct_length: float
    hub_half_size: tuple[float, float, float]
    arm_radius: float


def body_geometry(arms: Arms = PAPER_ARMS) -> BodyGeometry:
    """The body drawn from its arms: fan 0 at (+l0, 0), fan 1 at (-a, -b), fan 2 at (-a, +b) (the live and
    offline Rerun views and the MCAP's scene alike)."""
    a, b, l0 = arms
    fans = np.array([[l0, 0.0, 0.0], [-a, -b, 0.0], [-a, b, 0.0]])
    span = float(np.max(np.linalg.norm(fans[:, :2], axis=1)))
    duct = 0.35 * min(b, l0, span)
    return BodyGeometry(fans, duct, 0.35 * duct, (0.5 * span, 0.3 * span, 0.12 * span), 0.06 * span)


def _number(v: Any) -> float | None:
    """``v`` as a finite float, or None (missing, null, NaN, not a number)."""
    if v is None or isinstance(v, bool | str):
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def pose_rows(usec: np.ndarray) -> np.ndarray:
    """The rows of a table with finite times that go into a 3D view: at most :data:`POSE_RATE_HZ` a second."""
    ok = np.isfinite(usec)
    dt = float(np.median(np.diff(usec[ok]))) * 1e-6 if ok.sum() > 1 else 0.0
    step = max(1, int(round(1.0 / (POSE_RATE_HZ * dt)))) if dt > 0 else 1
    return np.flatnonzero(ok)[::step]


def pose_table(frame: Mapping[str, Sequence | np.ndarray], prefix: str, rows: np.ndarray | None = None):
    """(time_usec, position, quaternion w x y z) of the estimate (``prefix`` ``""``: north, east, height and the
    estimated attitude) or the truth (``"truth_"``: the simulator's position and attitude) in the paper's world
    frame, at ``rows`` (default :func:`pose_rows`) where roll and pitch are known; None without them."""
    if f"{prefix}roll_rad" not in frame or f"{prefix}pitch_rad" not in frame:
        return None
    usec = np.asarray(frame["time_usec"], dtype=np.float64)
    rows = pose_rows(usec) if rows is None else rows

    def col(name: str, default: float | None = None) -> np.ndarray:
        if name not in frame:
            return np.full(len(rows), default)
        x = np.asarray(pd_float(frame[name]), dtype=np.float64)[rows]
        return x if default is None else np.where(np.isfinite(x), x, default)

    roll, pitch, yaw = col(f"{prefix}roll_rad"), col(f"{prefix}pitch_rad"), col(f"{prefix}yaw_rad", 0.0)
    if prefix:
        pos = np.column_stack([col(f"truth_{k}_m", 0.0) for k in "xyz"])
    else:
        pos = np.column_stack([col("north_m", 0.0), -col("east_m", 0.0), col("height_m", 0.0)])
    keep = np.isfinite(roll) & np.isfinite(pitch)
    q = np.array([euler_to_quat(r, pt, y) for r, pt, y in zip(roll[keep], pitch[keep], yaw[keep], strict=True)])
    return usec[rows][keep], pos[keep], q.reshape(-1, 4)


def pd_float(values: Sequence | np.ndarray) -> np.ndarray:
    """A column as float64 with NaN for what is not a number (None, booleans as 0/1)."""
    arr = np.asarray(values)
    if arr.dtype.kind in "fiub":
        return arr.astype(np.float64)
    return np.array([x if (x := _number(v)) is not None else (float(v) if isinstance(v, bool) else math.nan)
                     for v in arr.tolist()])


def _g(v: Any) -> str:
    x = _number(v)
    return "-" if v is None else (f"{x:g}" if x is not None else str(v))


def event_text(event: Mapping[str, Any]) -> str:
    """An event as one line of the text log: its run time, then what happened in words for the kinds of
    ``vtav/<id>/events``, or its kind and other fields as ``key=value``."""
    kind = str(event.get("kind", "text"))
    e = event.get
    t_s = _number(e("t_s"))
    when = f"t={t_s:.3f} s " if t_s is not None and t_s >= 0 else ""
    why = f" ({e('why')})" if e("why") else ""
    if kind == "text" and e("text") is not None:
        line = str(e("text"))
        when = "" if "t=" in line else when
    elif kind == "arming" and "armed" in event:
        line = ("armed" if e("armed") else "disarmed") + why
    elif kind in ("mode", "phase", "battery") and "new" in event:
        name = {"mode": "flight mode", "phase": "phase", "battery": "battery"}[kind]
        line = f"{name} {_g(e('old'))} -> {_g(e('new'))}" + (f": {e('text')}" if e("text") else "")
    elif kind == "param" and "name" in event:
        line = f"param {e('name')} {_g(e('old'))} -> {_g(e('new'))}" + (f" ({e('source')})" if e("source") else "")
    elif kind == "failsafe" and "entered" in event:
        line = (f"failsafe {e('monitor') or ''} {'entered' if e('entered') else 'cleared'}".replace("  ", " ")
                + (f", action {e('action')}" if e("action") and e("entered") else "")
                + (f": {e('detail')}" if e("detail") else ""))
    elif kind == "k_bound" and "new" in event:
        line = (f"K bound {_g(e('old'))} -> {_g(e('new'))}"
                + (" lowered" if e("lowered") else " restored" if "lowered" in event else "") + why)
    else:
        rest = {k: v for k, v in event.items() if k not in ("kind", "schema", "vehicle", "seq", "wall_time_s", "t_s",
                                                              "time_usec", "severity", "process")}
        line = f"{kind}: " + " ".join(f"{k}={v}" for k, v in rest.items())
    return (when + line).strip()
