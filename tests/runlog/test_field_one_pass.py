"""The field metrics fed in the summary's one pass over a log give the figures a pass of
their own over the truths, then one over the senses and status counters, gives."""

from __future__ import annotations

import json

import pytest

from swarm.core.coverage import Coverage, explorable
from swarm.core.errors import MessageError
from swarm.core.keys import Topics
from swarm.core.maps import beam_angles
from swarm.core.messages import Sense, Status, Truth
from swarm.core.world import rasterise
from swarm.runlog.field_metrics import figures
from swarm.runlog.reader import open_run
from swarm.runlog.summary import load, run_header, summarize

pytestmark = pytest.mark.net


def two_passes(path) -> dict:
    """The field metrics as a reading of its own: every truth first, then the senses."""
    log = open_run(path)
    _run, s, world = run_header(log)
    truth = rasterise(world, s.cell_size)
    cov = Coverage(truth, explorable(world, truth), beam_angles(s), s.laser_range, s.robots)
    poses: dict[int, dict[int, tuple[float, float, float]]] = {}
    tracks: dict[int, list[tuple[float, float]]] = {}
    for _t, _ns, payload in log.iter_raw(topics=[Topics.WORLD_TRUTH]):
        msg = Truth.decode(payload)
        if msg.t not in poses:
            poses[msg.t] = {r.robot: (r.x, r.y, r.theta) for r in msg.robots}
            for r in msg.robots:
                tracks.setdefault(r.robot, []).append((r.x, r.y))
    seen, sent = set(), {}
    for topic, _ns, payload in log.iter_raw(topics=[t for t in log.topics() if
                                                     t.endswith(("/sense", "/status"))]):
        try:
            if topic.endswith("/status"):
                st = Status.decode(payload, sender=Topics.sender_of(topic))
                sent[st.robot] = int(dict(st.counters)["bytes_sent"])
                continue
            t, k, _pose, ranges = Sense.decode_scan(payload)
        except MessageError:
            continue
        if (t, k) not in seen and k in poses.get(t, {}):
            seen.add((t, k))
            cov.add(k, t, poses[t][k], ranges)
    return figures(cov, max(poses) + 1, tracks, sent, s.dt)


def test_the_summary_gives_the_field_metrics_of_their_own_two_passes(swarm_run):
    out, written = swarm_run("--robots", "3", "--iterations", "300", "--seed", "0")
    ref = json.loads(json.dumps(two_passes(out)))
    assert written["field"] == ref  # what `swarm run` wrote, through JSON
    assert summarize(out)["field"] == two_passes(out)  # bit for bit, before JSON
    assert 0 < ref["team_coverage"] < 1 and ref["bytes_sent_per_robot"] > 0
    assert set(ref["coverage"]) == {"0", "1", "2"}
    # and without them the pass computes none
    assert load(open_run(out), field_figures=False).field_figures is None
