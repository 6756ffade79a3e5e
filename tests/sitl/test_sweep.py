"""``vtav sweep``: a 2 x 2 sweep of both controllers through the real runner, on a local cluster and on a real Dask
cluster started here (a ``dask scheduler`` and two ``dask worker`` processes on loopback) with the same
deterministic columns; resuming runs nothing twice; a failing point (a rate the autopilot refuses, a run killed
mid-way, a worker killed) is an ``error`` row, the campaign finishes and no process is left behind; the plots
and the table draw the results. Runs are 0.7 simulated seconds each."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from tests.sitl.dask_cluster import dask_cluster
from vtav.sweep.results import DETERMINISTIC, results_dir
from vtav.sweep.task import RUN_PREFIX, SCRATCH_ENV, clean_stale

pytestmark = pytest.mark.sitl

LAG, GAMMA = "simulator.actuators.lag_rad_s", "autopilot.params.SAC_GAMMA"
SWEEP = f"""
scenario = "unmodeled"
controllers = ["sac", "pid"]
estimator = "truth"
seeds = [1]
timeout_s = 120
[set]
"simulator.hold_s" = 0.2
"run.duration_s" = 0.5
[axes]
"{LAG}" = [2.0, 20.0]
"{GAMMA}" = [300.0, 1000.0]
"""
RUN_TIMEOUT_S = 240.0


def sweep(*args: str, timeout: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vtav.cli", "sweep", *args], capture_output=True, text=True,
                          timeout=timeout)


def run_processes() -> dict[int, list[str]]:
    """pid -> command line of every live process that belongs to a sweep run (its files are under RUN_PREFIX)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z" and any(RUN_PREFIX in a for a in argv):
            out[int(d.name)] = argv
    return out


