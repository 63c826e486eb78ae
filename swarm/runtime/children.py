"""The child processes of one `swarm run`, by name: spawned, signalled, waited for, stopped.

Every child is a fresh interpreter (`python -m swarm ...`), or a fork of a zygote that has
loaded the modules but opened no Zenoh session (`swarm.runtime.zygote`), never a fork after
Zenoh is open. Each is in its own session, so a Ctrl-C reaches only the launcher, which
then stops the children in order (`Children.stop_all`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

# what every child runs (`python -m swarm ...`), and what a zygote loads before forking them
CHILD_MAIN = "swarm"
CHILD_PRELOAD = ("swarm.cli", "robot_agent.agent", "world_server.server", "swarm.runtime.recorder",
                 "swarm.runtime.router", "numpy.random", "importlib.readers")


@dataclass
class Child:
    name: str
    proc: Any  # subprocess.Popen, or a swarm.runtime.zygote.ZygoteProcess
    log: IO[bytes]


class Children:
    """The processes of one run, each with its log `<logs>/<name>.log`.

    `zygote`: a `swarm.runtime.zygote.Zygote` to fork them from; None (or a lost zygote):
    fresh interpreters. `env` is laid over this process's environment.
    """

    def __init__(self, logs: Path, *, env: dict[str, str] | None = None, zygote: Any = None):
        self.logs = logs
        self.env = dict(env or {})
        self.zygote = zygote
        self.by_name: dict[str, Child] = {}
        self.args: dict[str, list[str]] = {}  # how each child was started (for restarts)

    def __getitem__(self, name: str) -> Child:
        return self.by_name[name]

    def get(self, name: str) -> Child | None:
        return self.by_name.get(name)

    def names(self) -> list[str]:
        return list(self.by_name)

    def agents(self) -> list[str]:
        return [n for n in self.by_name if n.startswith("robot-")]

    def pids(self) -> dict[str, int]:
        return {n: c.proc.pid for n, c in self.by_name.items()}

    def spawn(self, name: str, args: list[str]) -> Child:
        """Start child `name` as `swarm ARGS`, its output appended to its log."""
        self.logs.mkdir(parents=True, exist_ok=True)
        self.args[name] = args
        log = open(self.logs / f"{name}.log", "ab")
        env = dict(os.environ)
        env.update(self.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        proc = None
        if self.zygote is not None and not self.zygote.lost:
            from swarm.runtime.zygote import ZygoteError

            try:
                proc = self.zygote.spawn(args, log=self.logs / f"{name}.log", env=env,
                                         name=name)
            except ZygoteError as exc:  # a dead zygote costs the run nothing but time
                log.write(f"swarm run: {exc}; {name} starts a fresh interpreter\n".encode())
                log.flush()
        if proc is None:
            proc = subprocess.Popen([sys.executable, "-m", CHILD_MAIN, *args], stdout=log,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env=env, start_new_session=True)
        child = Child(name, proc, log)
        self.by_name[name] = child
        return child

    def signal(self, name: str, sig: int) -> None:
        child = self.by_name.get(name)
        if child is not None and child.proc.poll() is None:
            try:
                child.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def wait(self, names: list[str], timeout: float) -> bool:
        """Wait for all of `names` to exit; False if one is still running at `timeout`."""
        deadline = time.monotonic() + timeout
        for n in names:
            child = self.by_name.get(n)
            if child is None:
                continue
            left = max(0.0, deadline - time.monotonic())
            try:
                child.proc.wait(left)
            except subprocess.TimeoutExpired:
                return False
        return True

    def wait_while_writing(self, name: str, out: Path, idle_s: float) -> bool:
        """Wait for child `name` to exit for as long as the run's log files keep growing;
        False once they have not grown for `idle_s` seconds."""
        from swarm.runlog.reader import segment_paths

        child = self.by_name.get(name)
        if child is None:
            return True
        size, since = -1, time.monotonic()
        while True:
            try:
                child.proc.wait(0.5)
                return True
            except subprocess.TimeoutExpired:
                pass
            now_size = sum(p.stat().st_size for p in segment_paths(out / "run.mcap")
                           if p.exists())
            if now_size != size:
                size, since = now_size, time.monotonic()
            elif time.monotonic() - since > idle_s:
                return False

    def wait_ready(self, name: str, ready: Path, timeout: float) -> None:
        """Wait until child `name` has written its ready file; RuntimeError if it exits
        first or `timeout` passes."""
        deadline = time.monotonic() + timeout
        while not ready.exists():
            if self.by_name[name].proc.poll() is not None:
                raise RuntimeError(f"the {name} exited at start; see {self.logs / name}.log")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the {name} did not start within {timeout:g} s; see "
                                   f"{self.logs / name}.log")
            time.sleep(0.02)

    def note(self, name: str, text: str) -> None:
        """Append the launcher's line about child `name` to its log: what a SIGKILL leaves
        the child no chance to write there itself."""
        child = self.by_name.get(name)
        if child is not None and not child.log.closed:
            child.log.write(f"swarm run: {text}\n".encode())
            child.log.flush()

    # -- what a planned fault does to a child -------------------------------------------
    def kill(self, name: str) -> None:
        """SIGKILL child `name` and reap it."""
        child = self.by_name.get(name)
        self.signal(name, signal.SIGKILL)
        if child is not None:
            child.proc.wait()

    def restart(self, name: str) -> None:
        """Start child `name` again with the arguments it was first started with (killed
        first if it still runs)."""
        child = self.by_name.get(name)
        if child is not None and child.proc.poll() is None:
            self.signal(name, signal.SIGKILL)
            child.proc.wait()
        if child is not None:
            child.log.close()
        self.spawn(name, self.args[name])

    def freeze(self, name: str) -> None:
        """SIGSTOP child `name`, returning once it has stopped."""
        child = self.by_name.get(name)
        self.signal(name, signal.SIGSTOP)
        if child is not None:
            wait_stopped(child.proc.pid, 5.0)

    def thaw(self, name: str) -> None:
        self.signal(name, signal.SIGCONT)

    def stop_all(self) -> None:
        """Stop everything in order: agents and world first, then the recorder (which
        finishes the MCAP), the router last; whatever does not stop in time is killed."""
        agents = self.agents()
        for n in self.by_name:
            self.signal(n, signal.SIGCONT)  # a frozen process cannot handle SIGINT
        for n in ["world", *agents]:
            self.signal(n, signal.SIGINT)
        self.wait(["world", *agents], 10)
        for n in ["world", *agents]:
            self.signal(n, signal.SIGKILL)
        self.signal("recorder", signal.SIGINT)
        if not self.wait(["recorder"], 15):
            self.signal("recorder", signal.SIGKILL)
        self.signal("ros2-bridge", signal.SIGINT)  # a listener like the recorder, if started
        if not self.wait(["ros2-bridge"], 5):
            self.signal("ros2-bridge", signal.SIGKILL)
        self.signal("router", signal.SIGINT)
        if not self.wait(["router"], 5):
            self.signal("router", signal.SIGKILL)
        for child in self.by_name.values():
            try:
                child.proc.wait(5)
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
            child.log.close()


def wait_stopped(pid: int, timeout: float) -> bool:
    """Wait until process `pid` is stopped (state T in /proc): a SIGSTOP has landed."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] in ("T", "t"):
                    return True
        except (OSError, IndexError):
            return False
        time.sleep(0.002)
    return False
