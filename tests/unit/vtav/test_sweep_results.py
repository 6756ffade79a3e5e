"""The campaign's results without processes: batches written whole as new files, read back as one table with the
same columns whatever the rows (failed ones too), the keys a resumed campaign skips, the progress line, and the
table and plots drawn from rows made here."""

from __future__ import annotations

import io
import json
import os

import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vtav.sweep import results
from vtav.sweep.engine import Progress
from vtav.sweep.plot import PlotError, plot
from vtav.sweep.table import table
from vtav.sweep.task import RUN_PREFIX, clean_stale, error_row, flatten

pytestmark = pytest.mark.unit
EXAMPLES = int(os.environ.get("VTAV_HYPOTHESIS_EXAMPLES", "40"))
LAG, ALPHA = "simulator.actuators.lag_rad_s", "simulator.vehicle.alpha"


def task(key: str, lag: float, alpha=(0.5, 0.5, 0.5), controller: str = "sac") -> dict:
    return {"key": key, "map": "", "inputs": {LAG: lag, ALPHA: tuple(alpha)}, "scenario_name": "unmodeled",
            "controller": controller, "estimator": "truth", "seed": 1}


def ok_row(key: str, lag: float, outcome: str, controller: str = "sac", **metrics) -> dict:
    row = error_row(task(key, lag, controller=controller), "x")
    row.update(error=None, outcome=outcome, settling_time_s=metrics.get("settling", None), host="h",
               **flatten({"gain_max": {"roll": 100.0 + lag, "pitch": 90.0} if controller == "sac" else None}))
    row["max_abs_roll_rad"] = 0.2 + lag / 100
    return row


SCHEMA = results.schema(results.axis_types({LAG: [2.0, 20.0], ALPHA: [(0.5, 0.5, 0.5)]}))


def test_batches_are_new_files_read_back_as_one_table(tmp_path):
    a = [ok_row("k1", 2.0, "settled", settling=1.5), ok_row("k2", 20.0, "diverged", controller="pid")]
    b = [error_row(task("k3", 20.0), "the simulator was killed by SIGKILL")]
    f1 = results.write_batch(tmp_path, a, SCHEMA)
    f2 = results.write_batch(tmp_path, b, SCHEMA)
    assert f1 != f2 and f1.exists() and f2.exists()
    assert not [p for p in results.results_dir(tmp_path).iterdir() if p.name.startswith(".")]  # no half files
    df = pd.read_parquet(results.results_dir(tmp_path))  # pandas reads the folder as it is
    assert sorted(df["key"]) == ["k1", "k2", "k3"] and results.done_keys(tmp_path) == {"k1", "k2", "k3"}
    assert list(results.read(tmp_path).columns) == [f.name for f in SCHEMA]
    k3 = df.set_index("key").loc["k3"]
    assert pd.isna(k3["outcome"]) and "SIGKILL" in k3["error"] and json.loads(k3[ALPHA]) == [0.5, 0.5, 0.5]
    assert df.set_index("key").loc["k1", "gain_max.roll"] == 102.0
    assert pd.isna(df.set_index("key").loc["k2", "gain_max.roll"])  # PID has no adaptive gain


def test_a_file_of_an_earlier_version_without_a_column_still_reads(tmp_path):
    old = results.schema({LAG: results.F}).remove(results.schema({LAG: results.F}).get_field_index("run_wall_s"))
    results.write_batch(tmp_path, [ok_row("k1", 2.0, "settled")], old)
    results.write_batch(tmp_path, [dict(ok_row("k2", 20.0, "settled"), run_wall_s=1.5)], SCHEMA)
    df = results.read(tmp_path).set_index("key")
    assert pd.isna(df.loc["k1", "run_wall_s"]) and df.loc["k2", "run_wall_s"] == 1.5


def _rows(mix) -> list[dict]:
    return [error_row(task(f"k{i}", lag, controller=c), "boom") if outcome == "error"
            else ok_row(f"k{i}", lag, outcome, controller=c, settling=1.0) for i, (lag, outcome, c) in enumerate(mix)]


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from([2.0, 5.0, 20.0]), st.sampled_from(results.OUTCOMES),
                          st.sampled_from(["sac", "pid"])), min_size=1, max_size=12))
