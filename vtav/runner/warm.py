"""Runs that start warm (issue 27): a pre-imported process (a fork server) that forks a fresh simulator or
autopilot for each run, instead of ``python -m simulator`` / ``python -m autopilot`` paying 1.5 to 2 s of
imports each time.

The server (``python -m vtav.runner.warm FD``) is started by the runner with the environment of the runs it
will serve; it imports ``simulator.app`` and ``autopilot.app`` (and what they import: numpy, scipy, numba and
the physics kernels, loaded from numba's cache), never their ``__main__`` modules (importing those runs
``main()``), and checks that it is still one thread (``/proc/self/task``; OpenBLAS's thread pool is kept to
one thread, see :func:`_server_env`) before it forks anything: no thread, no zenoh session, no socket exists
when a child is made.

For each request, sent over an ``AF_UNIX`` socket with the child's stdout and stderr and a per-request channel
as passed fds (``socket.send_fds``), it forks a child that starts a new session, dies with the server
(``PR_SET_PDEATHSIG``), takes the fds as 1 and 2, changes to the request's folder, takes the request's
environment (plus what the server's imports set in theirs, as a cold process's imports would), resets every
signal to what a fresh interpreter has, reopens ``sys.stdout``/``sys.stderr`` (unbuffered under
``PYTHONUNBUFFERED``) and runs the module as ``__main__`` (``runpy``), then exits as ``python -m`` would:
``SystemExit``'s code, 1 and the traceback for an exception, SIGINT for an uncaught ``KeyboardInterrupt``.
The server reaps its children and reports each one's pid, then its ``Popen``-style returncode (negative: the
signal), over the request's channel. It ends when its client's end of the socket closes (the client ended or
was killed), killing whatever of its children is left.

Client side, :class:`WarmProcess` is what ``subprocess.Popen`` is to ``run.py`` (``pid``, ``returncode``,
``poll``, ``wait`` with ``TimeoutExpired``, ``send_signal``, ``terminate``, ``kill``, ``own_group``), and
:func:`enable` / :func:`warm_starts` make ``processes.start_in_group`` start ``[sys.executable, "-m",
"simulator"|"autopilot", ...]`` through one server per runner process, started lazily and reused. Anything the
server cannot serve (another command, a pipe asked for, the server gone) starts cold, as before.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time

MODULES = ("simulator", "autopilot")  # what ``python -m`` may ask of the server
# what the server imports (not their ``__main__``: it runs main()); pyarrow's Parquet and pandas too, which each
# process needs to seal its column log's last segment after its loop (pyarrow's first write imports pandas):
# 0.5 s of each run's fixed cost's stop otherwise
PRELOAD = ("simulator.app", "autopilot.app", "pyarrow.parquet", "pandas")
# set before the imports, so that they leave the server one thread: pyarrow's allocator has a background
# thread and the OpenMP runtime a pool otherwise (a fork copies a process with one thread only)
ONE_THREAD_ENV = {"JE_ARROW_MALLOC_CONF": "background_thread:false", "OMP_NUM_THREADS": "1"}
READY_WAIT_S = 120.0  # the server's imports (a cold numba cache compiles the kernels)
PID_WAIT_S = 10.0  # a request's fork
CMDLINE_ROOM = 16384  # bytes of the server's command line, which each child rewrites to its own
ENV = "VTAV_WARM_STARTS"  # "0": no warm starts where they are the default (see :func:`wanted`)
_MSG = 1 << 20  # the largest message (a request: its argv and environment)
#: set by a fresh interpreter, not default: Python's own SIGINT handler, SIGPIPE and SIGXFSZ ignored
_PYTHON_SIGNALS = {signal.SIGINT: signal.default_int_handler, signal.SIGPIPE: signal.SIG_IGN,
                   signal.SIGXFSZ: signal.SIG_IGN}


class WarmError(RuntimeError):
    """The server could not start a process (it is gone, or refused): the caller starts it cold."""


def threads() -> int:
    """The threads of this process, as the kernel counts them."""
    return len(os.listdir("/proc/self/task"))


# ------------------------------------------------------------------------------------------------- the server


def _send(sock: socket.socket, msg: dict) -> None:
    sock.send(json.dumps(msg).encode())


def _exit_code(code) -> int:
    """What the interpreter exits with for ``SystemExit(code)``."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _reopen_stdio(unbuffered: bool) -> None:
    """``sys.stdout`` and ``sys.stderr`` on fds 1 and 2, as a fresh interpreter makes them."""
    import io

    for fd, name in ((1, "stdout"), (2, "stderr")):
        old = getattr(sys, name)
        raw = io.FileIO(fd, "w", closefd=False)
        tty = raw.isatty()
        buf = raw if unbuffered else io.BufferedWriter(raw)
        f = io.TextIOWrapper(buf, encoding=old.encoding, errors=old.errors, write_through=unbuffered,
                             line_buffering=not unbuffered and (tty or fd == 2))
        setattr(sys, name, f)
        setattr(sys, f"__{name}__", f)


