"""`swarm experiment faults`: how coverage degrades when robots die, as a suite of real runs."""

from __future__ import annotations

import pytest

from swarm.analysis import experiment as ex


@pytest.mark.unit
def test_the_suite_pairs_every_condition_on_the_same_seeds():
    trials = ex.plan("faults", ex.Scale(), ex.base_settings(1000))
    conds = list(dict.fromkeys(t.condition for t in trials))
    assert conds == ["5/none", "5/kill1@50%", "5/kill2@50%", "5/kill1@50%+r70%",
                     "5/kill2@50%+r70%"]
    assert len(trials) == 10 * len(conds)
    assert {(t.settings.world, t.settings.robots, t.settings.strategy, t.settings.integration)
            for t in trials} == {("rooms1", 5, "ias-ss", True)}
    seeds: dict[int, set[int]] = {}
    for t in trials:
        seeds.setdefault(t.index, set()).add(t.settings.seed)
    assert all(len(s) == 1 for s in seeds.values())
    by = {t.condition: t for t in trials if t.index == 0}
    assert by["5/none"].faults == "" and by["5/kill2@50%+r70%"].faults == "kill:2@50%,restart@70%"
    # a no-fault trial is the same run as the integration suite's of the same settings
    integration = ex.plan("integration", ex.Scale(robot_counts=(5,)), ex.base_settings(1000))
    same = next(t for t in integration if t.index == 0 and t.condition == "ias-ss/5/yes")
    assert by["5/none"].key == same.key
    assert len({t.key for t in by.values()}) == len(conds)
    assert "faults" not in ex.SUITES  # `all` is the paper's experiments, not this one


@pytest.mark.unit
def test_a_restart_only_where_it_comes_after_the_kill():
    scale = ex.Scale(trials=1, kill_at=("30%", "80%"), kills=(1,), restart_at="70%",
                     fault_robots=(3, 4))
    conds = list(dict.fromkeys(t.condition for t in ex.plan("faults", scale,
                                                              ex.base_settings(100))))
    assert conds == ["3/none", "3/kill1@30%", "3/kill1@80%", "3/kill1@30%+r70%",
                     "4/none", "4/kill1@30%", "4/kill1@80%", "4/kill1@30%+r70%"]
    with pytest.raises(ex.ExperimentError, match="K must be 1..3"):
        ex.plan("faults", ex.Scale(kills=(4,), fault_robots=(3,)), ex.base_settings(100))
    with pytest.raises(ex.ExperimentError, match="'150%'"):
        ex.plan("faults", ex.Scale(kill_at=("150%",)), ex.base_settings(100))
