"""Running a swarm on several machines: the inventory and the SSH launcher.

Each process gets its role's Zenoh config from `swarm.runtime.profiles.render_profile` (re-exported
here). The inventory (`deploy/hosts.example.toml`) says which host runs the router, the world, the
recorder and which robots, and how to reach it by SSH. `swarm deploy up | status | down`
start the processes there (`ssh` with BatchMode, `setsid` so they outlive the session), and
at the end fetch every log and the MCAP back with `scp`. Building the command lines is
pure (the functions ending in `_argv` and `_script`); `Deployment` only runs them.

This module imports neither zenoh nor click: the processes it starts open the sessions.
"""

from __future__ import annotations

import json
import secrets
import shlex
import subprocess
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.core.settings import Settings, SettingsError
from swarm.runtime.keys import check_run_id
from swarm.runtime.profiles import (
    PROFILES,
    SERVER_ROLES,
    DeployError,
    check_certs,
    endpoint_protocol,
    profile_mode,
    render_profile,
    roles_of,
)

__all__ = ["PROFILES", "DeployError", "Deployment", "Host", "Inventory", "InventoryError",
           "RemoteError", "load_inventory", "parse_inventory", "render_profile", "roles_of"]

ROUTER_PORT = 7447


class InventoryError(DeployError):
    """The inventory file is wrong; the message names the file and the field."""


class RemoteError(RuntimeError):
    """A command on a host failed (SSH unreachable, a process that did not start...)."""


# --- the inventory -----------------------------------------------------------------------


@dataclass(frozen=True)
class Host:
    """One machine of the inventory and what runs on it."""

    name: str
    address: str
    user: str | None = None
    ssh_port: int = 22
    python: str = "python3"
    workdir: str = "swarm-deploy"
    identity: str | None = None
    ssh_options: tuple[str, ...] = ()
    roles: tuple[str, ...] = ()
    robots: tuple[int, ...] = ()

    @property
    def target(self) -> str:
        """`user@address` as ssh takes it."""
        return f"{self.user}@{self.address}" if self.user else self.address

    @property
    def processes(self) -> list[str]:
        """The process names this host runs, in start order."""
        return [r for r in SERVER_ROLES if r in self.roles] + [f"robot-{k}" for k in self.robots]


@dataclass(frozen=True)
class Inventory:
    """A deployment: hosts, the run's settings, the profile and where the logs come back."""

    source: Path
    hosts: tuple[Host, ...]
    settings: Settings
    profile: str = "lan"
    certs: Path | None = None
    port: int = ROUTER_PORT
    run_id: str | None = None
    out: Path | None = None
    join_timeout: float = 60.0
    zenoh: Mapping[str, Any] = field(default_factory=dict)

    def host_of(self, process: str) -> Host:
        for h in self.hosts:
            if process in h.processes:
                return h
        raise KeyError(process)

    @property
    def router(self) -> Host:
        return self.host_of("router")

    def out_dir(self, run_id: str) -> Path:
        return self.out if self.out is not None else Path("runs") / f"deploy-{run_id}"


_TOP = {"run_id", "profile", "certs", "port", "out", "join_timeout", "settings", "defaults",
        "hosts", "zenoh"}
_HOST = {"address", "user", "ssh_port", "python", "workdir", "identity", "ssh_options", "roles",
         "robots"}


def _get(table: Mapping[str, Any], key: str, kinds: type | tuple[type, ...], where: str,
         default: Any = None, what: str = "") -> Any:
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, bool) and bool not in (kinds if isinstance(kinds, tuple) else (kinds,)):
        value = object()  # true/false is not a number here
    if not isinstance(value, kinds):
        names = what or (kinds.__name__ if isinstance(kinds, type) else
                         " or ".join(k.__name__ for k in kinds))
        raise InventoryError(f"{where}.{key}: expected {names}, got {table[key]!r}")
    return value


