"""`vtav gcs view` on a flying `vtav sitl --lockstep` (paced at real time), through the real processes and real zenoh:

* ``--save FILE.rrd`` for a few seconds, a fault injected (`vtav gcs fault inject`) and a parameter set while it
  records, then SIGINT as a user's Ctrl-C: the file, read back by Rerun's own reader (``rerun.chunk.RrdReader``),
  has the body's transform and the series at the telemetry rate, the fault as a mark of the simulator's and the
  set as an autopilot event (instance 62);
* ``--web``: Rerun's web viewer it serves on loopback, opened in Debian's headless Chromium (software rendering)
  and driven over the DevTools protocol: once samples are drawn in the plots (fan 2's purple lines and legends,
  which only data brings), a screenshot of the page shows the body's colour (``gcs.view.scene.BODY_RGB``) in
  the 3D view, the top left of the layout; SIGTERM then ends the view as Ctrl-C does (instance 63). The
  screenshot is kept (the test's folder, and ``runs/test-artifacts/``), and its path is in the failure message.
"""

from __future__ import annotations

import base64
import json
import shutil
import signal
import socket
import subprocess
import time
import urllib.request
from collections import Counter
from pathlib import Path

import pytest

from tests.sitl import stack

pytestmark = pytest.mark.sitl

SAVE_INSTANCE, WEB_INSTANCE = 62, 63
TEL_RATE_HZ = 50.0  # TEL_RATE_HZ's default: telemetry on the simulated clock
ARTIFACTS = stack.REPO / "runs" / "test-artifacts"
CHROMIUM_HINT = "Debian's chromium is needed for the browser test: apt-get install -y chromium (make test installs it)"


def _view(s: stack.Sitl, instance: int, *args: str, out: Path) -> tuple[subprocess.Popen, object]:
    fh = open(out, "w")
    p = subprocess.Popen([stack.PY, "-m", "vtav.cli", "gcs", "--connect", s.endpoint, "--vehicle", s.vehicle, "view",
                          "--instance", str(instance), *args],
                         stdout=fh, stderr=subprocess.STDOUT, cwd=stack.REPO, text=True)
    return p, fh


