"""The key expressions of a run (swarm/core/keys.py): run ids, the layout under
`swarm/<run_id>/` as docs/design.md lists it, the wildcard keys and what they take in, and
the helpers that read a key back (strip, robot_of)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import zenoh

from swarm.core.keys import Keys, check_run_id

pytestmark = pytest.mark.unit

DESIGN = Path(__file__).resolve().parents[2] / "docs" / "design.md"


def includes(wide: str, key: str) -> bool:
    return zenoh.KeyExpr(wide).includes(zenoh.KeyExpr(key))


def concrete(keys: Keys, k: int = 3, j: int = 5) -> dict[str, str]:
    """Every key of one robot k (and peer j) that a process puts or queries."""
    return {
        "join": keys.join, "info": keys.info, "progress": keys.progress, "truth": keys.truth,
        "events": keys.events, "sense": keys.sense(k), "cmd": keys.cmd(k), "share": keys.share(k, j),
        "map": keys.map(k), "status": keys.status(k), "busy": keys.busy(k),
        "alive-world": keys.alive("world"), "alive-robot": keys.alive(Keys.robot_alive_suffix(k)),
        "alive-recorder": keys.alive("recorder"), "recorder-ended": keys.alive(Keys.RECORDER_ENDED),
        "hold": keys.hold(k), "launcher-fault": keys.launcher_fault,
        "recorder-receipt": keys.recorder_receipt, "alive-launcher": keys.alive(Keys.LAUNCHER),
    }


# -- run ids --------------------------------------------------------------------------------

@pytest.mark.parametrize("run_id", ["a", "A9", "run-2024_01", "x" * 64, "-", "_lead"])
def test_good_run_ids_are_returned(run_id):
    assert check_run_id(run_id) == run_id
    assert Keys(run_id).run_id == run_id




@pytest.mark.parametrize("run_id", ["", "x" * 65, "a b", "a/b", "a*", "**", "a$b", "r\u00e9",
                                    "a\nb", "a.b", "$*", "a\n"])
def test_bad_run_ids_are_refused_naming_them(run_id):
    with pytest.raises(ValueError, match="use 1-64 letters, digits, '-' or '_'") as err:
        check_run_id(run_id)
    assert repr(run_id) in str(err.value)
    with pytest.raises(ValueError):
        Keys(run_id)


def test_no_run_id_is_refused():
    with pytest.raises(ValueError, match="None"):
        check_run_id(None)  # type: ignore[arg-type]


# -- the layout -----------------------------------------------------------------------------

def test_the_layout():
    keys = Keys("r1")
    assert keys.prefix == "swarm/r1/"
    assert concrete(keys) == {
        "join": "swarm/r1/world/join", "info": "swarm/r1/world/info",
        "progress": "swarm/r1/world/progress",
        "truth": "swarm/r1/world/truth", "events": "swarm/r1/world/events",
        "sense": "swarm/r1/robot/3/sense", "cmd": "swarm/r1/robot/3/cmd",
        "share": "swarm/r1/robot/3/share/5", "map": "swarm/r1/robot/3/map",
        "status": "swarm/r1/robot/3/status", "busy": "swarm/r1/robot/3/busy",
        "alive-world": "swarm/r1/alive/world", "alive-robot": "swarm/r1/alive/robot/3",
        "alive-recorder": "swarm/r1/alive/recorder",
        "recorder-ended": "swarm/r1/alive/recorder/end",
        "hold": "swarm/r1/robot/3/hold", "launcher-fault": "swarm/r1/launcher/fault",
        "recorder-receipt": "swarm/r1/recorder/receipt",
        "alive-launcher": "swarm/r1/alive/launcher",
    }
    assert keys.shares_to(5) == "swarm/r1/robot/*/share/5"
    assert keys.all_cmds == "swarm/r1/robot/*/cmd"
    assert keys.all_busy == "swarm/r1/robot/*/busy"
    assert keys.everything == "swarm/r1/**"


def test_every_key_of_the_design_is_built_here():
    """docs/design.md's table of key expressions, <k> and <j> filled in: each is a key that
    Keys builds (without the run's prefix)."""
    text = DESIGN.read_text()
    section = text.split("## Key expressions", 1)[1].split("\n## ", 1)[0]
    rows = [ln.split("|")[1] for ln in section.splitlines() if ln.startswith("| `")]
    documented = {re.sub(r"\s*\(.*\)", "", k).replace("<k>", "3").replace("<j>", "5")
                  for row in rows for k in re.findall(r"`([^`]+)`", row)}
    assert {"world/join", "robot/3/share/5", "alive/recorder"} <= documented  # parsed
    built = {key.removeprefix("swarm/r1/") for key in concrete(Keys("r1")).values()}
    assert documented <= built, documented - built


def test_concrete_keys_are_valid_and_have_no_wildcard():
    for key in concrete(Keys("r-1")).values():
        assert "*" not in key and "$" not in key
        assert str(zenoh.KeyExpr(key)) == key  # zenoh takes it as it is (canonical)
    for key in (Keys("r-1").shares_to(2), Keys("r-1").all_cmds, Keys("r-1").everything):
        assert str(zenoh.KeyExpr(key)) == key


def test_wildcards_take_in_what_they_name():
    keys = Keys("r1")
    for k in range(4):
        assert includes(keys.shares_to(2), keys.share(k, 2))
        assert not includes(keys.shares_to(2), keys.share(2, k if k != 2 else 3))
        assert includes(keys.all_cmds, keys.cmd(k))
        assert not includes(keys.all_cmds, keys.sense(k))
        assert not includes(keys.all_cmds, keys.share(k, 1))
    for key in [*concrete(keys).values(), keys.shares_to(2), keys.all_cmds]:
        assert includes(keys.everything, key), key


def test_runs_do_not_hear_each_other():
    """A run's `**` stops at its own id: run `a` hears nothing of run `ab`, nor of `a-b`."""
    a = Keys("a")
    for other in ("ab", "a-b", "b"):
        for key in concrete(Keys(other)).values():
            assert not zenoh.KeyExpr(a.everything).intersects(zenoh.KeyExpr(key)), key
        assert not zenoh.KeyExpr(a.all_cmds).intersects(zenoh.KeyExpr(Keys(other).cmd(0)))


# -- reading a key back ---------------------------------------------------------------------

def test_strip_takes_off_the_runs_prefix_only():
    strip = Keys("r1").strip  # Keys.strip, not str.strip: it takes off a prefix only
    assert strip(Keys("r1").share(3, 5)) == "robot/3/share/5"
    assert strip(Keys("r1").truth) == "world/truth"
    other = Keys("r2").cmd(0)
    assert strip(other) == other  # another run's key is left whole
    assert strip("robot/1/cmd") == "robot/1/cmd"
    assert strip("swarm/r1/") == ""


def test_robot_of_reads_k_of_a_robot_key():
    keys = Keys("r1")
    for k in (0, 7, 63):
        for key in (keys.sense(k), keys.cmd(k), keys.share(k, 1), keys.map(k), keys.status(k)):
            assert keys.robot_of(key) == k, key
            assert keys.robot_of(keys.strip(key)) == k, key
    for key in (keys.truth, keys.events, keys.join, keys.alive("robot/3"), "robot/x/cmd",
                "robot/3", "robot/-1/cmd", "robot//cmd", Keys("r2").cmd(3), ""):
        assert keys.robot_of(key) is None, key
