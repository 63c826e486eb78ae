"""The world's clock waits for a robot that says it is still working (`robot/<k>/busy`)
and skips one that is silent for `tick_timeout`: a real `swarm router` and `swarm world`
process, and this test as robot 0 over a real Zenoh session on loopback."""

from __future__ import annotations

import json
import subprocess
import time
import uuid
from pathlib import Path

import pytest

from swarm.core.keys import Keys
from swarm.core.messages import PROTOCOL_VERSION, Busy, Cmd, Event, JoinReply, JoinRequest, Sense
from swarm.runtime.transport.config import free_tcp_endpoint, zenoh_config
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import declare_token
from swarm.runtime.transport.session import open_session, put
from tests.conftest import ROOT, swarm_cmd

pytestmark = pytest.mark.net

TICK_TIMEOUT = 2.0  # [s] the world's patience with a silent robot (ten busy beats)
WORK = 6.0  # [s] the busy tick's work: three times the patience


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(swarm_cmd(*args), cwd=ROOT, stdout=log.open("w"),
                            stderr=subprocess.STDOUT)


def _wait_file(path: Path, proc: subprocess.Popen, log: Path, timeout: float = 20) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, f"no {path.name}"
        time.sleep(0.05)


def test_a_busy_robot_is_waited_for_and_a_silent_one_is_skipped(tmp_path: Path) -> None:
    endpoint = free_tcp_endpoint()
    ready = tmp_path / "router.json"
    router = _start(["router", "--listen", endpoint, "--ready-file", str(ready)],
                    tmp_path / "router.log")
    world = None
    try:
        _wait_file(ready, router, tmp_path / "router.log")
        run_id = f"busy-{uuid.uuid4().hex[:6]}"
        keys = Keys(run_id)
        world = _start(["world", "--run-id", run_id, "--connect", endpoint, "--world", "empty",
                        "--robots", "1", "--iterations", "2", "--join-timeout", "30",
                        "--set", f"tick_timeout={TICK_TIMEOUT}"], tmp_path / "world.log")
        with open_session(zenoh_config(mode="peer", connect=[endpoint])) as z:
            events = Mailbox(z, keys.events)
            senses = Mailbox(z, keys.sense(0))
            token = declare_token(z, keys.prefix, Keys.robot_alive_suffix(0))
            req = JoinRequest(robot=0, protocol=PROTOCOL_VERSION, resume_tick=-1).encode()
            reply = None
            deadline = time.monotonic() + 30
            while reply is None and time.monotonic() < deadline:
                for r in z.get(keys.join, payload=req, timeout=2.0):
                    if r.ok is not None:
                        reply = JoinReply.decode(r.ok.payload.to_bytes())
                time.sleep(0.1)
            assert reply is not None and reply.accepted

            got: list[Event] = []

            def sensed(t: int) -> None:
                item = senses.get(timeout=30)
                assert item is not None, "no sense"
                assert Sense.decode(item[1]).t == t

            # a forged busy (robot 3's on robot 0's key) is dropped and counted
            put(z, keys.busy(0), Busy(t=0, robot=3, done=0, of=1).encode())
            sensed(0)  # busy for three patiences, saying so, then the cmd
            end = time.monotonic() + WORK
            while time.monotonic() < end:
                put(z, keys.busy(0), Busy(t=0, robot=0, done=1, of=2).encode())
                time.sleep(0.2)
            put(z, keys.cmd(0), Cmd(t=0, robot=0, heading=0.0).encode())
            sensed(1)  # silent: no cmd until the world has given up on tick 1
            def events_until(kind: str) -> None:
                deadline = time.monotonic() + 60  # ends a hung test only
                while not any(e.kind == kind for e in got):
                    assert time.monotonic() < deadline, f"no {kind} event: {got}"
                    if (item := events.get(timeout=0.5)) is not None:
                        got.append(Event.decode(item[1]))

            events_until("late")
            put(z, keys.cmd(0), Cmd(t=1, robot=0, heading=0.0).encode())
            assert world.wait(timeout=30) == 0, (tmp_path / "world.log").read_text()
            events_until("end")  # the world's last event: every earlier one came before it
            token.undeclare()
    finally:
        for proc in (world, router):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    late = [e.t for e in got if e.kind == "late"]
    assert late == [1], [(e.kind, e.t, e.text) for e in got]
    assert any(e.kind == "rejected" and e.reason == "sender" for e in got)
    end = json.loads(next(e.text for e in got if e.kind == "end"))
    assert end["lost"] == {"0": 1} and end["stalled_ticks"] == 1
