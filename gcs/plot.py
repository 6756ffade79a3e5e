"""`vtav gcs plot`: a recorded telemetry file (CSV or JSONL) drawn to a PNG with matplotlib."""

from __future__ import annotations

import math
from pathlib import Path

from gcs.client import GcsError
from gcs.record import file_format


def load(path: str | Path):
    """The recorded samples as a pandas DataFrame; GcsError when the file is missing, empty or unreadable."""
    import pandas as pd

    p = Path(path)
    if not p.exists():
        raise GcsError(f"{p}: no such file")
    try:
        df = pd.read_csv(p) if file_format(p) == "csv" else pd.read_json(p, lines=True)
    except ValueError as e:
        raise GcsError(f"{p}: not a telemetry recording ({e})") from None
    if df.empty or "roll_rad" not in df.columns:
        raise GcsError(f"{p}: no telemetry samples (a file written by `vtav gcs record` is expected)")
    return df


def time_axis(df):
    """Seconds since release where the recording has them (t_s >= 0), else since its first sample."""
    if "t_s" in df.columns and (df["t_s"] >= 0).all():
        return df["t_s"], "time since release (s)"
    return df["wall_time_s"] - df["wall_time_s"].iloc[0], "time since the first sample (s)"


def plot(path: str | Path, png: str | Path, title: str | None = None) -> Path:
    """Attitude and setpoint, adaptive gains, controller output, rotor commands and loop timing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = load(path)
    t, xlabel = time_axis(df)
    deg = 180.0 / math.pi
    fig, axes = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    ax = axes[0]
    for col, label in (("roll_rad", "roll"), ("pitch_rad", "pitch")):
        ax.plot(t, df[col] * deg, label=label)
        ref = "ref_" + col
        if ref in df.columns:
            ax.plot(t, df[ref] * deg, "--", label=f"{label} setpoint")
    ax.set_ylabel("angle (deg)\npaper frame")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    for col in ("k_roll", "k_pitch"):
        if col in df.columns and df[col].notna().any():
            ax.plot(t, df[col], label=col)
    ax.set_ylabel("adaptive gain K")
    if ax.lines:
        ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    for col in ("v_roll", "v_pitch"):
        ax.plot(t, df[col], label=col)
    ax.set_ylabel("controller v\n(rad/s²)")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[3]
    for i in range(3):
        ax.plot(t, df[f"cmd{i}_rad_s"], label=f"fan {i}")
    ax.set_ylabel("rotor command\n(rad/s)")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[4]
    ax.plot(t, df["loop_jitter_s"] * 1e3, label="jitter")
    ax.plot(t, df["loop_period_s"] * 1e3, label="period")
    ax.set_ylabel("loop (ms)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel(xlabel)
    vid = df["vehicle"].iloc[0] if "vehicle" in df.columns else "?"
    fig.suptitle(title or f"vehicle {vid}: {len(df)} telemetry samples from {Path(path).name}")
    fig.tight_layout()
    out = Path(png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
