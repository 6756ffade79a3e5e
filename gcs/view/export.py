"""Runs written for the viewers: a Rerun recording (``.rrd``, the Scene's layout), MCAP for Foxglove (and
Lichtblick, PlotJuggler) and flat Parquet tables for PlotJuggler; and the recording shown in Rerun's viewer.

MCAP (written with the ``mcap`` package): Foxglove's well-known schemas in protobuf (``foxglove-schemas-protobuf``,
registered by ``mcap-protobuf-support``) for what Foxglove draws by itself, JSON channels for the plots:

- ``/tf`` ``foxglove.FrameTransform``: ``world`` -> ``body`` (the autopilot's estimate) and ``world`` ->
  ``body_truth`` (the simulator's truth), in the paper's world frame (x forward/north, y left, z up: the frame
  Foxglove's 3D panel takes as its own); ``/body/pose`` and ``/body/pose_truth``, ``foxglove.PoseInFrame``; at
  most ``POSE_RATE_HZ`` a second (gcs/view/body.py).
- ``/autopilot`` and ``/simulator``: every row of each log as a JSON object of its columns (labels as text),
  for the plot panels (``/autopilot.est_roll_rad``).
- ``/body/model`` ``foxglove.SceneUpdate``: the body (hub, arms, three ducts) in the ``body`` frame, once.
- ``/events`` ``foxglove.Log``: the run's events (arming, modes, failsafes, faults, parameters, the
  processes' lines).

Every message is stamped with the simulated clock (``time_usec``; Foxglove shows it as a time after 1970).

Parquet: one file per process, ``NAME.flat.parquet``, one flat table: ``time_s`` (the simulated clock, seconds) first,
then every column of the log as float64 (an enumeration as its code, a boolean as 0/1; the labels, units and
descriptions in each field's metadata), as PlotJuggler's Parquet loader opens it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from gcs.view.body import BODY_RGB, FAN0_RGB, FAN_RGB, TIMELINE, body_geometry, event_text, pose_table
from gcs.view.runlog import PROCESSES, RunLog
from protocols.columnlog import read_schema

APPLICATION_ID = "vtav"
#: The flat tables' suffix: ``autopilot.flat.parquet`` beside the log ``autopilot.parquet/`` it is made from.
FLAT_SUFFIX = ".flat.parquet"
#: A long table says how far it is at least every this many rows (and every tenth of it).
PROGRESS_ROWS = 100_000


# --- Rerun ------------------------------------------------------------------------------------------------------
def draw(run: RunLog, scene) -> None:
    """A run into its Scene: both logs (the plots every row, the 3D view at most POSE_RATE_HZ), the events."""
    for proc in PROCESSES:
        if proc in run.frames:
            scene.columns(run.frames[proc])
    for e in run.events:
        scene.event(e)
    for e in run.sim_events:
        scene.sim_event(e)


def fill(rec, runs: Sequence[RunLog], say: Callable[[str], None] | None = None):
    """Draw ``runs`` (each its own Scene, named after the run) into ``rec``; returns the blueprint."""
    from gcs.view.scene import Scene, side_by_side  # Rerun: only the Rerun recordings need it

    rec.set_log_time_enabled(False)  # the simulated clock only: a log's rows have no wall time of drawing
    scenes = []
    for run in runs:
        if say:
            say(f"drawing {run.name} ({', '.join(f'{p} {n} rows' for p, n in run.rows.items())}) ...")
        scene = Scene(rec, run.name)
        draw(run, scene)
        scenes.append(scene)
    rec.set_log_time_enabled(True)
    return side_by_side(scenes)


def write_rrd(runs: Sequence[RunLog], path: Path, say: Callable[[str], None] | None = None) -> Path:
    """The runs side by side as one Rerun recording file, with its blueprint (the layout opens with it)."""
    import rerun as rr

    from gcs.view.scene import side_by_side

    rec = rr.RecordingStream(APPLICATION_ID, recording_id="+".join(r.name for r in runs))
    rec.save(path, default_blueprint=side_by_side([r.name for r in runs]))
    fill(rec, runs, say)
    rec.flush()
    rec.disconnect()
    return path


# --- Parquet (PlotJuggler) --------------------------------------------------------------------------------------
def write_parquet(run: RunLog, out: Path, say: Callable[[str], None] | None = None) -> list[Path]:
    """One flat table per process, ``out/NAME.flat.parquet``: ``time_s`` first, then every column (float64)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    written = []
    for proc, df in run.raw.items():
        schema = read_schema(run.folder / f"{proc}.parquet")
        fields = [pa.field("time_s", pa.float64(), metadata={"unit": "s", "description": "the simulated clock "
                                                             "(time_usec of the run, seconds)"})]
        arrays = [pa.array(run.time_usec[proc] * 1e-6, pa.float64())]
        for col in df.columns:
            meta = {k: json.dumps(v) if not isinstance(v, str) else v
                    for k, v in (schema[col].to_json().items() if col in schema else ())}
            fields.append(pa.field(col, pa.float64(), metadata=meta or None))
            arrays.append(pa.array(df[col].to_numpy(dtype=float), pa.float64()))
        path = out / f"{proc}{FLAT_SUFFIX}"
        pq.write_table(pa.Table.from_arrays(arrays, schema=pa.schema(fields)), path, compression="zstd")
        if say:
            say(f"{path}: {len(df)} rows, {len(df.columns) + 1} columns")
        written.append(path)
    return written


