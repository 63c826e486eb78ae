"""Zenoh configs of the swarm processes: mode, endpoints, shared memory, a profile file.

Multicast scouting is off and every process connects to explicit endpoints; peers listen so
that they can gossip-connect to each other.
"""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Iterable, Sequence
from typing import Any

import zenoh

MODES = ("peer", "client", "router")


PEER_DEFAULT_LISTEN = "tcp/127.0.0.1:0"


_PORTED_PROTOCOLS = {"tcp": socket.SOCK_STREAM, "tls": socket.SOCK_STREAM, "ws": socket.SOCK_STREAM,
                     "udp": socket.SOCK_DGRAM, "quic": socket.SOCK_DGRAM}


class TransportError(RuntimeError):
    """A Zenoh configuration or connection problem, worded for the person running the swarm."""


def split_endpoint(endpoint: str) -> tuple[str, str, str]:
    """'tcp/host:port?meta#cfg' -> ('tcp', 'host:port', '?meta#cfg')."""
    proto, _, rest = endpoint.partition("/")
    cut = min((i for i in (rest.find("?"), rest.find("#")) if i >= 0), default=len(rest))
    return proto, rest[:cut], rest[cut:]


def split_host_port(address: str) -> tuple[str, str]:
    """'host:port' -> ('host', 'port'); an IPv6 host keeps its brackets."""
    host, _, port = address.rpartition(":")
    return host, port


LAN_LISTEN = "tcp/0.0.0.0:0"  # the `lan` profile's listen endpoint: every interface
_SECURED = ("tls", "quic")  # protocols that need certificates from a config file
# A swarm routed through one router (more robots than a peer mesh takes): a starved agent's
# full queue can hold the router's reader of another link for as long as it takes the
# agent to drain it, so nothing may close a live link sooner than that (docs/design.md,
# liveliness under CPU starvation).
ROUTED_LEASE_MS = 60_000  # a frozen process is declared gone after this
ROUTED_BLOCK_CLOSE_US = 60_000_000  # a put waits this long for room before the link closes


def routed_swarm_config() -> dict:
    """The link settings of every process of a routed swarm, as a Zenoh config tree."""
    return {"transport": {"link": {"tx": {
        "lease": ROUTED_LEASE_MS,
        "queue": {"congestion_control": {"block": {"wait_before_close": ROUTED_BLOCK_CLOSE_US}}},
    }}}}


def is_loopback(endpoint: str) -> bool:
    """Whether an endpoint's host is this machine (127.0.0.0/8, ::1 or localhost)."""
    proto, address, _ = split_endpoint(endpoint)
    if proto not in _PORTED_PROTOCOLS:
        return True  # unix sockets and the like never leave the host
    host = split_host_port(address)[0].strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost: another machine


def remote_listen(connect: Sequence[str], config_file: str | None) -> str | None:
    """The listen endpoint a peer needs when it dials a router on another host without a
    config file: the `lan` profile's, since the default listens on loopback only and peers
    on other hosts could not reach it. None when the default fits.

    Raises:
        TransportError: for a TLS or QUIC router with no config file (certificates needed).
    """
    if config_file is not None:
        return None
    remote = [ep for ep in connect if not is_loopback(ep)]
    for ep in remote:
        if split_endpoint(ep)[0] in _SECURED:
            raise TransportError(
                f"--connect {ep}: a {split_endpoint(ep)[0]} router needs certificates; pass "
                "--zenoh-config with this role's file of the secure profile "
                "(`swarm deploy profile secure ROLE --certs DIR`)")
    return LAN_LISTEN if remote else None


def check_endpoints(key: str, endpoints: Any) -> list[str]:
    """`endpoints` as a list of endpoint strings, or TransportError naming `key`."""
    if isinstance(endpoints, str) or not isinstance(endpoints, Iterable):
        raise TransportError(f"{key}: expected a list of endpoints, got {endpoints!r}")
    out = []
    for ep in endpoints:
        if not isinstance(ep, str):
            raise TransportError(f"{key}: endpoint {ep!r} is not a string")
        proto, address, _ = split_endpoint(ep)
        if not proto or not address:
            raise TransportError(
                f"{key}: endpoint {ep!r} is not of the form <protocol>/<address>, "
                "e.g. tcp/127.0.0.1:7447"
            )
        if proto in _PORTED_PROTOCOLS:
            host, port = split_host_port(address)
            if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
                raise TransportError(
                    f"{key}: endpoint {ep!r} needs <host>:<port> with a port in 0..65535"
                )
        out.append(ep)
    return out


def _insert(conf: zenoh.Config, key: str, value: Any) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except zenoh.ZError as e:
        raise TransportError(f"zenoh config {key} = {json.dumps(value)} was refused: {e}") from e