def set_cmdline(args: list[str]) -> bool:
    """This process's command line as ``/proc/PID/cmdline`` (``ps``, the tests, ``vtav.runner.soak``) shows it:
    written over the original's memory (the server's is padded to :data:`CMDLINE_ROOM` bytes), NUL-padded,
    cut to fit. False where it cannot (no ``/proc``, another kernel)."""
    try:
        fields = open("/proc/self/stat").read().rsplit(")", 1)[1].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end: fields 48 and 49 of stat(5)
    except (OSError, IndexError, ValueError):
        return False
    size = end - start
    if start <= 0 or size <= 1:
        return False
    data = b"\0".join(os.fsencode(a) for a in args)[:size - 1]
    ctypes.memmove(start, data.ljust(size, b"\0"), size)  # the last byte NUL: no setproctitle reading
    return True


def _child(req: dict, out_fd: int, err_fd: int, close: list[int], server_pid: int, import_env: dict,
           started: int) -> None:
    """In the forked child: become the process ``python -m MODULE ARGS`` would be, run it, exit. Never returns.
    ``started`` is written to once the child leads its own session (its pid is its group's: ``killpg`` works)."""
    code = 1
    try:
        os.setsid()
        from vtav.runner.processes import die_with_parent

        die_with_parent()  # SIGKILL when the server ends
        if os.getppid() != server_pid:  # the server died before the prctl
            os._exit(1)
        os.write(started, b"s")
        os.close(started)
        signal.set_wakeup_fd(-1)
        for fd in close:
            with contextlib.suppress(OSError):
                os.close(fd)
        for sig in signal.valid_signals():
            if sig in (signal.SIGKILL, signal.SIGSTOP):
                continue
            with contextlib.suppress(OSError, ValueError, RuntimeError):
                signal.signal(sig, _PYTHON_SIGNALS.get(sig, signal.SIG_DFL))
        signal.pthread_sigmask(signal.SIG_SETMASK, ())
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        for fd in {out_fd, err_fd} - {0, 1, 2}:
            os.close(fd)
        os.chdir(req["cwd"])
        env = dict(req["env"])
        env.update(import_env)  # what the imports set in theirs (a cold process's imports set it too)
        os.environ.clear()
        os.environ.update(env)
        if sys.path and sys.path[0] == req["server_cwd"]:
            sys.path[0] = req["cwd"]  # ``-m``: the current folder first
        _reopen_stdio(bool(env.get("PYTHONUNBUFFERED")))
        import random

        random.seed()  # a fresh process's own entropy, not the server's state shared by all its children
        if "numpy.random" in sys.modules:
            sys.modules["numpy"].random.seed()
        set_cmdline([sys.executable, "-m", req["module"], *req["args"]])  # as a cold one's, for ps and the tests
        sys.argv = [req["module"], *req["args"]]
        code = _run_main(req["module"])
    finally:
        with contextlib.suppress(BaseException):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _run_main(module: str) -> int:
    """Run ``module`` as ``__main__`` and shut down as the interpreter does at its end; the exit status."""
    import runpy
    import traceback

    code = 0
    interrupted = False
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit as e:
        code = _exit_code(e.code)
    except KeyboardInterrupt:
        traceback.print_exc()
        interrupted = True
    except BaseException:  # noqa: BLE001 - the interpreter's own: the traceback, status 1
        traceback.print_exc()
        code = 1
    try:
        threading._shutdown()  # non-daemon threads joined, as at the interpreter's end
        import atexit

        atexit._run_exitfuncs()
        _flush_open_files()
    except BaseException:  # noqa: BLE001
        traceback.print_exc()
    if interrupted:  # an uncaught KeyboardInterrupt ends a fresh interpreter by SIGINT
        sys.stdout.flush()
        sys.stderr.flush()
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)
        code = 130
    return code


