"""A researcher's own strategy through `swarm run --strategy package.module:Class`: the
docs' example plugin (tests/plugins/open_space.py, put on PYTHONPATH) steers every agent
process, and a plugin that does not import is refused before any process starts."""

from __future__ import annotations

import json
import os
import re
import subprocess

import pytest

from tests.conftest import ROOT, swarm_cmd

PLUGINS = ROOT / "tests" / "plugins"


@pytest.mark.unit
def test_the_docs_show_the_example_plugin_as_it_is():
    doc = (ROOT / "docs" / "design.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", doc, flags=re.S)
    assert (PLUGINS / "open_space.py").read_text() in blocks


@pytest.mark.net  # `swarm run`: Zenoh sessions between real processes
def test_a_plugin_strategy_steers_the_robots_of_swarm_run(tmp_path):
    args = ["run", "--robots", "2", "--iterations", "100", "--strategy",
            "open_space:LongestRange", "--no-views", "--no-checkpoints", "--quiet"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        p for p in (str(PLUGINS), os.environ.get("PYTHONPATH", "")) if p)}
    proc = subprocess.run(swarm_cmd(*args, "--out", str(tmp_path / "run")), env=env,
                          capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["config"]["strategy"] == "open_space:LongestRange"
    for robot in summary["robots"].values():
        # the plugin's own counters, from each agent process: it chose every tick's turn
        assert robot["strategy"]["turns"] == 100 and robot["strategy"]["open"] > 0
    # without the plugin on the path, `swarm run` refuses before it starts a process
    env["PYTHONPATH"] = ""
    proc = subprocess.run(swarm_cmd(*args, "--out", str(tmp_path / "no")), env=env,
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    assert "--strategy open_space:LongestRange" in proc.stderr and "PYTHONPATH" in proc.stderr
    assert not (tmp_path / "no").exists()
