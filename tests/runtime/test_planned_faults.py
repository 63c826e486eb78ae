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
from tests.conftest import run_swarm, swarm_cmd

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
    f = quiet["faults"]["robots"]["2"]
    assert (f["fault_tick"], f["death_tick"], f["dropped_at"]) == (199, 199, 199)
    assert f["restarted"] and 0 < f["retention"] <= 1 and 0 < f["recovered"] <= 1
    # from the log alone: `swarm inspect` has them too
    shown = subprocess.run(swarm_cmd("inspect", str(tmp_path / "quiet")), capture_output=True,
                           text=True, timeout=120)
    assert "robot 2: killed at 199, dropped by the world at 199; retention" in shown.stdout
    # the kill came after the checkpoint of robot 2's last checkpoint tick, 198
    (resumed,) = (tmp_path / "loaded" / "checkpoints").glob("*robot-2.ckpt.resumed-*")
    from swarm.core.robot import RobotBrain

    assert RobotBrain.restore(resumed.read_bytes()).last_tick == 198


@pytest.mark.unit
def test_a_seeded_plan_picks_the_same_robots_for_the_same_seed():
    from swarm.core.faults import parse_fault_plan

    a = parse_fault_plan("kill:2@50%,restart@70%", 5, 1000, seed=7)
    assert a == parse_fault_plan("kill:2@50%,restart@70%", 5, 1000, seed=7)
    assert [(f.action, f.tick) for f in a] == [("kill", 500)] * 2 + [("restart", 700)] * 2
    killed = [f.robot for f in a if f.action == "kill"]
    assert killed == [f.robot for f in a if f.action == "restart"]
    # kill:1 picks the first robot kill:2 picks: the conditions of an experiment nest
    (one,) = parse_fault_plan("kill:1@50%", 5, 1000, seed=7)
    assert one.robot in killed
    picks = {tuple(f.robot for f in parse_fault_plan("kill:2@10", 5, 100, seed=s))
             for s in range(20)}
    assert len(picks) > 3, picks  # another seed, other robots
    assert {f.robot for f in parse_fault_plan("kill:2@10", 5, 100, seed=8)} != set(killed)
    # clauses never pick a robot twice; a freeze is a freeze and a thaw
    plan = parse_fault_plan("kill:2@10,freeze:3@20:30", 5, 100, seed=0)
    assert len({f.robot for f in plan}) == 5
    assert sorted({(f.action, f.tick) for f in plan}) == [("freeze", 20), ("kill", 10),
                                                          ("thaw", 30)]


@pytest.mark.unit
@pytest.mark.parametrize("plan,needle", [
    ("kill:6@10", "'kill:6@10': K must be 1..5"),
    ("kill:2@10,kill:4@20", "'kill:4@20': K must be 1..3"),
    ("restart@10", "'restart@10': restart@T restarts the robots of the kill"),
    ("kill:1@50,restart@40", "'restart@40': the restart must come after the kill at tick 50"),
    ("kill:1@100", "'kill:1@100': '100' is not a tick in 1..99"),
    ("kill:1@120%", "'kill:1@120%'"),
    ("kill:1", "'kill:1': expected kill:K@T"),
    ("explode:1@5", "'explode:1@5': expected kill:K@T"),
    ("freeze:1@30:20", "'freeze:1@30:20': T1 must come before T2"),
    ("", "an empty plan"),
])
def test_a_bad_plan_exits_2_naming_the_clause(plan, needle):
    from click.testing import CliRunner

    from swarm.cli import cli

    res = CliRunner().invoke(cli, ["run", "--robots", "5", "--iterations", "100",
                                   "--faults", plan])
    assert res.exit_code == 2, res.output
    assert needle in res.output, res.output


@pytest.mark.unit
def test_run_help_lists_the_plan_forms_with_an_example_each():
    from click.testing import CliRunner

    from swarm.cli import cli

    text = CliRunner().invoke(cli, ["run", "--help"]).output
    for form, example in (("kill:K@T ", "kill:2@50%"),
                          ("kill:K@T,restart@T2", "kill:1@50%,restart@70%"),
                          ("freeze:K@T1:T2", "freeze:1@30%:40%")):
        assert form in text and example in text, (form, text)


