"""The inventory of a deployment (`deploy/hosts.example.toml`): which host runs the router, the
world, the recorder and which robots, and how to reach it by SSH; for `swarm experiment
--cluster ssh:FILE`, which host runs the Dask scheduler and how many workers each host runs.
Every field is checked, by name.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.core.keys import check_run_id
from swarm.core.settings import Settings, SettingsError
from swarm.runtime.deploy.ros2 import Ros2Robots, check_field_run, parse_ros2
from swarm.runtime.profiles import (
    PROFILES,
    SERVER_ROLES,
    DeployError,
    check_certs,
    endpoint_protocol,
)

ROUTER_PORT = 7447


class InventoryError(DeployError):
    """The inventory file is wrong; the message names the file and the field."""


@dataclass(frozen=True)
class Host:
    """One machine of the inventory and what runs on it."""

    name: str
    address: str  # what the other hosts' processes dial (the router's host: every one)
    user: str | None = None
    ssh_port: int = 22
    python: str = "python3"
    workdir: str = "swarm-deploy"
    identity: str | None = None
    ssh_options: tuple[str, ...] = ()
    roles: tuple[str, ...] = ()
    robots: tuple[int, ...] = ()
    workers: int | None = None  # Dask workers of `--cluster ssh:` (one trial each) [its CPUs]
    ssh_address: str | None = None  # what the operator's ssh dials, when not `address`
    ros2: Ros2Robots | None = None  # its robots are ROS 2 robots (`swarm agent --ros2-robot`)

    @property
    def ssh_host(self) -> str:
        """The name or address ssh and scp dial."""
        return self.ssh_address or self.address

    @property
    def target(self) -> str:
        """`user@host` as ssh takes it."""
        return f"{self.user}@{self.ssh_host}" if self.user else self.ssh_host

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
    live: str | None = None  # [HOST:]PORT the recorder serves the run on (`swarm record --live`)
    live_insecure: bool = False
    scheduler: str | None = None  # the host that runs the Dask scheduler (`--cluster ssh:`)

    def host_of(self, process: str) -> Host:
        for h in self.hosts:
            if process in h.processes:
                return h
        raise KeyError(process)

    @property
    def router(self) -> Host:
        return self.host_of("router")

    @property
    def field(self) -> bool:
        """The robots are ROS 2 robots: no world server, the agents end the run."""
        return any(h.ros2 is not None for h in self.hosts)

    def out_dir(self, run_id: str) -> Path:
        return self.out if self.out is not None else Path("runs") / f"deploy-{run_id}"


_TOP = {"run_id", "profile", "certs", "port", "out", "join_timeout", "settings", "defaults",
        "hosts", "zenoh", "live", "live_insecure", "scheduler"}


_HOST = {"address", "ssh_address", "user", "ssh_port", "python", "workdir", "identity",
         "ssh_options", "roles", "robots", "workers", "ros2"}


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
    merged = {**{k: v for k, v in defaults.items() if k in _HOST - {"roles", "robots", "ros2"}},
              **table}
    address = _get(merged, "address", str, where, None, "a host name or IP address")
    if not address:
        raise InventoryError(f"{where}.address: missing (the name or IP address the other "
                             "hosts dial, and ssh too unless ssh_address is given)")
    ssh_address = _get(merged, "ssh_address", str, where, None,
                       "the host name or IP address ssh dials")
    if ssh_address == "":
        raise InventoryError(f"{where}.ssh_address: empty (leave it out to ssh to address)")
    roles = _str_list(merged, "roles", where)
    for r in roles:
        if r not in SERVER_ROLES:
            raise InventoryError(f"{where}.roles: {r!r} is not one of "
                                 f"{', '.join(SERVER_ROLES)} (robots go in `robots`)")
    robots = _get(merged, "robots", list, where, [], "a list of robot ids")
    if not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in robots):
        raise InventoryError(f"{where}.robots: expected robot ids >= 0, got {robots!r}")
    workers = _get(merged, "workers", int, where, None, "a number of Dask workers")
    if workers is not None and workers < 0:
        raise InventoryError(f"{where}.workers: expected 0 or more Dask workers, got {workers}")
    ros2 = (parse_ros2(merged["ros2"], tuple(robots), where, InventoryError)
            if "ros2" in merged else None)
    return Host(
        name=name, address=address,
        user=_get(merged, "user", str, where, None),
        ssh_port=_port(merged, "ssh_port", where, 22),
        python=_get(merged, "python", str, where, "python3", "the path of a Python with "
                    "swarm-map installed"),
        workdir=_get(merged, "workdir", str, where, "swarm-deploy"),
        identity=_get(merged, "identity", str, where, None, "the path of an SSH key"),
        ssh_options=_str_list(merged, "ssh_options", where),
        roles=roles, robots=tuple(robots), workers=workers, ssh_address=ssh_address,
        ros2=ros2)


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
    _unknown(defaults, _HOST - {"address", "ssh_address", "roles", "robots", "ros2"},
             f"{src}: defaults")
    tables = _get(data, "hosts", dict, src, None, "tables [hosts.NAME]")
    if not tables:
        raise InventoryError(f"{src}: hosts: no [hosts.NAME] table; every deployment needs "
                             "at least one host")
    hosts = tuple(_host(name, t, defaults, src) for name, t in tables.items())
    check_field_run(hosts, profile, src, InventoryError)
    field_run = any(h.ros2 is not None for h in hosts)
    for role in SERVER_ROLES:
        if role == "world" and field_run:
            continue  # checked: no world with ROS 2 robots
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
    live = _get(data, "live", str, src, None, "[HOST:]PORT, e.g. \"8765\"")
    if live is not None:
        from swarm.runtime.live import LiveError, parse_address

        try:
            live = str(parse_address(live, f"{src}.live"))
        except LiveError as exc:
            raise InventoryError(str(exc)) from None
    live_insecure = _get(data, "live_insecure", bool, src, False, "true or false")
    scheduler = _get(data, "scheduler", str, src, None, "the name of a [hosts.NAME] table")
    if scheduler is not None and scheduler not in tables:
        raise InventoryError(f"{src}.scheduler: no host named {scheduler!r} (hosts: "
                             f"{', '.join(tables)})")
    return Inventory(source=Path(source), hosts=hosts, settings=settings, profile=profile,
                     certs=Path(certs) if certs else None,
                     port=_port(data, "port", src, ROUTER_PORT), run_id=run_id,
                     out=Path(out) if out else None, join_timeout=float(join_timeout),
                     zenoh=zenoh_extra, live=live, live_insecure=live_insecure,
                     scheduler=scheduler)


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


def router_endpoint(inv: Inventory) -> str:
    """The endpoint every process dials: `tcp|tls/<router host address>:<port>`."""
    return f"{endpoint_protocol(inv.profile)}/{host_spec(inv.router.address)}:{inv.port}"

def host_spec(address: str) -> str:
    return f"[{address}]" if ":" in address else address
