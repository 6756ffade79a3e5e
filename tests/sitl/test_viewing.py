"""A real run, looked at (issue 29): a short lockstep ``vtav scenario run`` of the fan failure (the fault comes
in at 5 s) exported with ``vtav log export --rrd --mcap --parquet`` and read back by Rerun's reader, the
``mcap`` package's reader (Foxglove's protobuf schemas decoded) and pyarrow: each holds the log's samples (the
counts, the values at a few instants, on the simulated clock) and its events; ``vtav log view --save`` writes a
recording Rerun loads, ``--web`` serves the web viewer on loopback until interrupted; ``vtav scenario compare
--view --save`` writes both runs side by side."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rerun.chunk import RrdReader

from protocols.columnlog import read_log

pytestmark = pytest.mark.sitl
VTAV = [sys.executable, "-m", "vtav.cli"]


def vtav(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*VTAV, *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    """fan-failure for 6 s after release (the fault at 5 s), lockstep, the estimator on the sensors."""
    out = tmp_path_factory.mktemp("view") / "ff"
    p = vtav("scenario", "run", "fan-failure", "--duration", "6", "--out", out, "--quiet")
    assert p.returncode == 0, p.stderr
    return out


def rrd_entities(path: Path) -> dict[str, list[dict]]:
    got: dict[str, list[dict]] = {}
    for ch in RrdReader(path).stream():
        got.setdefault(ch.entity_path, []).extend(ch.to_record_batch().to_pylist())
    return got


def series(rows: list[dict]) -> dict[int, float]:
    """{time_usec: value} of a plotted line."""
    return {int(round(r["sim_time"].total_seconds() * 1e6)): r["Scalars:scalars"][0]
            for r in rows if r.get("Scalars:scalars")}


def instants(n: int) -> list[int]:
    return [0, n // 3, n // 2, n - 1]


def test_an_exported_run_holds_its_log_in_rerun_mcap_and_parquet(flight, tmp_path):
    p = vtav("log", "export", flight, "--rrd", "--mcap", "--parquet", "--out", tmp_path)
    assert p.returncode == 0, p.stderr
    ap, sim = read_log(flight / "autopilot"), read_log(flight / "simulator")
    n_ap, n_sim = len(ap), len(sim)
    assert n_ap > 6000 and n_sim > 6000  # held, then 6 s flown at 1 kHz
    usec = ap["time_usec"].to_numpy()
    release = float(np.median(usec[ap["t_s"].notna()] - ap["t_s"].dropna().to_numpy() * 1e6))
    sim_usec = np.round(release + sim["t_s"].to_numpy() * 1e6).astype(int)

    # Rerun: every row of each log in its line, at its time on the simulated clock
    got = rrd_entities(tmp_path / "ff.rrd")
    est = series(got["/ff/attitude/roll/estimate"])
    truth = series(got["/ff/attitude/roll/truth"])
    assert len(est) == n_ap and len(truth) == n_sim
    for i in instants(n_ap):
        assert est[int(usec[i])] == pytest.approx(ap["est_roll_rad"].iloc[i])
    for i in instants(n_sim):
        assert truth[int(sim_usec[i])] == pytest.approx(sim["roll_rad"].iloc[i])
    k = series(got["/ff/gain/k_roll"])
    assert len(k) == ap["k_roll"].notna().sum()
    texts = [r["TextLog:text"][0] for e, rows in got.items() if e.startswith("/ff/events") for r in rows
             if r.get("TextLog:text")]
    assert any("fault fan_thrust" in t and "injected" in t for t in texts), texts
    assert any(t.endswith("armed") or "armed (" in t for t in texts), texts
    fault_at = [r["sim_time"].total_seconds() for r in got["/ff/events/simulator/fault"]]
    assert fault_at and fault_at[0] == pytest.approx((release + 5e6) * 1e-6, abs=2e-3)
    lanes = [r["StateChange:state"][0] for r in got["/ff/state/faults"] if r.get("StateChange:state")]
    assert lanes[:2] == ["none", "fan_thrust"]
    assert RrdReader(tmp_path / "ff.rrd").blueprints()  # the layout opens with it

    # MCAP: the plot channels hold every row; the poses decode as Foxglove's schemas
    with open(tmp_path / "ff.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schema = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert schema["/tf"] == "foxglove.FrameTransform" and schema["/events"] == "foxglove.Log"
        assert schema["/body/pose"] == schema["/body/pose_truth"] == "foxglove.PoseInFrame"
        assert schema["/body/model"] == "foxglove.SceneUpdate"
        counts = summary.statistics.channel_message_counts
        by_topic = {c.topic: counts[cid] for cid, c in summary.channels.items()}
        assert by_topic["/autopilot"] == n_ap and by_topic["/simulator"] == n_sim
        rows = {msg.log_time // 1000: json.loads(msg.data) for _, _, msg in reader.iter_messages(["/autopilot"])}
        for i in instants(n_ap):
            assert rows[int(usec[i])]["est_roll_rad"] == pytest.approx(ap["est_roll_rad"].iloc[i])
        truth_xyz = {int(round(u)): (x, y, z) for u, x, y, z in zip(sim_usec, sim["x_m"], sim["y_m"], sim["z_m"],
                                                                    strict=True)}
        tfs = [(m.log_time // 1000, d) for _, _, m, d in reader.iter_decoded_messages(["/tf"])
               if d.child_frame_id == "body_truth"]
        assert len(tfs) > 400  # 9 s at 50 Hz
        for t, d in tfs[:: len(tfs) // 4]:
            assert (d.translation.x, d.translation.y, d.translation.z) == pytest.approx(truth_xyz[t])
        (model,) = [d for _, _, _, d in reader.iter_decoded_messages(["/body/model"])]
        assert model.entities[0].frame_id == "body" and len(model.entities[0].cylinders) == 3  # the three ducts
        logs = [d.message for _, _, _, d in reader.iter_decoded_messages(["/events"])]
        assert any("fault fan_thrust" in m and "injected" in m for m in logs), logs

    # Parquet: one flat table per process, the log's rows with the simulated clock first
    for name, df, clock in (("autopilot", ap, usec), ("simulator", sim, sim_usec)):
        table = pq.read_table(tmp_path / f"{name}.flat.parquet")
        assert table.num_rows == len(df) and table.column_names[0] == "time_s"
        assert table.column_names[1:] == list(df.columns)
        t = table.column("time_s").to_numpy()
        for i in instants(len(df)):
            assert t[i] == pytest.approx(clock[i] * 1e-6)
            for col in ("t_s", df.columns[5]):
                a, b = table.column(col).to_numpy()[i], df[col].iloc[i]
                assert a == pytest.approx(b, nan_ok=True)
        assert json.loads(table.schema.field("phase").metadata[b"labels"])[2] == "flight"


def test_mcap_and_parquet_exports_need_no_rerun(flight, tmp_path):
    """``vtav log export --mcap --parquet`` with Rerun not importable (the ``[mcap]`` extra alone): both written,
    the same MCAP messages as with it; ``--rrd`` then says how to install the viewer, exit 2."""
    no_rerun = ("import sys; sys.modules['rerun'] = None; sys.modules['rerun.blueprint'] = None; "
                "from vtav.cli import main; sys.exit(main(sys.argv[1:]))")
    p = subprocess.run([sys.executable, "-c", no_rerun, "log", "export", str(flight), "--mcap", "--parquet", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    with open(tmp_path / "ff.mcap", "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert n > 1000
    assert (tmp_path / "autopilot.flat.parquet").exists() and (tmp_path / "simulator.flat.parquet").exists()
    p = subprocess.run([sys.executable, "-c", no_rerun, "log", "export", str(flight), "--rrd", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "pip install '.[view]'" in p.stderr and "rerun-sdk" in p.stderr, p.stderr


def test_log_view_save_writes_a_recording_rerun_loads(flight, tmp_path):
    p = vtav("log", "view", flight / "autopilot.parquet", "--save", tmp_path / "out" / "ff.rrd")
    assert p.returncode == 0, p.stderr
    reader = RrdReader(tmp_path / "out" / "ff.rrd")
    assert [r.recording_id for r in reader.recordings()] == ["ff"]
    store = reader.store()
    assert len(store) > 10 and "/ff/world/vehicle" in store.summary()
    assert "reading" in p.stderr and "drawing ff" in p.stderr  # progress


def test_the_web_viewer_is_served_on_loopback_until_interrupted(flight):
    ports = []
    for _ in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    proc = subprocess.Popen([*VTAV, "log", "view", str(flight), "--web", "--web-port", str(ports[0]), "--port",
                             str(ports[1])], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline, page = time.monotonic() + 60, ""
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{ports[0]}/", timeout=2) as r:
                    page = r.read().decode()
                break
            except OSError:
                time.sleep(0.5)
        assert "<html" in page.lower(), proc.stderr.read() if proc.poll() is not None else "no page"
        listening = subprocess.run(["ss", "-Hltn"], capture_output=True, text=True).stdout
        ours = [ln.split()[3] for ln in listening.splitlines() if ln.split()[3].endswith(tuple(f":{p}" for p in ports))]
        assert sorted(ours) == sorted(f"127.0.0.1:{p}" for p in ports), listening
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:  # a failure, but never one that leaves the viewer to the next tests
            proc.kill()
            subprocess.run(["pkill", "-KILL", "-f", "--", f"--web-viewer-port {ports[0]}"], check=False)
            raise
    assert proc.returncode == 0, err
    left = subprocess.run(["ss", "-Hltn"], capture_output=True, text=True).stdout
    assert not any(ln.split()[3].endswith(f":{ports[0]}") for ln in left.splitlines()), left


def test_compare_view_save_writes_both_runs_side_by_side(tmp_path):
    p = vtav("scenario", "compare", "nominal", "--estimator", "truth", "--duration", "0.5", "--out", tmp_path / "c",
             "--quiet", "--view", "--save", tmp_path / "both.rrd")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "c" / "nominal-compare.png").exists()
    got = rrd_entities(tmp_path / "both.rrd")
    for c in ("sac", "pid"):
        rows = read_log(tmp_path / "c" / c / "autopilot")
        assert len(series(got[f"/{c}/attitude/roll/estimate"])) == len(rows)
        assert series(got[f"/{c}/attitude/pitch/estimate"])[int(rows["time_usec"].iloc[-1])] == pytest.approx(
            rows["est_pitch_rad"].iloc[-1])
    assert "/pid/gain/k_roll" not in {e for e, rows in got.items() if any(r.get("Scalars:scalars") for r in rows)}
    assert RrdReader(tmp_path / "both.rrd").blueprints()
