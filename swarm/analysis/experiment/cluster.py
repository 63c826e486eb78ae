"""`swarm experiment --cluster`: trials as tasks of a Dask distributed cluster.

A task is one whole trial, its router and processes, on one worker; every worker offers
one `trial` resource, so it runs one trial at a time. The worker runs the trial in its own
scratch folder, as `execute.run_trial` runs one under OUT/runs, and returns the run folder
(logs, MCAP, summary) as a tar, which the client unpacks into OUT/runs: the same folders,
figures and reuse as `--jobs`. A trial whose worker dies is run again on another by the
scheduler. Dask is imported by this module only, and this module only with --cluster.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import shlex
import shutil
import subprocess
import sys
import tarfile
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.analysis.experiment.execute import (
    Interrupted,
    Outcome,
    default_run,
    default_timeout,
    run_trial,
    trial_launch,
)
from swarm.analysis.experiment.plan import ExperimentError, Trial
from swarm.core.settings import Settings

RESOURCE = "trial"  # every worker offers 1: one trial at a time
TASK_RETRIES = 2  # a task that raises (the trial's own failures are run_trial's)
CLOSE_TIMEOUT_S = 30.0


class ClusterError(ExperimentError):
    """A bad --cluster, or a cluster that cannot run trials; the message says why."""


# -- on a worker ---------------------------------------------------------------------------

_spawner: Any = None
_spawner_lock = threading.Lock()


def _worker_spawner() -> Any:
    """This worker process's zygote (started by its first trial, ended with the process)."""
    global _spawner
    with _spawner_lock:
        if _spawner is None:
            from swarm.runtime.launcher import CHILD_MAIN, CHILD_PRELOAD
            from swarm.runtime.zygote import LazyZygote

            _spawner = LazyZygote(CHILD_MAIN, CHILD_PRELOAD)
        return _spawner


@dataclass(frozen=True)
class TrialJob:
    """How a worker runs a trial: the run function of `run_trial`, picklable."""

    timeout: float | None = None  # [s] per run [default_timeout]
    views: str = "none"
    zygote: bool = True

    def __call__(self, s: Settings, launch: Any) -> tuple[int, dict[str, Any] | None]:
        spawner = _worker_spawner() if self.zygote else None
        return default_run(s, trial_launch(launch, self.timeout or default_timeout(s),
                                             self.views, spawner))


def _attempts(runs: Path, name: str) -> list[Path]:
    """A trial's folders under `runs`: its run and its failed attempts'."""
    return [p for p in (runs / name, *(runs / f"{name}.failed-{k}" for k in (1, 2)))
            if p.exists()]


# Beside each trial, a process that outlives a worker killed outright and then kills the
# trial's processes, which nobody else would stop (the router would stay). It reads their
# pids while the worker lives: the worker's next incarnation deletes its folder at once.
WATCHDOG = """
import json, os, signal, sys, time
parent, listed, pids = int(sys.argv[1]), sys.argv[2], []
while os.getppid() == parent:
    try:
        with open(listed) as f:
            pids = [int(p) for p in json.load(f)["children"].values()]
    except (OSError, ValueError, KeyError):
        pass
    time.sleep(0.5)
for pid in pids:
    try:
        os.kill(pid, signal.SIGKILL)
    except OSError:
        pass
"""


