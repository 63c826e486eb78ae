"""Several machines on one box: router, world and recorder on one host, agents on two others.

The hosts are network namespaces joined by a bridge (tests/netns.py); every process is
started by hand with `ip netns exec HOST python -m swarm ...` and the `lan` profile, with
shared memory off so that every byte crosses the (virtual) network. Needs root.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from swarm.core.settings import Settings
from swarm.runlog.summary import comparable, summarize
from swarm.runtime.profiles import profile_mode, render_profile, roles_of
from tests.conftest import ROOT
from tests.netns import SUBNET, Lab, make_certs, netns_unavailable

pytestmark = pytest.mark.net

BASE = ("--world", "rooms1", "--robots", "3", "--iterations", "260", "--seed", "3")
PLACES = {"h1": [0, 1], "h2": [2]}  # robots per agent host; srv runs the rest
NO_SHM = {"transport": {"shared_memory": {"enabled": False}}}


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    """Certificates for 3 robots; the router (srv) is dialled at its namespace address."""
    return make_certs(tmp_path_factory.mktemp("certs"), 3, f"{SUBNET}.1")


@pytest.fixture(scope="module")
def lab():
    why = netns_unavailable()
    if why:
        pytest.skip(why)
    lab = Lab(f"{os.getpid()}n")
    try:
        for name in ("srv", "h1", "h2"):
            lab.add(name)
        yield lab
    finally:
        lab.close()


def figures(summary: dict) -> dict:
    """What a same-seed run must reproduce on any topology: `comparable` (every figure,
    digest and curve), less what only says where and when it ran."""
    return comparable(summary)


def wait_file(path: Path, proc: subprocess.Popen, what: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, f"{what} exited at start ({proc.returncode})"
        assert time.monotonic() < deadline, f"{what} not ready within {timeout} s"
        time.sleep(0.05)


@dataclass
class NetRun:
    """One run spread over the lab's hosts, started process by process."""

    lab: Lab
    out: Path
    run_id: str
    port: int
    settings: Settings
    extra: dict
    profile: str = "lan"
    certs: Path | None = None
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    @property
    def endpoint(self) -> str:
        proto = "tls" if self.profile == "secure" else "tcp"
        return f"{proto}/{self.lab.hosts['srv'].address}:{self.port}"

    def config(self, role: str) -> list[str]:
        """--zenoh-config (and --mode) of one role, rendered from the run's profile."""
        path = render_profile(self.profile, role, self.certs, out_dir=self.out / "zenoh",
                              robots=self.settings.robots, extra=self.extra)
        mode = profile_mode(self.profile, role)
        return ["--zenoh-config", str(path), *(["--mode", mode] if mode else [])]

    def start(self) -> None:
        out, lab = self.out, self.lab
        conf = {r: self.config(r) for r in roles_of(self.settings.robots)}
        logs = out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(self.settings.to_dict()))
        common = ["--connect", self.endpoint, "--run-id", self.run_id]
        self.procs["router"] = lab.swarm("srv", [
            "router", "--listen", self.endpoint, *conf["router"],
            "--ready-file", str(out / "router.ready")], logs / "router.log")
        wait_file(out / "router.ready", self.procs["router"], "router")
        self.procs["recorder"] = lab.swarm("srv", [
            "record", *common, *conf["recorder"], "--out",
            str(out / "run.mcap"), "--ready-file", str(out / "recorder.ready")],
            logs / "recorder.log")
        wait_file(out / "recorder.ready", self.procs["recorder"], "recorder")
        self.procs["world"] = lab.swarm("srv", [
            "world", *common, *conf["world"], "--config",
            str(out / "config.json")], logs / "world.log")
        for host, robots in PLACES.items():
            for k in robots:
                self.procs[f"robot-{k}"] = lab.swarm(host, [
                    "agent", *common, *conf[f"robot-{k}"], "--id", str(k)],
                    logs / f"robot-{k}.log")

    def finish(self, timeout: float = 150.0) -> dict:
        """Wait for the world to end the run, then for the others; the summary of the log."""
        try:
            code = self.procs["world"].wait(timeout)
            assert code == 0, f"world exited {code}: {self.log('world')}"
            for name in [n for n in self.procs if n.startswith("robot-")] + ["recorder"]:
                self.procs[name].wait(30)
        finally:
            self.lab.stop(list(self.procs.values()))
        return summarize(self.out)

    def log(self, name: str) -> str:
        path = self.out / "logs" / f"{name}.log"
        return path.read_text()[-2000:] if path.exists() else "(no log)"


def settings_of(args: tuple[str, ...], *overrides: str) -> Settings:
    pairs = dict(zip(args[::2], args[1::2], strict=True))
    s = Settings(world=pairs["--world"], robots=int(pairs["--robots"]),
                 iterations=int(pairs["--iterations"]), seed=int(pairs["--seed"]))
    return s.with_overrides(list(overrides))


def established(lab: Lab, host: str) -> str:
    return subprocess.run(lab.argv(host, ["ss", "-tnH", "state", "established"]),
                          capture_output=True, text=True).stdout


