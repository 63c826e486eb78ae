"""`swarm experiment --cluster`: trials as Dask tasks give the runs of `--jobs`.

One `--jobs 2` suite (strategy, 2 trials of 200 iterations) is the reference, run in a
fresh interpreter that must not import Dask. The same suite on a local cluster, with a
worker killed in the middle of a trial, and one trial of it on two network-namespace hosts
that each run a Dask worker started over SSH, must give the same trials.csv figures.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest

from swarm.analysis.experiment import Scale, run_experiment
from swarm.analysis.experiment.cluster import (
    ClusterError,
    check_spec,
    ssh_cluster_args,
    ssh_options,
)
from swarm.runtime.deploy.inventory import InventoryError, parse_inventory
from tests.conftest import ROOT, swarm_cmd
from tests.runtime.test_deploy import inventory, ssh_defaults, ssh_lab  # noqa: F401 - the SSH hosts

SUITE = ("strategy", "--trials", "2", "--iterations", "200")
# what may differ between two runs of one trial: when and where it ran
WHERE = {"wall_s", "run_wall_s", "run_dir", "run_id", "worker"}
DASK = ("dask", "distributed", "asyncssh")


def rows(out: Path) -> list[dict[str, str]]:
    with open(out / "trials.csv", newline="") as f:
        return list(csv.DictReader(f))


def figures(row: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in row.items() if k not in WHERE}


@pytest.fixture(scope="module")
def jobs_run(tmp_path_factory) -> Path:
    """The reference: `swarm experiment ... --jobs 2`, in an interpreter that reports the
    Dask modules it loaded."""
    out = tmp_path_factory.mktemp("jobs")
    code = ("import atexit, json, sys\n"
            f"atexit.register(lambda: print('LOADED', json.dumps(sorted(m for m in sys.modules"
            f" if m.split('.')[0] in {DASK!r}))))\n"
            "from swarm.cli import cli\ncli(sys.argv[1:])")
    proc = subprocess.run([sys.executable, "-c", code, "experiment", *SUITE, "--jobs", "2",
                           "--out", str(out), "--quiet"], capture_output=True, text=True,
                          cwd=ROOT, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    loaded = json.loads(proc.stdout.split("LOADED", 1)[1])
    assert loaded == [], f"a run without --cluster imported {loaded}"
    return out


# -- what is checked before anything starts -------------------------------------------------

@pytest.mark.unit
def test_cluster_values_and_inventory_fields_are_checked():
    for good in ("local", "ssh:hosts.toml", "tcp://10.0.0.1:8786"):
        check_spec(good)
    for bad in ("", "ssh:", "10.0.0.1:8786", "LOCAL"):
        with pytest.raises(ClusterError, match="expected local, ssh:INVENTORY"):
            check_spec(bad)
    inv = parse_inventory(inventory(scheduler="base"), "hosts.toml")
    assert inv.scheduler == "base" and inv.hosts[0].workers is None
    for edit, field in ((dict(scheduler="nas"), r"hosts.toml.scheduler: no host named 'nas'"),
                        (dict(scheduler=1), "hosts.toml.scheduler: expected the name"),
                        (dict(defaults={"workers": -1}), "hosts.base.workers: expected 0"),
                        (dict(defaults={"workers": "2"}), "hosts.base.workers: expected a")):
        with pytest.raises(InventoryError, match=field):
            parse_inventory(inventory(**edit), "hosts.toml")
    assert ssh_options(["-o", "UserKnownHostsFile=/k h", "-oStrictHostKeyChecking=no"]) == {
        "userknownhostsfile": "/k h", "stricthostkeychecking": "no"}


@pytest.mark.unit
def test_bad_cluster_flags_exit_2_naming_them(tmp_path):
    from click.testing import CliRunner

    from swarm.cli import cli

    def experiment(*args: str):
        return CliRunner().invoke(cli, ["experiment", *SUITE, "--out", str(tmp_path), *args])

    both = experiment("--jobs", "2", "--cluster", "local")
    assert both.exit_code == 2 and "--jobs and --cluster" in both.output
    assert "expected local, ssh:INVENTORY" in experiment("--cluster", "10.0.0.1:8786").output
    hosts = tmp_path / "hosts.toml"
    hosts.write_text('[settings]\nrobots = 1\n[hosts.a]\naddress = "10.0.0.1"\n'
                     'roles = ["router", "world", "recorder"]\nrobots = [0]\n')
    missing = experiment("--cluster", f"ssh:{hosts}")
    assert missing.exit_code == 2 and f"{hosts}.scheduler: missing" in missing.output


# -- a local cluster, one worker killed ----------------------------------------------------

def descendants(pid: int) -> list[int]:
    """Every process below `pid` (by parent, from /proc)."""
    parent: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    parent[int(entry)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        children = [c for c, pp in parent.items() if pp == p]
        found += children
        todo += children
    return found


def running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (OSError, IndexError):
        return False


def read_bytes(pid: int) -> int:
    """How many bytes process `pid` has read so far (`rchar` of /proc/PID/io)."""
    with open(f"/proc/{pid}/io") as f:
        return next(int(ln.split()[1]) for ln in f if ln.startswith("rchar:"))


def wait_until_read(listed: Path, below: list[int], deadline: float) -> None:
    """Until the trial's watchdog (the process below the worker that watches `listed`) has
    read the whole of `listed` once more after the test found it complete: from then on it
    holds the pids it is to kill."""
    def cmdline(p: int) -> bytes:
        try:
            return Path(f"/proc/{p}/cmdline").read_bytes()
        except OSError:
            return b""

    watchdog = next(p for p in below if str(listed).encode() in cmdline(p).split(b"\0"))
    while True:  # the launcher writes the file once, after its children are up
        try:
            json.loads(text := listed.read_text())["children"]
            break
        except (ValueError, KeyError):
            assert time.monotonic() < deadline, "processes.json stays incomplete"
            time.sleep(0.05)
    start = read_bytes(watchdog)
    while read_bytes(watchdog) - start < len(text.encode()):
        assert time.monotonic() < deadline, "the watchdog does not read processes.json"
        time.sleep(0.05)


def kill_a_worker_mid_trial(pool, killed: dict) -> None:
    """Wait until a worker's trial has all its processes running and its watchdog knows
    them, then SIGKILL that worker process alone."""
    client = pool.client
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not killed:
        for addr in list(client.processing()):
            found = client.run(lambda dask_worker: [
                str(p) for p in
                Path(dask_worker.local_directory, "swarm-trials").glob("*/processes.json")],
                workers=[addr]).get(addr, [])
            if found:
                pid = client.run(os.getpid, workers=[addr])[addr]
                wait_until_read(Path(found[0]), descendants(pid), deadline)
                below = descendants(pid)
                os.kill(pid, signal.SIGKILL)
                killed.update(worker=addr, trial=Path(found[0]).parent.name, below=below)
                return
        time.sleep(0.2)


@pytest.mark.proc
def test_local_cluster_gives_the_jobs_figures_though_a_worker_dies(jobs_run, tmp_path):
    from swarm.analysis.experiment.cluster import open_cluster

    began = time.monotonic()
    pool = open_cluster("local", local_workers=2)
    opened = time.monotonic() - began
    killed: dict = {}
    killer = threading.Thread(target=kill_a_worker_mid_trial, args=(pool, killed),
                              daemon=True)
    try:
        killer.start()
        result = run_experiment("strategy", scale=Scale(trials=2, iterations=200),
                                out=tmp_path, cluster=pool, progress=False,
                                echo=lambda _: None)
        with open_cluster(pool.cluster.scheduler_address) as joined:  # a running scheduler's
            assert joined.workers() and joined.workers().keys() == pool.workers().keys()
            assert joined.cluster is None
    finally:
        killer.join(5)
        pool.close()
    assert not result.failed
    assert killed, "no worker was killed mid-trial"
    deadline = time.monotonic() + 20  # the killed worker's trial is stopped by its watchdog
    while any(map(running, killed["below"])) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in killed["below"] if running(p)], "a killed worker's trial lives on"
    local, ref = rows(tmp_path), rows(jobs_run)
    assert [figures(r) for r in local] == [figures(r) for r in ref]
    assert set(local[0]) - set(ref[0]) == {"worker"}
    again = next(r for r in local if Path(r["run_dir"]).name == killed["trial"])
    assert again["worker"].startswith("tcp://") and again["worker"] != killed["worker"]
    assert again["attempts"] == "1"  # the worker's death is not an attempt of the trial
    for name in ("stats.json",):
        ours, theirs = (json.loads((d / name).read_text())["stats"] for d in (tmp_path, jobs_run))
        assert ours == theirs
    for d in ("logs", "run.mcap", "summary.json"):
        assert (tmp_path / again["run_dir"] / d).exists()
    print(f"\nlocal cluster: opened in {opened:.1f} s, suite {time.monotonic() - began:.1f} s "
          f"with {killed['worker']} killed during {killed['trial']}")


@pytest.mark.unit
def test_ssh_dials_ssh_address_and_the_scheduler_listens_on_address():
    data = inventory(scheduler="base")
    data["hosts"]["base"]["ssh_address"] = "station.example"
    inv = parse_inventory(data, "hosts.toml")
    base, pi = inv.hosts
    args = ssh_cluster_args([base, pi, pi], base)
    assert args["hosts"] == ["station.example", "10.0.0.2", "10.0.0.2"]
    assert args["scheduler_options"]["host"] == "10.0.0.1"
    assert len(args["connect_options"]) == len(args["remote_python"]) == 3


# -- two hosts, a worker each, started over SSH --------------------------------------------

@pytest.mark.net
def test_trials_run_on_ssh_workers_of_two_hosts(ssh_lab, jobs_run, tmp_path):  # noqa: F811
    lab, d = ssh_lab
    out = tmp_path / "out"
    hosts = tmp_path / "hosts.toml"
    hosts.write_text(f"""
