"""`swarm run`: start router, recorder, world server and one agent per robot, as processes.

Every child is a fresh interpreter (`python -m swarm ...`, never a fork after Zenoh is
open) in its own session, so a Ctrl-C reaches only the launcher, which then stops the
children in order: agents and world first, then the recorder (which finishes the MCAP),
the router last. Afterwards `summary.json`, `maps.png` and the table come from the MCAP.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from swarm.keys import check_run_id
from swarm.settings import Settings


def new_run_id(settings: Settings) -> str:
    name = Path(settings.world).stem.replace(".", "-")[:20]
    return f"{name}-s{settings.seed}-{secrets.token_hex(3)}"


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log: IO[bytes]


@dataclass
class Launch:
    """Options of one `swarm run` beside the settings."""

    out: Path
    run_id: str
    listen: str | None = None
    zenoh_config: str | None = None
    quiet: bool = False
    progress: bool = True
    timeout: float | None = None  # [s] wall limit for the whole run
    env: dict[str, str] = field(default_factory=dict)
    extra_world_args: list[str] = field(default_factory=list)


class Launcher:
    """Spawns and supervises the processes of one run."""

    def __init__(self, settings: Settings, launch: Launch):
        self.s = settings
        self.o = launch
        self.children: dict[str, Child] = {}
        self.out = launch.out
        self.logs = self.out / "logs"
        self.endpoint = launch.listen

    # -- processes ----------------------------------------------------------------------
    def spawn(self, name: str, args: list[str]) -> Child:
        self.logs.mkdir(parents=True, exist_ok=True)
        log = open(self.logs / f"{name}.log", "wb")
        env = dict(os.environ)
        env.update(self.o.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        proc = subprocess.Popen([sys.executable, "-m", "swarm", *args], stdout=log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                start_new_session=True)
        child = Child(name, proc, log)
        self.children[name] = child
        return child

    def _common(self) -> list[str]:
        args = ["--connect", self.endpoint or "", "--run-id", self.o.run_id]
        if self.o.zenoh_config:
            args += ["--zenoh-config", self.o.zenoh_config]
        return args

    def start(self) -> None:
        from swarm.transport import free_tcp_endpoint

        self.out.mkdir(parents=True, exist_ok=True)
        if self.endpoint is None:
            self.endpoint = free_tcp_endpoint()
        ready = self.out / "router.ready"
        ready.unlink(missing_ok=True)
        router_args = ["router", "--listen", self.endpoint, "--ready-file", str(ready)]
        if self.o.zenoh_config:
            router_args += ["--zenoh-config", self.o.zenoh_config]
        self.spawn("router", router_args)
        deadline = time.monotonic() + 20
        while not ready.exists():
            if self.children["router"].proc.poll() is not None:
                raise RuntimeError(f"the router exited at start; see {self.logs / 'router.log'}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the router did not start within 20 s; see "
                                   f"{self.logs / 'router.log'}")
            time.sleep(0.02)
        config = self.out / "config.json"
        config.write_text(json.dumps(self.s.to_dict(), indent=1))
        self.spawn("recorder", ["record", *self._common(), "--out", str(self.out / "run.mcap")])
        self.spawn("world", ["world", *self._common(), "--config", str(config),
                             "--checkpoint-dir", str(self.out / "checkpoints"),
                             *self.o.extra_world_args])
        for k in range(self.s.robots):
            self.spawn(f"robot-{k}", ["agent", *self._common(), "--id", str(k),
                                      "--checkpoint-dir", str(self.out / "checkpoints")])
        (self.out / "processes.json").write_text(json.dumps(
            {"launcher": os.getpid(), "endpoint": self.endpoint,
             "children": {n: c.proc.pid for n, c in self.children.items()}}, indent=1))

    def signal(self, name: str, sig: int) -> None:
        child = self.children.get(name)
        if child is not None and child.proc.poll() is None:
            try:
                child.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def wait(self, names: list[str], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        for n in names:
            child = self.children.get(n)
            if child is None:
                continue
            left = max(0.0, deadline - time.monotonic())
            try:
                child.proc.wait(left)
            except subprocess.TimeoutExpired:
                return False
        return True

    def stop_all(self) -> None:
        """Stop everything in order; whatever does not stop in time is killed."""
        agents = [n for n in self.children if n.startswith("robot-")]
        for n in ["world", *agents]:
            self.signal(n, signal.SIGINT)
        self.wait(["world", *agents], 10)
        for n in ["world", *agents]:
            self.signal(n, signal.SIGKILL)
        self.signal("recorder", signal.SIGINT)
        if not self.wait(["recorder"], 15):
            self.signal("recorder", signal.SIGKILL)
        self.signal("router", signal.SIGINT)
        if not self.wait(["router"], 5):
            self.signal("router", signal.SIGKILL)
        for child in self.children.values():
            try:
                child.proc.wait(5)
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
            child.log.close()

    # -- the run ------------------------------------------------------------------------
    def progress(self, stop: Any) -> int:
        """Follow the world's ticks on `world/truth` with a progress bar until it ends."""
        from tqdm import tqdm

        from swarm.messages import MessageError, Truth
        from swarm.transport import open_session, zenoh_config

        conf = zenoh_config(mode="client", connect=[self.endpoint or ""],
                            config_file=self.o.zenoh_config)
        import zenoh

        bar = tqdm(total=self.s.iterations, unit="tick", disable=not self.o.progress,
                   dynamic_ncols=True, desc=f"run {self.o.run_id}", file=sys.stderr)
        started = time.monotonic()
        world = self.children["world"].proc
        with open_session(conf) as z:
            sub = z.declare_subscriber(f"swarm/{self.o.run_id}/world/truth",
                                       zenoh.handlers.RingChannel(8))
            done = 0
            try:
                while world.poll() is None and not stop.is_set():
                    if self.o.timeout and time.monotonic() - started > self.o.timeout:
                        raise TimeoutError(f"run did not finish within {self.o.timeout} s")
                    sample = sub.try_recv()
                    if sample is None:
                        time.sleep(0.05)
                        continue
                    try:
                        t = Truth.decode(sample.payload.to_bytes()).t + 1
                    except MessageError:
                        continue
                    if t > done:
                        bar.update(t - done)
                        done = t
                if world.returncode == 0 and done < self.s.iterations:
                    bar.update(self.s.iterations - done)
            finally:
                sub.undeclare()
                bar.close()
        return world.returncode if world.returncode is not None else -1


