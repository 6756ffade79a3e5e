"""The flight logs of a run are readable by standard tools: pymavlink's mavlogdump.py for the .tlog files,
pandas for the columnar logs; and a bad scenario file fails with the file, the key and what is accepted."""

import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from autopilot.flightlog import COLUMNS
from protocols.columnlog import read_log
from vtav.runner.run import RunSpec, run

pytestmark = pytest.mark.sitl


def tree_bytes(root: Path) -> int:
    """Bytes in the files under ``root`` now; a file renamed or removed while it is listed (a log's open
    part becoming pending, a segment the cap removes) is left out."""
    total = 0
    for p in root.rglob("*"):
        try:
            if p.is_file():
                total += p.stat().st_size
        except FileNotFoundError:
            pass
    return total


def mavlogdump(path: Path, kind: str) -> list[str]:
    exe = shutil.which("mavlogdump.py", path=str(Path(sys.executable).parent)) or "mavlogdump.py"
    p = subprocess.run([sys.executable, exe, "--types", kind, str(path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return [ln for ln in p.stdout.splitlines() if kind in ln]


def test_tlogs_and_columnar_logs_open_in_standard_tools(tmp_path):
    m = run(RunSpec("nominal", "sac", "truth", None, 1.0, 1, tmp_path, progress=False))
    steps = m["cycles"]
    assert steps == 3000  # 2 s hold + 1 s flight
    assert len(mavlogdump(tmp_path / "autopilot.tlog", "HIL_ACTUATOR_CONTROLS")) == steps
    assert len(mavlogdump(tmp_path / "simulator.tlog", "HIL_SENSOR")) == steps
    assert len(mavlogdump(tmp_path / "simulator.tlog", "HIL_STATE")) >= steps
    ap = read_log(tmp_path / "autopilot")
    assert list(ap.columns) == COLUMNS and len(ap) == steps
    assert ap["k_roll"].iloc[-1] > 50.0
    sim = read_log(tmp_path / "simulator")
    assert len(sim) == steps + 1
    assert (tmp_path / "nominal.png").stat().st_size > 10000


def test_the_parquet_logs_of_a_run_say_what_their_codes_mean(tmp_path):
    """The sealed logs of a lockstep run as pandas and DuckDB read them, with no help from this project:
    phases and modes as their labels, booleans, units in the field metadata, no flight time before release."""
    import duckdb
    import pandas as pd
    import pyarrow.parquet as pq

    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "vtav.cli", "scenario", "run", "nominal", "--estimator", "truth",
                        "--duration", "1", "--out", str(tmp_path), "--quiet"], capture_output=True, text=True,
                       timeout=300)
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stderr
    # a cold run says its own fixed cost: the start and the stop around its stepping, within the command's time
    cost = json.loads((tmp_path / "metrics.json").read_text())["fixed_cost_s"]
    assert 0 < cost["start"] and 0 < cost["stepping"] and 0 <= cost["stop"], cost
    assert cost["start"] + cost["stepping"] + cost["stop"] < wall, (cost, wall)
    line = re.search(r"fixed cost ([\d.]+) s cold: start ([\d.]+) \+ stop ([\d.]+), against ([\d.]+) s of stepping",
                     p.stdout)
    assert line, p.stdout
    assert [float(x) for x in line.groups()[1:]] == pytest.approx([cost["start"], cost["stop"], cost["stepping"]],
                                                                 abs=0.006)  # printed to 10 ms
    ap = pd.read_parquet(tmp_path / "autopilot.parquet")
    assert len(ap) == 3000 and list(ap.columns) == COLUMNS
    assert ap["phase"].value_counts().to_dict() == {"hold": 2000, "flight": 1000, "waiting": 0, "finished": 0}
    assert ap.loc[ap["phase"] == "hold", "t_s"].isna().all()  # null before release, not -1
    assert ap.loc[ap["phase"] == "flight", "t_s"].iloc[0] == 0.0 and ap["t_s"].notna().sum() == 1000
    assert set(ap["controller"]) == {"sac"} and set(ap["landed_state"]) == {"in_air"}  # 1000 m up
    assert ap["armed"].dtype == bool and not ap["armed"].iloc[0] and ap["armed"].iloc[-1]
    assert ap.attrs["units"]["est_roll_rad"] == "rad" and ap.attrs["units"]["compute_us"] == "us"
    field = pq.read_schema(tmp_path / "autopilot.parquet" / "seg-000000.parquet").field("battery_v")
    assert field.metadata[b"unit"] == b"V"
    sim = pd.read_parquet(tmp_path / "simulator.parquet")
    assert set(sim["phase"]) == {"hold", "flight"} and sim["saturated"].dtype == bool
    hold = sim.loc[sim["phase"] == "hold", "t_s"]  # the simulator's clock: seconds to release in the hold
    assert hold.iloc[0] == pytest.approx(-2.0) and hold.iloc[-1] == pytest.approx(-0.001)
    got = duckdb.sql(f"SELECT phase, count(*), count(t_s) FROM '{tmp_path}/autopilot.parquet/*.parquet' "
                     "GROUP BY phase ORDER BY phase").fetchall()
    assert got == [("flight", 1000, 1000), ("hold", 2000, 0)]
    codes = read_log(tmp_path / "autopilot")  # the runner's reading: the codes, as the metrics compare them
    assert set(codes["phase"]) == {1.0, 2.0} and codes["t_s"].isna().sum() == 2000
    assert json.loads((tmp_path / "metrics.json").read_text())["outcome"] == "settled"


def test_a_bad_scenario_file_names_file_key_value_and_accepted(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (Path(__file__).resolve().parents[2] / "vtav" / "scenarios" / "nominal.toml").read_text()
    bad.write_text(text.replace("lag_rad_s = 0.0", "lag_rad_s = -2.0"))
    p = subprocess.run([sys.executable, "-m", "vtav.cli", "scenario", "run", str(bad), "--quiet"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert f"{bad}: simulator.actuators.lag_rad_s = -2.0 is not valid; accepted: a number in [0 .. 10000]" in p.stderr
    bad.write_text(text.replace('controller = "sac"', 'controller = "lqr"'))
    p = subprocess.run([sys.executable, "-m", "vtav.cli", "scenario", "run", str(bad), "--quiet"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "autopilot.controller = 'lqr'" in p.stderr and "'sac', 'pid'" in p.stderr
    bad.write_text(text.replace("CTL_TRIM0 = 5.4249", "CTL_TRIM0 = 1e9"))
    p = subprocess.run([sys.executable, "-m", "vtav.cli", "scenario", "run", str(bad), "--quiet"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "autopilot.params.CTL_TRIM0" in p.stderr and "out of range" in p.stderr


def test_scenario_list_shows_every_scenario_on_one_line():
    p = subprocess.run([sys.executable, "-m", "vtav.cli", "scenario", "list"], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0
    lines = p.stdout.strip().splitlines()
    names = [ln.split()[0] for ln in lines]
    assert {"nominal", "parametric", "unmodeled", "hover", "tilted"} <= set(names)
    assert not any("INVALID" in ln for ln in lines)


def test_ctrl_c_stops_both_processes_and_says_so(tmp_path):
    import signal
    import time

    p = subprocess.Popen([sys.executable, "-m", "vtav.cli", "scenario", "run", "parametric", "--controller", "pid",
                          "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not all((tmp_path / f"{name}.parquet" / "_open.bin").exists() for name in ("simulator", "autopilot")):
        # both processes are up and stepping
        assert time.monotonic() < deadline and p.poll() is None
        time.sleep(0.1)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "interrupted; both processes stopped" in err
    assert (tmp_path / "simulator.json").exists() and (tmp_path / "autopilot.json").exists()  # closed cleanly
    left = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True)
    assert left.stdout.strip() == ""


def test_when_a_process_dies_the_runner_says_which_and_why(tmp_path):
    import signal
    import time

    p = subprocess.Popen([sys.executable, "-m", "vtav.cli", "scenario", "run", "parametric", "--controller", "pid",
                          "--out", str(tmp_path), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    pid = None
    while pid is None:
        assert time.monotonic() < deadline and p.poll() is None
        found = subprocess.run(["pgrep", "-f", f"autopilot --scenario .*{tmp_path}"], capture_output=True, text=True)
        if found.stdout.strip() and (tmp_path / "simulator.parquet" / "_open.bin").exists():
            pid = int(found.stdout.split()[0])
        time.sleep(0.1)
    import os

    os.kill(pid, signal.SIGKILL)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2
    assert "the autopilot was killed by SIGKILL before the simulator finished" in err
    left = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True)
    assert left.stdout.strip() == ""  # the simulator was stopped too


def test_another_control_rate_runs_both_processes_at_it_and_a_useless_one_is_refused(tmp_path):
    m = run(RunSpec("nominal", "sac", "truth", 500.0, 2.0, 1, tmp_path / "r500", progress=False))
    assert m["control_rate_hz"] == 500.0 and m["cycles"] == 500 * (2 + 2)  # hold and flight, one step per sample
    assert m["outcome"] == "settled"
    ap = json.loads((tmp_path / "r500" / "autopilot.json").read_text())
    assert 0.7 * 300 < ap["k_limit"] < 0.7 * 400  # the bound follows the rate (about 356 at 500 Hz)
    p = subprocess.run([sys.executable, "-m", "vtav.cli", "scenario", "run", "nominal", "--rate", "50", "--quiet",
                        "--out", str(tmp_path / "r50")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "the autopilot exited with code 2" in p.stderr and "unstable for K above" in p.stderr


def test_a_scenario_at_500_hz_runs_the_autopilot_at_500_hz(tmp_path):
    """The runner hands the autopilot the rate (and the kinematics) the simulator reads from the scenario."""
    text = (Path(__file__).resolve().parents[2] / "vtav" / "scenarios" / "nominal.toml").read_text()
    assert "sensor_rate_hz = 1000" in text and 'kinematics = "paper"' in text
    scen = tmp_path / "nominal500.toml"
    scen.write_text(text.replace("sensor_rate_hz = 1000", "sensor_rate_hz = 500"))
    m = run(RunSpec(str(scen), "sac", "truth", None, 1.0, 1, tmp_path / "out", progress=False))
    ap = json.loads((tmp_path / "out" / "autopilot.json").read_text())
    assert ap["rate_hz"] == 500.0 and m["control_rate_hz"] == 500.0 and m["cycles"] == 500 * (2 + 1)
    log = (tmp_path / "out" / "autopilot.log").read_text()
    assert "500 Hz lockstep" in log


# --- long real-time runs: bounded, and ended by docker's SIGTERM or a SIGKILL without losing the end -------------

def _stack(tmp_path: Path, *log_args: str):
    """A real-time hover stack on a free port writing to ``tmp_path`` with ``log_args`` for both processes."""
    import signal

    from plumbing.scenarios import resolve_scenario
    from simulator import config as simconfig
    from tests.sitl.peers import free_udp_port, start_autopilot, start_sim

    port = free_udp_port()
    run_settings = simconfig.load(resolve_scenario("hover")).run_settings.as_args()
    sim = start_sim(Path("hover"), port, tmp_path, "--mode", "realtime", "--duration", "0", *log_args)
    ap = start_autopilot("hover", port, tmp_path, "--mode", "realtime", *run_settings, *log_args)

    def stop() -> None:
        for p in (ap, sim):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (ap, sim):
            try:
                p.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
    return sim, ap, stop


def _wait_rows(stem: Path, ncols: int, rows: int, procs) -> None:
    import time

    from protocols.columnlog import RowCounter

    counter, deadline = RowCounter(stem, ncols), time.monotonic() + 60
    while (counter.rows() or 0) < rows:
        assert time.monotonic() < deadline and all(p.poll() is None for p in procs), "the stack did not log"
        time.sleep(0.1)


def _tlog_hil_controls(path: Path) -> list[int]:
    """time_usec of every HIL_ACTUATOR_CONTROLS in all segments of the tlog ``path``, in order."""
    from pymavlink import mavutil

    from protocols.mavlink_link import TlogWriter

    out = []
    for seg in TlogWriter.segments(str(path)):
        m = mavutil.mavlink_connection(seg)
        while (msg := m.recv_match(type="HIL_ACTUATOR_CONTROLS")) is not None:
            out.append(msg.time_usec)
    return out


def test_a_real_time_run_stays_under_a_small_cap_and_a_sigterm_ends_it_within_the_grace_with_nothing_lost(tmp_path):
    import signal
    import time

    cap = 1.5e6
    sim, ap, stop = _stack(tmp_path, "--log-max-mb", "1.5", "--log-segment-mb", "0.04")
    try:
        _wait_rows(tmp_path / "autopilot", len(COLUMNS), 500, (sim, ap))
        sizes = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 8.0:  # some 4 MB of logs through a 1.5 MB cap
            assert sim.poll() is None and ap.poll() is None
            sizes.append(tree_bytes(tmp_path))
            time.sleep(0.1)
        assert max(sizes) <= cap, f"the logs grew to {max(sizes)} bytes under a cap of {cap:g}"
        for p in (ap, sim):
            p.send_signal(signal.SIGTERM)
        t_term = time.monotonic()
        for p in (ap, sim):
            p.communicate(timeout=10)  # docker's stop_grace_period: SIGKILL after 10 s
        assert ap.returncode == 0 and sim.returncode == 0 and time.monotonic() - t_term < 10.0
    finally:
        stop()
    report = json.loads((tmp_path / "autopilot.json").read_text())["log"]
    assert report["log_removed_segments"] > 5 and report["log_max_mb"] == 1.5 and report["log_stopped"] is None
    d = tmp_path / "autopilot.parquet"
    segs = sorted(int(p.stem[4:]) for p in d.glob("seg-*.parquet"))
    assert segs[0] > 0 and segs == list(range(segs[0], segs[-1] + 1))  # the newest kept, without a gap
    assert not (d / "_open.bin").exists()  # sealed at the SIGTERM
    log = read_log(tmp_path / "autopilot")
    sent = _tlog_hil_controls(tmp_path / "autopilot.tlog")
    assert int(log["time_usec"].iloc[-1]) == sent[-1]  # the last step is in both: nothing lost at the end
    assert len(set(log["time_usec"])) == len(log) and log["time_usec"].is_monotonic_increasing


def test_a_sigkill_leaves_a_thinned_log_readable_to_within_a_second_of_the_kill(tmp_path):
    import os
    import signal
    import time

    sim, ap, stop = _stack(tmp_path, "--log-rate-hz", "50")
    try:
        _wait_rows(tmp_path / "autopilot", len(COLUMNS), 250, (sim, ap))  # 5 s at 50 rows a second: armed
        os.kill(ap.pid, signal.SIGKILL)
        ap.communicate(timeout=10)
        time.sleep(0.3)  # the simulator notes the silence
    finally:
        stop()  # the simulator ends cleanly: its tlog holds what the autopilot last sent
    received = _tlog_hil_controls(tmp_path / "simulator.tlog")
    log = read_log(tmp_path / "autopilot")  # the sealed segments and the open rows of the killed process
    assert (tmp_path / "autopilot.parquet" / "_open.bin").exists()
    assert received[-1] - int(log["time_usec"].iloc[-1]) <= 1_000_000, "more than a second lost at the kill"
    steps = log["time_usec"].diff().dropna()
    assert 15_000 <= steps.median() <= 25_000  # thinned to 50 Hz from the 1 kHz loop
    assert log["armed"].iloc[0] == 0 and log["armed"].iloc[-1] == 1  # the hover armed itself after its hold