# --- MCAP (Foxglove, Lichtblick, PlotJuggler) -----------------------------------------------------------------
TF_TOPIC, POSE_TOPIC, POSE_TRUTH_TOPIC, EVENTS_TOPIC = "/tf", "/body/pose", "/body/pose_truth", "/events"
MODEL_TOPIC = "/body/model"
WORLD_FRAME, BODY_FRAME, TRUTH_FRAME = "world", "body", "body_truth"


def _json_schema(proc: str, df) -> dict:
    props = {}
    for col in df.columns:
        kind = df[col].dtype.kind
        props[col] = {"type": ["number", "null"]} if kind in "fiu" else (
            {"type": ["boolean", "null"]} if kind == "b" else {"type": ["string", "null"]})
    return {"title": f"vtav.{proc}", "type": "object", "properties": props}


def _json_value(v):
    if v is None:
        return None
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_ | bool):
        return bool(v)
    return v if isinstance(v, int | str) else str(v)


def write_mcap(run: RunLog, path: Path, say: Callable[[str], None] | None = None) -> dict[str, int]:
    """The run as one MCAP file; returns the messages written per topic."""
    import orjson
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.Log_pb2 import Log
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import CompressionType, Writer
    from mcap_protobuf.schema import register_schema

    counts: dict[str, int] = {}
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="vtav-sitl")
        proto = {}

        def channel(topic: str, message_type) -> int:
            if message_type not in proto:
                proto[message_type] = register_schema(w, message_type)
            return w.register_channel(topic=topic, message_encoding=MessageEncoding.Protobuf,
                                      schema_id=proto[message_type])

        def put(cid: int, topic: str, usec: float, data: bytes) -> None:
            ns = int(round(usec * 1000.0))
            w.add_message(channel_id=cid, log_time=ns, publish_time=ns, data=data, sequence=counts.get(topic, 0))
            counts[topic] = counts.get(topic, 0) + 1

        for proc, df in run.labelled.items():
            sid = w.register_schema(name=f"vtav.{proc}", encoding=SchemaEncoding.JSONSchema,
                                    data=json.dumps(_json_schema(proc, df)).encode())
            cid = w.register_channel(topic=f"/{proc}", message_encoding=MessageEncoding.JSON, schema_id=sid)
            usec = run.time_usec[proc]
            cols = list(df.columns)
            every = max(PROGRESS_ROWS, len(df) // 10)
            for i, row in enumerate(df.itertuples(index=False, name=None)):
                if math.isfinite(usec[i]):
                    put(cid, f"/{proc}", usec[i], orjson.dumps({c: _json_value(v) for c, v in zip(cols, row,
                                                                                                   strict=True)}))
                if say and i and i % every == 0:
                    say(f"  /{proc}: {i} of {len(df)} rows ...")
            if say:
                say(f"  /{proc}: {counts.get('/' + proc, 0)} messages")
        tf = channel(TF_TOPIC, FrameTransform)
        for topic, prefix, frame in ((POSE_TOPIC, "", BODY_FRAME), (POSE_TRUTH_TOPIC, "truth_", TRUTH_FRAME)):
            poses = _poses(run, prefix)
            if poses is None:
                continue
            pid = channel(topic, PoseInFrame)
            for usec, pos, q in poses:
                ns = int(round(usec * 1000.0))
                t = FrameTransform(parent_frame_id=WORLD_FRAME, child_frame_id=frame)
                t.timestamp.FromNanoseconds(ns)
                t.translation.x, t.translation.y, t.translation.z = pos
                t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z = q
                put(tf, TF_TOPIC, usec, t.SerializeToString())
                p = PoseInFrame(frame_id=WORLD_FRAME)
                p.timestamp.FromNanoseconds(ns)
                p.pose.position.x, p.pose.position.y, p.pose.position.z = pos
                p.pose.orientation.w, p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z = q
                put(pid, topic, usec, p.SerializeToString())
        scene = channel(MODEL_TOPIC, SceneUpdate)
        first = min((float(u[np.isfinite(u)][0]) for u in run.time_usec.values() if np.isfinite(u).any()),
                    default=0.0)
        put(scene, MODEL_TOPIC, first, _body_model(first).SerializeToString())
        lid = channel(EVENTS_TOPIC, Log)
        levels = {"debug": Log.DEBUG, "info": Log.INFO, "notice": Log.INFO, "warning": Log.WARNING,
                  "error": Log.ERROR, "critical": Log.FATAL, "alert": Log.FATAL, "emergency": Log.FATAL}
        events = [(e["time_usec"], e.get("process", "autopilot"), event_text(e), _severity(e)) for e in run.events] + [
            (e["time_usec"], "simulator", _fault_text(e), "warning") for e in run.sim_events]
        for usec, name, text, sev in sorted(events, key=lambda x: x[0]):
            m = Log(level=levels.get(sev, Log.INFO), message=text, name=name)
            m.timestamp.FromNanoseconds(int(round(usec * 1000.0)))
            put(lid, EVENTS_TOPIC, usec, m.SerializeToString())
        w.finish()
    return counts


def _body_model(usec: float):
    """The body as a ``foxglove.SceneUpdate`` in the ``body`` frame (kept for ever): the hub, the arms, the three
    ducts, in the Rerun views' colours and sizes (gcs.view.body.body_geometry)."""
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    g = body_geometry()

    def rgba(c, rgb):
        c.r, c.g, c.b, c.a = (*(x / 255.0 for x in rgb), 1.0)

    update = SceneUpdate()
    e = update.entities.add(frame_id=BODY_FRAME, id="vtav-body", frame_locked=True)
    e.timestamp.FromNanoseconds(int(round(usec * 1000.0)))
    hub = e.cubes.add()
    hub.size.x, hub.size.y, hub.size.z = (2 * h for h in g.hub_half_size)
    hub.pose.orientation.w = 1.0
    rgba(hub.color, BODY_RGB)
    arms = e.lines.add(type=LinePrimitive.LINE_LIST, thickness=2 * g.arm_radius)
    arms.pose.orientation.w = 1.0
    rgba(arms.color, BODY_RGB)
    for i, fan in enumerate(g.fans):
        arms.points.add()  # the centre
        end = arms.points.add()
        end.x, end.y, end.z = map(float, fan)
        duct = e.cylinders.add(bottom_scale=1.0, top_scale=1.0)
        duct.pose.position.x, duct.pose.position.y, duct.pose.position.z = map(float, fan)
        duct.pose.orientation.w = 1.0
        duct.size.x = duct.size.y = 2 * g.duct_radius
        duct.size.z = g.duct_length
        rgba(duct.color, FAN0_RGB if i == 0 else FAN_RGB)
    return update


def _severity(e: dict) -> str:
    sev = e.get("severity")
    if isinstance(sev, str):
        return sev
    if e.get("kind") == "failsafe":
        return "critical" if e.get("entered") else "info"
    return "warning" if e.get("kind") == "k_bound" else "info"


def _fault_text(e: dict) -> str:
    args = " ".join(f"{k}={v}" for k, v in (e.get("args") or {}).items())
    verb = "injected" if e.get("event") == "start" else "cleared"
    return f"fault {e.get('fault')}{' ' + args if args else ''} {verb}"


def _poses(run: RunLog, prefix: str):
    """(time_usec, position, quaternion w x y z) of the estimate (``""``) or the truth (``"truth_"``), as the 3D
    view has them (gcs.view.body.pose_table); None without the log."""
    frame = run.frames.get("simulator" if prefix else "autopilot")
    found = None if frame is None else pose_table(frame, prefix)
    if found is None:
        return None
    usec, pos, wxyz = found
    return [(float(u), tuple(map(float, p)), tuple(map(float, q))) for u, p, q in zip(usec, pos, wxyz, strict=True)]


__all__ = ["TIMELINE", "draw", "fill", "write_mcap", "write_parquet", "write_rrd"]
