"""`swarm experiment faults`: how coverage degrades when robots die, as a suite of real runs."""

from __future__ import annotations

import json
import re
import subprocess

import pytest

from swarm.analysis import experiment as ex
from swarm.analysis.experiment.faults import fault_stats
from swarm.analysis.report.faults import section_faults
from tests.conftest import ROOT, swarm_cmd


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


def _row(cond: str, trial: int, explored: float, kills: int = 0, at: int | None = None,
         restart: int | None = None, retention: float | None = None) -> dict:
    faults = f"kill:{kills}@{at}" + (f",restart@{restart}" if restart else "") if kills else ""
    return {"suite": "faults", "condition": cond, "trial": trial, "robots": 5, "status": "ok",
            "faults": faults, "kills": kills, "kill_at": at, "restart_at": restart,
            "team_explored": explored, "team_explored_survivors": explored - 0.05 * kills,
            "retention": retention, "retention_min": retention, "retention_merged": 0.25,
            "recovered": 1.0 if restart else None, "lost_sectors": 1 if kills else None,
            "failed_restarts": 0}


@pytest.mark.unit
def test_the_report_tests_against_no_fault_and_plots_retention_by_tick(tmp_path):
    rows = []
    for i in range(4):
        rows.append(_row("5/none", i, 0.6 + 0.01 * i))
        for at, ret in ((300, 0.5), (500, 0.75), (700, 0.9)):
            rows.append(_row(f"5/kill1@{at}", i, 0.55 + 0.02 * i, 1, at, None, ret))
            rows.append(_row(f"5/kill1@{at}+r800", i, 0.58 + 0.011 * i, 1, at, 800, ret))
    st = fault_stats(rows)
    kill = st["conditions"]["5/kill1@500"]
    assert kill["vs_none"]["team_explored"]["diff"] == pytest.approx(-0.05 + 0.01 * 1.5)
    assert kill["vs_none"]["team_explored"]["p"] is not None
    assert st["conditions"]["5/kill1@500+r800"]["vs_kill"]["condition"] == "5/kill1@500"
    st["curves"] = {c: {"n": 4, "ticks": [0, 10], "team": {"mean": [0.1, 0.2], "sd": [0, 0]},
                        "survivors": {"mean": [0.1, 0.15], "sd": [0, 0]}}
                    for c in st["order"]}
    meta = {"scale": {"iterations": 1000, "trials": 4}, "world": None}
    text = "\n".join(section_faults(st, meta, tmp_path))
    assert "| 5/kill1@500 | 1 killed at tick 500 | 4 |" in text
    assert "| 5/kill1@500 | 5/none | -0.035 |" in text
    assert "0.75 ± 0.00 of the sectors a killed robot had walked" in text
    for png in ("faults_coverage.png", "faults_retention.png"):
        assert (tmp_path / png).stat().st_size > 10_000, png
        assert f"]({png})" in text


@pytest.mark.net
def test_the_faults_suite_writes_its_report_and_its_faults_fire(tmp_path):
    out = tmp_path / "faults"
    proc = subprocess.run(swarm_cmd("experiment", "faults", "--trials", "2", "--iterations",
                                    "300", "--out", str(out), "--quiet"),
                          capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("report.md", "trials.csv", "stats.json", "faults_coverage.png"):
        assert (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report):
        assert (out / link).is_file(), link
    for head in ("## Faults at a glance", "## Faults: how coverage degrades",
                 "Paired t-tests", "### Where integration saves"):
        assert head in report, head
    rows = ex.read_csv(out / "trials.csv")
    assert len(rows) == 10 and all(r["status"] == "ok" for r in rows)
    by = {(r["condition"], r["trial"]): r for r in rows}
    for (cond, i), r in by.items():
        assert r["seed"] == by[("5/none", i)]["seed"]
        if cond == "5/none":
            assert r["kills"] == 0 and r["retention"] is None
            continue
        # the kills at 50 % and the restarts at 70 % of 300 ticks fired at their ticks
        assert r["kills"] == int(cond[6]) and len(r["killed"].split()) == r["kills"]
        assert r["kill_at"] == 150 and r["dropped_at"] == 150
        assert 0 <= r["retention"] <= 1 and r["failed_restarts"] == 0
        if "+r70%" in cond:
            assert r["restart_at"] == 210 and r["recovered"] is not None
            summary = json.loads((out / r["run_dir"] / "summary.json").read_text())
            back = [e for e in summary["faults"]["events"] if e[1] == "rejoin"]
            assert {e[0] for e in back} == {210} and len(back) == r["kills"]
        else:
            assert r["restart_at"] is None and r["recovered"] is None
    # before the first kill every condition's run is the no-fault run, tick for tick
    curves = json.loads((out / "stats.json").read_text())["stats"]["faults"]["curves"]
    none = dict(zip(curves["5/none"]["ticks"], curves["5/none"]["team"]["mean"], strict=True))
    for cond, c in curves.items():
        before = {t: m for t, m in zip(c["ticks"], c["team"]["mean"], strict=True) if t < 150}
        assert before and all(none[t] == m for t, m in before.items()), cond