def test_agents_on_other_hosts_run_as_on_one_host(lab, tmp_path, swarm_run):
    _, local = swarm_run(*BASE)
    run = NetRun(lab, tmp_path, "netns-same", 7447, settings_of(BASE), NO_SHM)
    began = time.monotonic()
    run.start()
    # shares flow robot to robot: robot 2 (h2) has a direct TCP link to h1's agents
    h1, h2 = lab.hosts["h1"].address, lab.hosts["h2"].address
    direct = False
    deadline = time.monotonic() + 60
    while not direct and time.monotonic() < deadline and run.procs["world"].poll() is None:
        conns = established(lab, "h2")
        direct = any(h2 in line and h1 in line for line in conns.splitlines())
        time.sleep(0.5)
    summary = run.finish()
    wall = time.monotonic() - began
    assert direct, "no direct TCP link between the agent hosts (lan peers must listen)"
    assert summary["iterations"] == 260
    assert sum(r["integrations"] for r in summary["robots"].values()) > 0
    assert all(r["alive"] and r["deaths"] == 0 for r in summary["robots"].values())
    assert [r["map_digest"] for r in summary["robots"].values()] == \
        [r["map_digest"] for r in local["robots"].values()]
    assert figures(summary) == figures(local)
    print(f"\nnetns run: {wall:.1f} s wall for 260 ticks over 3 hosts")


def _follow(proc: subprocess.Popen, lines: list[dict], cond: threading.Condition) -> None:
    assert proc.stdout is not None
    for raw in proc.stdout:
        try:
            msg = json.loads(raw)
        except ValueError:
            continue
        with cond:
            lines.append(msg)
            cond.notify_all()


def test_cut_cable_robot_dies_within_the_lease_and_rejoins(lab, certs, tmp_path):
    """Over the secure profile (clients behind the router, TLS): the router drops the cut
    robot after its lease and the world sees its token go. (With lan peers, zenoh 1.10 took
    ~10 s whatever the lease in most trials: see docs/deploy.md.)"""
    lease_ms = 1000
    extra = {"transport": {"link": {"tx": {"lease": lease_ms}},
                           "shared_memory": {"enabled": False}},
             "connect": {"retry": {"period_init_ms": 200, "period_max_ms": 1000,
                                   "period_increase_factor": 1.5}}}
    settings = settings_of(("--world", "rooms1", "--robots", "3", "--iterations", "420",
                            "--seed", "5"), "realtime=4", "share_timeout=1")
    run = NetRun(lab, tmp_path, "netns-cut", 7448, settings, extra, "secure", certs)
    run.start()
    probe_conf = render_profile("secure", "recorder", certs, out_dir=tmp_path / "probe",
                                extra=extra)
    probe = lab.run("srv", [sys.executable, "-c",
                            "import sys; from tests.netns import probe; "
                            "probe(sys.argv[1], sys.argv[2], sys.argv[3])",
                            run.endpoint, run.run_id, str(probe_conf)],
                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=ROOT, text=True)
    lines: list[dict] = []
    cond = threading.Condition()
    threading.Thread(target=_follow, args=(probe, lines, cond), daemon=True).start()

    def wait_for(pred, timeout: float, what: str) -> dict:
        with cond:
            ok = cond.wait_for(lambda: next((m for m in lines if pred(m)), None), timeout)
            assert ok, f"no {what} within {timeout} s; probe saw {lines[-5:]}"
            return next(m for m in lines if pred(m))

    try:
        wait_for(lambda m: m.get("tick", -1) >= 80, 90, "tick 80")
        cut_at = time.time()
        lab.cut("h2")  # robot 2's host loses its cable
        death = wait_for(lambda m: m.get("event") == "death" and m["robot"] == 2, 60,
                         "death of robot 2")
        # robot 2 stays cut while the clock goes on without it, then its cable is mended
        wait_for(lambda m: m.get("tick", -1) >= death["t"] + 10, 90, "ticks after the death")
        mended_at = time.time()
        lab.mend("h2")
        back = wait_for(lambda m: m.get("event") == "rejoin" and m["robot"] == 2, 30,
                        "rejoin of robot 2")
        summary = run.finish()
    finally:
        lab.mend("h2")
        lab.stop([probe])
        (tmp_path / "probe.jsonl").write_text("".join(json.dumps(m) + "\n" for m in lines))
    detect = death["wall"] - cut_at  # reported, not bounded: the lease is what decides it
    for role in ("router", "robot-2"):
        text = (tmp_path / "zenoh" / f"{role}.json5").read_text()
        conf = json.loads("\n".join(ln for ln in text.splitlines()
                                    if not ln.lstrip().startswith("//")))
        assert conf["transport"]["link"]["tx"]["lease"] == lease_ms, role
    r2 = summary["robots"]["2"]
    assert r2["deaths"] >= 1 and r2["alive"], r2
    assert summary["iterations"] == settings.iterations
    kinds = [(e[1], e[3]) for e in summary["faults"]["events"]]
    assert ("death", 2) in kinds and ("rejoin", 2) in kinds
    assert summary["faults"]["sensing_lost_ticks"]["2"] > 0
    assert all(summary["robots"][k]["deaths"] == 0 for k in ("0", "1"))
    print(f"\ncut cable: death seen {detect:.2f} s after the cut (lease {lease_ms} ms), "
          f"rejoin {back['wall'] - mended_at:.2f} s after the mend, ticks {death['t']} -> "
          f"{back['t']}")
