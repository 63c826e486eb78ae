"""`--views light|full|none`, `--no-views` and `--view-every` on `swarm run`, `swarm
record`, `swarm experiment` and `swarm log views`: each value reaches what builds the
log, and a bad one exits 2 naming its flag before anything starts."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.runlog.view_modes import LIGHT, ViewOptions

pytestmark = pytest.mark.unit


@pytest.fixture
def launches(monkeypatch):
    """What `swarm run` hands the launcher, instead of starting a run."""
    from swarm.runtime import launcher

    seen: list = []
    monkeypatch.setattr(launcher, "run", lambda s, launch: (seen.append((s, launch)), (0, None))[1])
    return seen


@pytest.fixture
def recordings(monkeypatch):
    """The views `swarm record` hands the recorder, instead of recording."""
    from swarm.runtime import recorder

    seen: list = []

    def record(conf, run_id, out, **kw):
        seen.append(kw["views"])
        return 0
    monkeypatch.setattr(recorder, "record", record)
    return seen


@pytest.fixture
def experiments(monkeypatch):
    """The views `swarm experiment` hands its suite, instead of running it."""
    from swarm.analysis import experiment

    seen: list = []

    def run_experiment(suite, **kw):
        seen.append(kw["views"])
        return SimpleNamespace(failed=[])
    monkeypatch.setattr(experiment, "run_experiment", run_experiment)
    return seen


@pytest.mark.parametrize("args, views, every", [
    ((), "light", None),
    (("--views", "full"), "full", None),
    (("--views", "light", "--view-every", "40"), "light", 40),
    (("--views", "full", "--view-every", "10"), "full", 10),
    (("--views", "none"), "none", None),
    (("--no-views",), "none", None),
    (("--no-views", "--views", "none"), "none", None),
])
def test_run_hands_the_launcher_its_views(launches, tmp_path, args, views, every):
    res = CliRunner().invoke(cli, ["run", "--out", str(tmp_path / "r"), "--quiet", *args])
    assert res.exit_code == 0, res.output
    (_, launch), = launches
    assert (launch.views, launch.view_every) == (views, every)


@pytest.mark.parametrize("args, views", [
    ((), LIGHT),
    (("--views", "full"), ViewOptions("full")),
    (("--views", "light", "--view-every", "30"), ViewOptions("light", 30)),
    (("--views", "none"), None),
    (("--no-views",), None),
])
def test_record_hands_the_recorder_its_views(recordings, tmp_path, args, views):
    res = CliRunner().invoke(cli, ["record", "--run-id", "flags", "--out",
                                   str(tmp_path / "run.mcap"), *args])
    assert res.exit_code == 0, res.output
    assert recordings == [views]


@pytest.mark.parametrize("args, views", [
    ((), "none"), (("--views", "light"), "light"), (("--views", "full"), "full"),
    (("--no-views",), "none"),
])
def test_experiment_keeps_no_views_unless_asked(experiments, tmp_path, args, views):
    res = CliRunner().invoke(cli, ["experiment", "strategy", "--out", str(tmp_path / "e"),
                                   "--trials", "1", "--quiet", *args])
    assert res.exit_code == 0, res.output
    assert experiments == [views]


@pytest.mark.parametrize("command", [
    ["run", "--out", "unused"],
    ["record", "--run-id", "flags", "--out", "unused.mcap"],
    ["experiment", "strategy", "--out", "unused"],
])
@pytest.mark.parametrize("args, needle", [
    (("--views", "fancy"), "'--views': 'fancy' is not one of 'light', 'full', 'none'"),
    (("--views", "full", "--no-views"), "--no-views means --views none, not --views full"),
])
def test_a_bad_views_value_exits_2_naming_the_flag(launches, recordings, experiments,
                                                   command, args, needle):
    res = CliRunner().invoke(cli, [*command, *args])
    assert res.exit_code == 2, res.output
    assert needle in res.output
    assert not launches and not recordings and not experiments


@pytest.mark.parametrize("args, needle", [
    (("--view-every", "5"), "--view-every 5: the grids come with the map snapshots, every "
                            "log_every = 10 ticks; give at least 10"),
    (("--set", "log_every=20", "--view-every", "10"), "--view-every 10"),
    (("--views", "none", "--view-every", "50"), "--view-every: there are no views"),
    (("--view-every", "0"), "'--view-every': 0 is not in the range x>=1"),
])
def test_a_bad_view_interval_exits_2_naming_the_flag(launches, args, needle):
    res = CliRunner().invoke(cli, ["run", "--out", "unused", *args])
    assert res.exit_code == 2, res.output
    assert needle in res.output
    assert not launches


def test_log_views_adds_light_or_full_views_only(tmp_path):
    log = tmp_path / "run.mcap"
    log.write_bytes(b"")
    res = CliRunner().invoke(cli, ["log", "views", str(log), "-o", str(tmp_path / "v.mcap"),
                                   "--views", "none"])
    assert res.exit_code == 2 and "'--views': 'none' is not one of 'light', 'full'" in res.output


def test_record_refuses_what_only_a_recorder_with_config_reads(recordings, tmp_path):
    """--restart-patience without --config, a --view-every below the --config's
    log_every and a --config that is not JSON settings: exit 2 naming the flag, before any
    recorder starts."""
    conf = tmp_path / "config.json"
    conf.write_text('{"log_every": 20}')
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00not json")
    base = ["record", "--run-id", "flags", "--out", str(tmp_path / "run.mcap")]
    for args, needle in [
        (("--restart-patience", "5"), "--restart-patience: only a recorder given --config"),
        (("--config", str(conf), "--view-every", "10"), "--view-every 10"),
        (("--config", str(binary)), f"--config {binary}: cannot read it as JSON settings"),
    ]:
        res = CliRunner().invoke(cli, [*base, *args])
        assert res.exit_code == 2, res.output
        assert needle in res.output, res.output
    assert recordings == []
    res = CliRunner().invoke(cli, [*base, "--config", str(conf), "--restart-patience", "5"])
    assert res.exit_code == 0, res.output
    assert recordings == [LIGHT]