def assert_nothing_left(timeout_s: float = 10.0) -> None:
    t_end = time.monotonic() + timeout_s
    while run_processes() and time.monotonic() < t_end:
        time.sleep(0.1)
    assert run_processes() == {}


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sweep") / "grid.toml"
    p.write_text(SWEEP)
    return p


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two one-thread workers on loopback; a task whose worker dies fails at once (no retry),
    so that the test of a killed worker sees KilledWorker."""
    logs = tmp_path_factory.mktemp("dask")
    scratch = logs / "scratch"  # the workers' run folders
    env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="0", **{SCRATCH_ENV: str(scratch)})
    with dask_cluster(logs, 2, env) as address:
        yield address, scratch


@pytest.fixture(scope="module")
def local(sweep_file, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local")
    r = sweep("run", str(sweep_file), "--out", str(out), "--workers", "2")
    assert r.returncode == 0, r.stderr
    return out


def test_a_2x2_sweep_of_both_controllers_runs_locally(local):
    df = pd.read_parquet(results_dir(local))
    assert len(df) == 8 and df["key"].is_unique
    assert df["error"].isna().all(), df["error"].dropna().tolist()
    grid = {(lag, g, c) for lag in (2.0, 20.0) for g in (300.0, 1000.0) for c in ("sac", "pid")}
    assert set(zip(df[LAG], df[GAMMA], df["controller"], strict=True)) == grid
    assert set(df["outcome"]) <= {"settled", "not_settled", "diverged"}
    assert (df["sim_time_s"] > 0.49).all() and (df["cycles"] > 0).all()  # run through the real runner
    sac, pid = df[df["controller"] == "sac"], df[df["controller"] == "pid"]
    assert sac["gain_max.roll"].notna().all() and pid["gain_max.roll"].isna().all()
    assert (df["max_abs_roll_rad"] >= 0.2).all()  # released at the scenario's initial roll, 0.2 rad
    assert not list(local.glob("logs")), "the runs' logs are deleted without --keep-logs"


def test_the_same_sweep_on_a_dask_cluster_gives_the_same_deterministic_columns(local, sweep_file, cluster,
                                                                               tmp_path):
    r = sweep("run", str(sweep_file), "--out", str(tmp_path), "--scheduler", cluster[0])
    assert r.returncode == 0, r.stderr
    cols = [LAG, GAMMA, *DETERMINISTIC]
    a = pd.read_parquet(results_dir(local))[cols].sort_values("key").reset_index(drop=True)
    b = pd.read_parquet(results_dir(tmp_path))[cols].sort_values("key").reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)


def test_resuming_runs_only_the_missing_points(local, sweep_file, tmp_path):
    files = sorted(results_dir(local).glob("part-*.parquet"))
    r = sweep("run", str(sweep_file), "--out", str(local), "--workers", "2")
    assert r.returncode == 0 and "0 to run" in r.stdout, r.stdout + r.stderr
    assert sorted(results_dir(local).glob("part-*.parquet")) == files  # nothing written, nothing rewritten
    wider = tmp_path / "wider.toml"  # PID alone, one more lag value: only its two runs are missing
    wider.write_text(SWEEP.replace("[2.0, 20.0]", "[2.0, 20.0, 8.0]").replace('["sac", "pid"]', '["pid"]'))
    r = sweep("run", str(wider), "--out", str(local), "--workers", "2", "--keep-logs")
    assert r.returncode == 0 and "4 already in" in r.stdout and "2 to run" in r.stdout, r.stdout + r.stderr
    df = pd.read_parquet(results_dir(local))
    assert len(df) == 10 and df["key"].is_unique
    new = df[df[LAG] == 8.0]
    assert sorted(new["controller"]) == ["pid", "pid"]
    kept = sorted(d.name for d in (local / "logs").iterdir())  # --keep-logs: the logs of the runs made now
    assert kept == sorted(new["key"]) and all((local / "logs" / k / "run" / "metrics.json").exists() for k in kept)


def test_plot_and_table_draw_the_results(local, tmp_path, capsys):
    import matplotlib.image as mpimg

    from vtav.sweep.cli import main

    heat, line = tmp_path / "heat.png", tmp_path / "line.png"
    assert main(["plot", str(local), "--x", LAG, "--y", GAMMA, "--metric", "max_abs_roll_rad", "-o", str(heat)]) == 0
    assert main(["plot", str(local), "--x", GAMMA, "--metric", "max_abs_roll_rad", "-o", str(line)]) == 0
    for png in (heat, line):
        h, w, _ = mpimg.imread(png).shape
        assert w > 400 and h > 300
    capsys.readouterr()
    assert main(["plot", str(local), "--x", "simulator.vehicle.mass_kg", "-o", str(tmp_path / "no.png")]) == 2
    assert LAG in capsys.readouterr().err and not (tmp_path / "no.png").exists()
    assert main(["table", str(local)]) == 0
    lines = [ln.split() for ln in capsys.readouterr().out.splitlines()[1:] if ln.strip()]
    by = {ln[1]: [int(x) for x in ln[2:7]] for ln in lines}
    assert set(by) == {"sac", "pid"}
    assert all(counts[0] == sum(counts[1:]) for counts in by.values())  # each run has one outcome


FAILING = """
scenario = "unmodeled"
controllers = ["sac"]
estimator = "truth"
timeout_s = 120
[set]
"simulator.hold_s" = 0.2
[maps.rate]
set = { "run.duration_s" = 1.0 }
axes = { "run.rate_hz" = [20.0] }   # the autopilot refuses it: the sampled loop is unstable at K(0)
[maps.long]
axes = { "run.duration_s" = [31.0, 32.0] }  # 31: its simulator is killed; 32: its worker is killed
"""


def test_failing_points_are_error_rows_and_nothing_is_left_behind(cluster, tmp_path):
    f = tmp_path / "failing.toml"
    f.write_text(FAILING)
    cli = subprocess.Popen([sys.executable, "-m", "vtav.cli", "sweep", "run", str(f), "--out", str(tmp_path / "o"),
                            "--scheduler", cluster[0]], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed: set[str] = set()
    t_end = time.monotonic() + 120
    while killed != {"run", "worker"} and time.monotonic() < t_end and cli.poll() is None:
        for pid, argv in run_processes().items():
            if "simulator" not in argv or "--duration" not in argv:
                continue
            duration = argv[argv.index("--duration") + 1]
            if duration == "31.0" and "run" not in killed:
                os.kill(pid, signal.SIGKILL)
                killed.add("run")
            elif duration == "32.0" and "worker" not in killed:
                os.kill(_worker(pid), signal.SIGKILL)
                killed.add("worker")
        time.sleep(0.2)
    out, err = cli.communicate(timeout=120)
    assert killed == {"run", "worker"}, err
    assert cli.returncode == 0, err
    assert "3 errors" in out
    df = pd.read_parquet(results_dir(tmp_path / "o"))
    assert len(df) == 3 and df["outcome"].isna().all() and df["error"].notna().all()
    (refused,) = df[df["run.rate_hz"] == 20.0]["error"]
    assert "autopilot exited with code 2" in refused and "unstable" in refused
    long = df[df["run.duration_s"].notna()].set_index("run.duration_s")["error"]
    assert "simulator was killed by SIGKILL" in long[31.0]
    assert "KilledWorker" in long[32.0]
    assert_nothing_left()
    # the folder of the run whose worker died is all that is left in the scratch, and a worker removes it
    left = sorted(cluster[1].glob(RUN_PREFIX + "*"))
    key = df[df["run.duration_s"] == 32.0]["key"].iloc[0]
    assert [d.name[len(RUN_PREFIX):].split("-")[0] for d in left] == [key]
    assert clean_stale(cluster[1]) == left and not any(d.exists() for d in left)
    # a resume runs none of them again, --retry-errors all three
    for extra, todo in (([], "0 to run"), (["--retry-errors"], "3 to run")):
        r = subprocess.run([sys.executable, "-m", "vtav.cli", "sweep", "run", str(f), "--out", str(tmp_path / "o"),
                            "--dry-run", *extra], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and todo in r.stdout, r.stdout + r.stderr


def _parent(pid: int) -> int:
    return int((Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[1])


def _worker(pid: int) -> int:
    """The worker that runs the process ``pid``: its parent, or its warm server's (vtav.runner.warm)."""
    parent = _parent(pid)
    if b"vtav.runner.warm" in (Path("/proc") / str(parent) / "cmdline").read_bytes().split(b"\0"):
        return _parent(parent)
    return parent
