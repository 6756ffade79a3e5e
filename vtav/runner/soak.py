"""`make soak`: the hover in real time for a long while, with a ground station at work, judged by its tail.

A real `vtav sitl` (both processes under their real-time scheduling, their logs sealed as they fill, capped)
and a ground-station client over zenoh that, every ``--every`` seconds, sets a gain, flies a setpoint and
back, reads the status, and injects and clears a fault that does not itself stall a loop (a fan's thrust
scaled, a gust): never ``pause`` nor ``command_loss``. Meanwhile it samples both processes' memory (their
resident set), the loops' gaps and the log directory against the cap. At the end it prints one summary
and writes it as ``soak.json`` in the log directory; the exit status is 0 only when the flight held:

- no stale-command action of the simulator, no sensor timeout of the autopilot, no failsafe;
- no clock slip of the simulator longer than its stale timeout;
- the log directory under its cap all along;
- each process's memory growing by less than 5 % after its first five minutes (for soaks that long).

``python -m vtav.runner.soak --duration 3600`` (``make soak``, ``SOAK_MIN=60`` by default); the SITL tests
run it for a minute with segments small enough that each process seals ten times.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from plumbing import arguments
from plumbing.loop_gaps import gaps_text
from protocols.addresses import Instance
from protocols.logcap import MB

#: Memory is judged after this long (the first minutes fill caches, the interpreter's arenas)
WARMUP_S = 300.0
#: Largest growth of a process's memory after the warm-up
MAX_GROWTH = 0.05
#: How long the ground station waits for the vehicle's and the simulator's services to answer at first
READY_S = 60.0


def rss_mb(pid: int) -> float | None:
    """The resident set of process ``pid`` (MB), None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024 / MB
    except (FileNotFoundError, ProcessLookupError, ValueError):
        return None
    return None


def children(pid: int) -> dict[str, int]:
    """The simulator's and the autopilot's pids under the `vtav sitl` of ``pid``."""
    found = {}
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except FileNotFoundError:
        return found
    for k in kids:
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes().split(b"\0")
        except FileNotFoundError:
            continue
        if b"simulator" in cmd:
            found["simulator"] = int(k)
        elif b"autopilot" in cmd:
            found["autopilot"] = int(k)
    return found


def tree_mb(root: Path) -> float:
    total = 0
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            try:
                total += os.stat(os.path.join(dirpath, f)).st_size
            except FileNotFoundError:
                pass
    return total / MB


class Operator:
    """The ground station at work, on a thread of its own: each round a gain, a setpoint and back, a status,
    a fault injected and cleared. Every request's outcome is counted; a refusal is not an error of the
    soak (a ground station may be told no), a request without an answer is."""

    GAINS = (("SAC_GAMMA", 900.0), ("SAC_GAMMA", 1000.0))
    FAULTS = (("fan_thrust", {"fan": 1, "scale": 0.9}),
              ("torque_disturbance", {"roll_nm": 0.05, "rise_s": 0.5}))

    def __init__(self, endpoint: str, vehicle: str, every_s: float, stop: threading.Event,
                 secrets: Path | None = None) -> None:
        self.endpoint, self.vehicle, self.every_s, self.stop = endpoint, vehicle, every_s, stop
        self.secrets = secrets
        self.done = {"param_set": 0, "setpoint": 0, "status": 0, "fault": 0}
        self.refused: dict[str, int] = {}
        self.failed: list[str] = []
        self.statuses: list[dict] = []
        self.thread = threading.Thread(target=self._run, name="soak-operator", daemon=True)

    def _run(self) -> None:
        from gcs.client import Client, Refused

        cred = {"secrets": self.secrets, "role": "operator"} if self.secrets else {}
        deadline = time.monotonic() + READY_S  # both services up (the simulator's joins the autopilot's later)
        while not self.stop.is_set():
            try:
                with Client(self.endpoint, vehicle=self.vehicle, timeout=2.0, **cred) as c:
                    c.status()
                    c.faults()
                break
            except Exception as e:
                if time.monotonic() > deadline:
                    self.failed.append(f"not up within {READY_S:g} s: {type(e).__name__}: {e}")
                    return
                self.stop.wait(1.0)
        k = 0
        while not self.stop.wait(self.every_s if k else 0.0):
            try:
                with Client(self.endpoint, vehicle=self.vehicle, timeout=5.0, **cred) as c:
                    self._round(c, k, Refused)
            except Exception as e:  # no answer within the timeout, a session that failed
                self.failed.append(f"round {k}: {type(e).__name__}: {e}")
            k += 1

    def _do(self, what: str, refused_type, fn, *args, **kw):
        try:
            out = fn(*args, **kw)
            self.done[what] += 1
            return out
        except refused_type:
            self.refused[what] = self.refused.get(what, 0) + 1
            return None

    def _round(self, c, k: int, refused_type) -> None:
        name, value = self.GAINS[k % len(self.GAINS)]
        self._do("param_set", refused_type, c.set_param, name, value)
        self._do("setpoint", refused_type, c.setpoint, roll_rad=0.02 * (1 if k % 2 else -1))
        if self.stop.wait(min(1.0, self.every_s / 4)):
            return
        self._do("setpoint", refused_type, c.setpoint, roll_rad=0.0, pitch_rad=0.0)
        st = self._do("status", refused_type, c.status)
        if st is not None:
            self.statuses.append(st)
        fault, args = self.FAULTS[k % len(self.FAULTS)]
        if self._do("fault", refused_type, c.inject_fault, fault, args) is not None:
            self.stop.wait(min(2.0, self.every_s / 3))
            self._do("fault", refused_type, c.clear_fault, fault)