def _wait_line(path: Path, words: str, proc: subprocess.Popen, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = path.read_text(errors="replace")
        for line in text.splitlines():
            if words in line:
                return line
        assert proc.poll() is None, f"vtav gcs view exited {proc.returncode}:\n{text}"
        time.sleep(0.1)
    raise AssertionError(f"no line with {words!r} within {timeout:g} s:\n{path.read_text(errors='replace')}")


def _flying(s: stack.Sitl) -> None:
    s.wait("armed and flying", lambda st: st["armed"] and st["phase"] == "flight", 90)


def _recording(path: Path) -> dict[str, list]:
    """Entity path -> the rows of its temporal chunks (dicts of column -> value), as Rerun's reader gives them."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if chunk.is_static:
            out.setdefault(chunk.entity_path, [])
            continue
        out.setdefault(chunk.entity_path, []).extend(chunk.to_record_batch().to_pylist())
    return out


def test_a_saved_view_interrupted_has_the_body_the_series_the_fault_and_the_set(tmp_path):
    s = stack.Sitl(tmp_path, SAVE_INSTANCE, "--duration", "120", lockstep=True)
    rrd, out = tmp_path / "flight.rrd", tmp_path / "view.out"
    view = fh = None
    try:
        _flying(s)
        view, fh = _view(s, SAVE_INSTANCE, "--save", str(rrd), out=out)
        _wait_line(out, f"viewing {s.vehicle}", view, 90)
        time.sleep(3.0)
        r = s.gcs("fault", "inject", "fan_thrust", "fan=1", "scale=0.9", "--duration", "1")
        assert r.returncode == 0, r.stdout + r.stderr
        r = s.gcs("param", "set", "SAC_K_MAX", "120")
        assert r.returncode == 0, r.stdout + r.stderr
        time.sleep(3.0)
        view.send_signal(signal.SIGINT)  # a user's Ctrl-C
        code = view.wait(timeout=30)
        assert code == 0, out.read_text()
    finally:
        if view is not None and view.poll() is None:
            view.kill()
        if fh is not None:
            fh.close()
        s.stop()
    text = out.read_text()
    assert "shown: " + s.vehicle in text, text
    rec = _recording(rrd)  # the reader refuses a file without its footer: complete after the SIGINT
    root = f"/{s.vehicle}"
    body = rec.get(f"{root}/world/vehicle", [])
    assert len(body) > 100 and all(row["Transform3D:quaternion"] for row in body), (len(body), sorted(rec))
    roll = rec[f"{root}/attitude/roll/estimate"]
    times = sorted(row["sim_time"].total_seconds() for row in roll)
    span = times[-1] - times[0]
    rate = (len(times) - 1) / span
    steps = Counter(round((b - a) * 1e3) for a, b in zip(times, times[1:], strict=False))  # ms between samples
    # every sample 1/TEL_RATE_HZ of simulated time after the last, but where the autopilot's publisher superseded
    # one (a busy host): the usual step is the telemetry period, and the mean rate near it
    assert span > 4.0 and steps.most_common(1)[0][0] == round(1e3 / TEL_RATE_HZ), (span, steps.most_common(5))
    assert 0.5 * TEL_RATE_HZ <= rate <= 1.02 * TEL_RATE_HZ, (span, rate, steps.most_common(5))
    faults = [t for row in rec.get(f"{root}/events/simulator/fault", []) for t in row["TextLog:text"]]
    assert any("fan_thrust" in t and "fan=1" in t and "injected" in t for t in faults), faults
    sets = [t for row in rec.get(f"{root}/events/autopilot/param", []) for t in row["TextLog:text"]]
    assert any("SAC_K_MAX" in t and "120" in t and "zenoh" in t for t in sets), sets
    # the marks sit on the simulated clock, inside the flight the series cover
    fault_t = [row["sim_time"].total_seconds() for row in rec[f"{root}/events/simulator/fault"]]
    assert all(times[0] - 1.0 <= t <= times[-1] + 1.0 for t in fault_t), (fault_t, times[0], times[-1])


# --- the browser test -----------------------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        return so.getsockname()[1]


class DevTools:
    """Chromium's DevTools protocol over its websocket (websocket-client): one page, commands answered by id."""

    def __init__(self, port: int, timeout: float = 30.0) -> None:
        import websocket

        deadline, last = time.monotonic() + timeout, None
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
                    pages = [t for t in json.load(r) if t.get("type") == "page"]
                if pages:
                    break
            except OSError as e:
                last = e
            time.sleep(0.2)
        else:
            raise AssertionError(f"Chromium's DevTools did not answer on 127.0.0.1:{port} within {timeout:g} s: {last}")
        self.ws = websocket.create_connection(pages[0]["webSocketDebuggerUrl"], timeout=60, suppress_origin=True)
        self._id = 0

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise AssertionError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def close(self) -> None:
        self.ws.close()


def _image(png: bytes):
    import io

    import numpy as np
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.float64)


def body_pixels(png: bytes) -> tuple[int, tuple[float, float]]:
    """How many pixels of the screenshot have the body's colour (its hue, lit or shaded), and where their centre is
    (fractions of the width and height; (nan, nan) without any).

    The body is drawn in BODY_RGB (255, 96, 0): green about 0.38 of red, no blue. The orange-ish lines of the plots
    (fan 1's, (230, 120, 30)) and the viewer's own orange warning text have green above half of red and some blue,
    and are not counted."""
    import numpy as np

    img = _image(png)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    hit = (r >= 110) & (g >= 0.22 * r) & (g <= 0.47 * r) & (b <= 0.1 * r)
    if not hit.any():
        return 0, (float("nan"), float("nan"))
    ys, xs = np.nonzero(hit)
    return int(hit.sum()), (float(xs.mean() / img.shape[1]), float(ys.mean() / img.shape[0]))


