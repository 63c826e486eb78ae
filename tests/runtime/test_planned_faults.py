"""Planned agent faults are events of the clock: a seed and a plan give one run at any load."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator

import pytest

from swarm.core.settings import Settings
from swarm.runlog.summary import comparable
from swarm.runtime import launcher
from swarm.runtime.launcher import CHILD_MAIN, CHILD_PRELOAD, Launch, parse_faults
from swarm.runtime.zygote import Zygote
from tests.conftest import run_swarm

RUN = ("--world", "rooms1", "--robots", "4", "--iterations", "400", "--seed", "3")
# robot 2's checkpoints fall on ticks 48, 98, 148, 198, ...: a kill at 199 comes right
# after the cmd of a checkpoint tick. Robot 1 is restarted 20 ticks before the end of an
# unpaced run, less than a fresh agent takes to start on a loaded machine
PLAN = {"kill": ["robot-2@199", "robot-1@370"], "restart": ["robot-2@250", "robot-1@380"]}


@contextlib.contextmanager
def cpu_hogs(n: int) -> Iterator[None]:
    hogs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def digests(summary: dict) -> dict[str, str]:
    return {k: r["map_digest"] for k, r in summary["robots"].items()}


@pytest.mark.net
def test_planned_kills_and_restarts_give_one_run_at_any_load(tmp_path):
    """Once fresh interpreters on a quiet machine, once forked from the zygote beside two
    CPU hogs: the same maps, figures and fault ticks."""
    cli = [f"--{a}={spec}" for a, specs in PLAN.items() for spec in specs]
    quiet = run_swarm(tmp_path / "quiet", *RUN, *cli, timeout=400)
    s = Settings(world="rooms1", robots=4, iterations=400, seed=3)
    with cpu_hogs(2), Zygote(CHILD_MAIN, CHILD_PRELOAD) as z:
        code, loaded = launcher.run(s, Launch(
            out=tmp_path / "loaded", run_id=f"pf-{os.getpid()}", quiet=True, progress=False,
            draw_maps=False, faults=parse_faults(PLAN, 4), zygote=z, timeout=600))
    assert code == 0 and loaded is not None
    assert digests(quiet) == digests(loaded)
    assert comparable(quiet) == comparable(loaded)
    for summary in (quiet, loaded):
        events = summary["faults"]["events"]
        assert [199, "death", "world", 2] in events and [250, "rejoin", "world", 2] in events
        # the restart 20 ticks before the end came back at its tick, however long it took
        assert [370, "death", "world", 1] in events and [380, "rejoin", "world", 1] in events
        assert summary["faults"]["failed"] == []
        assert summary["robots"]["1"]["alive"] and summary["robots"]["1"]["restarts"] == 1
        assert summary["faults"]["sensing_lost_ticks"]["2"] == 250 - 199
    # the kill came after the checkpoint of robot 2's last checkpoint tick, 198
    (resumed,) = (tmp_path / "loaded" / "checkpoints").glob("*robot-2.ckpt.resumed-*")
    from swarm.core.robot import RobotBrain

    assert RobotBrain.restore(resumed.read_bytes()).last_tick == 198