def run(duration_s: float, out: Path, *, instance: int, segment_mb: float, max_mb: float, every_s: float,
        sample_s: float = 5.0, say=print) -> dict:
    """Fly the soak and return its summary (also written to ``out/soak.json``)."""
    out.mkdir(parents=True, exist_ok=True)
    inst = Instance(instance)
    cmd = [sys.executable, "-m", "vtav.cli", "sitl", "--instance", str(instance), "--log-dir", str(out),
           "--duration", repr(duration_s), "--log-segment-mb", repr(segment_mb), "--log-max-mb", repr(max_mb)]
    log = open(out / "soak-sitl.out", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    stop = threading.Event()
    operator = Operator(inst.zenoh_listen(), inst.vehicle_id, every_s, stop)
    samples: list[dict] = []
    t0 = time.monotonic()
    pids: dict[str, int] = {}
    started = False
    try:
        while proc.poll() is None:
            time.sleep(sample_s if started else 0.5)
            pids = pids if len(pids) == 2 else children(proc.pid)
            now = time.monotonic() - t0
            if not started and (out / "autopilot.parquet").exists() and len(pids) == 2:
                started = True
                operator.thread.start()
            if now >= duration_s:  # the flight ends a little later (start-up, the hold): the station stops first
                stop.set()
            if started:
                samples.append({"t_s": round(now, 1), "log_mb": round(tree_mb(out), 3),
                                **{f"{n}_rss_mb": rss_mb(p) for n, p in pids.items()}})
                if len(samples) % max(1, int(60 / sample_s)) == 0:
                    last = samples[-1]
                    say(f"soak: {now / 60:.1f} of {duration_s / 60:.1f} min; log {last['log_mb']:.1f} MB of "
                        f"{max_mb:g}; memory simulator {last.get('simulator_rss_mb') or 0:.0f} MB, autopilot "
                        f"{last.get('autopilot_rss_mb') or 0:.0f} MB; requests {sum(operator.done.values())}")
            if now > duration_s + 120:
                say("soak: the stack did not end by itself; stopping it")
                proc.send_signal(signal.SIGINT)
                break
    except KeyboardInterrupt:
        proc.send_signal(signal.SIGINT)
    finally:
        stop.set()
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if operator.thread.is_alive():
            operator.thread.join(timeout=15)
        log.close()
    return summarise(out, proc.returncode, samples, operator, duration_s, max_mb)


def _growth(samples: list[dict], key: str) -> float | None:
    """Growth of ``key`` from the first sample after the warm-up to the last, as a fraction (None when the
    soak was shorter than the warm-up)."""
    after = [s[key] for s in samples if s["t_s"] >= WARMUP_S and s.get(key)]
    if len(after) < 2:
        return None
    return after[-1] / after[0] - 1.0


def summarise(out: Path, code: int, samples: list[dict], operator: Operator, duration_s: float,
              max_mb: float) -> dict:
    """The soak's summary and verdict from both processes' result files and the samples."""
    def load(name: str) -> dict:
        try:
            return json.loads((out / f"{name}.json").read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return {}

    sim, ap = load("simulator"), load("autopilot")
    stale_timeout = 0.2
    slips = sim.get("realtime_slips", 0)
    longest_slip = sim.get("longest_slip_s")
    mem = {n: {"first_mb": next((s[f"{n}_rss_mb"] for s in samples if s.get(f"{n}_rss_mb")), None),
               "last_mb": next((s[f"{n}_rss_mb"] for s in reversed(samples) if s.get(f"{n}_rss_mb")), None),
               "growth_after_warmup": _growth(samples, f"{n}_rss_mb")} for n in ("simulator", "autopilot")}
    gb = ap.get("gain_bound") or {}
    summary = {
        "duration_s": duration_s, "exit_code": code, "machine": machine(),
        "simulator": {"steps": sim.get("steps"), "stale_command_actions": sim.get("stale_events"),
                      "clock_slips": slips, "slipped_s": sim.get("slipped_s"), "longest_slip_s": longest_slip,
                      "loop_gaps": sim.get("loop_gaps"), "log_rows_dropped": sim.get("log_rows_dropped")},
        "autopilot": {"sensor_timeouts": (ap.get("failsafe_trips_by") or {}).get("sensor_timeout", 0),
                      "failsafe_trips": ap.get("failsafe_trips"), "loop_gaps": ap.get("loop_gaps"),
                      "unanswered_samples": (ap.get("loop") or {}).get("unanswered_samples"),
                      "log_rows_dropped": ap.get("log_rows_dropped"),
                      "k_bound_lowest": gb.get("lowest_delay_bound"), "k_bound_end": gb.get("k_bound"),
                      "outages": gb.get("outages")},
        "memory": mem,
        "log": {"max_mb": max_mb, "largest_mb": max((s["log_mb"] for s in samples), default=None),
                "segments_sealed": {n: len(list((out / f"{n}.parquet").glob("seg-*.parquet")))
                                    for n in ("simulator", "autopilot")},
                "removed_segments": (ap.get("log") or {}).get("log_removed_segments")},
        "ground_station": {"done": operator.done, "refused": operator.refused, "failed": operator.failed[:10]},
    }
    problems = []
    if code != 0:
        problems.append(f"the stack ended with code {code}")
    if not sim or not ap:
        problems.append("a process left no result file")
    if sim.get("stale_events"):
        problems.append(f"{sim['stale_events']} stale-command actions")
    if summary["autopilot"]["sensor_timeouts"]:
        problems.append(f"{summary['autopilot']['sensor_timeouts']} sensor timeouts")
    if ap.get("failsafe_trips"):
        problems.append(f"{ap['failsafe_trips']} failsafe trips ({ap.get('failsafe_trips_by')})")
    if longest_slip is not None and longest_slip > stale_timeout:
        problems.append(f"a clock slip of {longest_slip:.3f} s, longer than the stale timeout {stale_timeout} s")
    largest = summary["log"]["largest_mb"]
    if largest is not None and largest > max_mb:
        problems.append(f"the log directory reached {largest:.1f} MB, over its cap of {max_mb:g} MB")
    for n, m in mem.items():
        g = m["growth_after_warmup"]
        if g is not None and g >= MAX_GROWTH:
            problems.append(f"the {n}'s memory grew {g:.1%} after its first {WARMUP_S / 60:.0f} minutes")
    if operator.failed:
        problems.append(f"{len(operator.failed)} ground-station rounds got no answer ({operator.failed[0]})")
    summary["problems"] = problems
    summary["ok"] = not problems
    (out / "soak.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def machine() -> dict:
    return {"cpus": os.cpu_count(), "python": platform.python_version(), "system": platform.platform(),
            "load_average": [round(x, 2) for x in os.getloadavg()]}


def text(summary: dict) -> str:
    """The soak's summary as the lines it prints."""
    s, a, m, lg = summary["simulator"], summary["autopilot"], summary["memory"], summary["log"]
    lines = [f"soak of {summary['duration_s'] / 60:g} min on {summary['machine']['cpus']} cores "
             f"(load {summary['machine']['load_average']}): {'OK' if summary['ok'] else 'FAILED'}",
             f"  simulator: {s['steps']} steps, stale-command actions {s['stale_command_actions']}, clock slips "
             f"{s['clock_slips']} ({s['slipped_s'] or 0:.3f} s)"]
    if s.get("loop_gaps"):
        lines.append(f"    loop gaps: {gaps_text(s['loop_gaps'])}")
    lines.append(f"  autopilot: sensor timeouts {a['sensor_timeouts']}, failsafe trips {a['failsafe_trips']}, "
                 f"unanswered samples {a['unanswered_samples']}, log rows dropped {a['log_rows_dropped']}, "
                 f"lowest bound of K {a['k_bound_lowest']}, outages {a['outages']}")
    if a.get("loop_gaps"):
        lines.append(f"    loop gaps: {gaps_text(a['loop_gaps'])}")
    for n, x in m.items():
        g = x["growth_after_warmup"]
        lines.append(f"  memory {n}: {x['first_mb'] or 0:.0f} -> {x['last_mb'] or 0:.0f} MB"
                     + (f" ({g:+.1%} after the first {WARMUP_S / 60:.0f} min)" if g is not None else ""))
    lines.append(f"  log: largest {lg['largest_mb']} MB of a {lg['max_mb']:g} MB cap; segments sealed "
                 f"{lg['segments_sealed']} (kept; {lg['removed_segments']} removed by the cap)")
    gs = summary["ground_station"]
    lines.append(f"  ground station: {gs['done']}, refused {gs['refused'] or 'none'}")
    lines += [f"  PROBLEM: {p}" for p in summary["problems"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vtav.runner.soak", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=arguments.duration, default=3600.0, metavar="S",
                    help="seconds of flight (default 3600)")
    ap.add_argument("--instance", type=arguments.instance, default=41)
    ap.add_argument("--out", default=None, help="the log directory (default runs/soak-<instance>)")
    ap.add_argument("--log-segment-mb", type=arguments.megabytes, default=16.0, metavar="MB")
    ap.add_argument("--log-max-mb", type=arguments.megabytes, default=256.0, metavar="MB")
    ap.add_argument("--every", type=arguments.duration, default=5.0, metavar="S",
                    help="seconds between the ground station's rounds (default 5)")
    a = ap.parse_args(argv)
    out = Path(a.out or f"runs/soak-{a.instance}")
    summary = run(a.duration, out, instance=a.instance, segment_mb=a.log_segment_mb, max_mb=a.log_max_mb,
                  every_s=a.every)
    print(text(summary), flush=True)
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