def trial_task(trial: Trial, job: TrialJob) -> tuple[Outcome, bytes]:
    """Run `trial` on this worker; (its Outcome, run_dir relative, the tar of its folders)."""
    from distributed import get_worker

    worker = get_worker()
    runs = Path(worker.local_directory) / "swarm-trials"
    runs.mkdir(parents=True, exist_ok=True)
    watchdog = subprocess.Popen(
        [sys.executable, "-S", "-c", WATCHDOG, str(os.getpid()),
         str(runs / trial.name / "processes.json")], stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        outcome = run_trial(trial, runs, job)
    finally:
        watchdog.kill()
        watchdog.wait()
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        for folder in _attempts(runs, trial.name):
            tar.add(folder, arcname=folder.name)
            shutil.rmtree(folder)
    return (dataclasses.replace(outcome, run_dir=Path(outcome.run_dir.name),
                                worker=worker.address), buffer.getvalue())


# -- on the client -------------------------------------------------------------------------

def unpack(outcome: Outcome, data: bytes, runs: Path) -> Outcome:
    """A task's result into `runs` (replacing what was there of that trial); the Outcome
    with its run_dir there, and its worker in experiment.json."""
    name = outcome.run_dir.name.split(".failed-")[0]
    for folder in _attempts(runs, name):
        shutil.rmtree(folder)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar:
        if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4: no path outside `runs`
            tar.extractall(runs, filter="data")
        else:
            tar.extractall(runs)
    run_dir = runs / outcome.run_dir.name
    record = run_dir / "experiment.json"
    if outcome.status == "ok" and record.exists():
        record.write_text(json.dumps({**json.loads(record.read_text()),
                                      "worker": outcome.worker}, indent=1))
    return dataclasses.replace(outcome, run_dir=run_dir)


class Cluster:
    """A Dask client, and the cluster it started, if any (closed with it)."""

    def __init__(self, spec: str, client: Any, cluster: Any = None):
        self.spec = spec
        self.client = client
        self.cluster = cluster

    def workers(self) -> dict[str, Any]:
        """Address -> info of the workers that can run trials."""
        info = self.client.scheduler_info(n_workers=-1)["workers"]
        return {a: w for a, w in info.items() if w.get("resources", {}).get(RESOURCE)}

    def run(self, todo: Sequence[Trial], runs: Path, job: TrialJob,
            done: Callable[[Outcome], None]) -> None:
        """Every trial of `todo` as a task; `done` with each Outcome as it comes back."""
        from distributed import as_completed

        futures = {self.client.submit(trial_task, t, job, key=f"trial-{t.name}", pure=True,
                                      retries=TASK_RETRIES, resources={RESOURCE: 1}): t
                   for t in todo}
        try:
            for future in as_completed(futures):
                t = futures.pop(future)
                try:
                    outcome, data = future.result()
                except Exception as exc:  # the task failed on every worker it was given
                    if isinstance(exc, Interrupted):
                        raise
                    done(Outcome(t.key, runs / t.name, "failed", False, 0, None, None,
                                 f"cluster: {type(exc).__name__}: {exc}"))
                    continue
                finally:
                    future.release()
                done(unpack(outcome, data, runs))
        except KeyboardInterrupt:
            print("\ninterrupted: cancelling the cluster's trials", file=sys.stderr)
            self.client.cancel(list(futures))
            raise Interrupted("Ctrl-C") from None

    def close(self) -> None:
        """Close the client, then the cluster it started (its workers and scheduler)."""
        try:
            self.client.close(timeout=CLOSE_TIMEOUT_S)
            if self.cluster is not None:
                self.cluster.close(timeout=CLOSE_TIMEOUT_S)
        except (TimeoutError, OSError) as exc:  # a worker still starting can hold it up
            print(f"--cluster {self.spec}: not closed cleanly: {type(exc).__name__}: {exc}",
                  file=sys.stderr)

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
        (os.cpu_count() or 1)


def check_spec(spec: str) -> None:
    """A --cluster value's form (ClusterError if it is none of the three)."""
    if spec == "local" or (spec.startswith("ssh:") and spec[4:]):
        return
    if "://" in spec and spec.split("://", 1)[1]:
        return
    raise ClusterError(f"--cluster {spec!r}: expected local, ssh:INVENTORY or a scheduler "
                       "address like tcp://HOST:8786")


def open_cluster(spec: str, echo: Callable[[str], None] = print,
                 local_workers: int | None = None) -> Cluster:
    """`local` (a LocalCluster, a worker per core), `ssh:INVENTORY` (an SSHCluster on the
    inventory's hosts) or a scheduler's address (`tcp://HOST:PORT`) to join."""
    check_spec(spec)
    if spec.startswith("ssh:"):
        pool = _ssh_cluster(spec, spec.removeprefix("ssh:"), echo)
    else:
        pool = _cluster(spec, local_workers)
    if not pool.workers():
        pool.close()
        raise ClusterError(f"--cluster {spec}: no worker offers the `{RESOURCE}` resource; "
                           f"start workers with `dask worker SCHEDULER --nthreads 1 "
                           f"--resources {RESOURCE}=1`")
    return pool


def _dask() -> Any:
    """The `distributed` module, quiet below warnings (its INFO tells every event)."""
    try:
        import distributed
    except ImportError:
        raise ClusterError("--cluster needs Dask: pip install 'swarm-map[cluster]' (dask"
                           "[distributed] and asyncssh)") from None
    import logging

    logging.getLogger("distributed").setLevel(logging.WARNING)
    return distributed


def _cluster(spec: str, local_workers: int | None) -> Cluster:
    """A LocalCluster (`local`), or a client of a running scheduler (its address)."""
    distributed = _dask()
    if spec == "local":
        local = distributed.LocalCluster(n_workers=local_workers or cores(),
                                         threads_per_worker=1, processes=True,
                                         resources={RESOURCE: 1}, dashboard_address=None)
        return Cluster(spec, distributed.Client(local), local)
    try:
        client = distributed.Client(spec, timeout=30)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"--cluster {spec}: cannot reach the scheduler: {exc}") from None
    pool = Cluster(spec, client)
    if not pool.workers():
        try:
            pool.client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            pass
    return pool


