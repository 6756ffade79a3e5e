"""The column logs say what their codes mean (protocols/columnlog.py, Field): a sealed segment stores the
enumerations as dictionaries of their labels, booleans as booleans, integers as integers and "no value" as
null, with units and descriptions in the field metadata, so pandas and DuckDB show them as they are; read_log
gives the codes (or, asked, the labels) of sealed, pending and open parts alike; both processes declare every
column of their logs, with the labels of the codes they write."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from autopilot.commander.land_detector import LandedState
from autopilot.flightlog import BATTERY_LEVEL_CODES, COLUMNS, FIELDS, FLIGHT_MODE_CODES
from protocols.channels import PHASE_NAMES
from protocols.columnlog import (
    BOOL,
    ENUM,
    INT,
    ColumnLog,
    Field,
    _seal_pending,
    _table,
    _write_segment,
    log_dir,
    pending_name,
    read_log,
    write_schema,
)
from protocols.kinds import ControllerKind
from simulator.config import LOG_COLUMNS, log_fields
from simulator.faults.catalogue import BITS

pytestmark = pytest.mark.unit

COLS = ["t_s", "phase", "armed", "time_usec", "x_m", "faults"]
SCHEMA = {
    "t_s": Field(unit="s", description="time since release; null before it"),
    "phase": Field(ENUM, labels=("waiting", "hold", "flight", "finished")),
    "armed": Field(BOOL),
    "time_usec": Field(INT, unit="us"),
    "x_m": Field(unit="m"),
    "faults": Field(INT, bits=("a", "b")),
}


def rows(n: int, k0: int = 0) -> np.ndarray:
    """A hold of 10 rows (no time yet), then flight; a NaN position now and then (no value)."""
    k = np.arange(k0, k0 + n, dtype=float)
    hold = k < 10
    return np.column_stack([np.where(hold, np.nan, (k - 10) * 1e-3), np.where(hold, 1.0, 2.0), (k >= 5) * 1.0,
                            k * 1000.0, np.where(k % 7 == 3, np.nan, k * 0.5), k % 4])


def written(tmp_path, n: int, segment_rows: int) -> ColumnLog:
    log = ColumnLog(tmp_path / "x", COLS, segment_rows=segment_rows, schema=SCHEMA, budget=None)
    for r in rows(n):
        log.write(r)
    return log


def test_a_sealed_segment_read_by_pandas_shows_labels_booleans_nulls_and_units(tmp_path):
    log = written(tmp_path, 250, 100)
    assert log.sync()  # two segments sealed by the sealer process, from _schema.json
    log.close()  # the rest sealed here
    d = log_dir(tmp_path / "x")
    df = pd.read_parquet(d)
    assert len(df) == 250
    assert isinstance(df["phase"].dtype, pd.CategoricalDtype)
    assert list(df["phase"].cat.categories) == ["waiting", "hold", "flight", "finished"]  # code i is label i
    assert list(df["phase"].iloc[[0, 9, 10]]) == ["hold", "hold", "flight"]
    assert df["armed"].dtype == bool and not df["armed"].iloc[4] and df["armed"].iloc[5]
    assert df["time_usec"].dtype == np.int64 and df["time_usec"].iloc[-1] == 249_000
    assert df["t_s"].iloc[:10].isna().all() and df["t_s"].iloc[10] == 0.0
    assert df.attrs["units"] == {"t_s": "s", "time_usec": "us", "x_m": "m"}
    assert df.attrs["labels"] == {"phase": ["waiting", "hold", "flight", "finished"]}
    assert df.attrs["bits"] == {"faults": ["a", "b"]}
    for seg in ("seg-000000.parquet", "seg-000002.parquet"):  # the sealer's and close()'s alike
        schema = pq.read_schema(d / seg)
        assert schema.field("t_s").metadata[b"unit"] == b"s"
        assert schema.field("t_s").metadata[b"description"] == b"time since release; null before it"
        assert json.loads(schema.field("phase").metadata[b"labels"]) == ["waiting", "hold", "flight", "finished"]
        assert str(schema.field("phase").type) == "dictionary<values=string, indices=int32, ordered=0>"
        assert str(schema.field("armed").type) == "bool"
        t = pq.read_table(d / seg)
        assert t.column("x_m").null_count > 0 and not np.isnan(t.column("x_m").drop_null().to_numpy()).any()


def test_duckdb_shows_the_labels_the_nulls_and_the_units(tmp_path):
    duckdb = pytest.importorskip("duckdb")
    written(tmp_path, 250, 100).close()
    files = f"{log_dir(tmp_path / 'x')}/*.parquet"
    con = duckdb.connect()
    types = dict(con.sql(f"SELECT column_name, column_type FROM (DESCRIBE SELECT * FROM '{files}')").fetchall())
    assert types["phase"] == "VARCHAR" and types["armed"] == "BOOLEAN" and types["time_usec"] == "BIGINT"
    got = con.sql(f"SELECT phase, count(*), count(t_s) FROM '{files}' GROUP BY phase ORDER BY phase").fetchall()
    assert got == [("flight", 240, 240), ("hold", 10, 0)]  # no time before release: null, not a number
    kv = dict(con.sql(f"SELECT key, value FROM parquet_kv_metadata('{files}')").fetchall())
    assert json.loads(kv[b"PANDAS_ATTRS"])["units"]["x_m"] == "m"


def test_sealed_pending_and_open_parts_read_the_same(tmp_path):
    """A log as a killed process leaves it: one segment sealed, one pending, open rows."""
    d = log_dir(tmp_path / "x")
    d.mkdir()
    (d / "_columns.json").write_text(json.dumps(COLS))
    write_schema(d, SCHEMA)
    every = rows(300)
    _write_segment(d, 0, COLS, every[:100], SCHEMA)
    every[100:200].tofile(d / pending_name(1))
    every[200:].tofile(d / "_open.bin")
    codes, labelled = read_log(tmp_path / "x"), read_log(tmp_path / "x", labels=True)
    pd.testing.assert_frame_equal(codes, pd.DataFrame(every, columns=COLS))  # the codes, NaN where null
    pd.testing.assert_frame_equal(labelled, _table(COLS, every, SCHEMA).to_pandas())
    assert labelled.attrs["units"]["t_s"] == "s"
    _seal_pending(d, 1, len(COLS))  # the sealer's part, from _schema.json
    assert not (d / pending_name(1)).exists()
    pd.testing.assert_frame_equal(read_log(tmp_path / "x"), codes)
    pd.testing.assert_frame_equal(read_log(tmp_path / "x", labels=True), labelled)
    (d / "_open.bin").unlink()
    _write_segment(d, 2, COLS, every[200:], SCHEMA)
    pd.testing.assert_frame_equal(pd.read_parquet(d), labelled)  # pandas alone: what read_log labels


def test_a_code_the_enum_does_not_declare_keeps_its_number(tmp_path):
    r = rows(20)
    r[15, 1], r[16, 1] = 7.0, 2.5
    d = log_dir(tmp_path / "x")
    log = ColumnLog(tmp_path / "x", COLS, schema=SCHEMA, budget=None)
    for row in r:
        log.write(row)
    log.close()
    df = pd.read_parquet(d)
    assert list(df["phase"].iloc[14:17]) == ["flight", "7", "2.5"]
    pd.testing.assert_frame_equal(read_log(tmp_path / "x"), pd.DataFrame(r, columns=COLS))


def test_a_log_without_a_schema_stays_float64_and_a_schema_names_only_its_columns(tmp_path):
    log = ColumnLog(tmp_path / "plain", COLS, budget=None)
    log.write(rows(1)[0])
    log.close()
    assert set(pd.read_parquet(log_dir(tmp_path / "plain")).dtypes) == {np.dtype(float)}
    with pytest.raises(ValueError, match="names columns it does not have: y"):
        ColumnLog(tmp_path / "bad", COLS, schema={"y": Field()}, budget=None)
    with pytest.raises(ValueError):
        Field(ENUM)  # an enum without labels
    with pytest.raises(ValueError):
        Field(labels=("a",))  # labels on a float


def test_the_autopilot_declares_every_column_with_the_labels_of_its_codes():
    assert set(FIELDS) == set(COLUMNS)
    assert [FIELDS["phase"].labels[c] for c in PHASE_NAMES] == list(PHASE_NAMES.values())
    assert [FIELDS["controller"].labels[k.code] for k in ControllerKind] == [k.value for k in ControllerKind]
    assert [FIELDS["flight_mode"].labels[int(c)] for c in FLIGHT_MODE_CODES.values()] == \
        [m.value for m in FLIGHT_MODE_CODES]
    assert [FIELDS["battery_level"].labels[int(c)] for c in BATTERY_LEVEL_CODES.values()] == \
        [b.value for b in BATTERY_LEVEL_CODES]
    assert [FIELDS["landed_state"].labels[s] for s in LandedState] == [s.name.lower() for s in LandedState]
    assert {c for c, f in FIELDS.items() if f.kind == BOOL} == {"armed", "failsafe", "k_bound_active"}
    for c in COLUMNS:  # the unit in the name is the unit in the metadata
        for suffix, unit in (("_rad_s", "rad/s"), ("_rad", "rad"), ("_m", "m"), ("_s", "s"), ("_us", "us"),
                             ("_v", "V"), ("_a", "A")):
            if c.endswith(suffix):
                assert FIELDS[c].unit == unit, c
                break


def test_the_simulator_declares_every_column_with_the_labels_of_its_codes():
    fields = log_fields()
    assert set(fields) == set(LOG_COLUMNS)
    assert [fields["phase"].labels[c] for c in PHASE_NAMES] == list(PHASE_NAMES.values())
    assert [1 << i for i, _ in enumerate(fields["faults"].bits)] == [BITS[n] for n in fields["faults"].bits]
    assert fields["saturated"].kind == BOOL
    for c in LOG_COLUMNS:
        for suffix, unit in (("_rad_s", "rad/s"), ("_m_s", "m/s"), ("_rad", "rad"), ("_m", "m"), ("_s", "s"),
                             ("_v", "V"), ("_a", "A")):
            if c.endswith(suffix):
                assert fields[c].unit == unit, c
                break
