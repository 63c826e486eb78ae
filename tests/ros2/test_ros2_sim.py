"""`swarm run --ros2-sim`: the world as a ROS 2 simulator, the agents as ROS 2 robots' agents,
every robot driven only through rmw_zenoh topics; the synchronous mode repeats."""

from __future__ import annotations

import pytest

from swarm.core.messages import Share, Truth
from swarm.runlog.reader import open_run
from tests.conftest import run_swarm

pytestmark = pytest.mark.net

ARGS = ("--ros2-sim", "--robots", "3", "--iterations", "400", "--seed", "1")


def pairs_met(run_dir, since: int) -> set[tuple[int, int]]:
    """Pairs in radio range at some tick from `since` on (the world's truth)."""
    met = set()
    for _, _, payload in open_run(run_dir / "run.mcap").iter_raw("/zenoh/world/truth"):
        truth = Truth.decode(payload)
        if truth.t >= since:
            met |= {tuple(sorted(link)) for link in truth.links}
    return met


def shares(run_dir) -> dict[tuple[int, int], list[int]]:
    """(sender, receiver) -> the ticks of its shares in the log."""
    log = open_run(run_dir / "run.mcap")
    out: dict[tuple[int, int], list[int]] = {}
    for topic, _, payload in log.iter_raw([t for t in log.topics() if "/share/" in t]):
        share = Share.decode(payload, sender=int(topic.split("/")[3]))
        out.setdefault((share.sender, share.to), []).append(share.t)
    return out


def test_synchronous_ros2_sim_maps_merges_and_repeats(tmp_path) -> None:
    first = run_swarm(tmp_path / "a", *ARGS, timeout=600)
    robots = first["robots"]
    assert len(robots) == 3
    assert all(r["map_accuracy"] >= 0.95 for r in robots.values()), robots
    itbegin = first["config"]["itbegin_threshold"]
    met = pairs_met(tmp_path / "a", itbegin)
    assert met, "no two robots ever met: the test proves nothing about merges"
    sent = shares(tmp_path / "a")
    for i, j in met:
        # each end shared with the other at least once, and each merged
        assert sent.get((i, j)) and sent.get((j, i)), (i, j, sorted(sent))
    peers = {k: {p for pair in met if int(k) in pair for p in pair} - {int(k)} for k in robots}
    assert all(robots[k]["integrations"] >= len(peers[k]) for k in robots), robots
    assert first["rejected_messages"]["total"] == 0, first["rejected_messages"]
    second = run_swarm(tmp_path / "b", *ARGS, timeout=600)
    assert {k: r["map_digest"] for k, r in robots.items()} == \
        {k: r["map_digest"] for k, r in second["robots"].items()}
