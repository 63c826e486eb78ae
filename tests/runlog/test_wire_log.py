"""A log recorded by an earlier build still reads: every wire message decodes, encodes back
to the same bytes, and every agent replays on it bit for bit.

`tests/data/wire-v2.mcap` is `swarm run --robots 3 --iterations 160 --seed 0 --no-views
--no-checkpoints --set log_every=40 --set snapshot_layers=trace`, recorded with the
hand-written decoders of protocol 2 (shares at ticks 100 and 151).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.core.messages import MESSAGE_TYPES, PROTOCOL_VERSION, Sense, decode_any
from swarm.runlog.reader import open_run
from swarm.runlog.replay import check_agent

pytestmark = pytest.mark.unit

LOG = Path(__file__).resolve().parents[1] / "data" / "wire-v2.mcap"
ROBOTS = 3
TICKS = 160


def test_every_logged_message_decodes_and_encodes_back_to_its_bytes():
    seen: Counter[str] = Counter()
    for topic, _, payload in open_run(LOG).iter_raw():
        msg = decode_any(payload)
        assert type(msg).decode(payload, sender=msg.origin()) == msg, topic
        assert msg.encode() == payload, topic  # the same maps, keys in the same order
        if isinstance(msg, Sense):
            t, robot, pose, ranges = Sense.decode_scan(payload)
            assert (t, robot, pose) == (msg.t, msg.robot, msg.pose)
            assert ranges.tobytes() == msg.ranges.tobytes()
        seen[msg.TYPE] += 1
    assert seen == {"sense": ROBOTS * TICKS, "cmd": ROBOTS * TICKS, "truth": TICKS, "map": 14,
                    "status": 14, "share": 12, "event": 3, "run-info": 1}
    assert set(seen) <= set(MESSAGE_TYPES) and PROTOCOL_VERSION == 2


@pytest.mark.parametrize("robot", range(ROBOTS))
def test_every_agent_replays_bit_for_bit(robot):
    result = check_agent(open_run(LOG), robot)
    assert result.ok, result.describe()
    assert (result.first_tick, result.last_tick, result.ticks) == (0, TICKS - 1, TICKS)
    assert result.compared >= TICKS + 4  # every cmd, the snapshots and the shares


def test_replay_check_agent_command_passes():
    res = CliRunner().invoke(cli, ["replay", str(LOG), "--check-agent", "1", "--quiet"])
    assert res.exit_code == 0, res.output
    assert "identical" in res.output
