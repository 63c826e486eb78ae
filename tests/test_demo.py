"""The demo: what `make demo` runs (the installed `swarm` console script, `swarm run` with
the built-in defaults), as a new user would run it, in an empty working directory, only
shorter (`--iterations 120`). It writes runs/<run-id>/ there and prints each robot's table.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SWARM = Path(sys.executable).parent / "swarm"  # the venv's console script
ITERATIONS = 120
# swarm/runlog/summary.py's table(): its header row
HEADER = ["robot", "visited", "explored", "in-map", "mapped", "accuracy", "integr.", "shares", "sent",
          "kB", "full", "kB", "kbit/s", "collis.", "alive"]


@pytest.mark.unit
def test_make_demo_runs_swarm_run():
    """The Makefile's demo target is the console script's `run` with no options."""
    text = (ROOT / "Makefile").read_text()
    recipe = text.split("\ndemo:", 1)[1].split("\n\n", 1)[0]
    commands = [ln.strip() for ln in recipe.splitlines()[1:] if ln.startswith("\t")]
    assert commands[-1] == "$(BIN)/swarm run", commands


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    if not SWARM.is_file():
        pytest.fail(f"{SWARM} is missing: `make venv` installs the console script")
    cwd = tmp_path_factory.mktemp("demo")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the install alone
    proc = subprocess.run([str(SWARM), "run", "--iterations", str(ITERATIONS)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=600)
    return cwd, proc


@pytest.mark.net
@pytest.mark.timeout(660)
def test_the_demo_writes_a_run_directory_and_prints_the_table(demo):
    cwd, proc = demo
    assert proc.returncode == 0, f"exit {proc.returncode}:\n{proc.stderr[-3000:]}"
    runs = sorted((cwd / "runs").iterdir())
    assert len(runs) == 1 and runs[0].is_dir(), runs
    out = runs[0]
    for name in ("run.mcap", "summary.json", "maps.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "maps.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "run.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n"
    logs = {p.name for p in (out / "logs").iterdir()}
    assert {"router.log", "world.log", "recorder.log", "robot-0.log", "robot-1.log",
            "robot-2.log"} <= logs, logs

    summary = json.loads((out / "summary.json").read_text())
    assert summary["run_id"] == out.name
    assert summary["iterations"] == ITERATIONS
    assert summary["config"]["world"] == "rooms1" and summary["config"]["robots"] == 3
    assert sorted(summary["robots"]) == ["0", "1", "2"]
    for k, r in summary["robots"].items():
        assert 0 < r["explored_fraction"] <= 1, (k, r["explored_fraction"])
        assert r["alive"], k

    lines = proc.stdout.splitlines()
    head = next((i for i, ln in enumerate(lines) if ln.split() == HEADER), None)
    assert head is not None, f"no table header in stdout:\n{proc.stdout[-2000:]}"
    rows = [ln.split() for ln in lines[head + 1:head + 4]]
    assert [r[0] for r in rows] == ["0", "1", "2"]
    for row in rows:  # the table shows the summary's figures
        fig = summary["robots"][row[0]]
        assert row[1] == f"{100 * fig['visited_fraction']:.1f}%" and row[-1] == "yes"
        assert row[2] == f"{100 * fig['explored_fraction']:.1f}%"
    assert re.search(rf"team explored [\d.]+% of rooms1's sectors in {ITERATIONS} iterations",
                     proc.stdout)
    assert f"log: runs/{out.name}/run.mcap" in proc.stdout