def _unknown(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    for key in table:
        if key not in allowed:
            raise InventoryError(f"{where}.{key}: unknown field (expected one of "
                                 f"{', '.join(sorted(allowed))})")


def _port(table: Mapping[str, Any], key: str, where: str, default: int) -> int:
    value = _get(table, key, int, where, default, "an integer port")
    if not 1 <= value <= 65535:
        raise InventoryError(f"{where}.{key}: port {value} is not in 1..65535")
    return value


def _str_list(table: Mapping[str, Any], key: str, where: str) -> tuple[str, ...]:
    value = _get(table, key, list, where, [], "a list of strings")
    if not all(isinstance(v, str) for v in value):
        raise InventoryError(f"{where}.{key}: expected a list of strings, got {value!r}")
    return tuple(value)


def _host(name: str, table: Any, defaults: Mapping[str, Any], src: str) -> Host:
    where = f"{src}: hosts.{name}"
    if not isinstance(table, dict):
        raise InventoryError(f"{where}: expected a table ([hosts.{name}])")
    _unknown(table, _HOST, where)
    merged = {**{k: v for k, v in defaults.items() if k in _HOST - {"roles", "robots"}},
              **table}
    address = _get(merged, "address", str, where, None, "a host name or IP address")
    if not address:
        raise InventoryError(f"{where}.address: missing (the name or IP address ssh dials)")
    roles = _str_list(merged, "roles", where)
    for r in roles:
        if r not in SERVER_ROLES:
            raise InventoryError(f"{where}.roles: {r!r} is not one of "
                                 f"{', '.join(SERVER_ROLES)} (robots go in `robots`)")
    robots = _get(merged, "robots", list, where, [], "a list of robot ids")
    if not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in robots):
        raise InventoryError(f"{where}.robots: expected robot ids >= 0, got {robots!r}")
    return Host(
        name=name, address=address,
        user=_get(merged, "user", str, where, None),
        ssh_port=_port(merged, "ssh_port", where, 22),
        python=_get(merged, "python", str, where, "python3", "the path of a Python with "
                    "swarm-map installed"),
        workdir=_get(merged, "workdir", str, where, "swarm-deploy"),
        identity=_get(merged, "identity", str, where, None, "the path of an SSH key"),
        ssh_options=_str_list(merged, "ssh_options", where),
        roles=roles, robots=tuple(robots))


def parse_inventory(data: Mapping[str, Any], source: str | Path = "hosts.toml") -> Inventory:
    """An inventory from a decoded TOML table; InventoryError names the field that is wrong."""
    src = str(source)
    _unknown(data, _TOP, src)
    profile = _get(data, "profile", str, src, "lan")
    if profile not in PROFILES:
        raise InventoryError(f"{src}.profile: {profile!r} is not one of {', '.join(PROFILES)}")
    st = _get(data, "settings", dict, src, {}, "a table ([settings])")
    try:
        overrides = _str_list(st, "set", f"{src}: settings")
        base = Settings().replace(**{k: v for k, v in st.items() if k != "set"})
        settings = base.with_overrides(list(overrides))
        Settings.from_dict(settings.to_dict())  # types checked as a log would be read
    except SettingsError as exc:
        raise InventoryError(f"{src}: settings: {exc}") from None
    defaults = _get(data, "defaults", dict, src, {}, "a table ([defaults])")
    _unknown(defaults, _HOST - {"address", "roles", "robots"}, f"{src}: defaults")
    tables = _get(data, "hosts", dict, src, None, "tables [hosts.NAME]")
    if not tables:
        raise InventoryError(f"{src}: hosts: no [hosts.NAME] table; every deployment needs "
                             "at least one host")
    hosts = tuple(_host(name, t, defaults, src) for name, t in tables.items())
    for role in SERVER_ROLES:
        on = [h.name for h in hosts if role in h.roles]
        if len(on) != 1:
            raise InventoryError(f"{src}: hosts.*.roles: {role!r} must be on exactly one host"
                                 f" (found {', '.join(on) if on else 'none'})")
    seen: dict[int, str] = {}
    for h in hosts:
        for k in h.robots:
            if k in seen:
                raise InventoryError(f"{src}: hosts.{h.name}.robots: robot {k} is also on "
                                     f"{seen[k]}")
            if k >= settings.robots:
                raise InventoryError(f"{src}: hosts.{h.name}.robots: robot {k}, but "
                                     f"settings.robots = {settings.robots} (ids 0.."
                                     f"{settings.robots - 1})")
            seen[k] = h.name
    missing = sorted(set(range(settings.robots)) - set(seen))
    if missing:
        raise InventoryError(f"{src}: hosts.*.robots: no host runs robot(s) "
                             f"{', '.join(map(str, missing))} of settings.robots = "
                             f"{settings.robots}")
    run_id = _get(data, "run_id", str, src, None)
    if run_id is not None:
        try:
            check_run_id(run_id)
        except ValueError as exc:
            raise InventoryError(f"{src}.run_id: {exc}") from None
    certs = _get(data, "certs", str, src, None, "the path of make-certs.sh's output")
    if profile == "secure" and certs is None:
        raise InventoryError(f"{src}.certs: the secure profile needs the certificate "
                             "directory (deploy/make-certs.sh -o DIR ...)")
    join_timeout = _get(data, "join_timeout", (int, float), src, 60.0, "seconds")
    out = _get(data, "out", str, src, None, "a local directory")
    zenoh_extra = _get(data, "zenoh", dict, src, {}, "a table ([zenoh])")
    return Inventory(source=Path(source), hosts=hosts, settings=settings, profile=profile,
                     certs=Path(certs) if certs else None,
                     port=_port(data, "port", src, ROUTER_PORT), run_id=run_id,
                     out=Path(out) if out else None, join_timeout=float(join_timeout),
                     zenoh=zenoh_extra)


