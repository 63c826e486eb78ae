"""Faults and hostile input in real multi-process runs: kill, restart, freeze, fuzz, chaos."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from swarm.core.keys import Topics
from swarm.core.messages import MapSnapshot
from swarm.core.robot import RobotBrain
from swarm.core.snapshot import TileMap, decode_tiles
from swarm.runlog.reader import open_run, segment_paths
from swarm.runlog.summary import comparable
from swarm.runtime.transport.config import free_tcp_endpoint
from tests.conftest import ROOT, run_swarm, swarm_cmd

pytestmark = pytest.mark.net

RUN = ("--world", "rooms1", "--robots", "3", "--iterations", "260", "--seed", "11")


def readable(out: Path) -> int:
    n = 0
    for seg in segment_paths(out):
        with open(seg, "rb") as f:
            n += sum(1 for _ in make_reader(f).iter_messages())
    return n


def kinds(summary: dict) -> list[str]:
    return [e[1] for e in summary["faults"]["events"]]


def final_map(out: Path, robot: int, settings) -> TileMap:
    tm = TileMap(settings.tile_cells, settings.cell_size, settings.rho)
    for _topic, _ns, payload in open_run(out).iter_raw(topics=[Topics.robot_map(robot)]):
        m = MapSnapshot.decode(payload)
        tm.apply(decode_tiles(m.tiles, settings.tile_cells, 1 << 30), m.keyframe, m.map_time)
    return tm


def cells(arr: np.ndarray, corner, cell: float, mask: np.ndarray) -> set[tuple[int, int]]:
    iy, ix = np.nonzero(mask)
    ox, oy = int(round(corner[0] / cell)), int(round(corner[1] / cell))
    return set(zip((ix + ox).tolist(), (iy + oy).tolist(), strict=True))


def test_agent_killed_and_restarted_resumes_from_its_checkpoint(tmp_path):
    out = tmp_path / "run"
    # killed at 170, 20 ticks after its checkpoint of tick 149; the clock holds tick 190
    # until the restarted agent has joined
    summary = run_swarm(out, *RUN, "--kill", "robot-1@170", "--restart", "robot-1@190")
    assert summary["iterations"] == 260
    r1 = summary["robots"]["1"]
    assert r1["deaths"] == 1 and r1["restarts"] == 1 and r1["alive"]
    assert summary["faults"]["sensing_lost_ticks"]["1"] > 0
    assert {"fault", "death", "restart"} <= set(kinds(summary))
    assert readable(out) > 1000
    # everything robot 1 had mapped and merged before the kill is in its final map
    archived = sorted((out / "checkpoints").glob("*robot-1.ckpt.resumed-*"))
    assert archived, "the agent resumed from a checkpoint"
    before = RobotBrain.restore(archived[-1].read_bytes())
    # checkpoints every `checkpoint_every` ticks, staggered by robot id: the last one
    # written before the kill (tick 170)
    every = before.settings.checkpoint_every
    last = max(t for t in range(170 - 5) if (t + 1) % every == 0)
    assert before.last_tick >= last and before.counters.integrations > 0
    final = final_map(out, 1, before.settings)
    c = before.settings.cell_size
    for layer in ("trace", "occupancy"):
        arr0, corner0 = before.map.layer(layer).dense()
        arr1, corner1 = final.dense(layer)
        known0 = cells(arr0, corner0, c, arr0 != 0)
        known1 = cells(arr1, corner1, c, arr1 != 0)
        assert known0 and known0 <= known1, f"{layer}: cells known before the kill were lost"


def test_world_killed_and_restarted_resumes_the_clock(tmp_path):
    out = tmp_path / "run"
    summary = run_swarm(out, *RUN, "--kill", "world@120", "--restart", "world@125")
    assert summary["iterations"] == 260
    assert "resume" in kinds(summary)
    assert all(r["alive"] and r["deaths"] == 0 for r in summary["robots"].values())
    import pickle

    from swarm.core.messages import Truth
    from swarm.runtime.atomic import SlotFile

    (ckpt,) = (out / "checkpoints").glob("*-world.ckpt")
    assert Truth.decode(pickle.loads(SlotFile.read(ckpt))["truth"]).t == 259
    # the restart rule (docs/design.md, checkpoints): at least once, identical repeats. A
    # world resumed from its checkpoint of tick R puts the truth of R-1 again and redoes
    # R, whichever of them the killed world had got out: only those two may repeat, each
    # bit for bit, and no tick is missing
    resumed_at = next(e[0] for e in summary["faults"]["events"] if e[1] == "resume")
    assert resumed_at == 120  # the clock itself asked for the kill, before tick 120's senses
    logged: dict[int, list[bytes]] = {}
    for t, payload in _truths(out):
        logged.setdefault(t, []).append(payload)
    assert sorted(logged) == list(range(260))
    repeats = {t for t, got in logged.items() if len(got) > 1}
    assert repeats <= {resumed_at - 1, resumed_at}, (sorted(repeats), resumed_at)
    assert all(len(set(logged[t])) == 1 for t in repeats), "a repeated truth differs"
    # the summary counts each tick once: its per-robot collisions are those of one truth
    # per tick
    once = {t: Truth.decode(got[0]) for t, got in logged.items()}
    for k, r in summary["robots"].items():
        hits = sum(1 for tr in once.values() for x in tr.robots if x.robot == int(k) and x.collided)
        assert r["collisions"] == hits, k


def _truths(out: Path) -> list[tuple[int, bytes]]:
    from swarm.core.messages import Truth
    return [(Truth.decode(p).t, bytes(p))
            for _, _, p in open_run(out).iter_raw(topics=[Topics.WORLD_TRUTH])]


def _truth_ticks(out: Path) -> list[int]:
    return [t for t, _ in _truths(out)]


def _wait_listening(endpoint: str, run: subprocess.Popen, deadline: float = 120.0) -> None:
    """Until `swarm run`'s router accepts connections on `endpoint` (tcp/host:port)."""
    import socket

    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    end = time.monotonic() + deadline
    while True:
        assert run.poll() is None, "swarm run ended before its router listened"
        assert time.monotonic() < end, f"nothing listens on {endpoint}"
        try:
            with socket.create_connection((host, int(port)), timeout=1.0):
                return
        except OSError:
            time.sleep(0.05)