def run(settings: Settings, launch: Launch) -> tuple[int, dict[str, Any] | None]:
    """Run one experiment end to end; returns (exit code, summary or None)."""
    from swarm.summary import summarize, table
    from swarm.transport import StopFlag

    check_run_id(launch.run_id)
    launcher = Launcher(settings, launch)
    stop = StopFlag()
    started = time.monotonic()
    code = 1
    try:
        launcher.start()
        code = launcher.progress(stop)
        if code == 0:
            agents = [n for n in launcher.children if n.startswith("robot-")]
            launcher.wait(agents, 20)
            launcher.wait(["recorder"], 20)
    except TimeoutError as exc:
        print(f"swarm run: {exc}; stopping", file=sys.stderr)
        code = 124
    finally:
        interrupted = stop.is_set()
        launcher.stop_all()
        stop.restore()
    wall = time.monotonic() - started
    mcap = launch.out / "run.mcap"
    if not mcap.exists():
        print(f"swarm run: no log was written; see {launcher.logs}/", file=sys.stderr)
        return (code or 1), None
    summary = summarize(launch.out)
    summary["wall_time_s"] = summary.get("wall_time_s") or round(wall, 3)
    (launch.out / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
    try:
        from swarm.render import render_run
        render_run(launch.out, launch.out / "maps.png")
    except Exception as exc:  # a picture must never cost the run its summary
        print(f"swarm run: could not draw maps.png: {exc}", file=sys.stderr)
    if not launch.quiet:
        print(table(summary))
        print(f"\nlog: {mcap}\nsummary: {launch.out / 'summary.json'}\n"
              f"maps: {launch.out / 'maps.png'}")
    if interrupted:
        print(f"swarm run: interrupted at tick {summary['iterations']}; the log is complete "
              "up to there", file=sys.stderr)
        return 130, summary
    return code, summary
