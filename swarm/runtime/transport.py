"""Zenoh plumbing for the swarm processes: config, sessions, presence, mailboxes, the router.

This is the only module of `swarm` that imports zenoh; only the processes (world server,
robot agents, router, recorder, launcher) import it, never `swarm/__init__.py`.

Facts it relies on (see NOTES-zenoh.md): a session must always be closed, even on
SIGINT/SIGTERM, or the process can hang at exit; multicast scouting is off and every
process connects to explicit endpoints; peers must listen to gossip-connect to each other;
liveliness subscribers need `history=True`; anything that must arrive uses
`CongestionControl.BLOCK`.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import zenoh

log = logging.getLogger(__name__)

MODES = ("peer", "client", "router")
PEER_DEFAULT_LISTEN = "tcp/127.0.0.1:0"
_PORTED_PROTOCOLS = {"tcp": socket.SOCK_STREAM, "tls": socket.SOCK_STREAM, "ws": socket.SOCK_STREAM,
                     "udp": socket.SOCK_DGRAM, "quic": socket.SOCK_DGRAM}


class TransportError(RuntimeError):
    """A Zenoh configuration or connection problem, worded for the person running the swarm."""


# --- configuration -----------------------------------------------------------------------


def _split_endpoint(endpoint: str) -> tuple[str, str, str]:
    """'tcp/host:port?meta#cfg' -> ('tcp', 'host:port', '?meta#cfg')."""
    proto, _, rest = endpoint.partition("/")
    cut = min((i for i in (rest.find("?"), rest.find("#")) if i >= 0), default=len(rest))
    return proto, rest[:cut], rest[cut:]


def _split_host_port(address: str) -> tuple[str, str]:
    host, _, port = address.rpartition(":")
    return host, port


def _check_endpoints(key: str, endpoints: Any) -> list[str]:
    if isinstance(endpoints, str) or not isinstance(endpoints, Iterable):
        raise TransportError(f"{key}: expected a list of endpoints, got {endpoints!r}")
    out = []
    for ep in endpoints:
        if not isinstance(ep, str):
            raise TransportError(f"{key}: endpoint {ep!r} is not a string")
        proto, address, _ = _split_endpoint(ep)
        if not proto or not address:
            raise TransportError(
                f"{key}: endpoint {ep!r} is not of the form <protocol>/<address>, "
                "e.g. tcp/127.0.0.1:7447"
            )
        if proto in _PORTED_PROTOCOLS:
            host, port = _split_host_port(address)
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
            file turns it on. Measured here (10 robots, 400 ticks): with it on, each agent
            maps the shared pool and peaks at 301 MB RSS (91 MB anonymous) instead of 98 MB.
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
    connect = _check_endpoints("connect/endpoints", connect)
    if connect:
        _insert(conf, "connect/endpoints", connect)
    if listen is not None:
        _insert(conf, "listen/endpoints", _check_endpoints("listen/endpoints", listen))
    elif mode == "peer" and _get(conf, "listen/endpoints") == default_listen:
        _insert(conf, "listen/endpoints", [PEER_DEFAULT_LISTEN])
    _insert(conf, "scouting/multicast/enabled", False)
    if mode == "router" and not (config_file is not None and _file_sets(config_file, "delay")):
        # zenoh spends `scouting/delay` (500 ms) in `open` looking for peers; with multicast
        # off a router has nobody to find, and every `swarm run` waited for it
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


def _open_error(conf: zenoh.Config, err: Exception) -> TransportError:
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


@contextmanager
def open_session(conf: zenoh.Config) -> Iterator[zenoh.Session]:
    """A Zenoh session that is closed however the block ends.

    Raises:
        TransportError: when the session cannot open (router down, port taken...).
    """
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        raise _open_error(conf, e) from e
    try:
        yield session
    finally:
        session.close()


# --- stopping ----------------------------------------------------------------------------


class StopFlag:
    """SIGINT/SIGTERM set a flag that the main loop polls; nothing exits from the handler.

    So the main loop leaves its `with open_session(...)` block normally and the session is
    closed (a process exiting with an open session can hang). Outside the main thread
    no handler can be installed and the flag is only set by `.set()`.
    """

    def __init__(self, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self._event = threading.Event()
        self._previous: dict[int, Any] = {}
        self.signum: int | None = None
        if threading.current_thread() is threading.main_thread():
            for sig in signals:
                self._previous[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: object) -> None:
        self.signum = signum
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until stopped or `timeout` [s] passes; True when stopped."""
        return self._event.wait(timeout)

    def set(self) -> None:
        self._event.set()

    def restore(self) -> None:
        """Put back the signal handlers that were there before."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def __enter__(self) -> StopFlag:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.restore()


# --- endpoints and the router ------------------------------------------------------------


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


def _resolve_port_zero(endpoint: str) -> str:
    """An endpoint with port 0 -> the same endpoint with a port that is free now."""
    proto, address, tail = _split_endpoint(endpoint)
    if proto not in _PORTED_PROTOCOLS:
        return endpoint
    host, port = _split_host_port(address)
    if port != "0":
        return endpoint
    return f"{proto}/{host}:{_free_port(host, _PORTED_PROTOCOLS[proto])}{tail}"


def _write_json_atomic(path: str, value: Any) -> None:
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".ready-")
    with os.fdopen(fd, "w") as f:
        json.dump(value, f)
    os.replace(tmp, path)


def run_router(
    listen: Sequence[str],
    *,
    config_file: str | None = None,
    stop: StopFlag | None = None,
    ready_file: str | None = None,
) -> None:
    """Run a Zenoh router on `listen` until `stop` is set (by default: SIGINT/SIGTERM).

    A port 0 is replaced by a port picked free just before opening (retried if another
    process grabs it first): zenoh 1.10 reports the bound port only through its admin space,
    which is off by default and would expose the router's state to every client.
    `ready_file`, when given, receives the JSON list of the endpoints listened on, written
    atomically once the router is open.
    """
    listen = _check_endpoints("listen/endpoints", listen)
    if not listen:
        raise TransportError("listen/endpoints: a router needs at least one endpoint")
    own_stop = stop is None
    stop = stop if stop is not None else StopFlag()
    try:
        session, endpoints = _open_router(listen, config_file)
        try:
            log.info("router listening on %s", ", ".join(endpoints))
            if ready_file:
                _write_json_atomic(ready_file, endpoints)
            while not stop.wait(1.0):
                pass
        finally:
            session.close()
    finally:
        if own_stop:
            stop.restore()


def _open_router(listen: list[str], config_file: str | None) -> tuple[zenoh.Session, list[str]]:
    picks_port = any(_split_host_port(_split_endpoint(ep)[1])[1] == "0" for ep in listen)
    for attempt in range(5):
        endpoints = [_resolve_port_zero(ep) for ep in listen]
        conf = zenoh_config(mode="router", listen=endpoints, config_file=config_file)
        try:
            return zenoh.open(conf), endpoints
        except zenoh.ZError as e:
            if picks_port and "in use" in str(e) and attempt < 4:
                continue
            raise _open_error(conf, e) from e
    raise AssertionError("unreachable")


# --- presence ----------------------------------------------------------------------------


def _prefix(prefix: str) -> str:
    return prefix if prefix.endswith("/") else prefix + "/"


def declare_token(session: zenoh.Session, prefix: str, suffix: str) -> zenoh.LivelinessToken:
    """Announce `<prefix>alive/<suffix>` (e.g. `robot/3`) until undeclared or the process dies."""
    return session.liveliness().declare_token(f"{_prefix(prefix)}alive/{suffix}")


class Presence:
    """Who is alive under `<prefix>alive/**`, kept up to date by liveliness tokens.

    Suffixes are what follows `alive/`: `robot/3`, `world`, `recorder`. The optional
    `on_join` / `on_leave` run on zenoh's callback thread; an exception in them is logged.
    """

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        *,
        on_join: Callable[[str], Any] | None = None,
        on_leave: Callable[[str], Any] | None = None,
    ) -> None:
        self._base = f"{_prefix(prefix)}alive/"
        self._on_join = on_join
        self._on_leave = on_leave
        self._alive: set[str] = set()
        self._cond = threading.Condition()
        self._sub = session.liveliness().declare_subscriber(
            self._base + "**", self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if not key.startswith(self._base):
            return
        suffix = key[len(self._base):]
        joined = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            changed = (suffix not in self._alive) if joined else (suffix in self._alive)
            if joined:
                self._alive.add(suffix)
            else:
                self._alive.discard(suffix)
            self._cond.notify_all()
        hook = self._on_join if joined else self._on_leave
        if changed and hook is not None:
            try:
                hook(suffix)
            except Exception:
                log.exception("presence callback failed for %s", suffix)

    def alive(self) -> frozenset[str]:
        with self._cond:
            return frozenset(self._alive)

    def is_alive(self, suffix: str) -> bool:
        with self._cond:
            return suffix in self._alive

    def wait_for(self, suffix: str, timeout: float | None = None) -> bool:
        """Block until `suffix` is alive or `timeout` [s] passes; True if alive."""
        with self._cond:
            return self._cond.wait_for(lambda: suffix in self._alive, timeout)

    def wait_gone(self, suffix: str, timeout: float | None = None) -> bool:
        """Block until `suffix` is not alive or `timeout` [s] passes; True if gone."""
        with self._cond:
            return self._cond.wait_for(lambda: suffix not in self._alive, timeout)

    def close(self) -> None:
        self._sub.undeclare()

    def __enter__(self) -> Presence:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


# --- messages ----------------------------------------------------------------------------


def publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher whose messages are not dropped: reliable, congestion control BLOCK."""
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def put(session: zenoh.Session, key: str, payload: bytes) -> None:
    """A one-off put that is not dropped (congestion control BLOCK)."""
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


