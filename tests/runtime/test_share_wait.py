"""An agent waits for an announced share as long as its sender says it is at work, and as
long as the world still waits for that sender; only a sender the world has given up on
(silent past `tick_timeout`) is given up: a real `swarm router`, `swarm world` and `swarm
agent` (robot 0) process, and this test as robot 1 (a real `RobotBrain` over a real Zenoh
session on loopback) that holds its share past the patience, once with heartbeats and
twice silent, within the world's patience and past it. While robot 0 waits, a forged sense
of a future tick on its key is refused: robot 0 asks the world for its tick before it
skips ahead, however long it was stuck."""

from __future__ import annotations

import subprocess
import threading
import time
import uuid
from pathlib import Path

import msgspec.structs
import pytest

from swarm.core.keys import Keys
from swarm.core.messages import (
    PROTOCOL_VERSION,
    Busy,
    Cmd,
    Event,
    JoinReply,
    JoinRequest,
    Sense,
    Share,
)
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.runtime.transport.config import free_tcp_endpoint, zenoh_config
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import Presence, declare_token
from swarm.runtime.transport.session import open_session, put
from tests.conftest import ROOT, swarm_cmd

pytestmark = pytest.mark.net

PATIENCE = 1.0  # [s] share_timeout: robot 0's patience with a silent sender
TICK_TIMEOUT = 10.0  # [s] the world's patience with a silent robot, far beyond a quiet hold
# [s] robot 1 keeps its share back past robot 0's patience: saying it is busy, and silent
# while the world waits for it; silent past the world's patience, it holds its share until
# robot 0 has gone on without it (its cmd of the tick came)
HOLD = {"busy": 3 * PATIENCE, "quiet": 3 * PATIENCE}
MODES = ("busy", "quiet", "silent")
DEADLINE = 60.0  # [s] ends a hung test only


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(swarm_cmd(*args), cwd=ROOT, stdout=log.open("w"),
                            stderr=subprocess.STDOUT)


def _join(z, keys: Keys) -> JoinReply:
    req = JoinRequest(robot=1, protocol=PROTOCOL_VERSION, resume_tick=-1).encode()
    deadline = time.monotonic() + DEADLINE
    while time.monotonic() < deadline:
        for r in z.get(keys.join, payload=req, timeout=2.0):
            if r.ok is not None:
                return JoinReply.decode(r.ok.payload.to_bytes())
        time.sleep(0.1)
    raise AssertionError("the world never answered the join")


