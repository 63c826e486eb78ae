"""The flags of `swarm agent --ros2-robot` and `--ros2-sim` refuse bad input (exit 2)."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.runtime import ros2_launch as commands

pytestmark = pytest.mark.unit


@pytest.mark.parametrize(("args", "needle"), [
    (["agent", "--run-id", "r"], "--id is required"),
    (["agent", "--run-id", "r", "--ros2-robot", "/robot"], "give --id"),
    (["agent", "--run-id", "r", "--ros2-robot", "robot_0"], "--ros2-robot"),
    (["agent", "--run-id", "r", "--ros2-robot", "/robot_0", "--set", "dt=-1"], "dt"),
    (["agent", "--run-id", "r", "--ros2-robot", "/robot_0", "--stop-distance", "-1"],
     "--stop-distance"),
    (["run", "--ros2-sim", "--ros2"], "no --ros2"),
    (["run", "--ros2-sim", "--kill", "robot-0@5"], "no agent faults"),
    (["run", "--ros2-sim", "fast"], "--ros2-sim"),
    (["world", "--run-id", "r", "--ros2-sim", "fast"], "--ros2-sim"),
])
def test_bad_flags_exit_2_naming_them(args: list[str], needle: str) -> None:
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2, result.output
    assert needle in result.output


def test_run_gives_its_children_the_ros2_flags() -> None:
    cfg = Path("out/config.json")
    assert commands.world_args(None) == [] and commands.agent_args(None, 2, cfg) == []
    assert commands.world_args("sync") == ["--ros2-sim", "sync", "--cmd-vel-stamped"]
    assert commands.agent_args("sync", 2, cfg) == [
        "--ros2-robot", "/robot_2", "--config", str(cfg), "--cmd-vel-stamped", "--lockstep"]
    assert "--lockstep" not in commands.agent_args("free", 2, cfg)
