"""The flight logs of a run are readable by standard tools: pymavlink's mavlogdump.py for the .tlog files,
pandas for the columnar logs; and a bad scenario file fails with the file, the key and what is accepted."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from autopilot.flightlog import COLUMNS
from protocols.columnlog import read_log
from vtav.runner.run import RunSpec, run

pytestmark = pytest.mark.sitl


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
    while not (tmp_path / "simulator.parquet" / "_open.bin").exists():  # both processes are up and stepping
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
