"""What a golden entry is and how two are compared: the digests of tables of float64 columns, the values at
a few fixed instants, and a failure message that says which run, which columns and the first instant that
differ. Shared by the two golden tests and ``python -m tests.golden.regenerate``.

A table's digest is sha256 over, for each column in its fixed order, the column's name, a NUL and its values as
little-endian float64 bytes; every NaN is written as the one quiet NaN (a NaN's sign and payload are no
behaviour), everything else bit for bit (-0.0 is not 0.0). Each column also has its own digest (the first 16
hex digits of the same over that column alone), so a mismatch names the columns.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REGENERATE = "python -m tests.golden.regenerate"  # (make golden)
_NAN = np.float64("nan")


def canonical(values) -> bytes:
    a = np.asarray(values, dtype="<f8")
    a = np.where(np.isnan(a), _NAN, a)
    return np.ascontiguousarray(a, dtype="<f8").tobytes()


def column_digests(columns: list[str], data: np.ndarray) -> tuple[str, dict[str, str]]:
    """The table's digest and each column's; ``data`` has one column per name, rows in order."""
    data = np.asarray(data, dtype=float).reshape(-1, len(columns))
    whole = hashlib.sha256(f"{len(data)} rows\0".encode())
    per = {}
    for j, name in enumerate(columns):
        b = name.encode() + b"\0" + canonical(data[:, j])
        whole.update(b)
        per[name] = hashlib.sha256(b).hexdigest()[:16]
    return whole.hexdigest(), per


def json_digest(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, allow_nan=True).encode()).hexdigest()


def plain(v):
    """A value as the JSON file holds it: NaN as null, numbers as Python floats (their repr round-trips)."""
    if v is None:
        return None
    v = float(v)
    return None if math.isnan(v) else v


def row_near(t: np.ndarray, instant: float) -> int | None:
    """The row whose time is nearest ``instant`` (rows without a time skipped); None when none is within 1 ms."""
    ok = np.isfinite(t)
    if not ok.any():
        return None
    d = np.where(ok, np.abs(t - instant), np.inf)
    i = int(np.argmin(d))
    return i if d[i] <= 1e-3 + 1e-9 else None


def instants(tables: dict[str, tuple[list[str], np.ndarray, int]], times: tuple[float, ...]) -> dict:
    """``tables``: name -> (columns, data, index of the time column). The rows nearest each time, per table."""
    out = {}
    for t in times:
        at = {}
        for name, (cols, data, ti) in tables.items():
            i = row_near(data[:, ti], t)
            at[name] = None if i is None else {"row": i, **{c: plain(data[i, j]) for j, c in enumerate(cols)}}
        out[f"{t:g}"] = at
    return out


def entry(tables: dict[str, tuple[list[str], np.ndarray, int]], times: tuple[float, ...], **extra) -> dict:
    """One golden entry: rows, per-column digests and values at ``times`` of each table, and ``extra`` (JSON
    values compared as they are, such as metrics or replies); ``digest`` covers all of it."""
    digests, columns = {}, {}
    for name, (cols, data, _) in tables.items():
        digests[name], columns[name] = column_digests(cols, data)
    e = {"rows": {name: int(len(data)) for name, (_, data, _) in tables.items()}}
    e["digest"] = hashlib.sha256(json.dumps([digests, {k: json_digest(v) for k, v in extra.items()}],
                                            sort_keys=True).encode()).hexdigest()
    e["tables"] = digests
    e.update(extra)
    e["columns"] = columns
    e["instants"] = instants(tables, times)
    return e


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    return a == b


def _show(v) -> str:
    return "NaN" if v is None else repr(v)


def _first_difference(a: list, b: list) -> str:
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return f"first at [{i}]: stored {x!r}, now {y!r}"
    return f"stored {len(a)} items, now {len(b)}"


def differences(name: str, stored: dict | None, now: dict, max_columns: int = 12) -> list[str]:
    """What differs between a stored entry and a new one, for a person to read; [] when the digests agree."""
    if stored is None:
        return [f"{name}: not in the golden file (new? `{REGENERATE}` adds it)"]
    if stored.get("digest") == now["digest"]:
        return []
    out = [f"{name}: the digest differs"]
    for table, n in now["rows"].items():
        was = stored.get("rows", {}).get(table)
        if was != n:
            out.append(f"  {table}: {was} rows stored, {n} now")
    for table, cols in now["columns"].items():
        old = stored.get("columns", {}).get(table, {})
        changed = [c for c in cols if c in old and old[c] != cols[c]]
        added = [c for c in cols if c not in old]
        gone = [c for c in old if c not in cols]
        if changed:
            more = f" (+{len(changed) - max_columns} more)" if len(changed) > max_columns else ""
            out.append(f"  {table}: columns that differ: {', '.join(changed[:max_columns])}{more}")
        if added:
            out.append(f"  {table}: new columns: {', '.join(added)}")
        if gone:
            out.append(f"  {table}: columns no longer there: {', '.join(gone)}")
    for key, value in now.items():
        if key in ("rows", "digest", "tables", "columns", "instants"):
            continue
        was = stored.get(key)
        if was == value:
            continue
        if isinstance(value, dict) and isinstance(was, dict):
            keys = [k for k in value.keys() | was.keys() if was.get(k) != value.get(k)]
            out.append(f"  {key} differ: " + "; ".join(f"{k}: stored {was.get(k)!r}, now {value.get(k)!r}"
                                                       for k in sorted(keys)[:max_columns]))
        elif isinstance(value, list) and isinstance(was, list):
            out.append(f"  {key} differ: {_first_difference(was, value)}")
        else:
            out.append(f"  {key}: stored {was!r}, now {value!r}")
    first = None
    for t, at in now["instants"].items():
        old_at = stored.get("instants", {}).get(t, {})
        diffs = []
        for table, row in at.items():
            old = old_at.get(table)
            if old is None or row is None:
                if old != row:
                    diffs.append(f"{table}: stored {'no row' if old is None else 'a row'}, now "
                                 f"{'no row' if row is None else 'a row'}")
                continue
            diffs += [f"{table}.{c}: stored {_show(old.get(c))}, now {_show(v)}" for c, v in row.items()
                      if c not in old or not _same(old[c], v)]
        if diffs:
            first = (t, diffs)
            break
    if first is not None:
        t, diffs = first
        more = f" (+{len(diffs) - max_columns} more)" if len(diffs) > max_columns else ""
        out.append(f"  first stored instant that differs: t = {t} s: " + "; ".join(diffs[:max_columns]) + more)
    else:
        out.append("  the values at every stored instant agree: the first difference lies between them")
    return out


def load(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def save(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")


def report(stored: dict, now: dict) -> list[str]:
    """Every difference between two golden files (entries added, changed, gone)."""
    out = []
    for name in now:
        out += differences(name, stored.get(name), now[name])
    out += [f"{name}: in the golden file, no longer made (a run taken away?)" for name in stored if name not in now]
    return out