def _warm_kernels() -> None:
    """The physics kernels loaded from numba's cache, and numba's own lazy set-up (its registries, scipy's
    BLAS), as the simulator's ``World`` does before its first step: 1 to 2 s of every cold simulator's start.
    A ``World`` of the hover scenario is made and dropped; nothing of it is kept but the compiled code."""
    from plumbing.scenarios import resolve_scenario
    from simulator import config as simconfig
    from simulator.world import World

    World(simconfig.load(resolve_scenario("hover")), duration_s=1.0, seed=0, log=None, say=lambda _: None)


def _flush_open_files() -> None:
    """Every file still open for writing flushed, as the interpreter's finalization would when it drops them
    (``os._exit`` skips it: that is most of a cold process's second at its end). The server's objects are
    frozen (``gc.freeze``): only what the child made is looked at."""
    import gc
    import io

    buffered = (io.TextIOWrapper, io.BufferedWriter, io.BufferedRandom)  # concrete: io.IOBase's ABC check is slow
    for o in gc.get_objects():
        if isinstance(o, buffered):
            with contextlib.suppress(Exception):
                if not o.closed and o.writable():
                    o.flush()


def serve(fd: int) -> int:
    """The server's loop on the socket ``fd``, once the imports are done and the process is one thread."""
    import selectors

    ctl = socket.socket(fileno=fd)
    set_cmdline([sys.executable, "-m", "vtav.runner.warm", str(fd)])  # without its padding
    env_before = dict(os.environ)
    for k, v in ONE_THREAD_ENV.items():
        os.environ.setdefault(k, v)
    for name in PRELOAD:
        __import__(name)
    _warm_kernels()
    import_env = {k: v for k, v in os.environ.items() if env_before.get(k) != v}
    n = threads()
    if n != 1:
        _send(ctl, {"error": f"the warm server has {n} threads after its imports; it forks only as one"})
        return 1
    import gc

    gc.collect()
    gc.freeze()  # what the imports made: shared with the children, never traversed (nor copied) by their GC
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the terminal's Ctrl-C is the runner's; EOF ends this one
    sel = selectors.DefaultSelector()
    sel.register(ctl, selectors.EVENT_READ)
    sel.register(wake_r, selectors.EVENT_READ)
    children: dict[int, socket.socket] = {}
    me = os.getpid()
    server_cwd = os.getcwd()
    _send(ctl, {"ready": True, "pid": me, "imports": list(PRELOAD)})
    running = True
    while running:
        for key, _ in sel.select():
            if key.fileobj is ctl:
                try:
                    data, fds, _, _ = socket.recv_fds(ctl, _MSG, 3)
                except (ConnectionError, OSError):
                    data, fds = b"", []
                if not data:  # the client is gone
                    running = False
                    break
                chan = socket.socket(fileno=fds[2]) if len(fds) == 3 else None
                if chan is None:
                    for f in fds:
                        os.close(f)
                    continue
                req = dict(json.loads(data), server_cwd=server_cwd)
                close = [ctl.fileno(), wake_r, wake_w, sel.fileno(), chan.fileno(),
                         *(c.fileno() for c in children.values())]
                started_r, started_w = os.pipe()
                pid = os.fork()
                if pid == 0:
                    _child(req, fds[0], fds[1], close + [started_r], me, import_env, started_w)
                os.close(started_w)
                os.read(started_r, 1)  # its session made (or it died): its pid is its group's once reported
                os.close(started_r)
                os.close(fds[0])
                os.close(fds[1])
                children[pid] = chan
                with contextlib.suppress(OSError):
                    _send(chan, {"pid": pid})
            else:
                with contextlib.suppress(BlockingIOError):
                    while os.read(wake_r, 512):
                        pass
        _reap(children, 0)
    for pid in list(children):  # the client is gone: so are its runs
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pid, signal.SIGKILL)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    _reap(children, None)
    return 0


