"""The ROS 2 flags refuse bad input before any process starts (exit 2, naming the flag)."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.cli.ros2_options import bridge_args

pytestmark = pytest.mark.unit


@pytest.mark.parametrize(("args", "needle"), [
    (["run", "--ros2-truth"], "need --ros2"),
    (["run", "--ros2", "--ros2-namespace", "run a"], "--ros2-namespace"),
    (["run", "--ros2", "300"], "--ros2"),
    (["run", "--ros2", "--ros2-distro", "foxy"], "--ros2-distro"),
    (["run", "--ros2", "--profile", "secure"], "secure profile"),
    (["run", "--ros2=3", "--ros2-domain", "4"], "differ"),
    (["run", "--ros2-domain", "4", "--profile", "secure"], "secure profile"),
    (["replay", "nowhere.mcap", "--ros2"], "nowhere.mcap"),
    (["ros2", "bridge", "--run-id", "bad id"], "run id"),
    (["ros2", "bridge", "--run-id", "r", "--ros2-namespace", "/a//b"], "--ros2-namespace"),
    (["ros2", "bridge", "--run-id", "r", "--domain", "233"], "--domain"),
    (["log", "export", "nowhere.mcap", "--ros2", "-o", "x"], "nowhere.mcap"),
])
def test_bad_ros2_flags_exit_2_naming_them(args: list[str], needle: str) -> None:
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2, result.output
    assert needle in result.output


def test_ros2_flags_become_the_bridge_s() -> None:
    assert bridge_args(None, False, "", "jazzy") is None
    assert bridge_args(0, False, "", "jazzy") == ["--domain", "0", "--ros2-distro", "jazzy"]
    assert bridge_args(7, True, "/run_a", "humble") == [
        "--domain", "7", "--ros2-distro", "humble", "--ros2-namespace", "/run_a",
        "--ros2-truth"]
