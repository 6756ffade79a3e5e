"""`make bench`: the loops' gaps with logging and with zenoh telemetry against none, as ratios in the same run.

``python -m bench.loop_gaps [--repeat 5] [--duration 3] [--rt-repeat 2] [--rt-duration 12] [--no-realtime]``

**Lockstep** (the nominal scenario, SAC, through the processes' command lines as the runner builds them): each
configuration is flown ``--repeat`` times, interleaved (each round starts with the next configuration):

- ``base``: no log and zenoh off. The runner itself always logs (its metrics are read from the logs), so the
  baseline is the runner's own command lines without ``--log-dir``; this bench starts the two processes itself,
  the same way for every configuration, and reads each one's exit line.
- ``log``: with ``--log-dir``, as the runner flies (the column logs, both tlogs, the log budget).
- ``tel``: zenoh on, telemetry at 200 Hz (``TEL_RATE_HZ``, every 5th step), a ground station subscribed (to the
  autopilot's events too: each run line counts them; ``bench.events`` measures an event's cost on its own).
- ``log+tel``: both.

**Real time** (the hover, as ``vtav sitl`` flies it; ``--rt-repeat`` times each): the lightest stack (no log,
zenoh off, no MAVLink GCS link) against each helper thread's work on, alone and all together: the logs (1 MB
segments, so that both processes seal several times, and a cap, so that the budget thread measures and trims),
zenoh (telemetry at 200 Hz to a subscribed ground station that reads the status every second), the same with
a gain set every second (its binding on the zenoh request thread, the parameter saver's file), the MAVLink GCS
link (streaming to a socket of this bench). Its loops run under SCHED_FIFO where the host permits, so a helper
can delay them through the interpreter's lock, hardly through a core: the gap tail of each against none is that
cost, in the period and in the autopilot's reply (sample to reply: its step).

For each configuration: the period (answered sample to the next) of both processes, mean, p50, p99, p99.9 and
the longest, in ms, each the median over the repeats, and as a ratio to the baseline: the median over the rounds
of the ratio to the baseline flown in the same round (a few seconds apart, so that the host's drift cancels); the
load average at each run. With logs, the processes' result files also give each thread's CPU over the loop's
run (``threads``), printed for the configurations with everything on: a thread's CPU bounds the time it can
have held the interpreter's lock. Absolute figures move with the host; the ratios are what to read.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from plumbing.scenarios import resolve_scenario
from protocols.kinds import ControllerKind, EstimatorMode
from simulator import config as simconfig
from vtav.runner import run as runner
from vtav.runner import sitl
from vtav.runner.processes import start_in_group, stop_all

TEL_RATE_HZ = 200.0
GAP_KEYS = ("mean", "p50", "p99", "p999", "max")
_GAPS = re.compile(r"\[(autopilot|sim)\] loop gaps: period mean (\S+) p50 (\S+) p99 (\S+) p99\.9 (\S+) max (\S+) ms"
                   r".*?; reply mean (\S+) p50 (\S+) p99 (\S+) p99\.9 (\S+) max (\S+) ms")
VID = "vbench"


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _without(cmd: list[str], flag: str) -> list[str]:
    """``cmd`` without ``flag`` and its value."""
    if flag not in cmd:
        return cmd
    i = cmd.index(flag)
    return cmd[:i] + cmd[i + 2:]


class GroundStation:
    """A zenoh ground station in this process, subscribed to the telemetry before the autopilot starts: it listens
    at ``listen`` (the autopilot is given ``--zenoh-connect`` to it) and connects to the autopilot's ``connect``, so
    the subscription is there from the first step. Counts the telemetry; every second, on a thread, until
    :meth:`stop`: reads the status (``status``) and sets a gain (``sets``; a new value each time, so each is
    bound afresh: the binding runs on the autopilot's zenoh request thread)."""

    def __init__(self, connect: str, limit_s: float, status: bool = False, sets: bool = False) -> None:
        from gcs.client import Client
        from protocols.zenoh_keys import events_key, telemetry_key

        self.listen = f"tcp/127.0.0.1:{_free_tcp_port()}"
        self.status, self.sets_on, self.limit_s = status, sets, limit_s
        self.samples = self.sets = self.failures = self.events = 0
        self.client = Client(connect, vehicle=VID, timeout=2.0, listen=self.listen)
        self._sub = self.client.session.declare_subscriber(telemetry_key(VID), self._count)
        self._events_sub = self.client.session.declare_subscriber(events_key(VID), self._count_event)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-gcs", daemon=True)
        self._thread.start()

    def _count(self, _sample) -> None:
        self.samples += 1

    def _count_event(self, _sample) -> None:
        self.events += 1

    def _run(self) -> None:
        t_end = time.monotonic() + self.limit_s
        i = 0
        while not self._stop.wait(1.0) and time.monotonic() < t_end:
            if self.samples == 0:  # the vehicle is not up yet
                continue
            i += 1
            try:
                if self.status:
                    self.client.status()
                if self.sets_on:
                    self.client.set_param("SAC_KP", 5.0 + 0.001 * (i % 40))
                    self.sets += 1
            except Exception:
                self.failures += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)
        self._sub.undeclare()
        self._events_sub.undeclare()
        self.client.close()


