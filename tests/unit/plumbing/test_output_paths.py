"""Where the commands write (``plumbing.arguments.output_dir``): folders made with their parents where they can
be, a one-line refusal (exit 2) naming the path and why where they cannot, never a traceback; `vtav log export`
of a run's folder and of any one of its logs; a negative number where a value is expected (the home the runners
give the autopilot). No process is started, no socket opened."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pandas as pd
import pytest

from plumbing import arguments
from protocols.columnlog import ColumnLog

pytestmark = pytest.mark.unit
NOWHERE = "/proc/nosuch"  # a folder that cannot be made, whoever runs the tests (root included)


def run_main(main, argv):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


def one_line_refusal(code, err: str, path: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and path in lines[0] and "Traceback" not in err, err


def test_output_dir_makes_parents_and_says_why_it_cannot(tmp_path):
    deep = arguments.output_dir(tmp_path / "a" / "b" / "c")
    assert deep.is_dir()
    with pytest.raises(arguments.PathRefused, match=r"^/proc/nosuch: cannot create the folder: No such file"):
        arguments.output_dir(NOWHERE)
    (tmp_path / "f").write_text("x")
    with pytest.raises(arguments.PathRefused, match="not a folder"):
        arguments.output_dir(tmp_path / "f")
    with pytest.raises(arguments.PathRefused, match="cannot create the folder"):
        arguments.output_dir(tmp_path / "f" / "below")
    with pytest.raises(arguments.PathRefused, match="a folder, not a file"):
        arguments.output_file(tmp_path / "a")
    assert arguments.output_file(tmp_path / "new" / "x.csv").parent.is_dir()


def make_run(root: Path) -> Path:
    for name, n in (("simulator", 5), ("autopilot", 7)):
        log = ColumnLog(root / name, ["t_s", "a"], segment_rows=1000)
        for k in range(n):
            log.row[:] = (k * 1e-3, float(k))
            log.write()
        log.close()
    return root


def test_log_export_takes_a_run_or_any_of_its_logs_and_makes_its_out_folder(tmp_path):
    from vtav.cli import main

    run = make_run(tmp_path / "run")
    code, out, err = run_main(main, ["log", "export", str(run)])
    assert code == 0, err
    assert len(pd.read_csv(run / "simulator.csv")) == 5 and len(pd.read_csv(run / "autopilot.csv")) == 7
    for p in (run / "simulator.csv", run / "autopilot.csv"):
        p.unlink()
    for named in (run / "autopilot.parquet", run / "autopilot"):  # the dataset folder, or the log's stem
        code, out, err = run_main(main, ["log", "export", str(named)])
        assert code == 0, err
        assert (run / "autopilot.csv").exists() and not (run / "simulator.csv").exists()
    code, out, err = run_main(main, ["log", "export", str(run / "simulator.parquet"), "--out", str(tmp_path / "x/y")])
    assert code == 0 and len(pd.read_csv(tmp_path / "x" / "y" / "simulator.csv")) == 5, err


def test_log_export_refuses_in_one_line(tmp_path):
    from vtav.cli import main

    run = make_run(tmp_path / "run")
    code, _, err = run_main(main, ["log", "export", str(run), "--out", NOWHERE])
    one_line_refusal(code, err, NOWHERE)
    code, _, err = run_main(main, ["log", "export", str(tmp_path / "none")])
    one_line_refusal(code, err, str(tmp_path / "none"))
    (tmp_path / "empty").mkdir()
    code, _, err = run_main(main, ["log", "export", str(tmp_path / "empty")])
    one_line_refusal(code, err, "no column log")


class FakeClient:
    """A vehicle that streams telemetry, for the commands that record (no zenoh)."""

    def __init__(self, *a, **kw) -> None:
        self.vehicle = "v0"

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass

    def telemetry(self, count=None, duration=None):
        n = count or 4
        for k in range(n):
            yield {"vehicle": "v0", "seq": k, "t_s": k * 0.02, "wall_time_s": 100.0 + k * 0.02, "roll_rad": 0.01,
                   "pitch_rad": 0.0, "v_roll": 0.0, "v_pitch": 0.0, "cmd0_rad_s": 1.0, "cmd1_rad_s": 1.0,
                   "cmd2_rad_s": 1.0, "loop_jitter_s": 0.0, "loop_period_s": 0.001}


def test_gcs_record_makes_the_folder_or_refuses_before_connecting(tmp_path, monkeypatch):
    import gcs.client
    from gcs.cli import main

    monkeypatch.setattr(gcs.client, "Client", FakeClient)
    target = tmp_path / "new" / "dir" / "x.csv"
    code, out, err = run_main(main, ["record", str(target), "--count", "3"])
    assert code == 0 and len(pd.read_csv(target)) == 3, err

    def no_connection(*a, **kw):
        raise AssertionError("connected for a file that cannot be written")

    monkeypatch.setattr(gcs.client, "Client", no_connection)
    for bad in (f"{NOWHERE}/x.csv", str(target / "y.csv")):  # a folder that cannot be made; a file in the way
        code, _, err = run_main(main, ["record", bad])
        one_line_refusal(code, err, bad)
    code, _, err = run_main(main, ["plot", str(target), "-o", f"{NOWHERE}/x.png"])
    one_line_refusal(code, err, NOWHERE)


def test_a_scenario_run_into_a_folder_that_cannot_be_made_starts_nothing(monkeypatch):
    import vtav.runner.run
    from vtav.cli import main

    def started(*a, **kw):
        raise AssertionError("a process was started")

    monkeypatch.setattr(vtav.runner.run, "start_in_group", started)
    code, _, err = run_main(main, ["scenario", "run", "nominal", "--quiet", "--out", NOWHERE])
    one_line_refusal(code, err, NOWHERE)


def test_the_processes_refuse_a_log_folder_that_cannot_be_made():
    from simulator.app import main

    code, _, err = run_main(main, ["--scenario", "nominal", "--listen", "udpin:127.0.0.1:0", "--wait", "1",
                                   "--log-dir", NOWHERE, "--quiet"])
    one_line_refusal(code, err, NOWHERE)


def test_home_in_the_southern_and_western_hemispheres_reaches_the_autopilot():
    """The runners give ``--home LAT,LON,ALT``; a negative latitude was read as an unknown option."""
    from autopilot.app import build_parser
    from plumbing.run_settings import RunSettings

    settings = RunSettings(rate_hz=1000.0, kinematics="quaternion", home=(-33.9, -151.2, 10.0), ground=True)
    assert build_parser().parse_args(settings.as_args()).home == "-33.9,-151.2,10.0"