def _reap(children: dict[int, socket.socket], block: int | None) -> None:
    """Report every child that ended; with ``block`` None, wait for all of them."""
    while children:
        try:
            pid, status = os.waitpid(-1, 0 if block is None else os.WNOHANG)
        except ChildProcessError:
            children.clear()
            return
        if pid == 0:
            return
        chan = children.pop(pid, None)
        if chan is not None:
            with contextlib.suppress(OSError):
                _send(chan, {"returncode": os.waitstatus_to_exitcode(status)})
            chan.close()


# ------------------------------------------------------------------------------------------------- the client


class WarmProcess:
    """A process the server forked, as ``subprocess.Popen`` shows one: its pid, its returncode once it ended
    (as the server reported it), and signals sent to it (or, as ``own_group``, to its session's group)."""

    own_group = True
    warm = True  # started warm (a cold start is a plain Popen): what a run's fixed cost was measured on

    def __init__(self, args: list[str], pid: int, chan: socket.socket):
        self.args = args
        self.pid = pid
        self.returncode: int | None = None
        self._chan = chan

    def _read(self, timeout: float | None) -> None:
        if self.returncode is not None:
            return
        r, _, _ = select.select([self._chan], [], [], timeout)
        if not r:
            return
        try:
            data = self._chan.recv(4096)
        except OSError:
            data = b""
        # the channel closed with no status: the server died, and its children with it (PDEATHSIG)
        self.returncode = json.loads(data)["returncode"] if data else -signal.SIGKILL
        self._chan.close()

    def poll(self) -> int | None:
        self._read(0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        t_end = None if timeout is None else time.monotonic() + timeout
        while self.returncode is None:
            left = None if t_end is None else t_end - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            self._read(left)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def __del__(self):
        with contextlib.suppress(Exception):
            self._chan.close()


def _server_env(env: dict) -> dict:
    """The server's environment: the runs'; OpenBLAS's thread pool at one thread unless the runs set it (else
    numpy starts a thread at import, and a process forks safely only as one thread; the runs' matrices are
    too small for OpenBLAS to use more than one anyway)."""
    out = dict(env)
    if not any(k in out for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")):
        out["OPENBLAS_NUM_THREADS"] = "1"
    return out


class WarmServer:
    """One server, its socket, and the environment it was started with (and serves)."""

    def __init__(self, env: dict):
        self.env = dict(env)
        self._lock = threading.Lock()
        self._ctl, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "vtav.runner.warm", str(theirs.fileno()),
                                          "-" * CMDLINE_ROOM],  # room for each child's command line
                                         pass_fds=(theirs.fileno(),), env=_server_env(env), start_new_session=True,
                                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        finally:
            theirs.close()
        r, _, _ = select.select([self._ctl], [], [], READY_WAIT_S)
        msg = json.loads(self._ctl.recv(_MSG) or b"{}") if r else {}
        if not msg.get("ready"):
            self.close()
            raise WarmError(msg.get("error") or "the warm server did not start")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def start(self, module: str, args: list[str], env: dict, cwd: str, stdout: int, stderr: int,
              cmd: list[str]) -> WarmProcess:
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            req = json.dumps({"module": module, "args": list(args), "env": dict(env), "cwd": cwd}).encode()
            with self._lock:
                socket.send_fds(self._ctl, [req], [stdout, stderr, theirs.fileno()])
        except OSError as e:
            mine.close()
            raise WarmError(f"the warm server is gone: {e}") from None
        finally:
            theirs.close()
        r, _, _ = select.select([mine], [], [], PID_WAIT_S)
        msg = json.loads(mine.recv(4096) or b"{}") if r else {}
        if "pid" not in msg:
            mine.close()
            raise WarmError("the warm server did not start the process")
        return WarmProcess(cmd, msg["pid"], mine)

    def close(self) -> None:
        """The server ends (its children with it) once its socket closes."""
        self._ctl.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


_state_lock = threading.Lock()
_server: WarmServer | None = None
_enabled = 0
started = 0  # processes started warm by this process (the tests check that a run really was)
_broken: str | None = None  # why the server would not start (then every run starts cold, said once)


def _fd(f, default: int) -> int | None:
    """The fd a ``Popen`` stdout/stderr argument names; None for one the server cannot take (a pipe)."""
    if f is None:
        return default
    if isinstance(f, int):
        return f if f >= 0 else None
    try:
        return f.fileno()
    except (AttributeError, OSError, ValueError):
        return None


def _server_for(env: dict) -> WarmServer:
    global _server, _broken
    with _state_lock:
        if _server is not None and (_server.env != env or not _server.alive()):
            _server.close()  # a run with another environment: imports may read it, so another server
            _server = None
        if _server is None:
            try:
                _server = WarmServer(env)
            except (WarmError, OSError) as e:  # it will not start: this process's runs start cold from now on
                _broken = str(e)
                raise
        return _server


def start(cmd: list[str], popen_kw: dict) -> WarmProcess | None:
    """``cmd`` started warm when warm starts are on and the server can take it; None: start it cold."""
    if not _enabled or _broken or len(cmd) < 3 or cmd[0] != sys.executable or cmd[1] != "-m" or cmd[2] not in MODULES:
        return None
    if set(popen_kw) - {"stdout", "stderr", "env", "cwd"}:
        return None
    out = _fd(popen_kw.get("stdout"), 1)
    err = out if popen_kw.get("stderr") == subprocess.STDOUT else _fd(popen_kw.get("stderr"), 2)
    if out is None or err is None:
        return None
    env = dict(os.environ if popen_kw.get("env") is None else popen_kw["env"])
    cwd = os.path.abspath(popen_kw.get("cwd") or os.getcwd())
    global started
    try:
        p = _server_for(env).start(cmd[2], cmd[3:], env, cwd, out, err, cmd)
        started += 1
        return p
    except (WarmError, OSError) as e:
        print(f"vtav: a warm start failed ({e}); starting {cmd[2]} cold", file=sys.stderr)
        return None


def wanted() -> bool:
    """Warm starts where they are on by default (a sweep's and ``vtav test``'s workers), unless
    ``VTAV_WARM_STARTS=0`` asks every run to start its processes cold."""
    return sys.platform.startswith("linux") and \
        os.environ.get(ENV, "1").strip().lower() not in ("0", "off", "no", "false")


def enable() -> None:
    """Warm starts on for this process (until :func:`disable`); the server starts with the first run."""
    global _enabled
    from vtav.runner import processes

    with _state_lock:
        _enabled += 1
        processes.set_starter(start)


def disable() -> None:
    """One :func:`enable` undone; with the last, the server is closed."""
    global _enabled, _server
    with _state_lock:
        _enabled = max(_enabled - 1, 0)
        if _enabled:
            return
        server, _server = _server, None
    if server is not None:
        server.close()


def active() -> bool:
    return bool(_enabled)


@contextlib.contextmanager
def warm_starts():
    """``with warm_starts(): run(spec)``: the runs inside start their processes warm."""
    enable()
    try:
        yield
    finally:
        disable()


if __name__ == "__main__":
    sys.exit(serve(int(sys.argv[1])))