@pytest.mark.unit
@pytest.mark.parametrize("text,needle", [
    ("{", "not readable JSON"),
    ('{"action": "kill"}', "expected a list of faults"),
    ('[{"action": "kill", "robot": 1, "tick": 5}]', "fault 0: expected the fields"),
    ('[{"action": "explode", "robot": 1, "tick": 5, "order": 1}]', "action 'explode'"),
    ('[{"action": "kill", "robot": 9, "tick": 5, "order": 1}]', "robot 9 is not an integer"),
    ('[{"action": "kill", "robot": 1, "tick": -5, "order": 1}]', "tick -5 is not"),
])
def test_the_world_refuses_a_bad_fault_plan_naming_the_field(tmp_path, text, needle):
    from swarm.cli.common import SwarmError
    from swarm.cli.processes import read_fault_plan

    path = tmp_path / "faults.json"
    path.write_text(text)
    with pytest.raises(SwarmError, match=needle) as err:
        read_fault_plan(path, robots=3)
    assert err.value.exit_code == 2


@pytest.mark.net
def test_a_planned_restart_that_does_not_join_in_time_is_reported(tmp_path):
    # a fresh agent takes longer than 0.05 s to start and join (about 0.2 s on an idle
    # machine): the clock gives up on it, says so in the log and the summary, and treats
    # it as unplanned from then on (the run is long enough for it to join before the end:
    # an agent still joining holds up the launcher's shutdown)
    summary = run_swarm(tmp_path / "run", "--robots", "2", "--iterations", "600", "--seed",
                        "1", "--kill", "robot-1@50", "--restart", "robot-1@60",
                        "--set", "tick_timeout=0.05")
    assert [60, "restart-failed", 1] in summary["faults"]["failed"]
    assert [60, "restart-failed", "world", 1] in summary["faults"]["events"]
    assert [60, "rejoin", "world", 1] not in summary["faults"]["events"]
    assert "did not join" in (tmp_path / "run" / "logs" / "world.log").read_text()


class _Query:
    """What `Launcher._on_fault` uses of a zenoh query."""

    def __init__(self, payload: bytes):
        self.payload = type("P", (), {"to_bytes": lambda _self: payload})()
        self.key_expr = "swarm/x/launcher/fault"
        self.replies: list[bytes] = []
        self.errors: list[bytes] = []

    def reply(self, _key, data: bytes) -> None:
        self.replies.append(data)

    def reply_err(self, data: bytes) -> None:
        self.errors.append(data)


@pytest.mark.unit
def test_the_launcher_carries_out_only_the_steps_of_its_plan(tmp_path, monkeypatch):
    from swarm.core.messages import FaultStep

    plan = parse_faults({"kill": ["robot-1@50"], "restart": ["robot-2@80"]}, 3)
    la = launcher.Launcher(Settings(robots=3), Launch(out=tmp_path, run_id="x", faults=plan))
    done: list[tuple[str, str, int]] = []
    monkeypatch.setattr(la, "inject", lambda f: done.append((f.action, f.target, f.tick)))
    asks = [FaultStep(t=50, robot=1, action="kill"),  # planned
            FaultStep(t=80, robot=2, action="kill"),  # the kill a restart of a live robot is
            FaultStep(t=80, robot=2, action="restart"),
            FaultStep(t=51, robot=1, action="kill"),  # not planned: refused
            FaultStep(t=50, robot=0, action="kill")]
    queries = [_Query(a.encode()) for a in asks] + [_Query(b"\x93junk")]
    for q in queries:
        la._on_fault(q)
    assert done == [("kill", "robot-1", 50), ("kill", "robot-2", 80), ("restart", "robot-2", 80)]
    assert [bool(q.replies) for q in queries] == [True, True, True, False, False, False]
    assert all(b"refused" in q.errors[0] for q in queries[3:])
    assert la.refused_steps == 3
    assert FaultStep.decode(queries[0].replies[0]).ok
