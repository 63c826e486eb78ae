"""A planned router kill and restart, carried out on the world's clock: real `swarm run`
processes (3 robots, 200 ticks), a real router killed and started again."""

from __future__ import annotations

import json
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from swarm.core.keys import Topics
from swarm.core.messages import Truth
from swarm.runlog.reader import open_run
from swarm.runlog.summary import comparable
from swarm.runtime.launcher import FAULT_MISSED_EXIT
from swarm.runtime.transport.config import free_tcp_endpoint
from tests.conftest import ROOT, run_swarm, swarm_cmd

RUN = ("--robots", "3", "--iterations", "200", "--seed", "4")
ROUTER_FAULT = ("--kill", "router@60", "--restart", "router@70")


def truth_ticks(out: Path) -> set[int]:
    return {Truth.decode(p).t for _, _, p in open_run(out).iter_raw(topics=[Topics.WORLD_TRUTH])}


def without_router_faults(summary: dict) -> dict:
    """The summary's comparable part, less the world's events of the router's faults."""
    out = comparable(summary)
    out["faults"]["events"] = [e for e in out["faults"]["events"] if e[1:] != ["fault", "world", -1]]
    return out


@pytest.mark.net
def test_a_router_killed_and_restarted_at_its_ticks_costs_the_run_nothing(tmp_path):
    runs = [run_swarm(tmp_path / name, *RUN, *ROUTER_FAULT, timeout=300) for name in "ab"]
    for summary in runs:
        done = [(r["action"], r["target"], r["tick"], r.get("clock")) for r in
                summary["faults"]["injected"]]
        assert done == [("kill", "router", 60, True), ("restart", "router", 70, True)]
        # the world held its clock for each at the tick asked, and logged both there
        assert [(h[0], h[1], h[2]) for h in summary["faults"]["fault_holds"]] == \
            [(60, "kill", -1), (70, "restart", -1)]
        assert [60, "fault", "world", -1] in summary["faults"]["events"]
        assert [70, "fault", "world", -1] in summary["faults"]["events"]
        assert summary["iterations"] == 200
        assert all(r["alive"] for r in summary["robots"].values())
        assert all(r["map_digest"] for r in summary["robots"].values())
    assert truth_ticks(tmp_path / "a") == set(range(200))  # the log missed no tick
    # the peers' direct links carry the run while the router is down: the same seed and
    # plan give the same run, and the same as with no fault at all
    assert comparable(runs[0]) == comparable(runs[1])
    clean = run_swarm(tmp_path / "clean", *RUN, timeout=300)
    assert without_router_faults(runs[0]) == comparable(clean)
    router_log = (tmp_path / "a" / "logs" / "router.log").read_text()
    assert "SIGKILL router at tick 60" in router_log and "restart router at tick 70" in router_log


def _hold_port_once_killed(endpoint: str, log: Path, stop: threading.Event,
                           held: list[socket.socket]) -> None:
    """Listen on the router's port as soon as its log says it was killed, so that its
    restart cannot listen there."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    while not stop.is_set():
        if log.exists() and "SIGKILL router" in log.read_text(errors="replace"):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, int(port)))
            s.listen()
            held.append(s)
            return
        time.sleep(0.002)


@pytest.mark.net
def test_a_planned_restart_that_fails_is_reported_and_exits_non_zero(tmp_path):
    out = tmp_path / "run"
    endpoint = free_tcp_endpoint()
    stop, held = threading.Event(), []
    watch = threading.Thread(target=_hold_port_once_killed,
                             args=(endpoint, out / "logs" / "router.log", stop, held))
    watch.start()
    try:
        # paced at real time: the 12 s between kill and restart leave the watcher, which
        # polls every 2 ms, room to take the port however loaded the machine, and the 10 s
        # after it leave the restarted router time to fail while the recorder still logs
        proc = subprocess.run(swarm_cmd("run", "--out", str(out), "--quiet", "--robots", "3",
                                        "--iterations", "260", "--seed", "4", "--listen",
                                        endpoint, "--kill", "router@40", "--restart",
                                        "router@160", "--realtime", "1"),
                              capture_output=True, text=True, timeout=300, cwd=ROOT)
    finally:
        stop.set()
        watch.join()
        for s in held:
            s.close()
    assert held, "the router was never killed"
    assert proc.returncode == FAULT_MISSED_EXIT, proc.stderr[-3000:]
    assert "planned but never carried out: --restart router@160" in proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [(r["action"], r["tick"]) for r in summary["faults"]["injected"]] == [("kill", 40)]
    assert [160, "fault-failed", "launcher", -1] in summary["faults"]["events"]
    assert summary["iterations"] == 260  # the run itself went on without its router


@pytest.mark.unit
@pytest.mark.parametrize("args, needle", [
    (("--robots", "33", "--kill", "router@5"), "--kill router@5: past 32 robots"),
    (("--robots", "40", "--restart", "router@5"), "--restart router@5: past 32 robots"),
])
def test_a_router_fault_the_clock_cannot_carry_out_is_refused_before_anything_starts(
        tmp_path, args, needle):
    out = tmp_path / "run"
    proc = subprocess.run(swarm_cmd("run", "--out", str(out), "--iterations", "10", *args),
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert needle in proc.stderr and "no agent reaches the world" in proc.stderr
    assert not out.exists()  # refused before any process started