def test_the_table_counts_any_mix_of_outcomes(tmp_path, mix):
    out = tmp_path / f"t{len(list(tmp_path.iterdir()))}"
    results.write_batch(out, _rows(mix), SCHEMA)
    text = table(results.read(out))
    for c in {r[2] for r in mix}:
        line = next(ln.split() for ln in text.splitlines() if ln.split()[1:2] == [c])
        counts = [int(x) for x in line[2:7]]
        assert counts[0] == sum(counts[1:]) == sum(1 for r in mix if r[2] == c)
        assert counts[1:] == [sum(1 for r in mix if r[2] == c and r[1] == o) for o in results.OUTCOMES]


def test_plots_draw_every_outcome_and_cells_without_colour(tmp_path):
    mix = [(2.0, "settled", "sac"), (5.0, "not_settled", "sac"), (20.0, "error", "sac"), (2.0, "diverged", "pid"),
           (5.0, "diverged", "pid"), (20.0, "diverged", "pid")]  # PID: not one cell with a colour
    results.write_batch(tmp_path, _rows(mix), SCHEMA)
    df = results.read(tmp_path)
    for y, name in ((None, "line.png"), (ALPHA, "heat.png")):
        png = plot(df, LAG, y, "max_abs_roll_rad", tmp_path / name)
        import matplotlib.image as mpimg

        h, w, _ = mpimg.imread(png).shape
        assert w > 400 and h > 300


def test_a_plot_of_what_is_not_there_says_what_is(tmp_path):
    results.write_batch(tmp_path, [ok_row("k1", 2.0, "settled")], SCHEMA)
    df = results.read(tmp_path)
    with pytest.raises(PlotError, match=LAG):
        plot(df, "simulator.vehicle.mass_kg", None, "settling_time_s", tmp_path / "x.png")
    with pytest.raises(PlotError, match="no metric"):
        plot(df, LAG, None, "speed", tmp_path / "x.png")
    with pytest.raises(PlotError, match="no map"):
        plot(df, LAG, None, "settling_time_s", tmp_path / "x.png", map_name="other")
    assert not (tmp_path / "x.png").exists()


def test_the_progress_line_counts_errors_and_says_what_is_left():
    buf = io.StringIO()
    p = Progress(4, buf, live=True)
    p.update(error=False)
    p.update(error=True)
    assert "2/4 done, 1 errors" in p.line() and "runs/min" in p.line() and "ETA -" not in p.line()
    p.close()
    assert buf.getvalue().endswith("\n")


def test_off_a_terminal_the_progress_is_a_line_every_tenth_of_the_runs():
    buf = io.StringIO()
    p = Progress(30, buf, live=False)
    for _ in range(30):
        p.update(error=False)
    p.close()
    lines = buf.getvalue().splitlines()
    assert [ln.split(" done")[0] for ln in lines] == [f"[sweep] {k}/30" for k in (3, 6, 9, 12, 15, 18, 21, 24, 27, 30)]
    assert "\r" not in buf.getvalue()


def test_a_dead_workers_run_folders_are_cleaned_and_a_live_ones_kept(tmp_path):
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()  # its pid is gone
    dead = tmp_path / f"{RUN_PREFIX}abc123-p{p.pid}-x1"
    live = tmp_path / f"{RUN_PREFIX}abc123-p{os.getpid()}-x2"
    other = tmp_path / f"{RUN_PREFIX}notours"
    for d in (dead, live, other):
        d.mkdir()
    assert clean_stale(tmp_path) == [dead]
    assert not dead.exists() and live.exists() and other.exists()


