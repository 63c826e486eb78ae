"""Settings: paper Table 1 defaults, `--set` parsing, dict round trip (swarm/settings.py)."""

from __future__ import annotations

import dataclasses
import json

import pytest

from swarm.core.settings import Settings, SettingsError, describe

pytestmark = pytest.mark.unit


def test_defaults_are_table_1():
    s = Settings()
    assert s.iterations == 1000
    assert s.sense_radius == 8.0  # R_D
    assert s.radius == 8.0  # R_C
    assert s.speed == 0.5  # [m/s]
    assert s.sigma == pytest.approx(0.4 * 8.0)  # sigma = 0.4 R_D
    assert s.rho == 1e-4
    assert s.tau0 == 0.5
    assert s.gamma == 0.5
    assert s.intervals == 360  # S
    assert s.u_fraction == 0.30
    assert s.v_fraction == 0.10
    assert s.itbegin_threshold == 100
    assert s.it_interval == 50


def test_sigma_follows_r_d():
    assert Settings(sense_radius=4.0).sigma == pytest.approx(1.6)
    assert Settings(sigma_factor=0.5).sigma == pytest.approx(4.0)


def test_with_overrides_converts_to_each_type():
    s = Settings().with_overrides(["robots=5", "dt=0.2", "noise=true", "strategy=uniform",
                                   "sense-radius=4", " gamma = 0.25 ", "world=path/to/w.toml"])
    assert (s.robots, s.dt, s.noise, s.strategy, s.sense_radius, s.gamma, s.world) == \
        (5, 0.2, True, "uniform", 4.0, 0.25, "path/to/w.toml")
    assert isinstance(s.sense_radius, float) and isinstance(s.robots, int)
    assert Settings().with_overrides(["noise=off"]).noise is False
    assert Settings().with_overrides([]) == Settings()


@pytest.mark.parametrize("pair, name", [
    ("robots=abc", "robots"),
    ("robots=2.5", "robots"),
    ("robots=0", "robots"),
    ("dt=fast", "dt"),
    ("dt=nan", "dt"),
    ("dt=-1", "dt"),
    ("noise=maybe", "noise"),
    ("strategy=random", "strategy"),
    ("fusion=sum", "fusion"),
    ("exchange=broadcast", "exchange"),
    ("pheromone_share_step=3", "pheromone_share_step"),
    ("gamma=2", "gamma"),
    ("delta=1", "delta"),
    ("rho=inf", "rho"),
    ("u_fraction=0.95", "v_fraction"),  # U + V would exceed all intervals
    ("dt=1001", "dt"),  # a sweep of the laser longer than a sense holds
    ("nosuch=1", "nosuch"),
    ("tile_cells=2", "tile_cells"),
    ("tile_cells=6", "pheromone_share_step"),  # 4 does not divide it
])
def test_bad_overrides_name_the_setting(pair, name):
    with pytest.raises(SettingsError) as exc:
        Settings().with_overrides([pair])
    assert f"'{name}'" in str(exc.value)


def test_override_without_equals_is_refused():
    with pytest.raises(SettingsError, match="KEY=VALUE"):
        Settings().with_overrides(["robots"])


def test_from_dict_round_trip_and_json():
    s = Settings().with_overrides(["robots=7", "noise=1", "fusion=max", "seed=42"])
    assert Settings.from_dict(s.to_dict()) == s
    assert Settings.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    assert Settings.from_dict({}) == Settings()
    assert isinstance(Settings.from_dict({"dt": 1}).dt, float)  # an int is a number


@pytest.mark.parametrize("data, name", [
    ({"robots": True}, "robots"),  # bool is not an int
    ({"robots": 2.0}, "robots"),
    ({"dt": "0.1"}, "dt"),
    ({"noise": 1}, "noise"),
    ({"world": 3}, "world"),
    ({"bogus": 1}, "bogus"),
    ({"gamma": -0.1}, "gamma"),
])
def test_from_dict_refusals_name_the_setting(data, name):
    with pytest.raises(SettingsError) as exc:
        Settings.from_dict(data)
    assert f"'{name}'" in str(exc.value)


def test_from_dict_needs_a_mapping():
    with pytest.raises(SettingsError):
        Settings.from_dict([("robots", 3)])  # type: ignore[arg-type]


def test_settings_are_frozen_and_replace_validates():
    s = Settings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.robots = 4  # type: ignore[misc]
    with pytest.raises(SettingsError, match="'robots'"):
        s.replace(robots=0)
    with pytest.raises(SettingsError, match="'nope'"):
        s.replace(nope=1)


def test_describe_documents_every_setting():
    rows = describe()
    names = [r[0] for r in rows]
    assert names == [f.name for f in dataclasses.fields(Settings)]
    for name, default, _unit, doc in rows:
        assert doc, f"{name} has no description"
        assert default == repr(getattr(Settings(), name))
    units = {r[0]: r[2] for r in rows}
    assert units["sense_radius"] == "m" and units["speed"] == "m/s"
