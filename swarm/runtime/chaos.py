"""`swarm chaos`: kill and restart random robot agents of a running deployment (soak tests).

It finds the agents of a run among the local processes it can see (their command line
names `agent` and the run id), kills one now and then with SIGKILL at `kill_rate` kills
per second on average, and restarts each with its own command line, working directory
and environment after a short delay, so the agent resumes from its checkpoint. It stops
when the duration is over or the world announces the end of the run, and then waits for
the agents it started.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.core.seeding import EXPERIMENT_STREAM, seed_sequence


@dataclass(frozen=True)
class AgentProcess:
    pid: int
    robot: int
    argv: list[str]
    cwd: str
    env: dict[str, str]


def find_agents(run_id: str) -> dict[int, AgentProcess]:
    """The local agent processes of run `run_id`, by robot id."""
    out: dict[int, AgentProcess] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            raw = (entry / "cmdline").read_bytes().split(b"\0")
            argv = [a.decode() for a in raw if a]
            if "agent" not in argv or "--run-id" not in argv:
                continue
            if argv[argv.index("--run-id") + 1] != run_id or "--id" not in argv:
                continue
            stat = (entry / "stat").read_text().split()
            if stat[2] == "Z":
                continue
            robot = int(argv[argv.index("--id") + 1])
            env = dict(line.split("=", 1) for line in
                       (entry / "environ").read_bytes().decode(errors="replace").split("\0")
                       if "=" in line)
            out[robot] = AgentProcess(int(entry.name), robot, argv, os.readlink(entry / "cwd"),
                                      env)
        except (OSError, ValueError, IndexError):
            continue  # gone meanwhile, or not ours to read
    return out


@dataclass
class ChaosReport:
    kills: list[tuple[float, int]] = field(default_factory=list)  # (seconds, robot)
    restarts: list[tuple[float, int]] = field(default_factory=list)
    ended_by: str = "duration"


def run_chaos(conf, run_id: str, *, kill_rate: float, seed: int, duration: float,
              restart_after: tuple[float, float] = (1.0, 3.0), log_dir: Path | None = None
              ) -> ChaosReport:
    """Kill and restart agents of run `run_id` until `duration` [s] or the run's end."""
    import zenoh

    from swarm.core.keys import Keys
    from swarm.core.messages import Event, MessageError
    from swarm.runtime.transport.session import StopFlag, open_session

    rng = np.random.Generator(np.random.PCG64(seed_sequence(seed, EXPERIMENT_STREAM, 7)))
    keys = Keys(run_id)
    stop = StopFlag()
    report = ChaosReport()
    pending: list[tuple[float, AgentProcess]] = []  # (when, what) to restart
    started: list[subprocess.Popen] = []
    began = time.monotonic()
    step = 0.1
    try:
        with open_session(conf) as z:
            events = z.declare_subscriber(keys.events, zenoh.handlers.FifoChannel(4096))
            while not stop.is_set():
                now = time.monotonic() - began
                if now > duration:
                    break
                ended = False
                while (sample := events.try_recv()) is not None:
                    try:
                        ev = Event.decode(sample.payload.to_bytes())
                    except MessageError:
                        continue
                    ended |= ev.source == "world" and ev.kind in ("end", "stopped")
                if ended:
                    report.ended_by = "end of run"
                    break
                for when, agent in list(pending):
                    if now >= when:
                        pending.remove((when, agent))
                        log = (open(log_dir / f"chaos-robot-{agent.robot}.log", "ab")
                               if log_dir else subprocess.DEVNULL)
                        started.append(subprocess.Popen(agent.argv, cwd=agent.cwd,
                                                        env=agent.env, stdout=log,
                                                        stderr=subprocess.STDOUT,
                                                        stdin=subprocess.DEVNULL,
                                                        start_new_session=True))
                        report.restarts.append((round(now, 3), agent.robot))
                if rng.random() < kill_rate * step:
                    waiting = {a.robot for _, a in pending}
                    agents = {k: a for k, a in find_agents(run_id).items() if k not in waiting}
                    if agents:
                        victim = agents[sorted(agents)[int(rng.integers(len(agents)))]]
                        try:
                            os.kill(victim.pid, signal.SIGKILL)
                        except ProcessLookupError:
                            pass
                        else:
                            report.kills.append((round(now, 3), victim.robot))
                            pending.append((now + float(rng.uniform(*restart_after)), victim))
                stop.wait(step)
            events.undeclare()
    finally:
        stop.restore()
        for proc in started:  # they end with the run (or after their join timeout)
            try:
                proc.wait(90)
            except subprocess.TimeoutExpired:
                proc.kill()
    return report