def load_inventory(path: str | Path) -> Inventory:
    """Read and check an inventory file (TOML)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise InventoryError(f"{p}: no such inventory file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InventoryError(f"{p}: not valid TOML: {exc}") from None
    inv = parse_inventory(data, p)
    if inv.profile == "secure":
        roles = [r for h in inv.hosts for r in h.processes]
        check_certs(inv.certs, roles)
    return inv


# --- command lines (pure) ----------------------------------------------------------------


def _host_spec(address: str) -> str:
    return f"[{address}]" if ":" in address else address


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
    return f"{user}{_host_spec(host.address)}:{path}"


def upload_argv(host: Host, files: Sequence[str | Path], remote_dir: str) -> list[str]:
    """`scp` copying local `files` into `remote_dir` on `host`."""
    return [*_scp_base(host), *(str(f) for f in files), _remote(host, remote_dir.rstrip("/") + "/")]


def download_argv(host: Host, remote_paths: Sequence[str], local_dir: str | Path) -> list[str]:
    """`scp` copying `remote_paths` (globs allowed) from `host` into `local_dir`."""
    return [*_scp_base(host), *(_remote(host, p) for p in remote_paths), str(local_dir)]


def router_endpoint(inv: Inventory) -> str:
    """The endpoint every process dials: `tcp|tls/<router host address>:<port>`."""
    return f"{endpoint_protocol(inv.profile)}/{_host_spec(inv.router.address)}:{inv.port}"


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
        return [*base, "record", *common, "--out", f"{rundir}/out/run.mcap",
                "--ready-file", f"{rundir}/out/recorder.ready"]
    if name == "world":
        return [*base, "world", *common, "--config", f"{rundir}/config.json",
                "--checkpoint-dir", f"{rundir}/checkpoints",
                "--join-timeout", f"{inv.join_timeout:g}"]
    k = int(name.removeprefix("robot-"))
    return [*base, "agent", *common, "--id", str(k), "--checkpoint-dir",
            f"{rundir}/checkpoints", "--join-timeout", f"{inv.join_timeout:g}"]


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


# --- running it ----------------------------------------------------------------------------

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
            if rundir is None:
                out.update({n: ("absent", "") for n in mine})
                continue
            proc = self.runner(ssh_argv(h, status_script(mine, rundir)))
            if proc.returncode != 0:
                out.update({n: ("unreachable", proc.stderr.strip()[-80:]) for n in mine})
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
        world_host = inv.host_of("world")
        world_file = Path(settings.world)
        extra_files: list[Path] = []
        if world_file.suffix == ".toml" and world_file.is_file():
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
            if h is world_host:
                self.copy(upload_argv(h, [config, *extra_files], self.rundirs[h.name]), h)
        self._save("up")
        router = inv.router
        self._start(router, ["router"])
        self._wait_file(router, "router", f"{self.rundirs[router.name]}/out/router.ready", 30)
        recorder = inv.host_of("recorder")
        self._start(recorder, ["recorder"])
        self._wait_file(recorder, "recorder",
                        f"{self.rundirs[recorder.name]}/out/recorder.ready", 60)
        self._start(world_host, ["world"])
        for h in inv.hosts:
            agents = [n for n in h.processes if n.startswith("robot-")]
            if agents:
                self._start(h, agents)
        self.echo(f"run {self.run_id} is up; router at {router_endpoint(inv)}")

    def wait(self, timeout: float | None = None, poll: float = 2.0) -> bool:
        """Until the world process ends (True) or `timeout` [s] passes (False)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while deadline is None or time.monotonic() < deadline:
            if self.statuses(["world"]).get("world", ("absent", ""))[0] != "running":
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


def status_table(statuses: Mapping[str, tuple[str, str]], inv: Inventory) -> str:
    """`swarm deploy status` output: one line per process."""
    lines = []
    for h in inv.hosts:
        for n in h.processes:
            state, detail = statuses.get(n, ("absent", ""))
            label = {"running": f"running (pid {detail})", "exited": f"exited ({detail})"}.get(
                state, state)
            lines.append(f"{n:<10} {h.name:<12} {h.target:<24} {label}")
    return "\n".join(lines)

