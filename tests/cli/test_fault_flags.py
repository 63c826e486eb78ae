"""Planned faults are checked before any process starts: a plan that cannot happen as
written exits 2 naming the flag."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.core.faults import check_faults, parse_fault_plan, parse_faults

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("args, needle", [
    (("--kill", "robot-1@500", "--iterations", "200"),
     "--kill robot-1@500: tick 500 is outside the run"),
    (("--kill", "world@0"), "--kill world@0: tick 0 is outside the run"),
    (("--freeze", "robot-0@20:300", "--iterations", "200"), "--freeze robot-0@20:300"),
    (("--restart", "recorder@1000"), "--restart recorder@1000"),
    (("--kill", "robot-1@100", "--restart", "robot-1@50"),
     "--restart robot-1@50: robot-1 is not down at tick 50"),
    (("--kill", "world@100", "--restart", "world@100"),
     "--restart world@100: the restart must come after the kill at tick 100"),
    (("--kill", "robot-1@100", "--kill", "robot-1@120"),
     "--kill robot-1@120: robot-1 is already killed at tick 100"),
    (("--kill", "robot-1@100", "--restart", "robot-1@150", "--restart", "robot-1@180"),
     "--restart robot-1@180: robot-1 is not down"),
    (("--freeze", "world@50:60"), "--freeze world@50:60: while the world is frozen"),
    (("--freeze", "router@50:60"), "--freeze router@50:60: while the router is frozen"),
])
def test_a_plan_that_cannot_happen_exits_2_naming_the_flag(args, needle):
    res = CliRunner().invoke(cli, ["run", "--out", "unused", *args])
    assert res.exit_code == 2, res.output
    assert needle in res.output


def test_plans_that_can_happen_are_kept():
    ok = [{"kill": ["robot-1@100", "world@120"], "restart": ["robot-1@150", "world@121"]},
          {"restart": ["robot-2@80"]},  # a restart while it runs: SIGKILL, start again
          {"kill": ["robot-0@10", "robot-0@30"], "restart": ["robot-0@20"]},
          {"freeze": ["robot-0@1:999"]}]
    for spec in ok:
        check_faults(parse_faults(spec, 3), 1000)
    check_faults(parse_fault_plan("kill:2@50%,restart@70%", 5, 1000, seed=7), 1000)


def test_a_seeded_plan_that_clashes_with_a_flag_names_the_plan():
    plan = parse_fault_plan("kill:3@500", 3, 1000, seed=0)
    with pytest.raises(ValueError, match="^--faults: robot-. is already killed at tick 300"):
        check_faults(parse_faults({"kill": ["robot-0@300", "robot-1@300", "robot-2@300"]}, 3)
                     + plan, 1000)
