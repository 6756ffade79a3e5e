"""Columnar logs of the processes: float64 rows appended to ``NAME.bin`` (flushed at least every second, so a
crash loses at most the last second), converted to ``NAME.csv`` (pandas reads it) when the process ends.
``read_log`` opens either form, so the scenario runner can read a log of a process that crashed."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np


class ColumnLog:
    def __init__(self, path_stem: str | Path, columns: list[str], flush_s: float = 1.0) -> None:
        self.stem = Path(path_stem)
        self.columns = list(columns)
        self.stem.parent.mkdir(parents=True, exist_ok=True)
        Path(str(self.stem) + ".columns.json").write_text(json.dumps(self.columns))
        self._f = open(str(self.stem) + ".bin", "wb", buffering=1 << 20)
        self._flush_s = flush_s
        self._last = time.monotonic()
        self._n = 0
        self.row = np.zeros(len(columns))

    def write(self, row: np.ndarray | None = None) -> None:
        """Append one row (default: ``self.row``, which callers may fill in place)."""
        self._f.write((self.row if row is None else row).tobytes())
        self._n += 1
        if self._n & 255 == 0:
            now = time.monotonic()
            if now - self._last >= self._flush_s:
                self._f.flush()
                self._last = now

    def close(self, csv: bool = True) -> None:
        if self._f.closed:
            return
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        if csv:
            df = read_log(self.stem)
            df.to_csv(str(self.stem) + ".csv", index=False, float_format="%.9g")
            os.remove(str(self.stem) + ".bin")


def read_log(path_stem: str | Path):
    """A DataFrame of a log, from its CSV or, if the process died before writing one, its raw rows."""
    import pandas as pd

    stem = Path(path_stem)
    csv = Path(str(stem) + ".csv")
    if csv.exists():
        return pd.read_csv(csv)
    cols = json.loads(Path(str(stem) + ".columns.json").read_text())
    raw = np.fromfile(str(stem) + ".bin", dtype=np.float64)
    n = len(raw) // len(cols)
    return pd.DataFrame(raw[: n * len(cols)].reshape(n, len(cols)), columns=cols)
