"""What a newcomer types first: a mistyped or out-of-range setting, an unknown world, a
filtered settings list, and the README's first example against the Foxglove layout."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.core.world import builtin_worlds

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args))


def test_a_mistyped_setting_gets_one_hint_and_the_nearest_name():
    res = invoke("run", "--set", "detla=0.05")
    assert res.exit_code == 2
    assert "unknown setting 'detla' (did you mean 'delta'?)" in res.output
    assert res.output.count("swarm settings") == 1, res.output


def test_an_out_of_range_setting_names_its_range():
    res = invoke("run", "--set", "delta=5")
    assert res.exit_code == 2
    assert "setting 'delta': value 5.0 is out of range; it needs 0 < delta < 1" in res.output
    res = invoke("run", "--set", "robots=300")
    assert "it needs 1 <= robots <= 256" in res.output


def test_an_unknown_world_names_the_flag_and_the_built_ins():
    res = invoke("run", "--world", "nosuch")
    assert res.exit_code == 2
    built_in = ", ".join(builtin_worlds())
    assert f"--world nosuch: no built-in world of that name (built-in: {built_in};" in res.output
    assert "--world x/no.toml: no such file" in invoke("run", "--world", "x/no.toml").output
    assert "field '(world)'" not in res.output


def test_settings_filters_by_name_meaning_or_glob():
    names = lambda res: [ln.split()[0] for ln in res.output.splitlines()]  # noqa: E731
    assert names(invoke("settings", "merge_*")) == ["merge_cost_ticks", "merge_cost_kbit_s"]
    by_meaning = names(invoke("settings", "PHEROMONE"))
    assert "tau0" in by_meaning and "robots" not in by_meaning
    res = invoke("settings", "no-such-thing")
    assert res.exit_code == 2 and "no setting matches 'no-such-thing'" in res.output


def test_the_readme_s_first_run_shows_in_the_foxglove_layout():
    readme = (ROOT / "README.md").read_text()
    first = re.search(r"^swarm run .*--robots (\d+)", readme, re.M)
    assert first is not None
    config = json.loads((ROOT / "docs" / "foxglove" / "layout.json").read_text())["configById"]
    shown = {int(m) for key in config for m in re.findall(r"robot(\d+)-", key)}
    assert shown == set(range(int(first.group(1)))), shown
    assert f"(robots 0-{int(first.group(1)) - 1})" in readme
