"""A recorded run of two `swarm agent --ros2-robot` agents and no world: the base station's
recorder logs it, the summary and `swarm inspect` say that there is no ground truth, and
`swarm replay --check-agent` runs each brain again on its field log, shares integrated
late included. The processes are started with the command lines `swarm deploy` builds for
an inventory of ROS 2 robots; the robots are scripted ones on their own clock that see
each other 2 m ahead (tests/ros2/test_robot_agent.py's)."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from swarm.core.keys import Topics
from swarm.core.messages import Event
from swarm.core.settings import Settings
from swarm.ros2 import msgs, robot_io
from swarm.runlog.reader import open_run
from swarm.runlog.replay import check_agent
from swarm.runlog.summary import summarize
from swarm.runtime.deploy.commands import process_argv
from swarm.runtime.deploy.inventory import parse_inventory
from swarm.runtime.profiles import render_profile
from tests.ros2 import test_bridge, test_robot_agent
from tests.ros2.test_bridge import wait_for
from tests.ros2.test_robot_agent import ROOT, Robot

pytestmark = pytest.mark.net
router = test_bridge.router
session = test_robot_agent.session  # a peer session on the router, for the robots
TICKS = 80


class Seen(Robot):
    """A scripted robot that also publishes its rendezvous: the peer 2 m straight ahead."""

    def __init__(self, z, k: int):
        self.k = k
        super().__init__(z, f"/robot_{k}", stamped=False)

    def _put(self, topic: str, msgtype: str, data: bytes) -> None:
        super()._put(topic, msgtype, data)
        if topic == "scan":  # one detection cycle per scan, stamped like it
            peer = 1 - self.k
            stamp = robot_io.stamp_ns(msgs.deserialize(data, msgs.LASER_SCAN).header)
            super()._put("rendezvous", msgs.TF_MESSAGE, robot_io.rendezvous_tf(
                f"robot_{self.k}/base_link", [(f"robot_{peer}/base_link", 2.0, 0.0)], stamp))


def _inventory(router: str, python: str, ticks: int = TICKS) -> dict:
    host, port = router.removeprefix("tcp/").rsplit(":", 1)
    return {"profile": "local", "port": int(port),
            "settings": {"robots": 2, "iterations": ticks,
                         "set": ["it_interval=8", "log_every=5", "checkpoint_every=10"]},
            "defaults": {"python": python},
            "hosts": {"base": {"address": host, "roles": ["router", "recorder"]},
                      "tb": {"address": host, "robots": [0, 1],
                             "ros2": {"router": router, "stop_distance": 0.3}}}}


def _finish(proc: subprocess.Popen, log: Path, timeout: float = 120) -> int:
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise AssertionError(f"{proc.args[3:5]} did not end: "
                             f"{log.read_text()[-2000:]}") from None


def _events(log) -> list[Event]:
    return [Event.decode(p) for _t, _ns, p in log.iter_raw(topics=[Topics.WORLD_EVENTS])]


class FieldRun:
    """A run of two scripted robots as `swarm deploy` starts it: the inventory, the run's
    directory (`tmp`), and its processes by role, which `start` starts and `close` kills."""

    def __init__(self, router: str, session, tmp: Path, ticks: int = TICKS):
        self.inv = parse_inventory(_inventory(router, sys.executable, ticks), tmp / "hosts.toml")
        self.run_id = f"field-{uuid.uuid4().hex[:6]}"
        self.tmp = tmp
        for sub in ("out", "checkpoints"):
            (tmp / sub).mkdir()
        for role in ("recorder", "robot-0", "robot-1"):
            render_profile("local", role, out_dir=tmp / "zenoh")
        (tmp / "config.json").write_text(json.dumps(self.inv.settings.to_dict()))
        self.robots = [Seen(session, 0), Seen(session, 1)]
        self.procs: dict[str, subprocess.Popen] = {}
        self.start("recorder")
        wait_for(lambda: (tmp / "out" / "recorder.ready").exists(), 60,
                 "the recorder did not start: " + (tmp / "recorder.log").read_text())

    def log_path(self, name: str) -> Path:
        return self.tmp / f"{name}.log"

    def start(self, name: str) -> None:
        log = self.log_path(name)  # a restarted process's output follows the first's
        self.procs[name] = subprocess.Popen(
            process_argv(self.inv, name, self.run_id, str(self.tmp)), cwd=ROOT,
            stdout=log.open("ab"), stderr=subprocess.STDOUT, start_new_session=True)

    def finish(self, *names: str) -> None:
        for name in names:
            assert _finish(self.procs[name], self.log_path(name)) == 0, \
                self.log_path(name).read_text()[-2000:]

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for r in self.robots:
            r.close()


def test_a_ros2_robot_run_is_recorded_summarised_and_replays(router, session, tmp_path):
    run = FieldRun(router, session, tmp_path)
    inv, run_id = run.inv, run.run_id
    try:
        run.start("robot-0")
        run.start("robot-1")
        run.finish("robot-0", "robot-1", "recorder")  # the recorder ends with the agents
    finally:
        run.close()
    log = open_run(tmp_path / "out")
    s = Settings.from_dict({k: v for k, v in log.metadata().items() if k != "run_id"})
    assert s == inv.settings
    # the summary: the log's own figures; the truth's are None, and it says why
    summary = summarize(tmp_path / "out")
    assert summary["ground_truth"].startswith("none: a run of ROS 2 robots")
    assert summary["team"]["explored_fraction"] is None
    for k in ("0", "1"):
        r = summary["robots"][k]
        assert r["ticks"] >= TICKS - 5 and r["map_accuracy"] is None
        assert r["integrations"] >= 1 and r["shares_sent"] >= 1 and r["map_digest"]
    proc = subprocess.run([sys.executable, "-m", "swarm", "inspect", str(tmp_path / "out")],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "no world server" in proc.stdout and "no ground truth" in proc.stdout
    # the replay: shares integrated after their tick, with the observation the agent took
    late = [(ev.robot, ev.t, int(re.search(r"shares of tick (\d+)", ev.text).group(1)))
            for ev in _events(log) if ev.kind == "integrate"]
    assert {k for k, _, _ in late} == {0, 1} and all(stamp < t for _, t, stamp in late)
    for k in (0, 1):
        result = check_agent(log, k)
        assert result.ok, result.describe()
        # every tick's cmd, every snapshot and the shares: all compared
        assert result.ticks >= TICKS - 5 and result.compared > result.ticks * 6 // 5
    proc = subprocess.run([sys.executable, "-m", "swarm", "replay", str(tmp_path / "out"),
                           "--check-agent", "1"], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)
    assert proc.returncode == 0 and "identical" in proc.stdout, proc.stdout + proc.stderr
    assert list((tmp_path / "checkpoints").glob(f"{run_id}-robot-*.ckpt"))
    assert math.isfinite(summary["robots"]["0"]["share_kbit_s"])
