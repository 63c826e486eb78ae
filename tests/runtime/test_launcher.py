"""The launcher's children (`swarm.runtime.children`), with real child processes, and its
run-directory housekeeping (`swarm.runtime.run_dir`). The launcher's patience with a
recorder is a clock the test drives, so no outcome depends on how fast anything runs."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import types

import pytest

from swarm.runtime import children as children_module
from swarm.runtime.children import Child, Children
from swarm.runtime.run_dir import clear_previous_run, previous_run
from tests.conftest import run_swarm

# a recorder that writes one record per line on stdin, says so, and exits at "end"
WRITER = ("import sys\nf = open(sys.argv[1], 'ab')\nfor line in sys.stdin:\n"
          "    if line.strip() == 'end':\n        break\n"
          "    f.write(b'x' * 100); f.flush(); print('ok', flush=True)\n")


def _children(tmp_path, code: str, **popen) -> Children:
    children = Children(tmp_path / "logs")
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "run.mcap")], **popen)
    children.by_name["recorder"] = Child("recorder", proc, open(tmp_path / "log", "wb"))
    return children


class Paced:
    """The recorder's process as the launcher sees it, in lockstep with the test's clock:
    each of the launcher's waits is `timeout` seconds on that clock, during which the
    recorder writes one record, until `writes` are done; then it is told to exit."""

    def __init__(self, proc: subprocess.Popen, writes: int) -> None:
        self.proc, self.writes, self.now = proc, writes, 0.0

    def monotonic(self) -> float:
        return self.now

    def wait(self, timeout: float) -> int:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.now += timeout
        if self.writes == 0:
            self.proc.stdin.write("end\n")
            self.proc.stdin.flush()
            return self.proc.wait(60)
        self.writes -= 1
        self.proc.stdin.write("w\n")
        self.proc.stdin.flush()
        assert self.proc.stdout.readline() == "ok\n", "the recorder stopped writing"
        raise subprocess.TimeoutExpired("recorder", timeout)

    def poll(self) -> int | None:
        return self.proc.poll()


@pytest.mark.proc
def test_a_recorder_that_keeps_writing_is_waited_for(tmp_path, monkeypatch):
    children = _children(tmp_path, WRITER, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True)
    paced = Paced(children["recorder"].proc, writes=16)  # 8 s of writes on the test's clock
    children.by_name["recorder"].proc = paced
    monkeypatch.setattr(children_module, "time", types.SimpleNamespace(monotonic=paced.monotonic))
    assert children.wait_while_writing("recorder", tmp_path, idle_s=3.0)
    assert paced.now > 2 * 3.0, "it returned before the recorder was done"
    assert paced.proc.returncode == 0
    assert (tmp_path / "run.mcap").stat().st_size == 16 * 100


@pytest.mark.proc
def test_a_recorder_that_stopped_writing_is_given_up_on(tmp_path):
    children = _children(tmp_path, "import time\ntime.sleep(3600)\n")
    given_up: list[bool] = []
    waiter = threading.Thread(target=lambda: given_up.append(
        children.wait_while_writing("recorder", tmp_path, idle_s=1.0)), daemon=True)
    try:
        waiter.start()
        waiter.join(120)  # a launcher that waited for the child would hang: this ends it
        assert given_up == [False], "it waited for a recorder that writes nothing"
        assert children["recorder"].proc.poll() is None, "it gave up only once the child ended"
    finally:
        children["recorder"].proc.kill()
        children["recorder"].proc.wait()


@pytest.mark.unit
def test_previous_run_lists_and_clear_removes_an_earlier_runs_files(tmp_path):
    assert previous_run(tmp_path) == []
    for name in ("run.mcap", "run.1.mcap", "summary.json", "maps.png"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "a.ckpt").write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("mine")  # not a run's file: kept
    assert {p.name for p in previous_run(tmp_path)} == {
        "run.mcap", "run.1.mcap", "summary.json", "maps.png", "checkpoints"}
    clear_previous_run(tmp_path)
    assert previous_run(tmp_path) == []
    assert (tmp_path / "notes.txt").read_text() == "mine"


@pytest.mark.net
def test_a_run_of_100_robots_completes_with_every_robot(tmp_path):
    """100 agents, each its own process (clients of the router past MESH_ROBOTS), all
    join and the summary has every robot's figures."""
    out = tmp_path / "run"
    summary = run_swarm(out, "--world", "empty", "--robots", "100", "--iterations", "20",
                        "--no-views", "--no-checkpoints", timeout=300)
    assert summary["iterations"] == 20
    assert sorted(int(k) for k in summary["robots"]) == list(range(100))
    for k, fig in summary["robots"].items():
        assert fig["alive"] and fig["deaths"] == 0, k
        assert fig["map_digest"] and fig["explored_fraction"] > 0, k
    children = json.loads((out / "processes.json").read_text())["children"]
    agents = {n: pid for n, pid in children.items() if n.startswith("robot-")}
    assert len(agents) == 100 and len(set(agents.values())) == 100
    # a routed swarm's links outlast a starved agent's full queue (docs/design.md)
    routed = json.loads((out / "zenoh" / "routed.json5").read_text())
    tx = routed["transport"]["link"]["tx"]
    assert tx["lease"] == 60_000
    assert tx["queue"]["congestion_control"]["block"]["wait_before_close"] == 60_000_000
