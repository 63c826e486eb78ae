"""`swarm inspect`, `swarm replay --render` and `swarm log recover` on real and broken logs."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from PIL import Image

from swarm.cli import cli
from swarm.core.messages import Truth
from swarm.runlog.inspection import LOG_KEY
from swarm.runlog.reader import BrokenLogError, open_run
from swarm.runlog.summary import comparable
from swarm.runlog.writer import RunWriter
from tests.conftest import ROOT, run_swarm, swarm_cmd

TICKS = 250


@pytest.fixture(scope="module")
def real_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("inspect-run")
    return out, run_swarm(out, "--robots", "3", "--iterations", str(TICKS), "--seed", "5")


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


# -- inspect ----------------------------------------------------------------------------

@pytest.mark.net
def test_inspect_json_equals_summary_and_lists_topics(real_run):
    out, summary = real_run
    res = invoke("inspect", "--json", str(out / "run.mcap"))
    assert res.exit_code == 0, res.output
    report = json.loads(res.output)
    details = report.pop(LOG_KEY)
    assert comparable(report) == comparable(summary)
    log = open_run(out)
    assert {t: v["messages"] for t, v in details["topics"].items()} == log.topics()
    assert details["topics"]["/zenoh/robot/0/sense"]["messages"] == TICKS, \
        "every tick's sense is in the log, from tick 0 on"
    assert details["topics"]["/zenoh/robot/0/sense"]["schema"] == "swarm.Sense"
    assert details["world"]["name"] == "rooms1" and details["world"]["sectors"] == [6, 4]
    assert details["events"]["by_kind"].get("end") == 1
    assert details["events"]["by_kind"].get("start") == 1, "the run's start is recorded"
    assert report["iterations"] == TICKS


@pytest.mark.net
def test_inspect_text_says_what_the_run_was(real_run):
    out, summary = real_run
    res = invoke("inspect", str(out))
    assert res.exit_code == 0, res.output
    text = res.output
    for needle in (summary["run_id"], "rooms1: 30 x 20 m", f"ticks     {TICKS} of {TICKS}",
                   "/zenoh/robot/2/cmd", "foxglove.Grid", "events", "explored", "SE = "):
        assert needle in text, needle


# -- render -----------------------------------------------------------------------------

@pytest.mark.net
def test_render_writes_world_and_map_pictures_and_a_gif(real_run, tmp_path):
    out, _ = real_run
    pics = tmp_path / "pics"
    res = invoke("replay", str(out / "run.mcap"), "--render", str(pics), "--at", "60,200",
                 "--robots", "0,2", "--quiet")
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in pics.iterdir())
    assert names == sorted(["run.gif"] + [f"{kind}_t{t:05d}.png" for t in (60, 200)
                                          for kind in ("world", "robot0", "robot2")])
    for name in names:
        with Image.open(pics / name) as im:
            assert im.width > 300 and im.height > 200
    with Image.open(pics / "run.gif") as gif:
        assert gif.n_frames >= TICKS // 10
    early = (pics / "world_t00060.png").read_bytes()
    assert early != (pics / "world_t00200.png").read_bytes()
    assert (pics / "robot0_t00060.png").read_bytes() != (pics / "robot0_t00200.png").read_bytes()


@pytest.mark.net
def test_render_refuses_a_tick_outside_the_log(real_run, tmp_path):
    out, _ = real_run
    res = invoke("replay", str(out), "--render", str(tmp_path / "x"), "--at", "99999")
    assert res.exit_code == 2 and "covers ticks 0.." in res.output


# -- broken files -------------------------------------------------------------------------

def _small_log(path: Path, n: int = 300) -> None:
    with RunWriter(path, flush_interval_s=0.0) as w:
        w.start({"world": "rooms1", "robots": 1, "dt": 0.1, "run_id": "small"})
        for t in range(n):
            w.write_raw("/zenoh/world/truth", "swarm.Truth",
                        Truth(t=t, robots=(), starts=(), links=()).encode(), t * 100_000_000)
            if t % 10 == 0:
                w.flush()


@pytest.mark.unit
def test_broken_file_is_refused_with_exit_2_and_a_recover_hint(tmp_path):
    good = tmp_path / "good.mcap"
    _small_log(good)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    for args in (("inspect", str(broken)), ("inspect", "--json", str(broken)),
                 ("replay", str(broken), "--check-agent", "0"),
                 ("replay", str(broken), "--render", str(tmp_path / "r"))):
        res = CliRunner().invoke(cli, list(args))
        assert res.exit_code == 2, (args, res.output)
        assert "swarm log recover" in res.output and "truncated" in res.output


@pytest.mark.unit
def test_log_recover_keeps_every_complete_message_and_says_where_it_stopped(tmp_path):
    good = tmp_path / "good.mcap"
    _small_log(good)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(good.read_bytes()[: good.stat().st_size * 2 // 3])
    fixed = tmp_path / "fixed.mcap"
    res = invoke("log", "recover", str(broken), "-o", str(fixed))
    assert res.exit_code == 0, res.output
    complete = _complete_messages(broken)
    assert 50 < len(complete) < 300
    assert f"kept {len(complete)} messages" in res.output and "stopped:" in res.output
    assert f"(tick {complete[-1][1] // 100_000_000})" in res.output
    assert _messages(fixed) == complete
    not_mcap = tmp_path / "junk.mcap"
    not_mcap.write_bytes(b"hello")
    res = CliRunner().invoke(cli, ["log", "recover", str(not_mcap), "-o", str(fixed)])
    assert res.exit_code == 2 and "not an MCAP file" in res.output


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, bytes(m.data))
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def _complete_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """Every message a streaming reader gets out of a truncated file before the break."""
    out = []
    with open(path, "rb") as f:
        try:
            for _, c, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                out.append((c.topic, m.log_time, bytes(m.data)))
        except EndOfFile:
            pass
        except Exception:  # a record cut in half reads as garbage: the break
            pass
    return out


# -- a recorder killed for real -----------------------------------------------------------

@pytest.mark.net
def test_recover_after_sigkill_keeps_everything_up_to_the_last_flush(tmp_path):
    out = tmp_path / "run"
    chunk = 1024 * 1024  # the recorder's chunk size [bytes]
    # paced at 5 ticks/s (~160 kB/s of log): a recorder that only wrote full chunks would
    # put nothing of the run on disk until the log passed a chunk
    proc = subprocess.Popen(swarm_cmd("run", "--robots", "3", "--iterations", "100000",
                                      "--realtime", "0.5", "--out", str(out), "--quiet"),
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    log, snap = out / "run.mcap", tmp_path / "snap.mcap"
    try:
        deadline = time.monotonic() + 120  # ends a hung test only
        while not (out / "processes.json").exists():
            assert time.monotonic() < deadline and proc.poll() is None, "the run did not start"
            time.sleep(0.1)
        procs = json.loads((out / "processes.json").read_text())
        # three flushes, each with ticks the last did not have, all inside the first chunk
        size, ticks = -1, [-1]
        while len(ticks) < 4:
            assert time.monotonic() < deadline and proc.poll() is None, "the run does not tick"
            if log.stat().st_size == size:
                time.sleep(0.1)
                continue
            size = log.stat().st_size
            shutil.copy(log, snap)
            got = [Truth.decode(p).t for t, _, p in _complete_messages(snap)
                   if t == "/zenoh/world/truth"]
            assert size < chunk, f"a full chunk before three flushes of ticks: {ticks}"
            if got and got[-1] > ticks[-1]:
                ticks.append(got[-1])
        os.kill(procs["children"]["recorder"], signal.SIGKILL)
        shutil.copy(log, tmp_path / "broken.mcap")
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    broken, fixed = tmp_path / "broken.mcap", tmp_path / "fixed.mcap"
    with pytest.raises(BrokenLogError, match="truncated"):
        open_run(broken)
    res = invoke("log", "recover", str(broken), "-o", str(fixed))
    assert res.exit_code == 0, res.output
    complete = _complete_messages(broken)
    assert f"kept {len(complete)} messages" in res.output
    assert _messages(fixed) == complete, "every complete message, and nothing else"
    truth = [Truth.decode(p).t for t, _, p in complete if t == "/zenoh/world/truth"]
    assert truth[0] == 0 and truth == sorted(truth)
    # what was flushed before the kill is kept: at least the last flush the test saw
    assert truth[-1] >= ticks[-1], f"kept ticks up to {truth[-1]}, flushed {ticks}"
    assert open_run(fixed).metadata()["robots"] == 3
    assert b"walls" in open_run(fixed).attachments()["world.toml"]