def test_recorder_killed_and_restarted_writes_a_second_segment(tmp_path):
    out = tmp_path / "run"
    summary = run_swarm(out, *RUN, "--kill", "recorder@100", "--restart", "recorder@101")
    segments = segment_paths(out / "run.mcap")
    assert [p.name for p in segments] == ["run.mcap", "run.1.mcap"]
    assert readable(out) > 1000  # both segments open with the plain mcap reader
    assert summary["iterations"] == 260
    # the clock kills the recorder at its tick and holds until the restarted one listens:
    # from then on every tick is in the log, and so is the kill (what the killed one had
    # not flushed, up to a second of the run, is lost with it)
    ticks = set(_truth_ticks(out))
    assert 0 in ticks and set(range(100, 260)) <= ticks
    # the kill and the restart, logged by the launcher once the recorder is back
    faults = [e for e in summary["faults"]["events"] if e[1] == "fault"]
    assert faults == [[100, "fault", "launcher", -1]] * 2, summary["faults"]["events"]
    assert any(i["target"] == "recorder" and i["action"] == "kill" and i["tick"] == 100
               for i in summary["faults"]["injected"])
    assert all(r["map_digest"] for r in summary["robots"].values())


def test_router_killed_and_restarted_the_run_goes_on(tmp_path):
    out = tmp_path / "run"
    summary = run_swarm(out, *RUN, "--kill", "router@100", "--restart", "router@101",
                        timeout=300)
    assert summary["iterations"] == 260
    assert all(r["alive"] for r in summary["robots"].values())


def test_frozen_agent_is_silent_from_t1_and_answers_again_from_t2(tmp_path):
    out = tmp_path / "run"
    summary = run_swarm(out, *RUN, "--freeze", "robot-2@100:130", "--set", "tick_timeout=3",
                        timeout=300)
    assert summary["iterations"] == 260
    assert summary["robots"]["2"]["alive"]
    lost = summary["faults"]["sensing_lost_ticks"]
    # tick 100 is the first share tick: no peer waits for the frozen robot's share
    assert all(n == 0 for k, n in lost.items() if k != "2"), lost
    # the clock freezes it at 100 and thaws it at 130 (no liveliness, no timeout)
    assert [100, "freeze", "world", 2] in summary["faults"]["events"]
    assert [130, "thaw", "world", 2] in summary["faults"]["events"]
    assert lost["2"] == 30


