"""A `swarm agent --ros2-robot` agent SIGKILLed mid-run and started again with the same
command line (its `--checkpoint-dir` included), as `swarm deploy` starts it, beside a peer
that is never killed; the robots are scripted ones on their own clock (no /clock) that see
each other (tests/ros2/test_robot_record.py's). The restarted agent resumes from its latest
checkpoint, runs no tick twice, and stops at the run's iteration count as its peer does
(which ended first: the recorder waits for a robot that stopped short);
`swarm replay --check-agent` replays both of its processes from the recorded log."""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys
import threading

import pytest

from swarm.core.keys import Keys, Topics
from swarm.core.messages import Sense
from swarm.ros2 import checkpoint
from swarm.runlog.reader import open_run
from swarm.runlog.replay import check_agent
from tests.ros2 import test_bridge, test_robot_agent
from tests.ros2.test_bridge import wait_for
from tests.ros2.test_robot_agent import ROOT
from tests.ros2.test_robot_record import FieldRun, _events

pytestmark = pytest.mark.net
router = test_bridge.router
session = test_robot_agent.session
ITERATIONS = 60
EVERY = 10  # checkpoint_every of the inventory: robot 0 checkpoints at ticks 0 mod 10


def _senses(log, k: int) -> list[Sense]:
    return [Sense.decode(p) for _t, _ns, p in log.iter_raw(topics=[Topics.robot_prefix(k)
                                                                  + "sense"])]


def test_a_killed_ros2_agent_resumes_from_its_checkpoint(router, session, tmp_path):
    run = FieldRun(router, session, tmp_path, ticks=ITERATIONS)
    ckpt = tmp_path / "checkpoints" / f"{run.run_id}-robot-0.ckpt"
    put: list[int] = []  # robot 0's ticks as its agent puts their senses
    lock = threading.Lock()

    def on_sense(sample) -> None:
        with lock:
            put.append(Sense.decode(sample.payload.to_bytes()).t)

    sub = session.declare_subscriber(Keys(run.run_id).sense(0), on_sense)
    try:
        run.start("robot-0")
        run.start("robot-1")

        def midway() -> bool:  # past a checkpoint, and several ticks before the next one
            with lock:
                return len(put) >= 2 * EVERY and put[-1] % EVERY == EVERY // 2 - 1
        wait_for(midway, 120, "robot 0 ran no 20 ticks: " + run.log_path("robot-0").read_text())
        os.killpg(run.procs["robot-0"].pid, signal.SIGKILL)
        run.procs["robot-0"].wait()
        with lock:
            killed_at = put[-1]
        brain, state, _ = checkpoint.read(ckpt)
        resumed_from = brain.last_tick
        assert resumed_from % EVERY == 0 and state.iterations < ITERATIONS
        # the peer ends its run while robot 0 is down: the recorder waits for robot 0
        run.finish("robot-1")
        wait_for(lambda: "did not reach their last tick" in run.log_path("recorder").read_text(),
                 60, "the recorder did not notice robot 0 stopped short")
        assert run.procs["recorder"].poll() is None, run.log_path("recorder").read_text()
        run.start("robot-0")  # the same command line, the same --checkpoint-dir
        run.finish("robot-0", "recorder")
    finally:
        sub.undeclare()
        run.close()
    # it kept the checkpoint it resumed from, and it is the one read above
    kept = ckpt.with_name(f"{ckpt.name}.resumed-{resumed_from}")
    assert checkpoint.read(kept)[0].last_tick == resumed_from
    log = open_run(tmp_path / "out")
    lives = [ev for ev in _events(log) if ev.kind == "ros2-robot" and ev.robot == 0]
    assert len(lives) == 2 and "with empty maps" in lives[0].text
    assert (f"resumed from its checkpoint of tick {resumed_from} after {state.iterations} of "
            f"{ITERATIONS} iterations") in lives[1].text
    first_of_second = lives[1].t
    # no tick run twice: the second process starts after the first's last tick
    senses = _senses(log, 0)
    counts = collections.Counter(s.t for s in senses)
    assert max(counts.values()) == 1, [t for t, n in counts.items() if n > 1]
    before = [s.t for s in senses if s.t < first_of_second]
    after = [s.t for s in senses if s.t >= first_of_second]
    assert resumed_from <= killed_at <= max(before) < first_of_second == min(after)
    # its brain ran the asked iterations, as its peer's did: those up to its checkpoint,
    # then the second process's; the ticks the first ran after the checkpoint are lost
    assert state.iterations == len([t for t in before if t <= resumed_from])
    assert state.iterations + len(after) == ITERATIONS
    assert senses[-1].final and not any(s.final for s in senses[:-1])
    peer = _senses(log, 1)
    assert len(peer) == ITERATIONS and peer[-1].final
    # the replay runs both processes' brains: the second from the checkpoint it took
    result = check_agent(log, 0)
    assert result.ok, result.describe()
    assert (f"a new process from its checkpoint of tick {resumed_from}, at tick "
            f"{first_of_second}") in result.notes
    # the only ticks it may not compare whole are the first process's last one
    partial = [n for n in result.notes if "the rest of that tick is not compared" in n]
    assert all(n.startswith(f"tick {max(before)}:") for n in partial), result.notes
    assert result.ticks == len(senses) and result.compared > len(senses)
    assert check_agent(log, 1).ok
    proc = subprocess.run([sys.executable, "-m", "swarm", "replay", str(tmp_path / "out"),
                           "--check-agent", "0"], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)
    assert proc.returncode == 0 and "identical" in proc.stdout, proc.stdout + proc.stderr
    assert f"checkpoint of tick {resumed_from}, at tick {first_of_second}" in proc.stdout
