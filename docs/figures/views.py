"""Remakes the Rerun pictures of docs/viewing.md from runs this stack flies: ``vtav scenario compare fan-failure
--view --save`` (both controllers, the fault at 5 s), then screenshots taken by Rerun's own viewers of what
``vtav log view`` shows: the native viewer in its headless mode (no window; it needs a Vulkan adapter, Mesa's
software ``lavapipe`` will do: Debian's mesa-vulkan-drivers), and the web viewer that ``vtav log view --web``
serves, in a headless Chromium driven over its DevTools protocol (tests/sitl/test_view.py's client).

    python docs/figures/views.py [--out docs/figures]    (about two minutes: two 15 s runs, three pictures)
"""

from __future__ import annotations

import argparse
import base64
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
VTAV = [sys.executable, "-m", "vtav.cli"]
SIZE = (1800, 1100)
AT_S = 9.0  # the time cursor: 9 s into the flight (the fault came at 5 s), as the run's clock has it


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def release_s(run: Path) -> float:
    """The run's release on the simulated clock (seconds)."""
    from gcs.view.runlog import load

    return (load(run).release_usec or 0.0) * 1e-6


def native(rrd: Path, png: Path, at_s: float) -> None:
    """A screenshot of Rerun's native viewer, headless, with ``rrd`` open at ``at_s`` on the simulated clock."""
    import rerun as rr

    viewer = rr.Viewer.spawn(headless=True, port=free_port(), hide_welcome_screen=True,
                             executable_path=str(Path(sys.executable).parent / "rerun"),
                             extra_args=["--window-size", f"{SIZE[0]}x{SIZE[1]}"])
    try:
        viewer.open(str(rrd))
        time.sleep(8.0)  # loaded and laid out
        viewer.set_time("sim_time", duration=at_s, play_state="paused")
        time.sleep(3.0)
        viewer.save_screenshot(str(png))
    finally:
        viewer.quit()
    print(f"{png}: Rerun's native viewer (headless)")


def web(run: Path, png: Path, work: Path) -> None:
    """A screenshot of the web viewer ``vtav log view RUN --web`` serves, in a headless Chromium."""
    sys.path.insert(0, str(ROOT))
    from tests.sitl.test_view import DevTools

    page, grpc, tools_port = free_port(), free_port(), free_port()
    view = subprocess.Popen([*VTAV, "log", "view", str(run), "--web", "--web-port", str(page), "--port", str(grpc)],
                            stderr=subprocess.DEVNULL)
    browser = subprocess.Popen(
        ["chromium", "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--remote-debugging-address=127.0.0.1", f"--remote-debugging-port={tools_port}",
         f"--user-data-dir={work / 'chromium'}", f"--window-size={SIZE[0]},{SIZE[1]}", "--no-first-run",
         "--no-default-browser-check", "--disable-extensions", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tools = None
    try:
        time.sleep(10.0)  # the recording written and served
        tools = DevTools(tools_port)
        tools.call("Page.enable")
        tools.call("Page.navigate", url=f"http://127.0.0.1:{page}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}"
                                        "%2Frelay")
        time.sleep(60.0)  # WebGL in software: the page, the data, the first frames
        png.write_bytes(base64.b64decode(tools.call("Page.captureScreenshot", format="png")["data"]))
    finally:
        if tools is not None:
            tools.close()
        browser.terminate()
        view.send_signal(signal.SIGINT)
        browser.wait(timeout=20)
        view.wait(timeout=30)
    print(f"{png}: Rerun's web viewer in Chromium (headless)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).parent), help="the folder of the pictures")
    a = ap.parse_args()
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="vtav-views-") as tmp:
        work = Path(tmp)
        compare = work / "compare.rrd"
        subprocess.run([*VTAV, "scenario", "compare", "fan-failure", "--out", str(work / "runs"), "--quiet",
                        "--view", "--save", str(compare)], check=True)
        sac = work / "runs" / "sac"
        subprocess.run([*VTAV, "log", "view", str(sac), "--save", str(work / "sac.rrd")], check=True)
        at = release_s(sac) + AT_S
        native(work / "sac.rrd", out / "view-fan-failure.png", at)
        native(compare, out / "view-compare-fan-failure.png", at)
        web(sac, out / "view-web.png", work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