def test_fuzzed_run_equals_the_clean_run(tmp_path):
    # Both paced at 3x real time (260 ticks: 8.7 s), so the fuzzer overlaps the run on any
    # machine; pacing changes when ticks happen, never what they compute.
    paced = (*RUN, "--realtime", "3")
    clean = run_swarm(tmp_path / "clean", *paced)
    endpoint = free_tcp_endpoint()
    run = subprocess.Popen(swarm_cmd("run", *paced, "--out", str(tmp_path / "fuzzed"), "--quiet",
                                     "--listen", endpoint, "--run-id", "fuzzed"),
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_listening(endpoint, run)
        fuzz = subprocess.run(swarm_cmd("fuzz", "--connect", endpoint, "--run-id", "fuzzed",
                                        "--robots", "3", "--duration", "8", "--rate", "300"),
                              cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert fuzz.returncode == 0, fuzz.stderr[-2000:]
        _, err = run.communicate(timeout=240)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 0, err.decode()[-3000:]
    fuzzed = json.loads((tmp_path / "fuzzed" / "summary.json").read_text())
    a, b = comparable(clean), comparable(fuzzed)
    rejected = b.pop("rejected_messages")
    a.pop("rejected_messages")
    assert a == b, "hostile messages changed the run"
    # the fuzz reached the run: every kind of hostile message was refused (how many got
    # through the router before the run ended depends on the machine's load)
    assert rejected["total"] > 0, fuzz.stdout
    assert {"msgpack", "sender", "shape", "version"} <= set(rejected["by_reason"])
    assert {"stale", "future"} & set(rejected["by_reason"])
    assert {"oversized"} & set(rejected["by_reason"])


def test_chaos_soak_the_run_completes(tmp_path):
    endpoint = free_tcp_endpoint()
    out = tmp_path / "soak"
    # Paced at 2x real time, so the 400 ticks last 20 s however fast the machine: chaos
    # (seed 3) kills at about 0.1, 4.9 and 7.1 s of its run, all inside the run.
    run = subprocess.Popen(swarm_cmd("run", "--robots", "5", "--iterations", "400", "--seed", "2",
                                     "--out", str(out), "--quiet", "--listen", endpoint,
                                     "--run-id", "soak", "--realtime", "2"),
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_listening(endpoint, run)
        chaos = subprocess.run(swarm_cmd("chaos", "--connect", endpoint, "--run-id", "soak",
                                         "--kill-rate", "0.5", "--seed", "3", "--duration", "60",
                                         "--log-dir", str(out / "logs")),
                               cwd=ROOT, capture_output=True, text=True, timeout=240)
        assert chaos.returncode == 0, chaos.stderr[-2000:]
        _, err = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 0, err.decode()[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == 400
    deaths = sum(r["deaths"] for r in summary["robots"].values())
    assert deaths >= 1, chaos.stdout
    assert readable(out) > 1000


def test_a_restarted_frontier_robot_resumes_its_goal_path_and_counts(tmp_path):
    """--strategy frontier through real processes: the checkpoint the restarted agent
    resumes from holds the goal and path, and its plan count goes on from there."""
    out = tmp_path / "run"
    summary = run_swarm(out, "--world", "rooms1", "--robots", "2", "--iterations", "220",
                        "--seed", "5", "--strategy", "frontier", "--no-views",
                        "--kill", "robot-1@190", "--restart", "robot-1@200")
    r1 = summary["robots"]["1"]
    assert r1["deaths"] == 1 and r1["restarts"] == 1 and r1["alive"]
    (resumed,) = (out / "checkpoints").glob("*robot-1.ckpt.resumed-*")
    before = RobotBrain.restore(resumed.read_bytes())
    st = before.strategy
    from swarm.core.frontier import FrontierStrategy

    assert isinstance(st, FrontierStrategy) and before.last_tick >= 140
    assert st.planned_at is not None and (st.fallback or st.path is not None)
    # a strategy started afresh would count only the plans of the last 20 ticks
    assert r1["strategy"]["plans"] > st.stats["plans"] >= 5