def _get(conf: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(conf.get_json(key))
    except (zenoh.ZError, ValueError):
        return None


def _check_int(key: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise TransportError(f"{key}: expected an integer >= {low}, got {value!r}")
    return value


def zenoh_config(
    *,
    mode: str = "peer",
    connect: Sequence[str] = (),
    listen: Sequence[str] | None = None,
    config_file: str | None = None,
    shared_memory: bool | None = None,
    lease_ms: int | None = None,
    connect_timeout_ms: int | None = None,
) -> zenoh.Config:
    """A Zenoh config: the JSON5 file when given, then these flags on top of it.

    Args:
        mode: "peer", "client" or "router".
        connect: endpoints to connect to (the router's); empty keeps the file's.
        listen: endpoints to listen on; None keeps the file's, and for a peer whose file
            does not set them, listens on `tcp/127.0.0.1:0` so that peers gossip-connect.
        config_file: a Zenoh JSON5 config read first.
        shared_memory: same-host shared memory for large payloads. None: off unless the
            file turns it on, since each agent then maps the whole shared pool (its RSS
            grows several times over).
        lease_ms: link lease [ms]; a frozen peer is declared dead after it.
        connect_timeout_ms: how long `open` waits for the connect endpoints; 0 fails at
            once, -1 waits for the router.

    Raises:
        TransportError: naming the key and the value that was wrong.
    """
    if mode not in MODES:
        raise TransportError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
    if config_file is not None:
        try:
            conf = zenoh.Config.from_file(config_file)
        except zenoh.ZError as e:
            raise TransportError(f"zenoh config file {config_file}: {e}") from e
    else:
        conf = zenoh.Config()
    default_listen = _get(zenoh.Config(), "listen/endpoints")

    _insert(conf, "mode", mode)
    connect = check_endpoints("connect/endpoints", connect)
    if connect:
        _insert(conf, "connect/endpoints", connect)
    if listen is not None:
        _insert(conf, "listen/endpoints", check_endpoints("listen/endpoints", listen))
    elif mode == "peer" and _get(conf, "listen/endpoints") == default_listen:
        _insert(conf, "listen/endpoints", [PEER_DEFAULT_LISTEN])
    _insert(conf, "scouting/multicast/enabled", False)
    if mode == "router" and not (config_file is not None and _file_sets(config_file, "delay")):
        # zenoh spends `scouting/delay` in `open` looking for peers; with multicast off a
        # router has nobody to find, and waiting only delays every run's start
        _insert(conf, "scouting/delay", 0)
    if shared_memory is None:
        shared_memory = bool(_get(conf, "transport/shared_memory/enabled")) \
            if config_file is not None and _file_sets(config_file, "shared_memory") else False
    if shared_memory is not None:
        if not isinstance(shared_memory, bool):
            raise TransportError(
                f"transport/shared_memory/enabled: expected true/false, got {shared_memory!r}"
            )
        _insert(conf, "transport/shared_memory/enabled", shared_memory)
    if lease_ms is not None:
        _insert(conf, "transport/link/tx/lease", _check_int("transport/link/tx/lease", lease_ms, 1))
    if connect_timeout_ms is not None:
        _insert(conf, "connect/timeout_ms", _check_int("connect/timeout_ms", connect_timeout_ms, -1))
    return conf


def _file_sets(config_file: str, word: str) -> bool:
    """Whether a JSON5 config file mentions a key (its own choice wins over our default)."""
    try:
        with open(config_file, encoding="utf-8") as f:
            return word in f.read()
    except OSError:
        return False


def _endpoints_of(conf: zenoh.Config, key: str) -> list[str]:
    """Endpoints under `key`, resolving the per-mode form {"router": [...], "peer": [...]}."""
    value = _get(conf, key)
    if isinstance(value, dict):
        value = value.get(_get(conf, "mode") or "peer", [])
    return [str(v) for v in value or []]


def uses_tls(conf: zenoh.Config) -> bool:
    """Whether a config secures its links (the `secure` profile): TLS or QUIC endpoints, a
    TLS-only protocol list, or TLS certificates."""
    endpoints = _endpoints_of(conf, "connect/endpoints") + _endpoints_of(conf, "listen/endpoints")
    protocols = _get(conf, "transport/link/protocols") or []
    return (any(split_endpoint(ep)[0] in _SECURED for ep in endpoints)
            or any(p in _SECURED for p in protocols)
            or _get(conf, "transport/link/tls/root_ca_certificate") is not None)


def open_error(conf: zenoh.Config, err: Exception) -> TransportError:
    """Zenoh's failure to open a session with `conf`, said as what to do about it."""
    text = str(err)
    connect = _endpoints_of(conf, "connect/endpoints")
    listen = _endpoints_of(conf, "listen/endpoints")
    if "Unable to connect" in text and connect:
        where = ", ".join(connect)
        return TransportError(
            f"cannot reach the router at {where}; start one with "
            f"`swarm router --listen {connect[0]}` or pass --connect"
        )
    if "listener" in text or "socket address" in text or "in use" in text:
        return TransportError(f"cannot listen on {', '.join(listen) or '(none)'}: {text}")
    return TransportError(f"cannot open a zenoh session ({_get(conf, 'mode')}): {text}")


def _free_port(host: str, kind: int = socket.SOCK_STREAM) -> int:
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, kind) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """`tcp/<host>:<port>` with a port that was free a moment ago."""
    port = _free_port(host)
    return f"tcp/[{host.strip('[]')}]:{port}" if ":" in host else f"tcp/{host}:{port}"


def resolve_port_zero(endpoint: str) -> str:
    """An endpoint with port 0 -> the same endpoint with a port that is free now."""
    proto, address, tail = split_endpoint(endpoint)
    if proto not in _PORTED_PROTOCOLS:
        return endpoint
    host, port = split_host_port(address)
    if port != "0":
        return endpoint
    return f"{proto}/{host}:{_free_port(host, _PORTED_PROTOCOLS[proto])}{tail}"
