"""The command line: bad flags and world files give a message naming the problem, exit 2."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from swarm.cli import cli

pytestmark = pytest.mark.unit


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args))


@pytest.mark.parametrize("args, needle", [
    (("run", "--robots", "0"), "--robots"),
    (("run", "--strategy", "random"), "--strategy"),
    (("run", "--strategy", "no_such_pkg_xyz.mod:Steer"), "--strategy no_such_pkg_xyz.mod:Steer"),
    (("run", "--set", "strategy=pkg.mod"), "strategy"),
    (("run", "--world", "nowhere"), "nowhere"),
    (("run", "--set", "rho=abc"), "rho"),
    (("run", "--set", "no_such=1"), "no_such"),
    (("run", "--set", "delta=2"), "delta"),
    (("run", "--set", "justtext"), "KEY=VALUE"),
    (("run", "--kill", "robot-9@10"), "robot-9@10"),
    (("run", "--kill", "world@soon"), "world@soon"),
    (("run", "--freeze", "robot-0@20:10"), "robot-0@20:10"),
    (("run", "--run-id", "bad id!"), "--run-id"),
    (("run", "--restart", "robot-0@10", "--no-checkpoints"), "--no-checkpoints"),
    (("worlds", "show", "atlantis"), "atlantis"),
    (("run", "--robots", "257"), "--robots"),
    (("run", "--set", "robots=300"), "robots"),
    (("run", "--robots", "120"), "cannot hold 120 robots"),  # rooms1's start room
    (("bench", "--robots", "3,300"), "--robots"),
    (("world", "--robots", "257"), "--robots"),
    (("fuzz", "--run-id", "r", "--robots", "257"), "--robots"),
    (("deploy", "profile", "local", "router", "--robots", "257"), "--robots"),
    (("experiment", "faults", "--robots", "3,257"), "--robots"),
    (("experiment", "integration", "--robot-counts", "257"), "--robot-counts"),
])
def test_bad_command_lines_exit_2_naming_the_problem(args, needle):
    res = invoke(*args)
    assert res.exit_code == 2, res.output
    assert needle in res.output


def test_bad_world_file_names_file_and_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nwidth = -3.0\nheight = 20.0\nsectors = [6, 4]\n'
                   "start = [0.5, 0.5, 5.0, 5.0]\n")
    res = invoke("run", "--world", str(bad))
    assert res.exit_code == 2
    assert "bad.toml" in res.output and "width" in res.output


def test_settings_lists_every_setting_with_unit():
    res = invoke("settings")
    assert res.exit_code == 0
    for name in ("sense_radius", "rho", "tau0", "gamma", "itbegin_threshold", "it_interval",
                 "delta", "dt"):
        assert name in res.output
    assert "m/s" in res.output


def test_worlds_lists_and_shows(tmp_path):
    res = invoke("worlds")
    assert res.exit_code == 0 and {"empty", "rooms1", "rooms2"} <= set(res.output.split())
    res = invoke("worlds", "show", "rooms1")
    assert res.exit_code == 0 and "#" in res.output
    png = tmp_path / "w.png"
    res = invoke("worlds", "show", "rooms2", "--png", str(png))
    assert res.exit_code == 0 and png.read_bytes()[:4] == b"\x89PNG"


def test_a_start_region_that_holds_the_robots_is_accepted_up_to_the_cap():
    """The check runs the world server's own seeded placement: the empty world's start
    region holds 256 robots, rooms1's start room fewer than 120."""
    from swarm.cli.common import SwarmError, start_check
    from swarm.core.settings import MAX_ROBOTS, Settings
    from swarm.core.world import load_world

    start_check(Settings(robots=MAX_ROBOTS, world="empty"), load_world("empty"))
    start_check(Settings(robots=80), load_world("rooms1"))
    with pytest.raises(SwarmError, match="rooms1"):
        start_check(Settings(robots=120), load_world("rooms1"))
