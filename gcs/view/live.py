"""`vtav gcs view`: a live look at one vehicle, or at every vehicle alive side by side, in Rerun.

A zenoh session of the ground station (an observer's credential is enough on a secure stack) subscribes to each
vehicle's telemetry, its autopilot's events and its simulator's fault events, and feeds them to the one layout
(:class:`gcs.view.scene.Scene`). Zenoh's threads only queue the payloads (bounded, the rest counted); one thread,
the command's, decodes them and logs them, because Rerun's time cursor is per thread.

Where the recording goes: Rerun's web viewer served on loopback (``--web``: a Rerun relay and the viewer's page,
at ports derived from ``--instance``, so that two stacks' viewers do not collide), a file (``--save FILE.rrd``,
complete however the command ends: SIGINT and SIGTERM end it as ``--duration`` does, and the file is flushed and
closed), or else Rerun's native viewer, spawned.
"""

from __future__ import annotations

import os
import queue
import signal
import sys
import threading
import time
import urllib.parse
from collections.abc import Callable
from pathlib import Path

from gcs.client import Client, NoVehicle
from protocols import zenoh_keys as zk
from protocols.addresses import Instance

QUEUE_MAX = 20000  # payloads waiting for the view's thread beyond this are dropped (counted)
#: A text event's severity (MAVLink's names, protocols.zenoh_keys.SEVERITIES) as Rerun's text log level
LEVELS = {"emergency": "CRITICAL", "alert": "CRITICAL", "critical": "CRITICAL", "error": "ERROR", "warning": "WARN",
          "notice": "INFO", "info": "INFO", "debug": "DEBUG"}
APPLICATION_ID = "vtav"


class ViewError(RuntimeError):
    """The view could not start (a port in use, a file that cannot be written); the message says why."""


class LiveView:
    """The subscriptions of one view and the scenes they feed; :meth:`run` until stopped or the duration ends.

    Parameters
    ----------
    client : gcs.client.Client
        The ground station's session (and, without ``all_vehicles``, the vehicle it addresses).
    rec : rerun.RecordingStream
        Where the scenes log, its sinks already set.
    all_vehicles : bool
        Every vehicle alive (their ``alive`` tokens), each added as it appears, side by side.
    """

    def __init__(self, client: Client, rec, all_vehicles: bool = False, say: Callable[[str], None] = print) -> None:
        from gcs.view.scene import Scene, side_by_side

        self._scene_type, self._side_by_side = Scene, side_by_side
        self.client, self.rec, self.all, self.say = client, rec, all_vehicles, say
        self.scenes: dict[str, Scene] = {}
        self._subs: dict[str, list] = {}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._waiting = 0  # a bound on the queue's length (zenoh's threads add, this thread takes)
        self._lock = threading.Lock()
        self.dropped = 0
        self.counts = {"telemetry": 0, "events": 0, "sim_events": 0, "refused": 0, "failed": 0}
        self.stop = threading.Event()
        self._watch = None

    # --- zenoh's threads: queue only --------------------------------------------------------------------
    def _enqueue(self, item: tuple) -> None:
        with self._lock:
            if self._waiting >= QUEUE_MAX:
                self.dropped += 1
                return
            self._waiting += 1
        self._q.put(item)

    def _subscriber(self, what: str, vid: str):
        def on_sample(sample) -> None:
            self._enqueue((what, vid, sample.payload.to_bytes()))
        return on_sample

    # --- the view's thread ----------------------------------------------------------------------------------
    def add(self, vid: str) -> None:
        """Start showing ``vid``: its scene, its subscriptions, the layout with it."""
        if vid in self.scenes:
            return
        s = self.client.session
        self.scenes[vid] = self._scene_type(self.rec, vid)
        self._subs[vid] = [s.declare_subscriber(zk.telemetry_key(vid), self._subscriber("telemetry", vid)),
                           s.declare_subscriber(zk.events_key(vid), self._subscriber("events", vid)),
                           s.declare_subscriber(zk.sim_events_key(vid), self._subscriber("sim_events", vid))]
        self.rec.send_blueprint(self._side_by_side([self.scenes[v] for v in sorted(self.scenes)]))
        self.say(f"viewing {vid}")

    def _handle(self, what: str, vid: str, data) -> None:
        scene = self.scenes.get(vid)
        if what == "alive":
            if data and scene is None:
                self.add(vid)
            elif not data and scene is not None:
                self.say(f"{vid} is gone (its last data stays in the view)")
            return
        if scene is None:
            return
        try:
            if what == "telemetry":  # a message may carry several samples, oldest first: each drawn is counted
                key = zk.telemetry_key(vid)
                for one in zk.telemetry_samples(zk.decode(data, key), key):
                    scene.telemetry(one)
                    self.counts["telemetry"] += 1
            elif what == "events":
                ev = zk.decode_event(data, zk.events_key(vid))
                if ev["kind"] == "text":
                    ev["level"] = LEVELS[ev["severity"]]
                scene.event(ev)
                self.counts["events"] += 1
            else:
                scene.sim_event(zk.decode(data, zk.sim_events_key(vid)))
                self.counts["sim_events"] += 1
        except zk.PayloadError:
            self.counts["refused"] += 1
        except Exception as e:  # what the scene could not draw: said once, counted, the view goes on
            self.counts["failed"] += 1
            if self.counts["failed"] == 1:
                self.say(f"a {what} sample of {vid} was not drawn ({type(e).__name__}: {e}); counting the rest")

    def run(self, duration: float | None = None) -> dict:
        """Show the vehicle(s) until :attr:`stop` is set or ``duration`` s have passed; what was shown."""
        if self.all:
            self._watch = self.client.watch_vehicles(lambda vid, alive: self._enqueue(("alive", vid, alive)))
        else:
            self.add(self.client.vehicle)
        end = time.monotonic() + duration if duration is not None else float("inf")
        try:
            while not self.stop.is_set():
                left = end - time.monotonic()
                if left <= 0:
                    break
                try:
                    item = self._q.get(timeout=min(0.2, left))
                except queue.Empty:
                    continue
                with self._lock:
                    self._waiting -= 1
                self._handle(*item)
        finally:
            self.close()
        return {"vehicles": sorted(self.scenes), **self.counts, "dropped": self.dropped}

    def close(self) -> None:
        if self._watch is not None:
            self._watch.undeclare()
            self._watch = None
        for subs in self._subs.values():
            for sub in subs:
                try:
                    sub.undeclare()
                except Exception:
                    pass
        self._subs.clear()


