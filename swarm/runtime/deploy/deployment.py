"""`swarm deploy up | status | down`: running a deployment's command lines, and fetching every
log and the MCAP back at the end. It imports neither zenoh nor click: the processes it starts
open the sessions, each with its role's Zenoh config (`swarm.runtime.profiles`).
"""

from __future__ import annotations

import json
import secrets
import shlex
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from swarm.runtime.deploy.commands import (
    download_argv,
    host_files,
    needs_config,
    parse_status,
    process_argv,
    signal_script,
    ssh_argv,
    start_script,
    status_script,
    upload_argv,
)
from swarm.runtime.deploy.inventory import Host, Inventory, router_endpoint
from swarm.runtime.profiles import (
    DeployError,
    render_profile,
)


class RemoteError(RuntimeError):
    """A command on a host failed (SSH unreachable, a process that did not start...)."""


Runner = Callable[[list[str]], subprocess.CompletedProcess]


def _run(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)


class Deployment:
    """`up`, `status` and `down` of one inventory; state in OUT/deploy.json."""

    def __init__(self, inv: Inventory, *, run_id: str | None = None, runner: Runner = _run,
                 echo: Callable[[str], None] = print, fresh: bool = False):
        """`fresh` (for `up`): a new run id unless one is given or a deployment is up."""
        self.inv = inv
        self.runner = runner
        self.echo = echo
        state = self._find_state(run_id)
        if fresh and state is not None and state.get("state") != "up" and \
                run_id is None and inv.run_id is None:
            state = None
        self.run_id: str = run_id or (state or {}).get("run_id") or inv.run_id or \
            f"deploy-s{inv.settings.seed}-{secrets.token_hex(3)}"
        self.out = inv.out_dir(self.run_id)
        self.state_path = self.out / "deploy.json"
        self.rundirs: dict[str, str] = dict((state or {}).get("rundirs", {}))
        self.recorded = state is not None  # an `up` of this inventory was found

    def _find_state(self, run_id: str | None) -> dict[str, Any] | None:
        rid = run_id or self.inv.run_id
        if rid is not None:
            path = self.inv.out_dir(rid) / "deploy.json"
        elif self.inv.out is not None:
            path = self.inv.out / "deploy.json"
        else:  # the newest deployment made from this inventory
            cands = sorted(Path("runs").glob("deploy-*/deploy.json"),
                           key=lambda p: p.stat().st_mtime, reverse=True)
            src = str(self.inv.source.resolve())
            path = next((p for p in cands
                         if json.loads(p.read_text()).get("inventory") == src), Path("-"))
        return json.loads(path.read_text()) if path.is_file() else None

    # -- plumbing --------------------------------------------------------------------------
    def ssh(self, host: Host, script: str, *, check: bool = True) -> str:
        proc = self.runner(ssh_argv(host, script))
        if check and proc.returncode != 0:
            raise RemoteError(f"host {host.name} ({host.target}, port {host.ssh_port}): "
                              f"ssh exited {proc.returncode}: "
                              f"{(proc.stderr or proc.stdout).strip()[-500:]}")
        return proc.stdout

    def copy(self, argv: list[str], host: Host) -> None:
        proc = self.runner(argv)
        if proc.returncode != 0:
            raise RemoteError(f"host {host.name}: scp exited {proc.returncode}: "
                              f"{proc.stderr.strip()[-500:]}")

    def _save(self, state: str) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self.state_path.write_text(json.dumps(
            {"run_id": self.run_id, "inventory": str(self.inv.source.resolve()),
             "profile": self.inv.profile, "endpoint": router_endpoint(self.inv),
             "rundirs": self.rundirs, "state": state, "time": time.time()}, indent=1))

    def statuses(self, names: Sequence[str] | None = None) -> dict[str, tuple[str, str]]:
        """{process: (state, detail)} of `names` (default: every process), one ssh per host."""
        out: dict[str, tuple[str, str]] = {}
        for h in self.inv.hosts:
            mine = [n for n in h.processes if names is None or n in names]
            if not mine:
                continue
            rundir = self.rundirs.get(h.name)
            # no run here: the host is still tried, so that an unreachable one says why
            proc = self.runner(ssh_argv(h, "true" if rundir is None
                                        else status_script(mine, rundir)))
            if proc.returncode == 3 and rundir is not None:  # status_script: no such rundir
                out.update({n: ("absent", "") for n in mine})
            elif proc.returncode != 0:
                said = (proc.stderr or proc.stdout).strip().splitlines()
                out.update({n: ("unreachable", said[-1][-200:] if said else
                                f"ssh exited {proc.returncode}") for n in mine})
            elif rundir is None:
                out.update({n: ("absent", "") for n in mine})
            else:
                got = parse_status(proc.stdout)
                out.update({n: got.get(n, ("absent", "")) for n in mine})
        return out

    def _wait_file(self, host: Host, name: str, path: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        rundir = self.rundirs[host.name]
        while True:
            text = self.ssh(host, f"test -f {shlex.quote(path)} && echo ready; "
                            + status_script([name], rundir))
            if text.startswith("ready"):
                return
            state = parse_status(text).get(name, ("absent", ""))[0]
            if state in ("exited", "lost") or time.monotonic() > deadline:
                tail = self.ssh(host, f"tail -n 20 {shlex.quote(rundir)}/logs/{name}.log",
                                check=False)
                why = "exited" if state in ("exited", "lost") else f"not ready in {timeout:.0f} s"
                raise RemoteError(f"{name} on {host.name} {why}; its log ends:\n{tail}")
            time.sleep(0.3)

    def _start(self, host: Host, names: Sequence[str]) -> None:
        rundir = self.rundirs[host.name]
        script = " && ".join(start_script(n, process_argv(self.inv, n, self.run_id, rundir),
                                          rundir) for n in names)
        self.ssh(host, script)
        self.echo(f"started {', '.join(names)} on {host.name}")

    # -- the commands ----------------------------------------------------------------------
    def up(self) -> None:
        """Copy configs and secrets to every host, then start router, recorder, world, agents."""
        if self.state_path.is_file():
            if json.loads(self.state_path.read_text()).get("state") == "up":
                raise DeployError(f"{self.state_path}: run {self.run_id} is already up; "
                                  "`swarm deploy down` it first")
            raise DeployError(f"{self.state_path}: run {self.run_id} has been run already "
                              "(its world would resume at the end); give another run_id, or "
                              "none for a fresh one")
        inv = self.inv
        for h in inv.hosts:
            if not h.processes:
                continue
            d = f"{h.workdir.rstrip('/')}/{self.run_id}"
            q = shlex.quote(d)
            text = self.ssh(h, f"mkdir -p {q}/logs {q}/pids {q}/zenoh {q}/certs {q}/out "
                            f"{q}/checkpoints && chmod 700 {q}/certs && cd {q} && pwd")
            self.rundirs[h.name] = text.strip().splitlines()[-1]
        zenoh_dir = self.out / "zenoh"
        for h in inv.hosts:
            for n in h.processes:
                render_profile(inv.profile, n, inv.certs, out_dir=zenoh_dir,
                               robots=inv.settings.robots,
                               certs_at=f"{self.rundirs[h.name]}/certs", extra=inv.zenoh)
        settings = inv.settings
        world_host = None if inv.field else inv.host_of("world")
        world_file = Path(settings.world)
        extra_files: list[Path] = []
        if world_host is not None and world_file.suffix == ".toml" and world_file.is_file():
            settings = settings.replace(world=f"{self.rundirs[world_host.name]}/"
                                              f"{world_file.name}")
            extra_files.append(world_file)
        self.out.mkdir(parents=True, exist_ok=True)
        config = self.out / "config.json"
        config.write_text(json.dumps(settings.to_dict(), indent=1))
        for h in inv.hosts:
            if not h.processes:
                continue
            for sub, files in host_files(inv, h, zenoh_dir).items():
                self.copy(upload_argv(h, files, f"{self.rundirs[h.name]}/{sub}"), h)
            if needs_config(inv, h):
                files = [config, *extra_files] if h is world_host else [config]
                self.copy(upload_argv(h, files, self.rundirs[h.name]), h)
        self._save("up")
        router = inv.router
        self._start(router, ["router"])
        self._wait_file(router, "router", f"{self.rundirs[router.name]}/out/router.ready", 30)
        recorder = inv.host_of("recorder")
        self._start(recorder, ["recorder"])
        self._wait_file(recorder, "recorder",
                        f"{self.rundirs[recorder.name]}/out/recorder.ready", 60)
        if world_host is not None:
            self._start(world_host, ["world"])
        for h in inv.hosts:
            agents = [n for n in h.processes if n.startswith("robot-")]
            if agents:
                self._start(h, agents)
        self.echo(f"run {self.run_id} is up; router at {router_endpoint(inv)}")

    def running(self) -> bool:
        """The run goes on: its world runs, or in a field run some agent does."""
        return goes_on(self.statuses(carriers(self.inv)), self.inv)

    def wait(self, timeout: float | None = None, poll: float = 2.0) -> bool:
        """Until the run ends (True: `running` no more) or `timeout` [s] passes (False)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while deadline is None or time.monotonic() < deadline:
            if not self.running():
                return True
            time.sleep(poll)
        return False

    def _signal(self, names: Sequence[str], sig: str) -> None:
        for h in self.inv.hosts:
            mine = [n for n in h.processes if n in names]
            if mine and h.name in self.rundirs:
                self.ssh(h, signal_script(mine, self.rundirs[h.name], sig), check=False)

    def _stop(self, names: Sequence[str], grace: float) -> None:
        """SIGTERM what of `names` still runs; SIGKILL what still runs after `grace` [s]."""
        running = [n for n, (state, _) in self.statuses(names).items() if state == "running"]
        if not running:
            return
        self._signal(running, "TERM")
        deadline = time.monotonic() + grace
        while running and time.monotonic() < deadline:
            time.sleep(0.3)
            running = [n for n, (state, _) in self.statuses(running).items()
                       if state == "running"]
        if running:
            self._signal(running, "KILL")
            self.echo(f"killed {', '.join(running)} (still running after {grace:g} s)")

    def down(self, *, grace: float = 20.0) -> dict[str, Any] | None:
        """Stop what still runs (SIGTERM to agents and world, then recorder, then router; SIGKILL
        after `grace` [s]), fetch logs and the MCAP into OUT, write OUT/summary.json; returns
        the summary (None without a log)."""
        if not self.rundirs:
            raise DeployError(f"no deployment state in {self.state_path}; was it brought up "
                              "with `swarm deploy up` from this directory?")
        agents = [f"robot-{k}" for k in range(self.inv.settings.robots)]
        self._stop(["world", *agents], grace)
        self._stop(["recorder"], grace)
        self._stop(["router"], 5.0)
        self.echo(f"run {self.run_id} is down; fetching logs and the log file")
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        for h in self.inv.hosts:
            if h.processes and h.name in self.rundirs:
                self.copy(download_argv(h, [f"{self.rundirs[h.name]}/logs/*.log"], logs), h)
        rec = self.inv.host_of("recorder")
        self.copy(download_argv(rec, [f"{self.rundirs[rec.name]}/out/*.mcap"], self.out), rec)
        self._save("down")
        from swarm.runlog.summary import summarize
        from swarm.runtime.recorder import repair_segments

        mcap = self.out / "run.mcap"
        for path, report in repair_segments(mcap):
            self.echo(f"the recorder did not finish {path.name}; kept {report.kept} messages")
        if not mcap.exists():
            return None
        summary = summarize(self.out)
        (self.out / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
        return summary


def carriers(inv: Inventory) -> list[str]:
    """The processes whose running is the run's: the world, or a field run's agents."""
    return [f"robot-{k}" for k in range(inv.settings.robots)] if inv.field else ["world"]


def goes_on(statuses: Mapping[str, tuple[str, str]], inv: Inventory) -> bool:
    return any(statuses.get(n, ("absent", ""))[0] == "running" for n in carriers(inv))


def status_table(statuses: Mapping[str, tuple[str, str]], inv: Inventory) -> str:
    """`swarm deploy status` output: one line per process."""
    lines = []
    for h in inv.hosts:
        for n in h.processes:
            state, detail = statuses.get(n, ("absent", ""))
            label = {"running": f"running (pid {detail})", "exited": f"exited ({detail})",
                     "unreachable": f"unreachable: {detail}"}.get(state, state)
            lines.append(f"{n:<10} {h.name:<12} {h.target:<24} {label}")
    return "\n".join(lines)
