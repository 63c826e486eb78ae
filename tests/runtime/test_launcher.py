"""The launcher's children (`swarm.runtime.children`), with real child processes, and its
run-directory housekeeping (`swarm.runtime.run_dir`). The waits' time bounds are generous
limits on how long the launcher waits (it does wait for a writing recorder, it does not wait
forever), not speed claims."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from swarm.runtime.children import Child, Children
from swarm.runtime.run_dir import clear_previous_run, previous_run
from tests.conftest import run_swarm


def _children(tmp_path, code: str) -> Children:
    children = Children(tmp_path / "logs")
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "run.mcap")])
    children.by_name["recorder"] = Child("recorder", proc, open(tmp_path / "log", "wb"))
    return children


@pytest.mark.proc
def test_a_recorder_that_keeps_writing_is_waited_for(tmp_path):
    # writes for 4 s, each write well inside the 3 s idle limit (a slow start included)
    code = ("import sys, time\nf = open(sys.argv[1], 'ab')\n"
            "for _ in range(8):\n    f.write(b'x' * 100); f.flush(); time.sleep(0.5)\n")
    children = _children(tmp_path, code)
    began = time.monotonic()
    assert children.wait_while_writing("recorder", tmp_path, idle_s=3.0)
    assert time.monotonic() - began > 3.5, "it returned before the recorder was done"
    assert children["recorder"].proc.poll() == 0


@pytest.mark.proc
def test_a_recorder_that_stopped_writing_is_given_up_on(tmp_path):
    children = _children(tmp_path, "import time\ntime.sleep(30)\n")
    began = time.monotonic()
    try:
        assert not children.wait_while_writing("recorder", tmp_path, idle_s=1.0)
        # gave up after the idle limit, not after the child's 30 s (a generous bound)
        assert time.monotonic() - began < 20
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
