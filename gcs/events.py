"""`vtav gcs events`: the autopilot's event stream (``vtav/<id>/events``), one line per event, or JSON lines."""

from __future__ import annotations

import json
import sys
from typing import TextIO

from gcs.client import Client


def _num(x) -> str:
    return "-" if x is None else f"{x:.6g}" if isinstance(x, float) else str(x)


def describe(ev: dict) -> str:
    """What an event says, in a few words (its kind-specific fields)."""
    kind = ev["kind"]
    if kind == "text":
        return f"[{ev['severity']}] {ev['text']}"
    if kind == "param":
        return f"{ev['name']} {_num(ev['old'])} -> {_num(ev['new'])} ({ev['source']})"
    if kind == "arming":
        return f"{'armed' if ev['armed'] else 'disarmed'} ({ev['why']})"
    if kind in ("mode", "phase"):
        return f"{ev['old']} -> {ev['new']}"
    if kind == "failsafe":
        return f"{ev['monitor']} {'entered' if ev['entered'] else 'cleared'} (action {ev['action']}): {ev['detail']}"
    if kind == "k_bound":
        return f"{'lowered' if ev['lowered'] else 'restored'} {_num(ev['old'])} -> {_num(ev['new'])}: {ev['why']}"
    if kind == "battery":
        return f"{ev['old']} -> {ev['new']}: {ev['text']}"
    return json.dumps({k: v for k, v in ev.items() if k not in ("schema", "vehicle", "seq", "kind")})


def line(ev: dict) -> str:
    """One event as a line: the vehicle, its run time (or before release), its number, kind and what it says."""
    when = "before release" if ev["t_s"] < 0 else f"t={ev['t_s']:.3f} s"
    return f"{ev['vehicle']} #{ev['seq']:<5d} {when:>14s}  {ev['kind']:8s} {describe(ev)}"


def print_events(client: Client, count: int | None, duration: float | None, as_json: bool,
                 out: TextIO = sys.stdout) -> int:
    """Print the events as they come (``count`` of them, for ``duration`` s, or until interrupted); how many."""
    n = 0
    for ev in client.events(count=count, duration=duration):
        out.write((json.dumps(ev) if as_json else line(ev)) + "\n")
        out.flush()
        n += 1
    return n
