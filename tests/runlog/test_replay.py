"""`swarm replay`: an agent re-run on its recorded inputs, and a republished run re-recorded."""

from __future__ import annotations

import subprocess
from pathlib import Path

import msgpack
import numpy as np
import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.core.messages import Cmd
from swarm.runlog.reader import RunLog, open_run
from swarm.runlog.replay import ReplayError, check_agent, first_difference
from swarm.runlog.summary import comparable, summarize
from swarm.runlog.writer import RunWriter
from swarm.runtime.transport.config import free_tcp_endpoint
from tests.conftest import ROOT, run_swarm, swarm_cmd

TICKS = 250
ROBOTS = 3


@pytest.fixture(scope="module")
def real_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("replay-run")
    return out, run_swarm(out, "--robots", str(ROBOTS), "--iterations", str(TICKS),
                          "--seed", "7")


def copy_log(log: RunLog, dst: Path, change=None, drop=None) -> None:
    """A copy of a run's raw wire channels, metadata and attachments; `change(topic, payload)`
    may return a different payload for a message, and `drop(topic, payload)` leave it out."""
    channels = log.channels()
    with RunWriter(dst) as w:
        w.start(log.metadata())
        for name in log.metadata_names():
            if name != "run":
                w.add_metadata(name, log.metadata(name))
        for name, data in log.attachments().items():
            w.attach(name, data)
        for topic, ns, payload in log.iter_raw():
            if drop is not None and drop(topic, payload):
                continue
            new = change(topic, payload) if change else None
            w.write_raw(topic, channels[topic][1], payload if new is None else new, ns)


# -- check-agent ----------------------------------------------------------------------------

@pytest.mark.net
def test_check_agent_reproduces_every_robot_bit_for_bit(real_run):
    out, _ = real_run
    log = open_run(out)
    for k in range(ROBOTS):
        result = check_agent(log, k)
        assert result.ok, result.describe()
        assert (result.first_tick, result.last_tick, result.ticks) == (0, TICKS - 1, TICKS)
        # every tick's cmd, the map snapshots, and the shares
        assert result.compared >= TICKS + TICKS // 10
    res = CliRunner().invoke(cli, ["replay", str(out / "run.mcap"), "--check-agent", "1"])
    assert res.exit_code == 0, res.output
    assert "identical" in res.output


@pytest.mark.net
def test_check_agent_finds_a_changed_sense(real_run, tmp_path):
    out, _ = real_run
    log = open_run(out)
    robot, tick = 1, 123

    def change(topic: str, payload: bytes) -> bytes | None:
        if topic != f"/zenoh/robot/{robot}/sense":
            return None
        msg = msgpack.unpackb(payload, raw=False)
        if msg["t"] != tick:
            return None
        ranges = np.frombuffer(msg["ranges"], dtype="<f4").copy()
        ranges[40:140] = 0.6  # a wall that was not there [m]
        msg["ranges"] = ranges.tobytes()
        return msgpack.packb(msg, use_bin_type=True)

    altered = tmp_path / "altered.mcap"
    copy_log(log, altered, change)
    assert check_agent(open_run(altered), 0).ok, "robot 0's own inputs are unchanged"
    result = check_agent(open_run(altered), robot)
    assert not result.ok
    div = result.divergence
    assert div is not None
    assert tick <= div.tick <= tick + 10  # at the latest, the next map snapshot differs
    assert div.topic.startswith(f"/zenoh/robot/{robot}/") and div.message in ("cmd", "map",
                                                                             "share")
    assert div.field
    res = CliRunner().invoke(cli, ["replay", str(altered), "--check-agent", str(robot)])
    assert res.exit_code == 1, res.output
    assert f"DIVERGES at tick {div.tick}, {div.message} on {div.topic}" in res.output
    assert "field" in res.output