scheduler = "pi-1"
[settings]
robots = 2
{ssh_defaults(d)}
workers = 1
[hosts.station]
address = "{lab.hosts['srv'].address}"
roles = ["router", "world", "recorder"]
workers = 0
[hosts.pi-1]
address = "{lab.hosts['h1'].address}"
robots = [0]
[hosts.pi-2]
address = "192.0.2.22"  # what other hosts would dial (nothing answers); ssh goes to ssh_address
ssh_address = "{lab.hosts['h2'].address}"
robots = [1]
""")
    tomllib.loads(hosts.read_text())
    began = time.monotonic()
    proc = subprocess.run(lab.argv("op", swarm_cmd(
        "experiment", "strategy", "--trials", "1", "--iterations", "200",
        "--cluster", f"ssh:{hosts}", "--out", str(out), "--quiet")),
        capture_output=True, text=True, cwd=ROOT, timeout=240)
    wall = time.monotonic() - began
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-2000:]
    ours = rows(out)
    ref = [r for r in rows(jobs_run) if r["trial"] == "0"]
    assert [figures(r) for r in ours] == [figures(r) for r in ref]
    on = {r["worker"].removeprefix("tcp://").rsplit(":", 1)[0] for r in ours}
    assert on == {lab.hosts["h1"].address, lab.hosts["h2"].address}
    for r in ours:
        assert (out / r["run_dir"] / "logs" / "world.log").exists()
    print(f"\nssh cluster: 2 trials on 2 hosts in {wall:.1f} s")
