"""``vtav sitl``: the full stack in real time as local processes (simulator, autopilot with its zenoh
interface and MAVLink GCS link), armed and hovering until Ctrl-C or the duration, with a live status line."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

from protocols.addresses import Instance
from vtav.runner.processes import stop_all

STATUS = re.compile(r"\[sim\] (\w+) t=\s*([-\d.]+)/\S+ s roll=([-+\d.]+) pitch=([-+\d.]+) z=([-\d.]+) m")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vtav sitl", description=__doc__)
    ap.add_argument("--scenario", default="hover")
    ap.add_argument("--duration", type=float, default=0.0, help="seconds of flight; 0 runs until Ctrl-C")
    ap.add_argument("--instance", type=int, default=0)
    ap.add_argument("--controller", choices=("sac", "pid"), default=None)
    ap.add_argument("--log-dir", default=None, help="default runs/sitl-<instance>")
    ap.add_argument("--gcs-link", default=None, help="MAVLink GCS link target (default udpout:127.0.0.1:14550+i)")
    ap.add_argument("--zenoh", default=None, help="zenoh listen endpoint (default tcp/127.0.0.1:7447+i)")
    a = ap.parse_args(argv)
    inst = Instance(a.instance)
    out = Path(a.log_dir or f"runs/sitl-{a.instance}")
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sim_cmd = [py, "-m", "simulator", "--scenario", a.scenario, "--mode", "realtime", "--duration",
               repr(a.duration), "--instance", str(a.instance), "--log-dir", str(out), "--progress"]
    ap_cmd = [py, "-m", "autopilot", "--scenario", a.scenario, "--mode", "realtime", "--instance",
              str(a.instance), "--log-dir", str(out), "--params-file", str(out / "params.json")]
    if a.controller:
        ap_cmd += ["--controller", a.controller]
    if a.gcs_link:
        ap_cmd += ["--gcs-link", a.gcs_link]
    if a.zenoh:
        ap_cmd += ["--zenoh", a.zenoh]
    print(f"vtav sitl: scenario {a.scenario}, instance {a.instance}; logs in {out}\n"
          f"  zenoh: {a.zenoh or inst.zenoh_listen()}   (vtav gcs watch)\n"
          f"  MAVLink GCS: {a.gcs_link or inst.gcs_mavlink()}   (QGroundControl, MAVProxy)\n"
          f"  Ctrl-C stops", flush=True)
    sim = subprocess.Popen(sim_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
    apn = subprocess.Popen(ap_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
    tty = sys.stdout.isatty()
    lock = threading.Lock()
    state = {"sim": "", "ap": ""}

    def pump(proc, name: str, logf) -> None:
        with open(logf, "w") as f:
            for line in proc.stdout:
                f.write(line)
                f.flush()
                m = STATUS.search(line)
                with lock:
                    if m:
                        ph, t, r, p, z = m.groups()
                        state["sim"] = f"{ph:6s} t={float(t):7.1f} s roll={float(r):+.3f} pitch={float(p):+.3f} " \
                                       f"rad z={float(z):6.2f} m"
                        if tty:
                            sys.stdout.write(f"\r\x1b[K{state['sim']}  {state['ap']}")
                            sys.stdout.flush()
                        else:
                            print(state["sim"], flush=True)
                    else:
                        if tty:
                            sys.stdout.write("\r\x1b[K")
                        print(line.rstrip(), flush=True)

    threads = [threading.Thread(target=pump, args=(sim, "sim", out / "simulator.log"), daemon=True),
               threading.Thread(target=pump, args=(apn, "ap", out / "autopilot.log"), daemon=True)]
    for t in threads:
        t.start()
    code = 0
    try:
        while True:
            if sim.poll() is not None:
                code = sim.returncode
                break
            if apn.poll() == 0:  # it saw the simulator finish
                sim.wait(timeout=15)
                code = sim.returncode
                break
            if apn.poll() is not None:
                print(f"\nvtav sitl: the autopilot exited with code {apn.returncode}; see {out / 'autopilot.log'}")
                code = apn.returncode or 1
                break
            time.sleep(0.1)
    except KeyboardInterrupt:
        print("\nvtav sitl: stopping")
    finally:
        stop_all((sim, apn))
        for t in threads:
            t.join(timeout=2)
    print(f"\nvtav sitl: done; logs in {out}")
    return code