def test_a_busy_sender_is_waited_for_past_the_patience_a_silent_one_is_not(tmp_path: Path):
    endpoint = free_tcp_endpoint()
    ready = tmp_path / "router.json"
    router = _start(["router", "--listen", endpoint, "--ready-file", str(ready)],
                    tmp_path / "router.log")
    procs = [router]
    run_id = f"wait-{uuid.uuid4().hex[:6]}"
    keys = Keys(run_id)
    sets = [f"share_timeout={PATIENCE}", f"tick_timeout={TICK_TIMEOUT}", "itbegin_threshold=2",
            "it_interval=3", f"resync_after={PATIENCE / 4}"]
    cmd_at: dict[int, float] = {}  # tick -> when robot 0's cmd of it came
    share_at: dict[int, float] = {}  # tick -> when robot 1's held share went out
    modes: dict[int, str] = {}  # share tick -> "busy" or "silent"
    try:
        deadline = time.monotonic() + DEADLINE
        while not ready.exists():
            assert router.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        common = ["--run-id", run_id, "--connect", endpoint]
        procs.append(_start(["world", *common, "--world", "empty", "--robots", "2",
                             "--iterations", "12", "--join-timeout", "60",
                             *[a for s in sets for a in ("--set", s)]],
                            tmp_path / "world.log"))
        procs.append(_start(["agent", "--id", "0", *common], tmp_path / "agent.log"))
        with open_session(zenoh_config(mode="peer", connect=[endpoint])) as z:
            events = Mailbox(z, keys.events)
            senses = Mailbox(z, keys.sense(1))
            shares_in = Mailbox(z, keys.shares_to(1))
            cmd_sub = z.declare_subscriber(keys.cmd(0), lambda s: cmd_at.setdefault(
                Cmd.decode(s.payload.to_bytes()).t, time.monotonic()))
            token = declare_token(z, keys.prefix, Keys.robot_alive_suffix(1))
            presence = Presence(z, keys.prefix)
            assert presence.wait_for(Keys.robot_alive_suffix(0), DEADLINE), "no agent 0"
            reply = _join(z, keys)
            assert reply.accepted, reply.reason
            brain = RobotBrain(1, Settings.from_dict(reply.settings))
            for t in range(12):
                item = senses.get(timeout=DEADLINE)
                assert item is not None, f"no sense of tick {t}"
                sense = Sense.decode(item[1])
                assert sense.t == t
                if not (sense.share_to or sense.await_from):
                    cmd = brain.steer_first(sense)
                else:
                    out = brain.on_sense(sense)
                    if 0 in sense.share_to and len(modes) < len(MODES):
                        modes[t] = MODES[len(modes)]
                        forged = msgspec.structs.replace(sense, robot=0, t=t + 5)
                        put(z, keys.sense(0), forged.encode())  # any session can
                        end = time.monotonic() + HOLD.get(modes[t], DEADLINE)
                        while time.monotonic() < end:  # robot 1 at work on its share
                            if modes[t] == "silent" and t in cmd_at:
                                break
                            if modes[t] == "busy":
                                put(z, keys.busy(1), Busy(t=t, robot=1, done=0, of=0).encode())
                            time.sleep(PATIENCE / 10)
                        assert modes[t] != "silent" or t in cmd_at, \
                            "robot 0 never went on without the silent robot's share"
                        share_at[t] = time.monotonic()
                    for m in out:
                        put(z, keys.share(1, m.to), m.encode())
                    got = []
                    for _ in sense.await_from:
                        item = shares_in.get(timeout=DEADLINE)
                        assert item is not None, f"no share of robot 0 at tick {t}"
                        got.append(Share.decode(item[1], sender=0))
                    cmd = brain.decide(got)
                put(z, keys.cmd(1), cmd.encode())
                brain.settle()
            assert procs[1].wait(timeout=DEADLINE) == 0, (tmp_path / "world.log").read_text()
            assert procs[2].wait(timeout=DEADLINE) == 0, (tmp_path / "agent.log").read_text()
            got_events = []
            while (e := events.get(timeout=0.5)) is not None:
                got_events.append(Event.decode(e[1]))
            cmd_sub.undeclare()
            presence.close()
            token.undeclare()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    busy_t, quiet_t, silent_t = sorted(modes)
    assert [modes[t] for t in sorted(modes)] == list(MODES), modes
    timeouts = [e.t for e in got_events if e.kind == "share-timeout"]
    # the busy sender's share was waited for: robot 0's cmd came after it, no timeout; and
    # so was the quiet one's, since the world still waited for robot 1
    for t in (busy_t, quiet_t):
        assert cmd_at[t] > share_at[t], modes[t]
        assert t not in timeouts, modes[t]
    # the silent one's was not, once the world gave up on robot 1: robot 0 went on
    # without it (the hold ended on its cmd, not on the deadline) and said so
    assert cmd_at[silent_t] < share_at[silent_t]
    assert timeouts == [silent_t], [(e.kind, e.t, e.text) for e in got_events]
    assert [e.t for e in got_events if e.kind == "late" and e.robot == 1] == [silent_t]
    # stuck past resync_after twice, robot 0 skipped to no forged tick: the world said no
    assert not [e for e in got_events if e.kind == "resync"]
    refused = [e for e in got_events if e.kind == "rejected" and e.robot == 0
               and "the world is at tick" in e.text]
    assert [e.reason for e in refused] == ["future"] * len(MODES), refused


def test_the_heartbeat_thread_says_busy_only_while_a_phase_runs() -> None:
    """The heartbeat with a stand-in session: nothing while idle, a `Busy` of `of` 0 for
    the tick at work once a phase has run longer than the period."""
    from robot_agent.heartbeat import WORKING, Heartbeat

    puts: list[tuple[str, bytes]] = []
    said = threading.Event()

    class Session:
        def put(self, key: str, payload: bytes, **_: object) -> None:
            puts.append((key, payload))
            said.set()

    beat = Heartbeat(Session(), Keys("hb"), 3)  # type: ignore[arg-type]
    thread = threading.Thread(target=beat.beat, args=(0.05,), daemon=True)
    thread.start()
    try:
        assert not said.wait(0.3)  # idle: nothing said
        beat.working = (7, time.monotonic())
        assert said.wait(DEADLINE)
    finally:
        beat.close()
        thread.join(DEADLINE)
    key, payload = puts[0]
    msg = Busy.decode(payload, sender=3)
    assert key == Keys("hb").busy(3) and (msg.t, msg.of) == (7, WORKING)