class Publishers:
    """Declared publishers (as `publisher`), one per key, made on first use: for the keys
    a process puts on every tick. A declared publisher's put skips resolving the key
    each time (1 kB on loopback: 5.8 -> 2.9 us per put)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.z = session
        self._pubs: dict[str, zenoh.Publisher] = {}

    def put(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = publisher(self.z, key)
        pub.put(payload)

    def close(self) -> None:
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except Exception:  # the session may be closing
                pass
        self._pubs.clear()


_WAKE = b"\x00swarm-mailbox-wake:"  # a wake-up's payload prefix (never a msgpack message)


def _wake_key(expr: str) -> str:
    """A key that the key expression `expr` matches, for the mailbox's own wake-ups."""
    chunks = ["_mailbox_wake" if "*" in c else c for c in expr.split("/")]
    return "/".join(chunks)


class Mailbox:
    """Messages on key expressions, queued until the owner's main loop reads them.

    The first key expression feeds a zenoh FIFO channel that the reader blocks on inside
    zenoh (`get`), so a message reaches the main thread without passing through another
    Python thread: per message that is about a third less CPU than a callback thread that
    hands it over (measured in `swarm bench`'s round trip, and on whole runs). Further key
    expressions (the agent's shares) go through a callback that queues the message and
    wakes the reader. What the loop sees depends only on what arrived, in arrival order
    per key expression.

    `get(timeout)` must return when nothing came: a waker thread, polling a few times per
    timeout, puts a wake-up on a key the expression matches, for this session only
    (`Locality.SESSION_LOCAL`: it never reaches the network). A full channel (`capacity`
    messages waiting) holds zenoh back instead of dropping messages, so a flood is read,
    validated and counted by its reader like any other message. DELETE samples are
    skipped, and so are wake-ups of other mailboxes of the same session.
    """

    def __init__(self, session: zenoh.Session, key: str | Sequence[str], *,
                 capacity: int = 4096) -> None:
        from collections import deque

        keys = [key] if isinstance(key, str) else list(key)
        self.key = keys[0] if len(keys) == 1 else ",".join(keys)
        self.capacity = capacity
        self._z = session
        self._token = _WAKE + os.urandom(8).hex().encode()
        self._wake_key = _wake_key(keys[0])
        self._gen = 0  # the blocking `get` in progress (its wake-ups name it)
        self._deadline: float | None = None  # when that get times out (None: no get blocks)
        self._period = 0.05  # the waker's poll [s]: half the shortest timeout asked for
        self._closed = False
        self._waker: threading.Thread | None = None
        self._extra: deque[tuple[str, bytes]] = deque()  # what the callbacks queued
        self._sub = session.declare_subscriber(keys[0], zenoh.handlers.FifoChannel(capacity))
        self._others = [session.declare_subscriber(k, self._on_sample) for k in keys[1:]]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Callback of the further key expressions: queue, and wake a blocked reader."""
        try:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            self._extra.append((str(sample.key_expr), sample.payload.to_bytes()))
            if self._deadline is not None:
                self._wake(-1)
        except Exception:  # never raise into zenoh
            log.exception("mailbox %s: callback failed", self.key)

    def _wake(self, gen: int) -> None:
        self._z.put(self._wake_key, self._token + b":%d" % gen,
                    allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def _waker_loop(self) -> None:
        while not self._closed:
            time.sleep(self._period)
            deadline, gen = self._deadline, self._gen
            if deadline is not None and time.monotonic() >= deadline:
                try:
                    self._wake(gen)
                except Exception:  # the session is closing
                    return

    def _item(self, sample: Any) -> tuple[str, bytes] | int | None:
        """(key, payload) of a sample; the generation of one of our wake-ups; None to skip."""
        if sample.kind != zenoh.SampleKind.PUT:
            return None
        payload = sample.payload.to_bytes()
        if payload.startswith(_WAKE):
            if payload.startswith(self._token):
                try:
                    return int(payload[len(self._token) + 1:])
                except ValueError:
                    return None
            return None  # another mailbox's wake-up (the token is never on the network)
        return (str(sample.key_expr), payload)

    def get(self, timeout: float | None = None) -> tuple[str, bytes] | None:
        """The next (key, payload), waiting at most `timeout` [s] (None: forever)."""
        while True:  # what is already there
            if self._extra:
                return self._extra.popleft()
            if self._closed:
                return None
            sample = self._sub.try_recv()
            if sample is None:
                break
            item = self._item(sample)
            if isinstance(item, tuple):
                return item
        if timeout == 0:
            return None
        deadline = None if timeout is None else time.monotonic() + timeout
        if timeout is not None:
            self._period = min(self._period, max(timeout / 2, 0.005))
            if self._waker is None:
                self._waker = threading.Thread(target=self._waker_loop, daemon=True,
                                               name=f"mailbox-waker {self.key}")
                self._waker.start()
        self._gen += 1
        gen = self._gen
        self._deadline = deadline if deadline is not None else float("inf")
        try:
            while True:
                if self._extra:
                    return self._extra.popleft()
                try:
                    sample = self._sub.recv()  # in zenoh, without the GIL
                except Exception:  # the subscriber was undeclared
                    return None
                item = self._item(sample)
                if isinstance(item, tuple):
                    return item
                if item == gen and deadline is not None and time.monotonic() >= deadline:
                    return self._extra.popleft() if self._extra else None
        finally:
            self._deadline = None

    def drain(self) -> list[tuple[str, bytes]]:
        """Everything queued now, without waiting: what the further key expressions
        brought, then the first's, each oldest first."""
        out = []
        while self._extra:
            out.append(self._extra.popleft())
        if self._closed:
            return out
        while (sample := self._sub.try_recv()) is not None:
            item = self._item(sample)
            if isinstance(item, tuple):
                out.append(item)
        return out

    def close(self) -> None:
        self._closed = True
        for sub in [self._sub, *self._others]:
            try:
                sub.undeclare()
            except Exception:  # the session may be closing
                pass
        if self._waker is not None:
            self._waker.join(1.0)

    def __enter__(self) -> Mailbox:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