def ssh_options(options: Sequence[str]) -> dict[str, str]:
    """The `-o Key=Value` pairs of an inventory host's ssh_options (keys lower case)."""
    pairs: dict[str, str] = {}
    items = list(options)
    for k, item in enumerate(items):
        text = items[k + 1] if item == "-o" and k + 1 < len(items) else \
            item[2:] if item.startswith("-o") and len(item) > 2 else ""
        if "=" in text:
            key, value = text.split("=", 1)
            pairs[key.strip().lower()] = value.strip()
    return pairs


def _connect_options(h: Any) -> dict[str, Any]:
    """asyncssh's options for inventory host `h`: its login, key and known hosts."""
    opts = ssh_options(h.ssh_options)
    out: dict[str, Any] = {"port": h.ssh_port}
    if h.user:
        out["username"] = h.user
    if h.identity:
        out["client_keys"] = [os.path.expanduser(h.identity)]
    if "userknownhostsfile" in opts:
        out["known_hosts"] = os.path.expanduser(shlex.split(opts["userknownhostsfile"])[0])
    return out


def ssh_cluster_args(placed: Sequence[Any], sched: Any) -> dict[str, Any]:
    """`distributed.SSHCluster`'s arguments for the inventory hosts `placed` (the
    scheduler's first, then one entry per worker): SSH dials each host's `ssh_host`
    (`ssh_address`, else `address`), while the scheduler listens on `sched.address`,
    the one the other hosts reach it at."""
    return {"hosts": [h.ssh_host for h in placed],
            "connect_options": [_connect_options(h) for h in placed],
            "remote_python": [h.python for h in placed],
            "scheduler_options": {"host": sched.address, "port": 0, "dashboard": False},
            "worker_options": {"nthreads": 1, "resources": {RESOURCE: 1}}}


def _ssh_cluster(spec: str, path: str, echo: Callable[[str], None]) -> Cluster:
    """An SSHCluster on the inventory's hosts: the scheduler on its `scheduler` host, and
    `workers` workers (one trial each) on every host [its CPUs]."""
    from swarm.runtime.deploy.commands import ssh_argv
    from swarm.runtime.deploy.inventory import load_inventory
    from swarm.runtime.profiles import DeployError

    try:
        inv = load_inventory(path)
    except DeployError as exc:
        raise ClusterError(str(exc)) from None
    if inv.scheduler is None:
        raise ClusterError(f"{inv.source}.scheduler: missing; --cluster ssh: needs the name "
                           "of the host that runs the Dask scheduler")
    # OpenSSH first, with the host's own options: it checks that the host is reachable,
    # records a new host key where the options accept one, and counts the CPUs
    counts: dict[str, int] = {}
    for h in inv.hosts:
        try:
            proc = subprocess.run(ssh_argv(h, "nproc"), capture_output=True, text=True,
                                  timeout=30)
        except subprocess.TimeoutExpired:
            proc = subprocess.CompletedProcess([], 255, "", "timed out")
        if proc.returncode != 0 or not proc.stdout.strip().isdigit():
            raise ClusterError(f"{inv.source}: hosts.{h.name}: ssh {h.target} failed: "
                               f"{proc.stderr.strip() or proc.stdout.strip()}")
        counts[h.name] = h.workers if h.workers is not None else int(proc.stdout)
    if not sum(counts.values()):
        raise ClusterError(f"{inv.source}: hosts.*.workers: no host runs a worker")

    distributed = _dask()
    sched = next(h for h in inv.hosts if h.name == inv.scheduler)
    placed = [sched, *(h for h in inv.hosts for _ in range(counts[h.name]))]
    echo(f"cluster: scheduler on {sched.name}, workers "
         + ", ".join(f"{counts[h.name]} on {h.name}" for h in inv.hosts if counts[h.name]))
    try:
        cluster = distributed.SSHCluster(**ssh_cluster_args(placed, sched))
    except Exception as exc:  # asyncssh's and Dask's own errors, raised as they are
        raise ClusterError(f"--cluster {spec}: the cluster did not start: "
                           f"{type(exc).__name__}: {exc}") from None
    return Cluster(spec, distributed.Client(cluster), cluster)
