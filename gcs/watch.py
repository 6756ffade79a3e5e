"""`vtav gcs watch`: a live table of one vehicle refreshed in place, or telemetry as JSON lines."""

from __future__ import annotations

import json
import math
import sys
import time
from typing import TextIO

from gcs.client import Client, Collector


def _deg(x) -> str:
    return f"{math.degrees(x):+8.2f}°" if isinstance(x, int | float) else f"{'-':>9s}"


def _num(x, fmt: str = "8.2f") -> str:
    return format(x, fmt) if isinstance(x, int | float) and not isinstance(x, bool) else f"{'-':>8s}"


def log_line(status: dict) -> str:
    """The logs' line: their size against the cap, or why logging stopped (the flight goes on)."""
    size, cap = status.get("log_size_mb"), status.get("log_max_mb")
    if size is None:
        return "log off"
    text = f"log {size:.1f} MB of {'no cap' if cap is None else f'{cap:g} MB cap'}"
    if status.get("log_removed_segments"):
        text += f"  ({status['log_removed_segments']} oldest segments removed)"
    if status.get("log_stopped"):
        text += f"  LOGGING STOPPED: {status['log_stopped']}"
    return text


def gaps_line(status: dict) -> str | None:
    """The loop's tail: the longest gap and p99 of the loop's period, and what gaps caused so far."""
    gaps = (status.get("loop_gaps") or {}).get("period") or {}
    if not gaps.get("n"):
        return None
    at = gaps.get("max_at_s")
    return (f"loop gaps p50 {gaps['p50_ms']:.3g} p99 {gaps['p99_ms']:.3g} p99.9 {gaps['p999_ms']:.3g} max "
            f"{gaps['max_ms']:.4g} ms{'' if at is None else f' (t={at:.1f} s)'}  sensor timeouts "
            f"{status.get('sensor_timeouts', 0)}  log rows dropped {status.get('log_rows_dropped', 0)}")


def render(tel: dict | None, status: dict | None) -> list[str]:
    """The lines of the live table for the latest telemetry and status (either may be None)."""
    lines = []
    if status:
        fs = ", ".join(status.get("failsafe") or []) or "none"
        lines.append(f"vehicle {status.get('vehicle')}  {'ARMED' if status.get('armed') else 'disarmed'}  "
                     f"phase {status.get('phase')}  controller {status.get('controller')}  "
                     f"estimator {status.get('estimator')}  failsafe {fs}  "
                     f"link {'ok' if status.get('link_ok') else 'LOST'}")
        lines.append(log_line(status))
        gaps = gaps_line(status)
        if gaps:
            lines.append(gaps)
    else:
        lines.append("(no status yet)")
    if not tel:
        lines.append("(no telemetry yet)")
        return lines
    ref_h = tel.get("ref_height_m")
    remaining = tel.get("battery_remaining")
    lines += [
        f"seq {tel.get('seq')}  t {_num(tel.get('t_s'), '.2f')} s  (angles in the paper's frame)",
        f"{'':12s}{'roll':>9s} {'pitch':>9s}",
        f"{'attitude':12s}{_deg(tel.get('roll_rad'))} {_deg(tel.get('pitch_rad'))}   yaw "
        f"{_deg(tel.get('yaw_rad'))}",
        f"{'setpoint':12s}{_deg(tel.get('ref_roll_rad'))} {_deg(tel.get('ref_pitch_rad'))}   height "
        f"{_num(tel.get('height_m'))} m (setpoint {_num(ref_h) if ref_h is not None else '-'} m)",
        f"{'rate °/s':12s}{_deg(tel.get('p_rad_s'))} {_deg(tel.get('q_rad_s'))}",
        f"{'K':12s} {_num(tel.get('k_roll'))}  {_num(tel.get('k_pitch'))}   bound {_num(tel.get('k_bound'), '.4g')}"
        f"{' (K at it)' if tel.get('k_bound_active') else ''}",
        f"{'y_a':12s} {_num(tel.get('y_a_roll'), '8.4f')}  {_num(tel.get('y_a_pitch'), '8.4f')}",
        f"{'v rad/s²':12s} {_num(tel.get('v_roll'), '8.3f')}  {_num(tel.get('v_pitch'), '8.3f')}   v_z "
        f"{_num(tel.get('v_z'), '.3f')}",
        f"{'rotors':12s} {_num(tel.get('cmd0_rad_s'))}  {_num(tel.get('cmd1_rad_s'))}  "
        f"{_num(tel.get('cmd2_rad_s'))} rad/s",
        f"{'estimator':12s} error {_deg(tel.get('est_err_rad'))}  tilt std {_deg(tel.get('tilt_std_rad'))}",
        f"{'battery':12s} {_num(tel.get('battery_v'), '.1f')} V  {_num(tel.get('battery_a'), '.1f')} A  "
        f"{_num(None if remaining is None else remaining * 100, '.0f')} %  {tel.get('battery_level') or '-'}",
        f"{'loop':12s} period {_num((tel.get('loop_period_s') or 0) * 1e3, '.3f')} ms  jitter "
        f"{_num((tel.get('loop_jitter_s') or 0) * 1e3, '.3f')} ms  compute "
        f"{_num(tel.get('loop_compute_us'), '.0f')} us (max {_num(tel.get('loop_compute_max_us'), '.0f')})"
        f"  late {tel.get('loop_late')}",
    ]
    return lines


def watch_json(client: Client, count: int | None, out: TextIO = sys.stdout) -> int:
    """Print telemetry samples as JSON lines (``count`` of them, or until interrupted); returns how many."""
    n = 0
    for msg in client.telemetry(count=count):
        out.write(json.dumps(msg) + "\n")
        out.flush()
        n += 1
    return n


def watch_table(client: Client, count: int | None, out: TextIO = sys.stdout, refresh_hz: float = 10.0) -> int:
    """Redraw the table in place (on a terminal) at ``refresh_hz``, ``count`` times (each with the newest
    sample) or until interrupted; returns how many times it was drawn. (The samples come faster than the
    redraws: a count of samples would be reached before the first one.)"""
    tty = out.isatty()
    coll = Collector(client)
    coll.start()
    shown = 0
    try:
        deadline = time.monotonic() + client.timeout
        while coll.telemetry is None:
            if time.monotonic() > deadline:
                from gcs.client import Timeout

                raise Timeout(f"vehicle {client.vehicle}: no telemetry for {client.timeout:g} s")
            time.sleep(0.05)
        drawn = 0
        while count is None or drawn < count:
            if drawn:
                time.sleep(1.0 / refresh_hz)
            lines = render(coll.telemetry, coll.status)
            if tty and shown:
                out.write(f"\x1b[{shown}F\x1b[J")  # back to the table's first line, clear below
            out.write("\n".join(lines) + "\n")
            out.flush()
            shown = len(lines) if tty else 0
            drawn += 1
    finally:
        coll.stop()
    return drawn
