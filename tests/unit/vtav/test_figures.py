"""The run's figure (``vtav/runner/figures.py``) draws the settling time of the metrics: a dotted line where the
run settled, the words "not settled" where it has none, never a line at 0 s. Checked on the figure's artists."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.unit


def flight(roll) -> pd.DataFrame:
    from protocols.channels import PHASE_FLIGHT

    t = np.arange(len(roll)) * 0.01
    return pd.DataFrame({"phase": PHASE_FLIGHT, "t_s": t, "roll_rad": roll, "pitch_rad": 0.0 * t,
                         **{f"cmd{i}_rad_s": 0.0 * t for i in range(3)}})


@pytest.mark.parametrize("case", ["settled", "not settled", "not finite"])
def test_the_figure_draws_the_settling_time_or_says_not_settled(case):
    import matplotlib.pyplot as plt

    from vtav.runner.figures import draw_runs
    from vtav.runner.metrics import settling_time

    t = np.arange(1000) * 0.01
    roll = {"settled": 0.3 * np.exp(-t), "not settled": 0.05 + 0.02 * np.cos(3 * t),
            "not finite": np.where(t < 9, 0.3 * np.exp(-t), math.nan)}[case]
    fig = draw_runs([("SAC", flight(roll), None, (0.0, 0.0, 0.0))], "x")
    try:
        ax = fig.axes[0]
        lines = [ln for ln in ax.lines if ln.get_label().startswith("settled at")]
        texts = [tx.get_text() for tx in ax.texts]
        if case == "settled":
            ts = settling_time(t, roll, 0 * t)
            assert len(lines) == 1 and list(lines[0].get_xdata()) == [ts, ts] and ts > 3.0
            assert not any("not settled" in tx for tx in texts)
        else:  # no line anywhere on the time axis: the words
            assert not lines and any(tx.startswith("not settled") for tx in texts)
            assert all(len(set(ln.get_xdata())) > 1 for ln in ax.lines if ln.get_label() in ("roll φ", "pitch θ"))
    finally:
        plt.close(fig)
