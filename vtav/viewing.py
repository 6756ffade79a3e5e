"""``vtav log view`` and the viewer exports of ``vtav log export`` (``--rrd``, ``--mcap``, ``--parquet``), and
the viewer of ``vtav scenario compare --view``: runs in the Scene's layout (gcs/view/scene.py), in Rerun's
native viewer, its web viewer on loopback, or a recording file (docs/viewing.md).

The viewers are the ``[view]`` extra; without it these commands say how to install it and exit 2. Bad input (no
such run, a folder that is not a run, an output that cannot be written) is one line and exit 2.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from plumbing import arguments as types
from vtav.runner.processes import describe_exit, start_in_group, stop_all

DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876


class ViewRefused(ValueError):
    """Input a viewer command cannot use; the message is one line saying what and what is accepted."""


def add_viewer_options(p: argparse.ArgumentParser, save_help: str) -> None:
    """The options that say where a recording goes: the native viewer (default), ``--web``, ``--save``."""
    p.add_argument("--web", action="store_true",
                   help="serve Rerun's web viewer on this machine (127.0.0.1) instead of opening the native one")
    p.add_argument("--web-port", type=types.tcp_port, default=DEFAULT_WEB_PORT, metavar="P",
                   help=f"the web viewer's HTTP port (default {DEFAULT_WEB_PORT})")
    p.add_argument("--port", type=types.tcp_port, default=DEFAULT_GRPC_PORT, metavar="P",
                   help=f"the viewer's gRPC port (default {DEFAULT_GRPC_PORT})")
    p.add_argument("--save", default=None, metavar="FILE.rrd", help=save_help)


def add_parsers(sub) -> None:
    """``vtav log view`` (and the formats of ``vtav log export``, added by the caller's parser)."""
    v = sub.add_parser("view", help="open runs in Rerun, in one layout, side by side")
    v.add_argument("runs", nargs="+", metavar="RUN",
                   help="a run's folder (a --out of `vtav scenario run`, a `vtav sitl` --log-dir, a sweep's kept "
                        "DIR/logs/KEY) or one of its logs (RUN/NAME.parquet); several go side by side")
    add_viewer_options(v, "write the recording to FILE.rrd instead of showing it (made with its folder)")


def rrd_target(path: str) -> Path:
    """``path`` as an .rrd file to write, its folder made; PathRefused or ViewRefused saying why not."""
    p = Path(path)
    if p.suffix != ".rrd":
        raise ViewRefused(f"{p}: not an .rrd file name; accepted: a file name ending in .rrd")
    return types.output_file(p)


def need_display(web: bool) -> None:
    """ViewRefused where the native viewer could not open (Linux without a display), unless ``web``."""
    if not web and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                              or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewRefused("no display here for the native viewer (DISPLAY and WAYLAND_DISPLAY are not set); "
                          "use --web (a browser on this machine) or --save FILE.rrd")


def free_port(flag: str, port: int) -> None:
    """ViewRefused unless TCP ``port`` on 127.0.0.1 is free (where a viewer would listen)."""
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as e:
            raise ViewRefused(f"{flag} {port}: 127.0.0.1:{port} is taken ({e.strerror or e}); accepted: a free "
                              "port (another viewer may be serving there)") from None


def ready_to_show(save: str | None, web: bool = False, web_port: int = DEFAULT_WEB_PORT,
                  grpc_port: int = DEFAULT_GRPC_PORT) -> None:
    """Before the work that makes the runs: the extra is there, and ``save`` can be written or the viewer can
    open, on free ports for the web viewer (else the error)."""
    _need_extra()
    if save:
        rrd_target(save)
        return
    need_display(web)
    if web:
        for flag, port in (("--web-port", web_port), ("--port", grpc_port)):
            free_port(flag, port)


def _need_extra() -> None:
    from gcs.view import require

    require()


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def load_runs(paths: Sequence[str | Path], names: Sequence[str] | None = None):
    """The runs read (gcs.view.runlog), each with its own name in the recording."""
    from gcs.view.runlog import find_run, load, run_name

    folders = [find_run(p) for p in paths]  # every path checked before anything is read
    taken: set[str] = set()
    out = []
    for i, f in enumerate(folders):
        name = names[i] if names else run_name(f, taken)
        out.append(load(f, name, say=_say))
    return out


def show(runs, web: bool = False, save: str | None = None, web_port: int = DEFAULT_WEB_PORT,
         grpc_port: int = DEFAULT_GRPC_PORT) -> int:
    """The runs in Rerun: written to ``save``, served to a browser (``web``), or in a native viewer."""
    from gcs.view.export import write_rrd

    if save:
        path = write_rrd(runs, rrd_target(save), say=_say)
        print(f"{path}: {', '.join(r.name for r in runs)} ({path.stat().st_size / 1e6:.1f} MB); open it with "
              f"`rerun {path}`")
        return 0
    ready_to_show(None, web, web_port, grpc_port)
    tmp = Path(tempfile.mkdtemp(prefix="vtav-view-"))
    try:
        rrd = write_rrd(runs, tmp / "run.rrd", say=_say)
        cmd = [sys.executable, "-m", "rerun_cli", "--port", str(grpc_port)]
        if web:
            cmd += ["--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(web_port)]
            _say(f"serving the web viewer on http://127.0.0.1:{web_port} (Ctrl-C stops it)")
        cmd.append(str(rrd))
        proc = start_in_group(cmd)
        before = signal.signal(signal.SIGTERM, _interrupted)  # a stop by SIGTERM stops the viewer too
        try:
            code = proc.wait()
        except KeyboardInterrupt:
            code = 0
        finally:
            stop_all([proc], timeout_s=5.0)
            signal.signal(signal.SIGTERM, before)
        if code:
            raise ViewRefused(f"the viewer {describe_exit(code)} (`{' '.join(cmd[1:])}`)")
        return 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _interrupted(signum, frame) -> None:
    raise KeyboardInterrupt


def view(args: argparse.Namespace) -> int:
    """``vtav log view RUN [RUN ...]``."""
    _need_extra()
    from gcs.view.runlog import find_run

    for path in args.runs:  # what was named, before where it goes
        find_run(path)
    ready_to_show(args.save, args.web, args.web_port, args.port)
    runs = load_runs(args.runs)
    return show(runs, args.web, args.save, args.web_port, args.port)


def export(args: argparse.Namespace, run_path: str, out: Path) -> list[Path]:
    """The viewer formats of ``vtav log export`` asked for (``--rrd``, ``--mcap``, ``--parquet``) into ``out``."""
    from gcs.view import MCAP_MODULES, require

    require(*(("rerun",) if args.rrd else ()), *(MCAP_MODULES if args.mcap else ()))  # Parquet: pyarrow only
    from gcs.view.export import write_mcap, write_parquet, write_rrd

    (run,) = load_runs([run_path])
    written = []
    if args.rrd:
        path = write_rrd([run], types.output_file(out / f"{run.name}.rrd"), say=_say)
        print(f"{path}: a Rerun recording ({path.stat().st_size / 1e6:.1f} MB)")
        written.append(path)
    if args.mcap:
        path = out / f"{run.name}.mcap"
        counts = write_mcap(run, path, say=_say)
        print(f"{path}: MCAP, {', '.join(f'{t} {n}' for t, n in counts.items())} messages")
        written.append(path)
    if args.parquet:
        written += write_parquet(run, out, say=print)
    return written
