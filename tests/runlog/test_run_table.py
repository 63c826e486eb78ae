"""The run table explains itself: every column and summary figure is defined in the README
and in `swarm run --help`, and no figure prints as a Python None."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.runlog.run_table import COLUMNS, TEAM_FIGURES, table

pytestmark = pytest.mark.unit

README = Path(__file__).resolve().parents[2] / "README.md"


def readme_defines() -> set[str]:
    """The terms the README's "The run table" section defines: `term`: at a list item."""
    text = README.read_text()
    section = text.split("### The run table", 1)[1].split("\n## ", 1)[0]
    return set(re.findall(r"`([^`]+)`(?: \([^)]*\))?:", section))


def test_the_readme_and_help_define_every_column_and_figure():
    defined = readme_defines()
    help_text = CliRunner().invoke(cli, ["run", "--help"]).output
    for term, _ in COLUMNS + TEAM_FIGURES:
        assert term in defined, f"README does not define {term!r}"
        assert re.search(rf"^\s+{re.escape(term)}\s{{2,}}\S", help_text, re.M), term


def summary_of(fault: dict) -> dict:
    return {"robots": {"0": {"visited_fraction": 0.25, "explored_fraction": 0.5,
                             "explored_mapped_fraction": None, "mapped_area_fraction": 0.4,
                             "map_accuracy": 0.99, "integrations": 1, "shares_sent": 2,
                             "bytes_sent": 3000, "full_map_bytes": 9000, "share_kbit_s": 1.5,
                             "collisions": 0, "alive": True}},
            "config": {"world": "rooms1", "iterations": 200, "dt": 0.1}, "iterations": 200,
            "rejected_messages": {"total": 0},
            "team": {"explored_fraction": 0.5, "exploration_time": None,
                     "surveillance_interval": 199, "surveillance_interval_visited": 80,
                     "sectors_unvisited": 10},
            "faults": {"robots": {"1": fault}}}


def test_a_restart_while_running_is_reported_without_none():
    fault = {"fault_tick": 100, "death_tick": 100, "dropped_at": None, "visited_before": 3,
             "retention": 1.0, "retention_merged": 0.0, "lost_sectors": [],
             "restarted": True, "recovered": 1.0}
    text = table(summary_of(fault))
    assert "None" not in text
    assert "robot 1: killed at 100, back before the world's next tick" in text
    lines = text.splitlines()
    assert lines[0].split()[:3] == ["robot", "visited", "explored"]
    assert lines[1].split()[1:3] == ["25.0%", "50.0%"]
    assert ("10 never visited; SE = not reached (a sector was never visited), "
            "SI = 199 iterations (80 over the visited sectors)") in text


def test_a_run_that_stopped_early_says_so():
    s = summary_of({"fault_tick": None, "death_tick": 50, "dropped_at": 51,
                    "visited_before": 0, "retention": None, "lost_sectors": [],
                    "restarted": False, "recovered": None})
    s["iterations"] = 120
    assert "in 120 of 200 iterations (the run stopped early)" in table(s)


def test_the_readme_stays_a_page_for_users():
    lines = README.read_text().splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines; move guides to docs/"