@pytest.mark.net
def test_check_agent_misses_a_map_snapshot_except_after_the_last_cmd(real_run, tmp_path):
    """A map snapshot missing from the log is a divergence, unless the agent's process
    ended right after that tick's cmd (a kill between the two, or the end of the log)."""
    out, _ = real_run
    log = open_run(out)
    robot = 1
    topic = f"/zenoh/robot/{robot}/map"
    ticks = sorted(msgpack.unpackb(p, raw=False)["t"] for _, _, p in log.iter_raw(topic))
    middle, last = ticks[len(ticks) // 2], ticks[-1]
    for tick, ok in ((middle, False), (last, True)):
        cut = tmp_path / f"cut-{tick}.mcap"
        copy_log(log, cut, drop=lambda t, p, tick=tick: t == topic and
                 msgpack.unpackb(p, raw=False)["t"] == tick)
        result = check_agent(open_run(cut), robot)
        assert result.ok == ok, result.describe()
        if ok:
            assert any(f"tick {tick}: the cmd went out but not the map snapshot" in n
                       for n in result.notes)
        else:
            div = result.divergence
            assert div is not None and (div.tick, div.topic, div.recorded) == (
                middle, topic, "nothing")


@pytest.mark.net
def test_check_agent_refuses_what_it_cannot_check(real_run, tmp_path):
    out, _ = real_run
    log = open_run(out)
    with pytest.raises(ReplayError, match="robots 0..2"):
        check_agent(log, 7)
    late = tmp_path / "late.mcap"  # as if the recorder had missed the first ticks
    copy_log(log, late, lambda topic, p: b"\xc0" if topic.endswith("/sense") and
             msgpack.unpackb(p)["t"] < 5 else None)
    res = CliRunner().invoke(cli, ["replay", str(late), "--check-agent", "0"])
    assert res.exit_code == 2 and "cannot check robot 0" in res.output


@pytest.mark.unit
def test_first_difference_names_the_field():
    a = Cmd(t=3, robot=1, heading=0.5).encode()
    b = Cmd(t=3, robot=1, heading=0.25).encode()
    assert first_difference(a, b) == ("heading", "0.5", "0.25")
    assert first_difference(a, b"\x01")[0] == "(payload)"


# -- republish ------------------------------------------------------------------------------

def _by_topic(log: RunLog) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    for topic, _ns, payload in log.iter_raw():
        out.setdefault(topic, []).append(payload)
    return out


@pytest.mark.net
def test_republish_is_recorded_as_the_same_wire_messages(real_run, tmp_path):
    out, _ = real_run
    endpoint = free_tcp_endpoint()
    new_id = "replayed-run"
    speed = 25.0  # 25 s of log time in about 1 s
    pub = subprocess.Popen(swarm_cmd("replay", str(out / "run.mcap"), "--republish",
                                     "--speed", str(speed), "--listen", endpoint,
                                     "--run-id", new_id, "--wait-recorder", "60", "--quiet"),
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rec = None
    try:
        lines = []
        while not any(line.startswith("republishing") for line in lines):
            line = pub.stdout.readline()
            assert line, f"the republisher stopped: {pub.stderr.read()[-2000:]}"
            lines.append(line)
        assert any(endpoint in line for line in lines)
        rec = subprocess.Popen(swarm_cmd("record", "--run-id", new_id, "--connect", endpoint,
                                         "--out", str(tmp_path / "again")), cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        assert rec.wait(timeout=60) == 0, rec.stderr.read()[-2000:]
        rest, err = pub.communicate(timeout=30)
        assert pub.returncode == 0, err[-2000:]
    finally:
        for p in (pub, rec):
            if p is not None and p.poll() is None:
                p.kill()
                p.communicate()
    published = [line for line in rest.splitlines() if line.startswith("published")]
    assert published, rest
    seconds = float(published[0].split(" in ")[1].split(" s")[0])
    assert seconds >= 0.9 * (TICKS - 1) * 0.1 / speed, "paced at the recorded speed"
    original, again = open_run(out), open_run(tmp_path / "again")
    assert again.metadata()["run_id"] == new_id
    assert again.attachments()["world.toml"] == original.attachments()["world.toml"]
    a, b = _by_topic(original), _by_topic(again)
    assert sorted(a) == sorted(b)
    for topic in a:
        assert a[topic] == b[topic], f"{topic}: different messages or order"
    assert comparable(summarize(tmp_path / "again")) == comparable(summarize(out))


@pytest.mark.net
def test_check_agent_follows_a_restart_from_a_checkpoint(tmp_path):
    out = tmp_path / "restarted"
    # paced, so that the restarted agent is back before the clock reaches the end
    run_swarm(out, "--robots", "2", "--iterations", "200", "--restart", "robot-1@110",
              "--realtime", "1.5")
    log = open_run(out)
    result = check_agent(log, 1)
    assert result.ok, result.describe()
    assert any("restarted from its checkpoint" in n for n in result.notes), result.notes
    assert result.last_tick == 199
    assert check_agent(log, 0).ok