class MavlinkSink:
    """A UDP socket that takes (and counts) what the MAVLink GCS link streams to it."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.datagrams = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-mavlink-sink", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.sock.recv(65536)
                self.datagrams += 1
            except OSError:  # the timeout; a closed socket
                continue

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


def _fly(sim_cmd: list[str], ap_cmd: list[str], out: Path, limit_s: float) -> tuple[str, str]:
    """Start the simulator, then the autopilot (at the port the simulator reports, when it is given a port
    file), until both end (the simulator's duration) or ``limit_s``; their outputs."""
    sim_log, ap_log = out / "simulator.out", out / "autopilot.out"
    with open(sim_log, "w") as so, open(ap_log, "w") as ao:
        sim = start_in_group(sim_cmd, stdout=so, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        procs = [sim]
        try:
            if "--port-file" in sim_cmd:
                port = runner.wait_for_port(sim, Path(sim_cmd[sim_cmd.index("--port-file") + 1]))
                if port is None:
                    raise RuntimeError("the simulator reported no port:\n" + sim_log.read_text()[-2000:])
                ap_cmd = list(ap_cmd)
                ap_cmd[ap_cmd.index("--connect") + 1] = f"udpout:127.0.0.1:{port}"
            ap = start_in_group(ap_cmd, stdout=ao, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))
            procs.append(ap)
            t_end = time.monotonic() + limit_s
            while time.monotonic() < t_end and (sim.poll() is None or ap.poll() is None):
                time.sleep(0.05)
        finally:
            stop_all(procs)
    return sim_log.read_text(), ap_log.read_text()


def _gaps(text: str, who: str) -> tuple[dict, dict] | None:
    """The period and reply histograms of ``who``'s exit line (ms)."""
    for m in _GAPS.finditer(text):
        if m.group(1) == who:
            v = [float(x) for x in m.groups()[1:]]
            return dict(zip(GAP_KEYS, v[:5], strict=True)), dict(zip(GAP_KEYS, v[5:], strict=True))
    return None


def _result(sim_out: str, ap_out: str, out: Path, logged: bool) -> dict:
    ap, sim = _gaps(ap_out, "autopilot"), _gaps(sim_out, "sim")
    if ap is None or sim is None:
        raise RuntimeError("no exit line with the loop's gaps:\n" + (ap_out if ap is None else sim_out)[-3000:])
    r = {"ap": ap[0], "sim": sim[0], "ap_reply": ap[1], "load": os.getloadavg()[0], "fifo": "SCHED_FIFO" in ap_out}
    if logged:
        a = json.loads((out / "autopilot.json").read_text())
        s = json.loads((out / "simulator.json").read_text())
        r.update(ap_threads=a.get("threads", {}), sim_threads=s.get("threads", {}),
                 zenoh=a.get("interfaces", {}).get("ZenohNode"), ap_cycles=a["loop"]["cycles"])
    return r


def lockstep(config: str, duration: float, work: Path) -> dict:
    """One lockstep run of the nominal scenario in ``config`` (base, log, tel, log+tel)."""
    path, sim_cfg, ap_cfg, _ = runner.load_scenario("nominal")
    out = Path(tempfile.mkdtemp(prefix="run-", dir=work))
    spec = runner.RunSpec("nominal", "sac", out=out)
    sim_cmd, ap_cmd = runner.commands(spec, path, sim_cfg, ControllerKind("sac"), EstimatorMode(ap_cfg.estimator),
                                      duration, out, 0)
    logged = "log" in config
    if not logged:
        sim_cmd, ap_cmd = _without(sim_cmd, "--log-dir"), _without(ap_cmd, "--log-dir")
    gcs = None
    if "tel" in config:
        endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
        gcs = GroundStation(endpoint, limit_s=120)
        ap_cmd = ap_cmd + ["--zenoh", endpoint, "--zenoh-connect", gcs.listen,
                           "--param", f"TEL_RATE_HZ={TEL_RATE_HZ:g}", "--vehicle-id", VID]
    try:
        sim_out, ap_out = _fly(sim_cmd, ap_cmd, out, limit_s=120)
    finally:
        if gcs:
            gcs.stop()
    r = _result(sim_out, ap_out, out, logged)
    r["received"] = gcs.samples if gcs else None
    r["events"] = gcs.events if gcs else None
    return r


def realtime(config: str, duration: float, instance: int, work: Path) -> dict:
    """One real-time hover in ``config``: base, or any of log, zenoh, sets (zenoh with a gain set every second),
    gcslink joined by '+', or all."""
    out = Path(tempfile.mkdtemp(prefix="rt-", dir=work))
    parts = set(config.split("+")) if config != "all" else {"log", "zenoh", "sets", "gcslink"}
    if "sets" in parts:
        parts.add("zenoh")
    endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
    sink = MavlinkSink() if "gcslink" in parts else None
    args = ["--scenario", "hover", "--duration", repr(duration), "--instance", str(instance),
            "--zenoh", endpoint if "zenoh" in parts else "off",
            "--gcs-link", f"udpout:127.0.0.1:{sink.port}" if sink else "off",
            "--log-segment-mb", "1", "--log-max-mb", "64"]
    a = sitl.build_parser().parse_args(args)
    sim_cmd, ap_cmd = sitl.commands(a, out, simconfig.load(resolve_scenario("hover")))
    if "log" not in parts:
        sim_cmd, ap_cmd = _without(sim_cmd, "--log-dir"), _without(ap_cmd, "--log-dir")
    gcs = None
    if "zenoh" in parts:
        gcs = GroundStation(endpoint, limit_s=duration + 60, status=True, sets="sets" in parts)
        ap_cmd += ["--zenoh-connect", gcs.listen, "--param", f"TEL_RATE_HZ={TEL_RATE_HZ:g}", "--vehicle-id", VID]
    else:
        ap_cmd = _without(ap_cmd, "--params-file")  # nothing sets a parameter: no saver either
    try:
        sim_out, ap_out = _fly(sim_cmd, ap_cmd, out, limit_s=duration + 60)
    finally:
        if gcs:
            gcs.stop()
        if sink:
            sink.stop()
    r = _result(sim_out, ap_out, out, "log" in parts)
    r["received"] = gcs.samples if gcs else None
    r["events"] = gcs.events if gcs else None
    r["sets"] = gcs.sets if gcs and "sets" in parts else None
    r["mavlink_datagrams"] = sink.datagrams if sink else None
    return r


def _median(runs: list[dict], who: str, key: str) -> float:
    return statistics.median(r[who][key] for r in runs)


def paired(res: dict[str, list[dict]], c: str, base: str, who: str, key: str) -> float:
    """The median over the rounds of each round's ratio to the base flown in the same round (a few seconds
    apart): a host whose load drifts over minutes moves both sides of each ratio alike."""
    return statistics.median(r[who][key] / max(b[who][key], 1e-9) for r, b in zip(res[c], res[base], strict=True))


def table(title: str, configs: list[str], res: dict[str, list[dict]], labels: dict[str, str],
          whos: tuple = ("ap", "sim")) -> None:
    base = configs[0]
    loads = [r["load"] for c in configs for r in res[c]]
    print(f"\n{title}\n  medians of {len(res[base])} runs each, interleaved; load average (1 min) at the runs "
          f"{min(loads):.2f} to {max(loads):.2f}; each ratio is the median over the rounds of the ratio to "
          f"'{base}' flown in the same round")
    head = "".join(f"{k if k != 'p999' else 'p99.9':>7s}" for k in GAP_KEYS)
    names = {"ap": "autopilot period (ms)", "sim": "simulator period (ms)", "ap_reply": "autopilot reply (ms)"}
    print(f"  {'':28s}" + "| ".join(f"{names[w]:35s}" for w in whos))
    print(f"  {'configuration':28s}" + " |".join(head for _ in whos))
    for c in configs:
        vals = " |".join("".join(f"{_median(res[c], w, k):7.3f}" for k in GAP_KEYS) for w in whos)
        print(f"  {labels.get(c, c):28s}{vals}")
        if c != base:
            rs = " |".join("".join(f"{paired(res, c, base, w, k):6.2f}x" for k in GAP_KEYS) for w in whos)
            print(f"  {'  ratio to ' + base:28s}{rs}")


def threads_table(title: str, runs: list[dict]) -> None:
    """Each thread's CPU over the loop's run (the median over the runs), as a share of a core and per step."""
    print(f"\n{title}: CPU of each thread over the loop's run (share of one core; us per control step)")
    for who in ("ap_threads", "sim_threads"):
        names = {n for r in runs for n in r.get(who, {})}
        rows = []
        for n in names:
            got = [r[who][n] for r in runs if n in r.get(who, {})]
            rows.append((n, statistics.median(g["share"] for g in got),
                         statistics.median(g.get("us_per_cycle", 0.0) for g in got)))
        rows.sort(key=lambda x: -x[1])
        shown = [f"{n} {s:.1%} ({u:.1f} us)" for n, s, u in rows if s >= 0.0005]
        print(f"  {'autopilot' if who == 'ap_threads' else 'simulator'}: " + "; ".join(shown))
    z = [r["zenoh"] for r in runs if r.get("zenoh")]
    if z:
        print("  zenoh publisher, per telemetry sample: its Python's CPU (the interpreter's lock held) "
              f"{statistics.median(x['publish_python_us_mean'] for x in z):.1f} us mean, "
              f"{statistics.median(x['publish_python_us_max'] for x in z):.0f} us longest; published "
              f"{statistics.median(x['telemetry_published'] for x in z):.0f}, superseded before they were "
              f"{statistics.median(x['telemetry_superseded'] for x in z):.0f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.loop_gaps", description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="lockstep runs of each configuration")
    ap.add_argument("--duration", type=float, default=3.0, help="lockstep: simulated seconds after release")
    ap.add_argument("--rt-repeat", type=int, default=2, help="real-time runs of each configuration")
    ap.add_argument("--rt-duration", type=float, default=12.0, help="real time: seconds of each hover")
    ap.add_argument("--no-realtime", action="store_true", help="the lockstep part only")
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="vtav-bench-gaps-"))
    ok = True
    try:
        configs = ["base", "log", "tel", "log+tel"]
        labels = {"base": "base: no log, zenoh off", "log": "log: the runner's logs",
                  "tel": f"tel: telemetry {TEL_RATE_HZ:g} Hz, GCS", "log+tel": "log+tel: both"}
        res: dict[str, list[dict]] = {c: [] for c in configs}
        print(f"bench loop_gaps: lockstep, nominal SAC, {a.duration:g} s after release, {a.repeat} runs of each of "
              f"{', '.join(configs)}", flush=True)
        for i in range(a.repeat):
            for c in configs[i % len(configs):] + configs[:i % len(configs)]:
                r = lockstep(c, a.duration, work)
                res[c].append(r)
                got = (f", GCS received {r['received']} (events {r['events']})" if r["received"] is not None
                       else "")
                print(f"  run {i + 1} {c:8s} period mean {r['ap']['mean']:.3f} ms (sim {r['sim']['mean']:.3f}), "
                      f"p99.9 {r['ap']['p999']:.2f} ms, load {r['load']:.2f}{got}", flush=True)
        table("lockstep", configs, res, labels)
        tel = paired(res, "tel", "base", "ap", "mean")
        both = paired(res, "log+tel", "log", "ap", "mean")
        met = tel <= 1.1
        ok &= met
        print(f"  lockstep period with telemetry at {TEL_RATE_HZ:g} Hz: {tel:.2f}x of none (target <= 1.10: "
              + ("met" if met else f"NOT met, by {tel / 1.1:.2f}x") + f"); with the logs on in both: {both:.2f}x")
        threads_table("lockstep, log+tel", res["log+tel"])
        if not a.no_realtime:
            inst = sitl.free_instance(60, "off")
            if inst is None:
                print("\nreal time: no free instance (ports) above 60; skipped")
                return 0
            rt = ["base", "log", "zenoh", "sets", "gcslink", "all"]
            rlabels = {"base": "base: no log, zenoh, link", "log": "log: 1 MB segments, cap",
                       "zenoh": "zenoh: 200 Hz, status 1/s", "sets": "sets: zenoh + a set 1/s",
                       "gcslink": "gcslink: MAVLink streams", "all": "all of them"}
            rres: dict[str, list[dict]] = {c: [] for c in rt}
            print(f"\nbench loop_gaps: real time, the hover, {a.rt_duration:g} s, {a.rt_repeat} runs of each of "
                  f"{', '.join(rt)} (instance {inst})", flush=True)
            for i in range(a.rt_repeat):
                for c in rt[i % len(rt):] + rt[:i % len(rt)]:
                    r = realtime(c, a.rt_duration, inst, work)
                    rres[c].append(r)
                    extra = "".join(f", {k} {r[k]}" for k in ("received", "events", "sets", "mavlink_datagrams")
                                    if r.get(k) is not None)
                    print(f"  run {i + 1} {c:8s} autopilot period p99.9 {r['ap']['p999']:.2f} max {r['ap']['max']:.2f}"
                          f" ms, simulator p99.9 {r['sim']['p999']:.2f} max {r['sim']['max']:.2f} ms, "
                          f"{'SCHED_FIFO' if r['fifo'] else 'normal scheduler'}, load {r['load']:.2f}{extra}",
                          flush=True)
            table("real time", rt, rres, rlabels, whos=("ap", "sim", "ap_reply"))
            threads_table("real time, all", rres["all"])
    finally:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    print("\nbench loop_gaps: " + ("target met" if ok else "target NOT met"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
