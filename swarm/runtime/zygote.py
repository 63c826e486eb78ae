"""A zygote: one interpreter with the run's modules loaded, forked for each child process.

Starting a child as a fresh interpreter (`python -m swarm agent ...`) costs CPU before it
does anything, nearly all of it importing numpy, Zenoh's bindings, click and our own
modules, and an experiment starts many such processes. A zygote imports them once and
forks a child for each request: the child is an ordinary OS process in its own session,
with its own log file, environment and arguments, which then runs the same `swarm`
command line as `python -m swarm` would.

The zygote never opens a Zenoh session, starts no thread and forks only while it has
exactly one thread (it checks, and refuses otherwise), so each child opens Zenoh for the
first time, as a fresh interpreter does (docs/design.md: never a fork after Zenoh is open).

The zygote reaps its children and reports each exit status to its client, the launcher;
`ZygoteProcess` gives the launcher the part of `subprocess.Popen` it uses (`pid`, `poll`,
`wait`, `send_signal`, `kill`, `returncode`). Children forked this way show the zygote's
command line in /proc, so `swarm run` keeps fresh interpreters (`swarm bench` and
`swarm chaos` find processes by their command line); `swarm experiment` uses a zygote.
"""

from __future__ import annotations

import os
import runpy
import signal
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

START_TIMEOUT_S = 60.0  # [s] for the zygote to load its modules


class ZygoteError(RuntimeError):
    pass