def web_url(web_port: int, relay_uri: str) -> str:
    """The address of the web viewer's page that opens the relay's recording."""
    return f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(relay_uri, safe='')}"


def _port_taken(what: str, port: int, instance: Instance, e: Exception) -> str:
    return (f"{what} port {port} (instance {instance.index}) cannot be had ({e}): is another view of this instance "
            "running? give another --instance")


def open_recording(instance: Instance, web: bool, save: Path | None, say: Callable[[str], None] = print):
    """A Rerun recording with its sinks: the web viewer's relay (``web``), the file (``save``), else a spawned
    native viewer. ViewError when a port or the file cannot be had. Returns ``(rec, web url or None)``."""
    import rerun as rr

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"live-{int(time.time())}")
    sinks, url = [], None
    if save is not None:
        try:
            save.parent.mkdir(parents=True, exist_ok=True)
            with open(save, "wb"):
                pass
        except OSError as e:
            raise ViewError(f"{save}: cannot write the recording: {e.strerror or e}") from None
        sinks.append(rr.FileSink(str(save)))
    if web:
        relay, page = instance.viewer_relay_port, instance.viewer_web_port
        try:
            sink = rr.RelayServerSink("127.0.0.1", relay,  # the viewer's page is served from the other port
                                      cors_allow_origin=[f"http://127.0.0.1:{page}", f"http://localhost:{page}"])
        except Exception as e:
            raise ViewError(_port_taken("the viewer's relay", relay, instance, e)) from None
        sinks.append(sink)
        uri = sink.uri
    if sinks:
        try:
            rec.set_sinks(*sinks)  # (the relay binds its port here)
        except Exception as e:
            raise ViewError(_port_taken("the viewer's relay", instance.viewer_relay_port, instance, e)) from None
    else:
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ViewError("no display for Rerun's native viewer; use --web (a browser on this machine) or --save "
                            "FILE.rrd")
        try:
            rec.spawn(port=instance.viewer_relay_port)
        except Exception as e:
            raise ViewError(f"Rerun's native viewer did not start ({e}); use --web (a browser) or --save FILE.rrd") \
                from None
        say("the native Rerun viewer was started")
    if web:
        try:
            rr.serve_web_viewer(bind_ip="127.0.0.1", web_port=page, open_browser=False, connect_to=uri)
        except Exception as e:
            raise ViewError(_port_taken("the web viewer's", page, instance, e)) from None
        url = web_url(page, uri)
    return rec, url


def view(client: Client, *, all_vehicles: bool, web: bool, save: Path | None, duration: float | None,
         instance: Instance, say: Callable[[str], None] = print) -> dict:
    """``vtav gcs view``: the recording opened, the vehicle(s) shown until SIGINT, SIGTERM or ``duration``, the
    recording flushed and closed (the file complete). Returns what was shown."""
    if not all_vehicles:
        client.vehicle  # noqa: B018 (resolved now: NoVehicle before a viewer starts)
    rec, url = open_recording(instance, web, save, say)
    live = LiveView(client, rec, all_vehicles, say)
    old = {}

    def stop(signum, frame) -> None:
        live.stop.set()

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, stop)
    try:
        if url:
            say(f"web viewer: {url}")
        if save is not None:
            say(f"recording to {save}")
        shown = live.run(duration)
    finally:
        try:
            rec.flush(timeout_sec=10.0)
        finally:
            rec.disconnect()  # the file's footer written, the servers stopped
            for sig, handler in old.items():
                signal.signal(sig, handler)
    if not shown["vehicles"] and all_vehicles:
        raise NoVehicle("no vehicle appeared (is `vtav sitl` running? check --connect)")
    return shown
