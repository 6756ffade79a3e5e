"""`vtav gcs record`: telemetry to a CSV file (one column per field) or a JSONL file (one sample a line)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from gcs.client import Client, GcsError
from plumbing.arguments import PathRefused, output_file
from protocols.zenoh_keys import TELEMETRY_NAMES

JSONL_SUFFIXES = (".jsonl", ".ndjson", ".json")


def file_format(path: str | Path) -> str:
    """``'csv'`` or ``'jsonl'`` from the file name; GcsError for any other suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return "csv"
    if suffix in JSONL_SUFFIXES:
        return "jsonl"
    raise GcsError(f"{path}: suffix {suffix or '(none)'!r} is not accepted; accepted: .csv, .jsonl")


def record(client: Client, path: str | Path, duration: float | None = None, count: int | None = None) -> int:
    """Write telemetry samples to ``path`` for ``duration`` seconds / ``count`` samples (or until
    interrupted); returns how many were written. The file is complete after an interruption too. Its folder is
    made where it is not there; PathRefused (the path and why) where the file cannot be written."""
    fmt = file_format(path)
    n = 0
    try:
        f = open(output_file(path), "w", newline="", encoding="utf-8")
    except OSError as e:
        raise PathRefused(f"{path}: cannot write the file: {e.strerror or e}") from None
    with f:
        writer = None
        if fmt == "csv":
            writer = csv.DictWriter(f, fieldnames=list(TELEMETRY_NAMES), extrasaction="ignore")
            writer.writeheader()
        try:
            for msg in client.telemetry(count=count, duration=duration):
                if writer is not None:
                    writer.writerow({k: ("" if v is None else v) for k, v in msg.items()})
                else:
                    f.write(json.dumps(msg) + "\n")
                n += 1
        except KeyboardInterrupt:
            pass
    return n