# --- benchmark ---------------------------------------------------------------------------


def _echo(connect: list[str], prefix: str, shared_memory: bool, seconds: float) -> None:
    """Child side of `roundtrip_benchmark`: echo `<prefix>ping` to `<prefix>pong`."""
    stop = StopFlag()
    conf = zenoh_config(mode="peer", connect=connect, shared_memory=shared_memory)
    with open_session(conf) as session:
        mailbox = Mailbox(session, prefix + "ping")
        pong = publisher(session, prefix + "pong")
        token = declare_token(session, prefix, "echo")
        deadline = time.monotonic() + seconds
        while not stop.is_set() and time.monotonic() < deadline:
            msg = mailbox.get(0.2)
            if msg is None:
                continue
            if msg[1] == b"quit":
                break
            pong.put(msg[1])
        token.undeclare()


def roundtrip_benchmark(n: int = 1000, *, size: int = 64, shared_memory: bool = False) -> dict:
    """Round trip [us] of `size`-byte messages to an echo peer in another process, and
    this process's CPU per round trip (one put, one message taken from its Mailbox).

    Both sides use this module's helpers (BLOCK publisher, Mailbox). The child connects
    straight to this process's listening endpoint; no router is involved.
    """
    listen = free_tcp_endpoint()
    prefix = f"swarm/bench-{os.getpid()}/"
    conf = zenoh_config(mode="peer", listen=[listen], shared_memory=shared_memory)
    code = (
        "from swarm.runtime.transport import _echo; "
        f"_echo({[listen]!r}, {prefix!r}, {shared_memory!r}, 120.0)"
    )
    with open_session(conf) as session:
        presence = Presence(session, prefix)
        pongs = Mailbox(session, prefix + "pong")
        ping = publisher(session, prefix + "ping")
        child = subprocess.Popen([sys.executable, "-c", code])
        try:
            if not presence.wait_for("echo", 20.0):
                raise TransportError("benchmark echo process did not come up")
            payload = bytes(size)
            for _ in range(50):  # warm up
                ping.put(payload)
                pongs.get(2.0)
            samples = []
            cpu0 = time.process_time()  # every thread of the process: zenoh's are the cost
            for _ in range(n):
                t0 = time.perf_counter()
                ping.put(payload)
                if pongs.get(2.0) is None:
                    raise TransportError("benchmark echo lost a message")
                samples.append((time.perf_counter() - t0) * 1e6)
            cpu = time.process_time() - cpu0
            ping.put(b"quit")
            child.wait(10)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
            presence.close()
    samples.sort()
    return {
        "n": n,
        "size": size,
        "median_us": statistics.median(samples),
        "p99_us": samples[min(n - 1, int(0.99 * n))],
        "max_us": samples[-1],
        "cpu_us": 1e6 * cpu / n,
    }