class ZygoteProcess:
    """A child forked by the zygote: the part of `subprocess.Popen` the launcher uses."""

    def __init__(self, zygote: Zygote, pid: int, args: list[str]):
        self.zygote = zygote
        self.pid = pid
        self.args = args
        self.returncode: int | None = None
        self._done = threading.Event()

    def _exited(self, code: int) -> None:
        self.returncode = code
        self._done.set()

    def poll(self) -> int | None:
        if self.returncode is None and self.zygote.lost:
            self._check_orphan()
        return self.returncode

    def _check_orphan(self) -> None:
        # the zygote is gone, so nobody reports this child's exit: it counts as running
        # while its pid exists and is not a zombie (whoever reaps it now gets its status)
        try:
            with open(f"/proc/{self.pid}/stat") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
            if state not in ("Z", "X"):
                return
        except (OSError, IndexError):
            pass
        self._exited(255)

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            step = 0.5 if deadline is None else max(0.0, min(0.5, deadline - time.monotonic()))
            if self._done.wait(step):
                break
            if self.zygote.lost:
                self._check_orphan()
                if self.returncode is not None:
                    break
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Zygote:
    """The client side: starts the zygote process and asks it for children.

    Thread-safe: an experiment's trials, each in its own thread, share one zygote."""

    def __init__(self, main_module: str, preload: tuple[str, ...] = (),
                 env: dict[str, str] | None = None):
        """`main_module` is what each child runs, as `python -m main_module` would;
        `preload` the modules the zygote imports before its first fork."""
        ours, theirs = socket.socketpair()
        zenv = dict(os.environ if env is None else env)
        # what the children's interpreters would have from the launcher: unbuffered output
        # (logs are read while a run goes), and numpy without an OpenBLAS thread pool,
        # which would also be a thread at the fork
        zenv.setdefault("PYTHONUNBUFFERED", "1")
        zenv.setdefault("OPENBLAS_NUM_THREADS", "1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "swarm.runtime.zygote", str(theirs.fileno()), main_module,
             ",".join(preload)],
            pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL, env=zenv,
            start_new_session=True)  # a Ctrl-C reaches the launcher only, as for children
        theirs.close()
        self.conn = Connection(ours.detach())
        self.lost = False
        self._lock = threading.Lock()
        self._procs: dict[int, ZygoteProcess] = {}
        self._early: dict[int, int] = {}  # exits reported before the pid was handed out
        self._started: dict[int, Any] = {}
        self._cond = threading.Condition(self._lock)
        self._next = 0
        self._reader: threading.Thread | None = None
        if not self.conn.poll(START_TIMEOUT_S):
            self.close()
            raise ZygoteError(f"the zygote did not load its modules within {START_TIMEOUT_S} s")
        try:
            hello = self.conn.recv()
        except EOFError:
            self.proc.wait()
            raise ZygoteError(f"the zygote exited at start (code {self.proc.returncode})") \
                from None
        if hello[0] != "ready":
            self.close()
            raise ZygoteError(f"the zygote could not start: {hello[1]}")
        self._reader = threading.Thread(target=self._read, name="zygote", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                break
            with self._cond:
                if msg[0] == "started":
                    self._started[msg[1]] = msg[2]
                    self._cond.notify_all()
                elif msg[0] == "exit":
                    pid, code = msg[1], msg[2]
                    proc = self._procs.pop(pid, None)
                    if proc is None:
                        self._early[pid] = code
                    else:
                        proc._exited(code)
        with self._cond:
            self.lost = True
            for n in list(self._started):
                if self._started[n] is None:
                    self._started[n] = ZygoteError("the zygote exited")
            self._cond.notify_all()

    def spawn(self, args: list[str], *, log: Path, env: dict[str, str],
              cwd: str | None = None, name: str | None = None) -> ZygoteProcess:
        """Fork `swarm ARGS...` with stdout and stderr appended to `log`, stdin from
        /dev/null, environment `env` and its own session; the child is running on return.
        `name` (15 bytes at most) is its process name in `ps -o comm` and `top`, since its
        command line in /proc stays the zygote's [swarm-ARGS[0]]."""
        with self._cond:
            if self.lost:
                raise ZygoteError("the zygote has exited")
            n = self._next
            self._next += 1
            self._started[n] = None
            self.conn.send(("spawn", n, {"args": list(args), "log": str(log), "env": env,
                                         "cwd": cwd or os.getcwd(),
                                         "name": name or f"swarm-{args[0]}"}))
            while self._started[n] is None:
                if not self._cond.wait(START_TIMEOUT_S):
                    raise ZygoteError("the zygote did not answer a spawn within "
                                      f"{START_TIMEOUT_S} s")
            got = self._started.pop(n)
            if isinstance(got, Exception):
                raise got
            if isinstance(got, str):
                raise ZygoteError(f"the zygote could not fork: {got}")
            proc = ZygoteProcess(self, got, ["swarm", *args])
            early = self._early.pop(got, None)
            if early is None:
                self._procs[got] = proc
            else:
                proc._exited(early)
            return proc

    def close(self) -> None:
        """Stop the zygote (its children, which are not in its session, go on)."""
        try:  # a shutdown, not only a close: the reader thread is blocked on the socket
            socket.socket(fileno=os.dup(self.conn.fileno())).shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        if self._reader is not None:
            self._reader.join(5)
        try:
            self.conn.close()
        except OSError:
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def __enter__(self) -> Zygote:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LazyZygote:
    """A `Zygote` started by the first `spawn` (so a caller that never launches a process
    starts none); thread-safe. Once it failed to start, or has exited, `lost` is true and
    `spawn` raises ZygoteError: the launcher then starts fresh interpreters instead."""

    def __init__(self, main_module: str, preload: tuple[str, ...] = ()):
        self.main_module = main_module
        self.preload = preload
        self.zygote: Zygote | None = None
        self.error: str | None = None
        self._lock = threading.Lock()

    @property
    def lost(self) -> bool:
        return self.error is not None or (self.zygote is not None and self.zygote.lost)

    def spawn(self, args: list[str], **kw: Any) -> ZygoteProcess:
        with self._lock:
            if self.zygote is None and self.error is None:
                try:
                    self.zygote = Zygote(self.main_module, self.preload)
                except (ZygoteError, OSError) as exc:
                    self.error = f"could not start the zygote: {exc}"
            if self.zygote is None:
                raise ZygoteError(self.error or "no zygote")
            zygote = self.zygote
        return zygote.spawn(args, **kw)

    def close(self) -> None:
        with self._lock:
            if self.zygote is not None:
                self.zygote.close()


# -- the zygote process ----------------------------------------------------------------

def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


def _send(conn: Connection, msg: tuple) -> None:
    try:
        conn.send(msg)
    except OSError:  # the client has gone: the next read ends the zygote
        pass


def _serve(conn: Connection) -> dict[str, Any] | None:
    """Answer spawn requests until the client goes; returns in each forked child its
    request, and in the zygote None once the client has gone."""
    import selectors

    r, w = os.pipe()
    os.set_blocking(r, False)
    os.set_blocking(w, False)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # a handler, so the wakeup fd is written
    signal.set_wakeup_fd(w)
    sel = selectors.DefaultSelector()
    sel.register(conn.fileno(), selectors.EVENT_READ, "conn")
    sel.register(r, selectors.EVENT_READ, "sig")

    def reap() -> None:
        while True:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            _send(conn, ("exit", pid, os.waitstatus_to_exitcode(status)))

    while True:
        for key, _ in sel.select():
            if key.data == "sig":
                try:
                    while os.read(r, 512):
                        pass
                except BlockingIOError:
                    pass
                continue
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return None
            _, n, req = msg
            threads = _threads()
            if threads != 1:  # a fork would copy a lock some other thread holds
                _send(conn, ("started", n, f"the zygote has {threads} threads"))
                continue
            try:
                pid = os.fork()
            except OSError as exc:
                _send(conn, ("started", n, str(exc)))
                continue
            if pid == 0:
                import gc

                gc.enable()
                signal.set_wakeup_fd(-1)
                signal.signal(signal.SIGCHLD, signal.SIG_DFL)
                signal.signal(signal.SIGINT, signal.default_int_handler)
                sel.close()
                os.close(r)
                os.close(w)
                conn.close()
                return req
            _send(conn, ("started", n, pid))
        reap()


def _become(req: dict[str, Any], main_module: str) -> None:
    """In a forked child: take the request's session, files, environment and arguments,
    then run the `swarm` command line."""
    os.setsid()
    fd = os.open(req["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    fd = os.open(os.devnull, os.O_RDONLY)
    os.dup2(fd, 0)
    os.close(fd)
    os.environ.clear()
    os.environ.update(req["env"])
    os.chdir(req["cwd"])
    # the request's PYTHONPATH, as a fresh interpreter would read it: a strategy plugin
    # (`--strategy package.module:Class`) is imported by module path in the child
    paths = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    sys.path[1:1] = [p for p in paths if p not in sys.path]
    _set_name(req.get("name") or "swarm")
    sys.argv = ["swarm", *req["args"]]
    try:
        runpy.run_module(main_module, run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        code = _exit_code(exc.code)
    except BaseException:  # noqa: BLE001 - as the interpreter would: traceback, code 1
        sys.excepthook(*sys.exc_info())
        code = 1
    _exit(code)


def _set_name(name: str) -> None:
    """The process's name (Linux `comm`: what `ps -o comm`, `top` and `pgrep` show)."""
    try:
        with open("/proc/self/comm", "w") as f:
            f.write(name.encode()[:15].decode(errors="ignore"))
    except OSError:
        pass


def _exit_code(code: object) -> int:
    """`sys.exit(code)`'s exit status, as the interpreter computes it."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _exit(code: int) -> None:
    """End a forked child as the interpreter's exit would, without tearing down its
    modules: a fork's teardown writes to nearly every page it shares with the zygote
    (reference counts), so each is copied only to be freed. What a command leaves to the
    exit still happens: non-daemon threads are joined, atexit functions run (logging's
    flush among them) and the standard streams are flushed."""
    import atexit
    import threading

    for t in threading.enumerate():
        if t is not threading.main_thread() and not t.daemon:
            t.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def main(argv: list[str]) -> None:
    conn = Connection(int(argv[0]))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher stops us by closing conn
    # as `swarm agent` does: hashlib without OpenSSL's libcrypto (resident in each child)
    sys.modules.setdefault("_hashlib", None)  # type: ignore[arg-type]  # typeshed omits None, which blocks the import
    import gc
    import importlib

    # Python's advice for a fork without exec (gc.freeze): no collection leaves holes in
    # the shared pages while loading, and the loaded objects are moved out of the
    # collector's reach, so a child's collections do not write to (and copy) their pages
    gc.disable()
    try:
        for name in filter(None, argv[2].split(",") if len(argv) > 2 else ()):
            importlib.import_module(name)
    except Exception as exc:  # noqa: BLE001 - reported to the client, which raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    if _threads() != 1:
        conn.send(("error", f"{_threads()} threads after loading the modules"))
        return
    gc.freeze()
    conn.send(("ready", os.getpid()))
    req = _serve(conn)
    if req is not None:
        _become(req, argv[1])


if __name__ == "__main__":
    main(sys.argv[1:])