def test_retrying_errors_runs_only_the_failed_points_and_their_newest_row_is_read(tmp_path):
    results.write_batch(tmp_path, [ok_row("k1", 2.0, "settled"), error_row(task("k2", 20.0), "timed out")], SCHEMA)
    assert results.done_keys(tmp_path) == {"k1", "k2"}  # a plain resume runs nothing
    assert results.done_keys(tmp_path, errors=False) == {"k1"}  # --retry-errors runs k2 again
    results.write_batch(tmp_path, [ok_row("k2", 20.0, "diverged")], SCHEMA)
    df = results.read(tmp_path).set_index("key")
    assert len(df) == 2 and df.loc["k2", "outcome"] == "diverged" and pd.isna(df.loc["k2", "error"])
    assert results.done_keys(tmp_path, errors=False) == {"k1", "k2"}
    assert len(pd.read_parquet(results.results_dir(tmp_path))) == 3  # nothing rewritten: the old row stays


def test_a_line_plot_draws_a_run_with_no_settling_time_as_not_settled_never_at_zero(tmp_path):
    """A 1-D plot drew `not_settled` runs at 0.00 s, which reads as settling at once."""
    import matplotlib.pyplot as plt

    from vtav.sweep.plot import MARKER, NO_VALUE_BAND, NO_VALUE_Y, figure

    rows = [ok_row("k1", 2.0, "settled", settling=6.5), ok_row("k2", 5.0, "not_settled"),
            ok_row("k3", 20.0, "diverged"), error_row(task("k4", 50.0), "boom")]
    results.write_batch(tmp_path, rows, SCHEMA)
    fig = figure(results.read(tmp_path), LAG, None, "settling_time_s")
    try:
        ax = fig.axes[0]
        drawn = {ln.get_label(): ln for ln in ax.lines if ln.get_marker() in MARKER.values()}
        assert list(drawn["settled"].get_ydata()) == [6.5]
        for outcome, x in (("not_settled", 5.0), ("diverged", 20.0), ("error", 50.0)):
            band = drawn[f"{outcome.replace('_', ' ')}: no settling_time_s"]
            assert list(band.get_xdata()) == [x] and list(band.get_ydata()) == [NO_VALUE_Y]
            assert band.get_transform() == ax.get_xaxis_transform()  # the panel's height, not a value of 0 s
            assert band.get_marker() == MARKER[outcome]
        valued = [y for ln in ax.lines if ln.get_transform() != ax.get_xaxis_transform() for y in ln.get_ydata()]
        assert 0.0 not in valued  # nothing drawn at 0 s
        lo, hi = ax.get_ylim()  # the band is above every value and every tick of the axis
        assert all(t <= lo + (hi - lo) * NO_VALUE_BAND for t in ax.get_yticks()) and NO_VALUE_Y > NO_VALUE_BAND
        assert "none" in [t.get_text() for t in ax.texts]
    finally:
        plt.close(fig)


def test_a_run_two_maps_share_is_in_the_plot_and_table_of_each(tmp_path):
    """The same run reached by two maps ran once and its row names one of them: read for each map, the other
    gets a copy with its own map and axis values, and a run no map reaches is not invented."""
    from types import SimpleNamespace as P

    lag_only = [ok_row("shared", 2.0, "settled", settling=1.0), ok_row("k2", 20.0, "diverged")]
    for r in lag_only:
        r["map"] = "lag"
    results.write_batch(tmp_path, lag_only, SCHEMA)
    runs = [P(key="shared", map="lag", inputs={LAG: 2.0}), P(key="k2", map="lag", inputs={LAG: 20.0}),
            P(key="shared", map="alpha", inputs={ALPHA: (0.5, 0.5, 0.5)}), P(key="never", map="alpha", inputs={})]
    df = results.with_shared_runs(results.read(tmp_path), runs)
    assert sorted(zip(df["map"], df["key"], strict=True)) == [("alpha", "shared"), ("lag", "k2"), ("lag", "shared")]
    copy = df[df["map"] == "alpha"].iloc[0]
    assert copy["outcome"] == "settled" and copy["settling_time_s"] == 1.0
    assert json.loads(copy[ALPHA]) == [0.5, 0.5, 0.5] and pd.isna(copy[LAG])
    assert "alpha" in table(df) and "lag" in table(df)
