"""Figures laid out like the paper's: roll and pitch, rotor inputs, adaptive gains; one column per controller.

The settling time of the metrics (``vtav/runner/metrics.py``) is drawn on the angles: a dotted line where the run
settled, the words "not settled" where it has no settling time (never a line at 0 s)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from protocols.channels import PHASE_FLIGHT  # noqa: E402
from vtav.runner.metrics import SETTLE_RAD, settling_time  # noqa: E402

NOT_SETTLED = "not settled"  # the label of a run with no settling time


def _column(axes, sim, ap, trim, title: str) -> None:
    fl = sim[sim["phase"] == PHASE_FLIGHT]
    t = fl["t_s"].to_numpy()
    ax = axes[0]
    ax.plot(t, fl["roll_rad"], label="roll φ")
    ax.plot(t, fl["pitch_rad"], label="pitch θ")
    ax.axhline(0.0, color="k", lw=0.5)
    _settling(ax, t, fl["roll_rad"].to_numpy(), fl["pitch_rad"].to_numpy())
    ax.set_ylabel("angle [rad]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    for i in range(3):
        ax.plot(t, fl[f"cmd{i}_rad_s"].to_numpy() - trim[i], lw=0.8, label=f"δω{i}")
    ax.set_ylabel("rotor input δω [rad/s]")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    if ap is not None and np.isfinite(ap["k_roll"]).any():
        apf = ap[(ap["phase"] == PHASE_FLIGHT) & (ap["t_s"] >= 0)]
        ax.plot(apf["t_s"], apf["k_roll"], label="K_φ")
        ax.plot(apf["t_s"], apf["k_pitch"], label="K_θ", ls="--")
        ax.legend(loc="lower right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no adaptive gain (PID)", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("adaptive gain K")
    ax.set_xlabel("time [s]")
    for a in axes:
        a.grid(True, alpha=0.3)


def _settling(ax, t, roll, pitch) -> None:
    """The settling time as the metrics have it: a dotted line where the run settled, else the words."""
    settled = settling_time(t, roll, pitch) if len(t) and np.isfinite(roll).all() and np.isfinite(pitch).all() \
        else None
    if settled is None:
        ax.text(0.02, 0.95, f"{NOT_SETTLED} (not within {SETTLE_RAD:g} rad to the end)",
                transform=ax.transAxes, ha="left", va="top", fontsize=8, color="C3")
    else:
        ax.axvline(settled, color="k", ls=":", lw=1.0, label=f"settled at {settled:.2f} s")


def draw_runs(runs: list[tuple], suptitle: str):
    """The figure of ``runs``: (title, sim DataFrame, autopilot DataFrame or None, trim) per column."""
    fig, axes = plt.subplots(3, len(runs), figsize=(6.0 * len(runs), 8.0), squeeze=False, sharex="col")
    for j, (title, sim, ap, trim) in enumerate(runs):
        _column(axes[:, j], sim, ap, trim, title)
    fig.suptitle(suptitle)
    fig.tight_layout()
    return fig


def plot_runs(runs: list[tuple], path: Path, suptitle: str) -> Path:
    """``runs`` (as :func:`draw_runs`) drawn to the PNG ``path``."""
    fig = draw_runs(runs, suptitle)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
