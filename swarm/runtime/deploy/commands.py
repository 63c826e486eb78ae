"""The command lines of a deployment, built as pure functions: ssh, scp, and the shell scripts
that start (`setsid`, so they outlive the session), check and signal the processes on a host.
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from pathlib import Path

from swarm.runtime.deploy.inventory import Host, Inventory, host_spec, router_endpoint
from swarm.runtime.profiles import (
    endpoint_protocol,
    profile_mode,
)


def ssh_argv(host: Host, script: str) -> list[str]:
    """`ssh` running `script` (one sh command line) on `host`, never prompting."""
    argv = ["ssh", "-o", "BatchMode=yes", "-o", "ConnectTimeout=10", "-p", str(host.ssh_port)]
    if host.identity:
        argv += ["-i", host.identity]
    return [*argv, *host.ssh_options, host.target, script]


def _scp_base(host: Host) -> list[str]:
    argv = ["scp", "-q", "-p", "-o", "BatchMode=yes", "-o", "ConnectTimeout=10",
            "-P", str(host.ssh_port)]
    if host.identity:
        argv += ["-i", host.identity]
    return [*argv, *host.ssh_options]


def _remote(host: Host, path: str) -> str:
    user = f"{host.user}@" if host.user else ""
    return f"{user}{host_spec(host.ssh_host)}:{path}"


def upload_argv(host: Host, files: Sequence[str | Path], remote_dir: str) -> list[str]:
    """`scp` copying local `files` into `remote_dir` on `host`."""
    return [*_scp_base(host), *(str(f) for f in files), _remote(host, remote_dir.rstrip("/") + "/")]


def download_argv(host: Host, remote_paths: Sequence[str], local_dir: str | Path) -> list[str]:
    """`scp` copying `remote_paths` (globs allowed) from `host` into `local_dir`."""
    return [*_scp_base(host), *(_remote(host, p) for p in remote_paths), str(local_dir)]


def process_argv(inv: Inventory, name: str, run_id: str, rundir: str) -> list[str]:
    """The `python -m swarm ...` command of process `name` on its host, files under `rundir`."""
    host = inv.host_of(name)
    conf = f"{rundir}/zenoh/{name}.json5"
    base = [host.python, "-m", "swarm"]
    if name == "router":
        listen = f"{endpoint_protocol(inv.profile)}/0.0.0.0:{inv.port}"
        return [*base, "router", "--listen", listen, "--zenoh-config", conf,
                "--ready-file", f"{rundir}/out/router.ready"]
    common = ["--connect", router_endpoint(inv), "--run-id", run_id, "--zenoh-config", conf]
    mode = profile_mode(inv.profile, name)
    if mode:
        common += ["--mode", mode]
    if name == "recorder":
        live = ["--live", inv.live] if inv.live else []
        # no world to answer world/info in a field run: the settings come with the recorder
        field = ["--config", f"{rundir}/config.json"] if inv.field else []
        return [*base, "record", *common, *field, "--out", f"{rundir}/out/run.mcap",
                "--ready-file", f"{rundir}/out/recorder.ready", *live,
                *(["--live-insecure"] if inv.live and inv.live_insecure else [])]
    if name == "world":
        return [*base, "world", *common, "--config", f"{rundir}/config.json",
                "--checkpoint-dir", f"{rundir}/checkpoints",
                "--join-timeout", repr(inv.join_timeout)]
    k = int(name.removeprefix("robot-"))
    if host.ros2 is not None:  # through its robot's rmw_zenoh router, which reaches ours
        common[1] = host.ros2.router
        return [*base, "agent", *common, "--config", f"{rundir}/config.json",
                "--checkpoint-dir", f"{rundir}/checkpoints", *host.ros2.agent_args(k)]
    return [*base, "agent", *common, "--id", str(k), "--checkpoint-dir",
            f"{rundir}/checkpoints", "--join-timeout", repr(inv.join_timeout)]


def start_script(name: str, argv: Sequence[str], rundir: str) -> str:
    """Start `argv` detached (own session, stdio to logs/NAME.log); pids/NAME.pid holds the
    session id, pids/NAME.rc the exit code once it ends."""
    q = shlex.quote
    inner = (f"echo $$ > pids/{name}.pid; trap true INT TERM; PYTHONUNBUFFERED=1 "
             f"{shlex.join(argv)} > logs/{name}.log 2>&1 < /dev/null; "
             f"echo $? > pids/{name}.rc")
    return (f"cd {q(rundir)} && rm -f pids/{name}.rc pids/{name}.pid && "
            f"(setsid sh -c {q(inner)} > /dev/null 2>&1 < /dev/null &)")


def status_script(names: Sequence[str], rundir: str) -> str:
    """One line per process: `NAME running PID`, `NAME exited RC`, `NAME lost` or `NAME absent`."""
    return (f"cd {shlex.quote(rundir)} 2>/dev/null || exit 3; for n in {' '.join(names)}; do "
            'if [ -f pids/$n.rc ]; then echo "$n exited $(cat pids/$n.rc)"; '
            'elif [ -f pids/$n.pid ] && kill -0 "$(cat pids/$n.pid)" 2>/dev/null; then '
            'echo "$n running $(cat pids/$n.pid)"; '
            'elif [ -f pids/$n.pid ]; then echo "$n lost"; else echo "$n absent"; fi; done')


def signal_script(names: Sequence[str], rundir: str, sig: str = "TERM") -> str:
    """Send `sig` to the process group of every listed process that is still running.

    TERM, not INT, asks a process to stop: a command started in the background by a
    non-interactive shell ignores SIGINT, and an ignored signal stays ignored across exec
    (the swarm processes treat SIGTERM as SIGINT: they close their session and exit)."""
    return (f"cd {shlex.quote(rundir)} 2>/dev/null || exit 0; for n in {' '.join(names)}; do "
            f'[ -f pids/$n.pid ] && [ ! -f pids/$n.rc ] && kill -{sig} "-$(cat pids/$n.pid)" '
            "2>/dev/null; done; true")


def parse_status(text: str) -> dict[str, tuple[str, str]]:
    """`status_script` output -> {name: (state, pid or exit code)}."""
    out: dict[str, tuple[str, str]] = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 2:
            out[parts[0]] = (parts[1], parts[2] if len(parts) > 2 else "")
    return out


def host_files(inv: Inventory, host: Host, zenoh_dir: Path) -> dict[str, list[Path]]:
    """Local files each host needs, by remote subdirectory: its roles' configs and secrets."""
    files: dict[str, list[Path]] = {"zenoh": [zenoh_dir / f"{n}.json5" for n in host.processes]}
    if inv.profile == "secure":
        assert inv.certs is not None
        certs = [inv.certs / "ca.crt"]
        for n in host.processes:
            certs += [inv.certs / f"{n}.crt", inv.certs / f"{n}.key"]
            if n == "router":
                certs.append(inv.certs / "users.txt")
        files["certs"] = certs
    return files


def needs_config(inv: Inventory, host: Host) -> bool:
    """The host gets the run's config.json: the world's, or in a field run (ROS 2 robots,
    no world) the recorder's and the agents'."""
    if inv.field:
        return "recorder" in host.roles or bool(host.robots)
    return "world" in host.roles
