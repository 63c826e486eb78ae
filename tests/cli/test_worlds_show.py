"""`swarm worlds show NAME --toml`: a built-in world's file, to start one's own from."""

from __future__ import annotations

import tomllib

import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.core.world import load_world, parse_world


@pytest.mark.unit
@pytest.mark.parametrize("name", ["rooms1", "rooms2"])
def test_worlds_show_toml_prints_the_built_in_file(name, tmp_path):
    res = CliRunner().invoke(cli, ["worlds", "show", name, "--toml"])
    assert res.exit_code == 0, res.output
    tomllib.loads(res.output)
    copy = tmp_path / "mine.toml"
    copy.write_text(res.output)
    assert parse_world(res.output, "mine.toml") == load_world(name) == load_world(str(copy))


@pytest.mark.unit
def test_worlds_show_refuses_png_and_toml_together(tmp_path):
    res = CliRunner().invoke(cli, ["worlds", "show", "rooms1", "--toml", "--png",
                                   str(tmp_path / "x.png")])
    assert res.exit_code == 2 and "--toml" in res.output
    assert not (tmp_path / "x.png").exists()
