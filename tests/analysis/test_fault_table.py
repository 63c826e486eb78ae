"""`swarm bench --faults` (swarm/analysis/bench/faults.py): five real runs with a planned
fault each, and the fault table they write between the markers of a document, the rest of
which stays as it was."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from swarm.analysis.bench import faults
from swarm.cli import cli

BEFORE = "# Design\n\nSome text before the table.\n\n"
AFTER = "\n\nSome text after it.\n"


def doc_with_markers(tmp_path, inside: str = "| an old | table |"):
    doc = tmp_path / "design.md"
    doc.write_text(BEFORE + faults.BEGIN + "\n" + inside + "\n" + faults.END + AFTER)
    return doc


def table_rows(text: str) -> list[list[str]]:
    """The cells of every body row of the Markdown table in `text`."""
    rows = [line.strip("|").split(" | ") for line in text.splitlines()
            if line.startswith("| ") and not line.startswith("| scenario")]
    return [[c.strip() for c in r] for r in rows]


@pytest.mark.net  # every scenario is a real `swarm run`: processes talking over zenoh
@pytest.mark.timeout(400)
def test_the_fault_table_is_measured_and_written_between_the_markers(tmp_path):
    doc = doc_with_markers(tmp_path)
    figures = tmp_path / "faults.json"
    args = ["bench", "--faults", "--robots", "2", "--iterations", "60", "--seed", "3",
            "--out", str(tmp_path / "runs"), "--json", str(figures), "--write", str(doc)]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    text = doc.read_text()
    assert text.startswith(BEFORE + faults.BEGIN + "\n") and text.endswith(faults.END + AFTER)
    assert "an old" not in text
    assert "(2 robots, `rooms1`, 60 ticks, seed 3;" in text
    rows = table_rows(text)
    assert [r[0] for r in rows] == [
        "agent killed at tick 22, restarted at 30 (planned)",
        "world SIGKILLed at tick 30, restarted",
        "recorder SIGKILLed at tick 30, restarted",
        "router SIGKILLed at tick 30, restarted",
        "agent frozen from tick 22 to 30 (planned)",
    ]
    for r in rows:
        assert len(r) == 4 and r[1].startswith("run completed 60/60 ticks"), r
    kill, world, recorder, router, freeze = rows
    # a planned kill and a freeze cost the robot exactly the ticks between fault and return
    assert "sensing lost: robot 1 for 8 ticks" in kill[2] and "deaths: robot 1 (1)" in kill[2]
    assert "events death@22, rejoin@30" in kill[3]
    assert "sensing lost: robot 1 for 8 ticks" in freeze[2] and "deaths: none" in freeze[2]
    assert "events freeze@22, thaw@30" in freeze[3]
    assert "deaths: none" in world[2] and "clock moving again" in world[3]
    # the clock holds for the recorder's kill and waits for the restarted one; a world
    # resumed from its checkpoint loses no tick
    assert "0 ticks missing from the log" in world[2]
    assert "clock held for the kill" in recorder[3] and "clock moving again" in recorder[3]
    assert "sensing lost: none" in router[2]
    # the table says what the JSON figures say
    data = json.loads(figures.read_text())["faults"]
    assert [d["exit_code"] for d in data] == [0] * 5
    assert data[0]["deaths"] == {"1": 1} and data[0]["sensing_lost"] == {"1": 8}
    assert all(d["completed"] == 60 and d["alive_at_end"] for d in data)
    # written again from the same figures, the block is replaced, not added to
    faults.write_fault_table(doc, faults.fault_table(data, iterations=60, seed=3, robots=2,
                                                     world="rooms1"))
    assert doc.read_text().count(faults.BEGIN) == 1 and table_rows(doc.read_text()) == rows


@pytest.mark.unit
def test_a_document_without_the_markers_is_refused_before_any_run(tmp_path):
    doc = tmp_path / "plain.md"
    doc.write_text("no table here\n" + faults.END + "\n" + faults.BEGIN + "\n")
    res = CliRunner().invoke(cli, ["bench", "--faults", "--write", str(doc),
                                   "--out", str(tmp_path / "runs")])
    assert res.exit_code == 2 and "no fault table to rewrite" in res.output
    assert not (tmp_path / "runs").exists()
    assert doc.read_text() == "no table here\n" + faults.END + "\n" + faults.BEGIN + "\n"


@pytest.mark.unit
@pytest.mark.parametrize("args, says", [
    (["--write", "README.md"], "--write goes with --faults"),
    (["--faults", "--core"], "--faults runs alone"),
    (["--faults", "--robots", "1"], "one count of at least 2"),
    (["--faults", "--robots", "2,3"], "one count of at least 2"),
])
def test_bad_fault_table_options_exit_2_naming_the_option(args, says, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "README.md").write_text("x\n")
    res = CliRunner().invoke(cli, ["bench", *args])
    assert res.exit_code == 2 and says in res.output


@pytest.mark.unit
def test_the_fault_ticks_scale_with_the_run():
    kill, world, *_ = faults.SCENARIOS
    assert faults.fault_ticks(kill, 400) == (150, 200)
    assert faults.fault_ticks(world, 400) == (200, 201)
    assert faults.fault_ticks(kill, 4) == (2, 3)  # the recovery always comes after
    assert kill.argv(150, 200, 3) == ["--kill", "robot-1@150", "--restart", "robot-1@200"]
    assert faults.SCENARIOS[-1].argv(150, 200, 3) == ["--freeze", "robot-2@150:200"]
