"""Planned agent faults are events of the clock: a seed and a plan give one run at any load."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from swarm.core.keys import Keys
from swarm.core.messages import FaultStep
from swarm.core.settings import Settings
from swarm.runlog.summary import comparable
from swarm.runtime import launcher
from swarm.runtime.children import CHILD_MAIN, CHILD_PRELOAD, Children
from swarm.runtime.fault_runner import FaultRunner, step_done, step_refused
from swarm.runtime.launcher import Launch, parse_faults
from swarm.runtime.transport.config import free_tcp_endpoint, zenoh_config
from swarm.runtime.transport.session import open_session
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
    """The restarted agent is spawned frozen (its shell SIGSTOPs itself before it execs
    the agent), so it cannot join however fast the machine: the clock gives up on it after
    `tick_timeout`, says so, and treats it as unplanned from then on: the run completes. A real router, world and agents; this test is the launcher (the
    real `FaultRunner` on its own Zenoh session)."""
    from swarm.core.messages import Event
    from swarm.runtime.children import Child
    from swarm.runtime.transport.mailbox import Mailbox
    from swarm.runtime.transport.presence import declare_token

    hung = 120.0  # [s] ends a hung test only
    endpoint = free_tcp_endpoint()
    run_id = f"nojoin-{os.getpid()}"
    keys = Keys(run_id)
    children = Children(tmp_path / "logs")
    plan = parse_faults({"kill": ["robot-1@20"], "restart": ["robot-1@30"]}, 2)
    runner = FaultRunner(children, plan, run_id, quiet=True)
    (tmp_path / "faults.json").write_text(json.dumps(runner.fault_plan()))
    frozen: list[subprocess.Popen] = []

    def frozen_restart(name: str) -> None:
        children.kill(name)
        log = open(tmp_path / "logs" / f"{name}.log", "ab")
        proc = subprocess.Popen(["sh", "-c", 'kill -STOP $$; exec "$@"', "sh", sys.executable,
                                 "-m", CHILD_MAIN, *children.args[name]],
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        children.by_name[name] = Child(name, proc, log)
        frozen.append(proc)

    children.restart = frozen_restart  # type: ignore[method-assign]
    common = ["--run-id", run_id, "--connect", endpoint]
    try:
        children.spawn("router", ["router", "--listen", endpoint,
                                  "--ready-file", str(tmp_path / "router.json")])
        deadline = time.monotonic() + hung
        while not (tmp_path / "router.json").exists():
            assert time.monotonic() < deadline, "no router"
            time.sleep(0.05)
        with open_session(zenoh_config(mode="peer", connect=[endpoint])) as z:
            events = Mailbox(z, keys.events)
            queryable = z.declare_queryable(keys.launcher_fault, runner.on_fault)
            token = declare_token(z, keys.prefix, Keys.LAUNCHER)
            runner.follow(z)
            world = children.spawn("world", ["world", *common, "--world", "empty",
                                             "--robots", "2", "--iterations", "60",
                                             "--fault-plan", str(tmp_path / "faults.json"),
                                             "--set", "tick_timeout=2"])
            for k in (0, 1):
                children.spawn(f"robot-{k}", ["agent", "--id", str(k), *common])
            got: list[Event] = []
            while not any(e.kind == "restart-failed" for e in got):
                item = events.get(timeout=hung)
                assert item is not None, "no restart-failed: " + repr([e.kind for e in got])
                got.append(Event.decode(item[1]))
            assert len(frozen) == 1 and frozen[0].poll() is None  # still frozen, not joined
            os.kill(frozen[0].pid, signal.SIGCONT)
            assert world.proc.wait(timeout=hung) == 0, (tmp_path / "logs" / "world.log").read_text()
            # the world put its end before it exited; what follows it is not the test's
            while not any(e.kind == "end" and e.source == "world" for e in got):
                item = events.get(timeout=hung)
                assert item is not None, "no end: " + repr([e.kind for e in got])
                got.append(Event.decode(item[1]))
            token.undeclare()
            queryable.undeclare()
            events.close()
    finally:
        children.stop_all()
    world_events = [(e.t, e.kind, e.robot) for e in got if e.source == "world"]
    assert (30, "restart-failed", 1) in world_events, world_events
    assert (30, "rejoin", 1) not in world_events
    end = next(e for e in got if e.kind == "end")
    assert json.loads(end.text)["ticks"] == 60
    assert "did not join" in (tmp_path / "logs" / "world.log").read_text()


class _Query:
    """What `FaultRunner.on_fault` uses of a zenoh query."""

    def __init__(self, payload: bytes):
        self.payload = type("P", (), {"to_bytes": lambda _self: payload})()
        self.key_expr = Keys("x").launcher_fault
        self.replies: list[bytes] = []
        self.errors: list[bytes] = []

    def reply(self, _key, data: bytes) -> None:
        self.replies.append(data)

    def reply_err(self, data: bytes) -> None:
        self.errors.append(data)


def _runner(tmp_path, plan) -> FaultRunner:
    return FaultRunner(Children(tmp_path / "logs"), plan, "x", quiet=True)


@pytest.mark.unit
def test_the_launcher_carries_out_only_the_steps_of_its_plan(tmp_path, monkeypatch):
    plan = parse_faults({"kill": ["robot-1@50"], "restart": ["robot-2@80"]}, 3)
    runner = _runner(tmp_path, plan)
    done: list[tuple[str, str, int]] = []
    monkeypatch.setattr(runner, "inject", lambda f: done.append((f.action, f.target, f.tick)))
    asks = [FaultStep(t=50, robot=1, action="kill"),  # planned
            FaultStep(t=80, robot=2, action="kill"),  # the kill a restart of a live robot is
            FaultStep(t=80, robot=2, action="restart"),
            FaultStep(t=51, robot=1, action="kill"),  # not planned: refused
            FaultStep(t=50, robot=0, action="freeze")]
    queries = [_Query(a.encode()) for a in asks] + [_Query(b"\x93junk")]
    for q in queries:
        runner.on_fault(q)
    assert done == [("kill", "robot-1", 50), ("kill", "robot-2", 80), ("restart", "robot-2", 80)]
    answers = [FaultStep.decode(q.replies[0]) for q in queries[:5]]
    assert [a.ok for a in answers] == [True, True, True, False, False]
    # every answer is the step asked for, refused ones too
    assert [(a.t, a.robot, a.action) for a in answers] == [(a.t, a.robot, a.action) for a in asks]
    assert all("not in the run's fault plan" in a.detail for a in answers[3:])
    # a request that is not a fault step has no step to answer with: an error reply
    assert not queries[5].replies and b"refused" in queries[5].errors[0]
    assert runner.refused_steps == 3


@pytest.mark.unit
def test_the_clock_asks_for_the_kills_of_the_world_and_the_recorder(tmp_path, monkeypatch):
    """A kill of the world or the recorder lands at its tick (the clock asks for it, as
    robot -3 or -2); their restarts stay with the launcher, since the clock stands."""
    plan = parse_faults({"kill": ["world@40", "recorder@20"],
                         "restart": ["world@41", "recorder@21"]}, 2)
    runner = _runner(tmp_path, plan)
    assert sorted((f["action"], f["robot"], f["tick"]) for f in runner.fault_plan()) == [
        ("kill", -3, 40), ("kill", -2, 20)]
    assert [(f.action, f.target) for f in runner.timed] == [("restart", "recorder"),
                                                          ("restart", "world")]
    done: list[tuple[str, str, int]] = []
    monkeypatch.setattr(runner, "inject", lambda f: done.append((f.action, f.target, f.tick)))
    asks = [FaultStep(t=20, robot=-2, action="kill"), FaultStep(t=40, robot=-3, action="kill"),
            FaultStep(t=40, robot=-3, action="kill"),  # asked again: done once
            FaultStep(t=21, robot=-2, action="restart")]  # not the clock's: refused
    queries = [_Query(a.encode()) for a in asks]
    for q in queries:
        runner.on_fault(q)
    assert done == [("kill", "recorder", 20), ("kill", "world", 40)]
    assert [FaultStep.decode(q.replies[0]).ok for q in queries] == [True, True, True, False]
    # the kills are carried out; the restarts are still the launcher's to fire
    assert sorted((f.action, f.target, f.tick) for f in runner.missed()) == [
        ("restart", "recorder", 21), ("restart", "world", 41)]


@pytest.mark.unit
def test_a_step_not_carried_out_is_answered_with_the_step_asked():
    for action in ("kill", "restart", "freeze", "thaw"):
        asked = FaultStep(t=12, robot=3, action=action)
        no = step_refused(asked, "why" * 2000)
        assert (no.t, no.robot, no.action, no.ok) == (12, 3, action, False)
        assert no.detail.startswith("whywhy") and len(no.detail) == 4000
        assert FaultStep.decode(no.encode()) == no  # within the wire's limits
        yes = step_done(asked)
        assert (yes.t, yes.robot, yes.action, yes.ok) == (12, 3, action, True)


def _ask(session, key: str, step: FaultStep) -> FaultStep:
    """Query `key` until its queryable answers (it may not be known to this session yet)."""
    deadline = time.monotonic() + 30  # ends a hung test only
    while time.monotonic() < deadline:
        for reply in session.get(key, payload=step.encode(), timeout=5.0):
            if reply.ok is not None:
                return FaultStep.decode(reply.ok.payload.to_bytes())
            assert reply.err is not None and reply.err.payload.to_bytes() == b"Timeout", \
                reply.err.payload.to_bytes()
        time.sleep(0.05)
    raise AssertionError(f"nobody answered on {key}")


@pytest.mark.net
def test_the_launchers_queryable_answers_each_step_with_the_action_asked(tmp_path,
                                                                         monkeypatch):
    """Real Zenoh: a session serves `launcher/fault` as the launcher does, another asks as
    the world's clock does; a refused or failed step comes back as the step asked for."""
    plan = parse_faults({"kill": ["robot-1@50"], "freeze": ["robot-0@20:30"]}, 2)
    runner = _runner(tmp_path, plan)

    def broken_freeze(name: str) -> None:
        raise OSError(f"cannot stop {name}")

    monkeypatch.setattr(runner.children, "freeze", broken_freeze)
    run_id = f"fq-{os.getpid()}"
    keys = Keys(run_id)
    runner.keys = keys
    endpoint = free_tcp_endpoint()
    with open_session(zenoh_config(mode="peer", listen=[endpoint])) as served, \
            open_session(zenoh_config(mode="client", connect=[endpoint])) as world:
        runner.follow(served)
        queryable = served.declare_queryable(keys.launcher_fault, runner.on_fault)
        try:
            refused = _ask(world, keys.launcher_fault, FaultStep(t=33, robot=1, action="thaw"))
            failed = _ask(world, keys.launcher_fault, FaultStep(t=20, robot=0, action="freeze"))
            done = _ask(world, keys.launcher_fault, FaultStep(t=50, robot=1, action="kill"))
        finally:
            queryable.undeclare()
    assert (refused.t, refused.robot, refused.action, refused.ok) == (33, 1, "thaw", False)
    assert "not in the run's fault plan" in refused.detail
    assert (failed.t, failed.robot, failed.action, failed.ok) == (20, 0, "freeze", False)
    assert "OSError: cannot stop robot-0" in failed.detail
    assert (done.t, done.robot, done.action, done.ok) == (50, 1, "kill", True)
    assert runner.refused_steps == 1
    assert [(r["action"], r["target"], r["tick"]) for r in runner.injected] == [
        ("kill", "robot-1", 50)]
