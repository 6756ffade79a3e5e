"""Figures laid out like the paper's: roll and pitch, rotor inputs, adaptive gains; one column per controller."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from protocols.channels import PHASE_FLIGHT  # noqa: E402


def _column(axes, sim, ap, trim, title: str) -> None:
    fl = sim[sim["phase"] == PHASE_FLIGHT]
    t = fl["t_s"].to_numpy()
    ax = axes[0]
    ax.plot(t, fl["roll_rad"], label="roll φ")
    ax.plot(t, fl["pitch_rad"], label="pitch θ")
    ax.axhline(0.0, color="k", lw=0.5)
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


def plot_runs(runs: list[tuple], path: Path, suptitle: str) -> Path:
    """``runs``: (title, sim DataFrame, autopilot DataFrame or None, trim) per column."""
    fig, axes = plt.subplots(3, len(runs), figsize=(6.0 * len(runs), 8.0), squeeze=False, sharex="col")
    for j, (title, sim, ap, trim) in enumerate(runs):
        _column(axes[:, j], sim, ap, trim, title)
    fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
