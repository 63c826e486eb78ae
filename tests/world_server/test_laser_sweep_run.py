"""The laser's sweep in real runs: an iteration of 0.1 s takes one scan and makes the
pinned maps, and one of 5.4 s puts every scan along the held command into the maps."""

from __future__ import annotations

import msgspec
import pytest

from swarm.core.keys import Topics
from swarm.core.messages import Sense
from swarm.core.robot import RobotBrain
from swarm.runlog.reader import open_run
from swarm.runlog.summary import run_header

pytestmark = pytest.mark.net

# `swarm run --robots 3 --iterations 200 --seed 0`: the pinned map digests of a run of one
# scan per iteration (x86-64; docs/design.md on the same inputs)
DIGESTS = {"0": "ac5fde2a1d4de0121e186e981a2337009967ba225e65ea8ae470ef04202367b3",
           "1": "7cfeb5f051e9b82b7a04a08b7b08a7ae57e9bd1dfa919cc727fc32bf85804be0",
           "2": "ceb8addf871f7f08bffd0ee36346f096ab73e063519d8680c9975b538f81f5af"}


def test_an_iteration_of_one_scan_matches_the_pinned_digests(swarm_run):
    out, summary = swarm_run("--robots", "3", "--iterations", "200", "--seed", "0")
    assert {k: r["map_digest"] for k, r in summary["robots"].items()} == DIGESTS
    log = open_run(out)
    senses = [p for _t, _ns, p in log.iter_raw(topics=[Topics.robot_prefix(0) + "sense"])]
    assert len(senses) == 200 and all(b"sweep" not in p for p in senses)


def _replayed(out, k: int, *, sweep: bool) -> str:
    """The digest of robot k's map fed its logged senses (with or without their sweeps)."""
    log = open_run(out)
    _run, s, _world = run_header(log)
    brain = RobotBrain(k, s)
    for _t, _ns, payload in log.iter_raw(topics=[Topics.robot_prefix(k) + "sense"]):
        sense = Sense.decode(payload)
        if not sweep:
            sense = msgspec.structs.replace(sense, sweep=msgspec.UNSET)
        brain.on_sense(sense)
        brain.on_shares([])
    return brain.map.digest()


def test_an_iteration_of_5_4_s_maps_every_scan_along_the_command(swarm_run):
    out, summary = swarm_run("--robots", "3", "--iterations", "30", "--seed", "1",
                             "--set", "dt=5.4", "--no-integration")
    log = open_run(out)
    for k in range(3):
        sweeps = [len(Sense.decode(p).swept()) for _t, _ns, p in
                  log.iter_raw(topics=[Topics.robot_prefix(k) + "sense"])]
        assert sweeps == [0] + [53] * 29, k  # 54 scans an iteration: the sense's and 53
    for k in ("0", "2"):
        logged = summary["robots"][k]["map_digest"]
        assert _replayed(out, int(k), sweep=True) == logged
        assert _replayed(out, int(k), sweep=False) != logged
