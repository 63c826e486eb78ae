"""What a run says when a planned fault ends it or lands elsewhere than asked: real
`swarm run` processes, 3 robots, 150 ticks."""

from __future__ import annotations

import json
import re
import subprocess

import pytest

from swarm.runlog.run_table import table
from swarm.runtime.launcher import WORLD_DIED_EXIT
from tests.conftest import ROOT, swarm_cmd
from tests.runlog.test_run_table import readme_defines

pytestmark = pytest.mark.net

RUN = ("--robots", "3", "--iterations", "150", "--seed", "3")


def swarm_run(out, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(swarm_cmd("run", "--out", str(out), *RUN, *args),
                          capture_output=True, text=True, timeout=240, cwd=ROOT)


def test_a_world_killed_with_no_restart_stops_the_run_and_says_why(tmp_path):
    out = tmp_path / "run"
    proc = swarm_run(out, "--kill", "world@100")
    assert proc.returncode == WORLD_DIED_EXIT, proc.stderr[-3000:]
    said = proc.stderr.replace("\r", "\n")
    assert "the world server was killed by SIGKILL at tick 100 (--kill world@100) and no " \
           "restart of it is planned, so the run stopped there" in said
    assert f"Its log: {out / 'logs' / 'world.log'}" in said
    assert "run it again, with --restart world@T after the kill" in said
    # the world had no chance to write: the launcher wrote what happened to it
    world_log = (out / "logs" / "world.log").read_text()
    assert "SIGKILL world at tick 100" in world_log and "no restart" in world_log
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == 100
    assert "in 100 of 150 iterations (the run stopped early)" in proc.stdout
    # every column header the run printed is defined in the README
    header = next(ln for ln in proc.stdout.splitlines() if ln.startswith("robot "))
    columns = re.split(r"\s{2,}", header.strip())
    assert len(columns) >= 12
    assert set(columns) <= readme_defines(), set(columns) - readme_defines()
    assert "swarm run --help" in proc.stdout
    assert not list(out.glob("*.ready"))


def test_a_world_restart_says_where_it_landed_and_what_was_asked(tmp_path):
    out = tmp_path / "run"
    proc = swarm_run(out, "--kill", "world@60", "--restart", "world@70")
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    restart = next(r for r in summary["faults"]["injected"]
                   if r["target"] == "world" and r["action"] == "restart")
    # the clock stands while the world is down: the restart lands before the tick asked
    assert restart["asked_tick"] == 70 and restart["tick"] < 70
    assert f"launcher: restart world at tick {restart['tick']} (asked for 70: the clock " \
           "stands while the world is down" in proc.stderr.replace("\r", "\n")
    assert f"restart world at tick {restart['tick']} (planned for tick 70)" in \
        (out / "logs" / "world.log").read_text()
    assert summary["iterations"] == 150


def test_a_quiet_run_says_where_it_went_and_a_live_restart_reads_right(tmp_path):
    out = tmp_path / "run"
    # robot 1 restarted while it runs: killed and started again within the held tick
    proc = swarm_run(out, "--quiet", "--restart", "robot-1@40")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines() == [f"swarm run: writing {out}/: run.mcap, "
                                                "summary.json, maps.png, logs/"]
    summary = json.loads((out / "summary.json").read_text())
    text = table(summary)
    assert "None" not in text and "robot 1: killed at 40" in text, text
    assert summary["iterations"] == 150
    assert not list(out.glob("*.ready"))
