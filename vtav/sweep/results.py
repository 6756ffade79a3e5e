"""The campaign's results: a Parquet dataset ``DIR/results/``, one file per batch of rows (written whole under a
hidden name, then renamed: nothing is rewritten and a reader never sees half a file), read as one table by
``pandas.read_parquet(DIR/results)``. Every file has the same columns: the axes, then :data:`COLUMNS`."""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from vtav.runner.metrics import NESTED, TILT_MARKS_RAD

S, F, I = pa.string(), pa.float64(), pa.int64()
#: The columns of every row after the axes, with their types.
COLUMNS = {
    "key": S, "map": S, "scenario": S, "controller": S, "estimator": S, "seed": I, "outcome": S, "error": S,
    "reason": S, "settling_time_s": F, "max_abs_roll_rad": F, "max_abs_pitch_rad": F, "final_abs_roll_rad": F,
    "final_abs_pitch_rad": F, "gain_max.roll": F, "gain_max.pitch": F, "gain_final.roll": F, "gain_final.pitch": F,
    "max_abs_rotor_delta": F, "saturation_fraction": F, "estimator_rms_error_rad": F, "control_rate_hz": F,
    "sim_time_s": F, "schema": I, "cycles": I, "resends": I, "dropped_packets": I, "wall_time_s": F, "run_wall_s": F,
    "host": S,
    "failsafe_trips": I, "max_tilt_rad": F, **{f"time_beyond_tilt_s.{t}": F for t in TILT_MARKS_RAD},
    "max_abs_height_error_m": F, "landed": pa.bool_(), **{f"fixed_cost_s.{p}": F for p in NESTED["fixed_cost_s"]},
}
#: The columns that do not depend on the machine or its load: the same for the same inputs, anywhere.
DETERMINISTIC = (
    "key", "map", "scenario", "controller", "estimator", "seed", "outcome", "reason", "settling_time_s",
    "max_abs_roll_rad", "max_abs_pitch_rad", "final_abs_roll_rad", "final_abs_pitch_rad", "gain_max.roll",
    "gain_max.pitch", "gain_final.roll", "gain_final.pitch", "max_abs_rotor_delta", "saturation_fraction",
    "estimator_rms_error_rad", "control_rate_hz", "sim_time_s", "schema",
    "failsafe_trips", "max_tilt_rad", *(f"time_beyond_tilt_s.{t}" for t in TILT_MARKS_RAD), "max_abs_height_error_m",
    "landed",
)
#: Outcomes a row can have: the runner's three, and ``error`` for a run that produced no metrics.
OUTCOMES = ("settled", "not_settled", "diverged", "error")


def results_dir(out: Path) -> Path:
    return Path(out) / "results"


def axis_types(axis_values: dict[str, list]) -> dict[str, pa.DataType]:
    """The column type of each axis from all its values: integers, numbers, booleans or text (vectors as JSON)."""
    out = {}
    for k, vals in axis_values.items():
        if all(isinstance(v, bool) for v in vals):
            out[k] = pa.bool_()
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
            out[k] = I
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            out[k] = F
        else:
            out[k] = S
    return out


def schema(axes: dict[str, pa.DataType]) -> pa.Schema:
    return pa.schema([(k, t) for k, t in axes.items()] + [(k, t) for k, t in COLUMNS.items() if k not in axes])


def _cell(v, t: pa.DataType):
    if v is None:
        return None
    if t == S:
        return str(v)
    if t == F:
        return float(v)
    if t == I:
        return int(v)
    return v


def write_batch(out: Path, rows: list[dict], sch: pa.Schema) -> Path | None:
    """One new file of ``rows`` in ``DIR/results/`` (columns outside the schema are left out)."""
    if not rows:
        return None
    d = results_dir(out)
    d.mkdir(parents=True, exist_ok=True)
    cols = {f.name: [_cell(r.get(f.name), f.type) for r in rows] for f in sch}
    table = pa.table(cols, schema=sch)
    name = f"part-{len(list(d.glob('part-*.parquet'))):05d}-{uuid.uuid4().hex[:8]}.parquet"
    tmp = d / f".{name}.tmp"
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, d / name)
    return d / name


def read(out: Path):
    """The whole dataset as a DataFrame (empty when there is none yet), one row per run: a point run again
    (``--retry-errors``) is its newest row, the files being named in the order they were written."""
    import pandas as pd

    d = results_dir(out)
    files = sorted(d.glob("part-*.parquet")) if d.is_dir() else []
    if not files:
        return pd.DataFrame(columns=list(COLUMNS))
    # the union of the files' columns: a file written by an earlier version may lack a newer column
    sch = pa.unify_schemas([pq.read_schema(f) for f in files], promote_options="permissive")
    df = pa.concat_tables([pq.read_table(f, schema=sch) for f in files]).to_pandas()
    return df.drop_duplicates("key", keep="last").reset_index(drop=True)


def done_keys(out: Path, errors: bool = True) -> set[str]:
    """The keys of the runs already in the dataset, which a resumed campaign skips: every row's, or with
    ``errors`` False only those whose newest row is not an error (``--retry-errors`` runs the others again)."""
    d = results_dir(out)
    newest: dict[str, bool] = {}  # key -> its newest row is an error
    for f in sorted(d.glob("part-*.parquet")) if d.is_dir() else ():
        t = pq.read_table(f, columns=["key", "error"])
        newest.update(zip(t.column("key").to_pylist(), (e is not None for e in t.column("error").to_pylist()),
                          strict=True))
    return {k for k, failed in newest.items() if errors or not failed}


def with_shared_runs(df, runs):
    """The rows of ``df`` (from :func:`read`) for every map of the campaign whose ``runs`` (``points.resolve``)
    reach them: a run that two maps share ran once, and its row names one map and that map's axes; each other
    map that holds it gets a copy with its own map name and axis values, so that its plot and table are whole."""
    import pandas as pd

    from vtav.sweep.task import encode

    if df.empty:
        return df
    have = set(zip(df["key"], df["map"], strict=True))
    axes = sorted({k for p in runs for k in p.inputs})
    by_key = df.set_index("key")
    extra = []
    for p in runs:
        if (p.key, p.map) in have or p.key not in by_key.index:
            continue
        row = by_key.loc[p.key].to_dict()
        row.update({k: None for k in axes if k in row})
        row.update({k: encode(v) for k, v in p.inputs.items()}, key=p.key, map=p.map)
        extra.append(row)
        have.add((p.key, p.map))
    if not extra:
        return df
    return pd.concat([df, pd.DataFrame(extra, columns=df.columns)], ignore_index=True)