def data_pixels(png: bytes) -> int:
    """Pixels of fan 2's purple (``FAN_LINE_RGB[2]``, (160, 60, 200)): its rotor command and tilt lines and their
    legends, drawn only once samples have come (the viewer's own interface has no purple)."""
    from gcs.view.scene import FAN_LINE_RGB

    img = _image(png)
    pr, pg, pb = FAN_LINE_RGB[2]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((abs(r - pr) <= 30) & (abs(g - pg) <= 30) & (abs(b - pb) <= 30)).sum())


def _keep(png: bytes, tmp_path: Path, name: str) -> Path:
    local = tmp_path / name
    local.write_bytes(png)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    kept = ARTIFACTS / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"
    shutil.copyfile(local, kept)
    return kept


def test_the_web_viewer_draws_the_body_in_a_browser(tmp_path):
    from gcs.view.scene import BODY_RGB

    assert BODY_RGB == (255, 96, 0), "body_pixels looks for this colour's hue"
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, CHROMIUM_HINT
    s = stack.Sitl(tmp_path, WEB_INSTANCE, "--duration", "420", lockstep=True)
    out = tmp_path / "view.out"
    view = fh = browser = tools = None
    kept: Path | None = None
    try:
        _flying(s)
        view, fh = _view(s, WEB_INSTANCE, "--web", "--duration", "360", out=out)
        url = _wait_line(out, "web viewer: ", view, 90).split("web viewer: ", 1)[1].strip()
        assert url.startswith("http://127.0.0.1:9153/?url=") and "9939" in url, url  # instance 63's ports
        port = _free_port()
        browser = subprocess.Popen(
            [chromium, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
             "--remote-debugging-address=127.0.0.1", f"--remote-debugging-port={port}",
             f"--user-data-dir={tmp_path / 'chromium'}", "--window-size=1600,1000", "--no-first-run",
             "--no-default-browser-check", "--disable-extensions", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "chromium.err", "w"))
        tools = DevTools(port)
        tools.call("Page.enable")
        tools.call("Page.navigate", url=url)
        deadline, png, seen = time.monotonic() + 240, b"", []
        while time.monotonic() < deadline:
            time.sleep(4.0)
            assert view.poll() is None, out.read_text()
            png = base64.b64decode(tools.call("Page.captureScreenshot", format="png")["data"])
            n, (x, y) = body_pixels(png)
            seen.append((n, data_pixels(png)))
            if seen[-1][1] >= 20 and n >= 200 and x < 0.6 and y < 0.6:  # the data, and the body in the 3D view
                break
        kept = _keep(png, tmp_path, "web-view.png") if png else None
        n, (x, y) = body_pixels(png) if png else (0, (0.0, 0.0))
        assert seen and seen[-1][1] >= 20, (f"no samples drawn in the web viewer's plots within 240 s (body, data "
                                            f"pixels at each look: {seen}); the screenshot: {kept}")
        assert n >= 200 and x < 0.6 and y < 0.6, (f"the body's colour was not found in the 3D view ({n} pixels "
                                                  f"centred at {x:.2f}, {y:.2f} of the page); the screenshot: {kept}")
        view.send_signal(signal.SIGTERM)  # ends it as Ctrl-C and --duration do
        assert view.wait(timeout=30) == 0 and f"shown: {s.vehicle}" in out.read_text(), out.read_text()
    finally:
        if tools is not None:
            tools.close()
        if browser is not None:
            browser.terminate()
            try:
                browser.wait(timeout=10)
            except subprocess.TimeoutExpired:
                browser.kill()
        if view is not None and view.poll() is None:
            view.send_signal(signal.SIGTERM)
            try:
                view.wait(timeout=30)
            except subprocess.TimeoutExpired:
                view.kill()
        if fh is not None:
            fh.close()
        s.stop()
    print(f"the web viewer's screenshot: {kept}")
