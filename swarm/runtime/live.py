"""Serving a run live to Foxglove: the Foxglove SDK's WebSocket server on the log's channels.

The server is one more sink of the `foxglove.Context` the run's log is written to
(`swarm.runlog.writer`), so a client gets the same topics, schemas and timestamps as the
MCAP file, encoded once for both; the raw `/zenoh/` channels are not served. The server
runs on the SDK's own threads: logging never waits for a client, a slow client loses its
oldest messages (`BACKLOG`), and nothing a client sends reaches the recorder's loop.
`serve_log` plays a logged run to the same server (`swarm replay RUN --serve`).
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import foxglove

from swarm.core.keys import Keys, Topics
from swarm.runlog.reader import RunLog
from swarm.runlog.recording import Recorder
from swarm.runlog.view_modes import LIGHT
from swarm.runlog.writer import RUN_METADATA, ChannelLog
from swarm.runtime.transport.session import StopFlag

log = logging.getLogger("swarm.live")

DEFAULT_HOST = "127.0.0.1"
# messages held per client before its oldest are dropped: a few seconds of a 5-robot run,
# without letting a stalled client hold hundreds of grids
BACKLOG = 256


class LiveError(ValueError):
    """A live address that cannot be served (bad, taken, or refused for the profile)."""


@dataclass(frozen=True)
class LiveAddress:
    """Where to serve: a host (name or address) and a TCP port (0: a free one)."""

    host: str
    port: int

    @property
    def loopback(self) -> bool:
        if self.host.lower() == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{host}:{self.port}"


def parse_address(text: str, flag: str = "--live") -> LiveAddress:
    """`PORT`, `HOST:PORT` or `[IPv6]:PORT`; the host defaults to 127.0.0.1.

    Raises:
        LiveError: naming `flag` and what is wrong.
    """
    raw = str(text).strip()
    host, port_text = DEFAULT_HOST, raw
    if raw.startswith("["):
        end = raw.find("]")
        if end < 0 or raw[end + 1:end + 2] != ":":
            raise LiveError(f"{flag} {text!r}: expected [HOST:]PORT, e.g. 8765 or "
                            "0.0.0.0:8765 or [::1]:8765")
        host, port_text = raw[1:end], raw[end + 2:]
    elif ":" in raw:
        host, _, port_text = raw.rpartition(":")
        if ":" in host:
            raise LiveError(f"{flag} {text!r}: write an IPv6 host in brackets, e.g. [::1]:8765")
    if not host:
        raise LiveError(f"{flag} {text!r}: the host before ':' is empty")
    if not port_text.isdigit():
        raise LiveError(f"{flag} {text!r}: the port must be a number 0-65535 (0: a free "
                        "port), as in 8765 or 0.0.0.0:8765")
    port = int(port_text)
    if not 0 <= port <= 65535:
        raise LiveError(f"{flag} {text!r}: port {port} is outside 0-65535")
    return LiveAddress(host, port)


def check_exposure(address: LiveAddress, *, tls: bool, insecure: bool,
                   flag: str = "--live") -> str | None:
    """A warning to print for a non-loopback address, None for loopback.

    Raises:
        LiveError: for a non-loopback address when the process's Zenoh links use TLS (the
            secure profile) and `insecure` is not given: the stream would leave the
            machine unauthenticated and unencrypted, beside links that are neither.
    """
    if address.loopback:
        return None
    if tls and not insecure:
        raise LiveError(
            f"{flag} {address}: this process's Zenoh links use TLS (the secure profile), "
            "but the live stream is unauthenticated and unencrypted; serve it on "
            "127.0.0.1 (and reach it through an SSH tunnel), or pass --live-insecure")
    return (f"{flag} {address}: the live stream is unauthenticated and unencrypted: "
            "anyone who can reach this port can watch the run")


def check_bindable(address: LiveAddress) -> None:
    """Fail early, as the server would: a host that does not resolve, a port that is taken.

    Raises:
        LiveError: naming the address and why.
    """
    try:
        infos = socket.getaddrinfo(address.host, address.port, type=socket.SOCK_STREAM)
        family, kind, proto, _, where = infos[0]
        with socket.socket(family, kind, proto) as probe:
            probe.bind(where)
    except OSError as exc:
        raise LiveError(f"cannot serve on {address}: {exc}") from None


def _served(channel: Any) -> bool:
    return not Topics.is_raw(channel.topic)


class LiveServer:
    """The Foxglove WebSocket server of one context, started at construction."""

    def __init__(self, context: foxglove.Context, address: LiveAddress, *, name: str,
                 **options: Any):
        try:
            self._server = foxglove.start_server(
                name=name, host=address.host, port=address.port, context=context,
                channel_filter=_served, message_backlog_size=BACKLOG, **options)
        except RuntimeError as exc:  # the SDK's FoxgloveError: a taken port, a bad host
            raise LiveError(f"cannot serve on {address}: {exc}") from None
        self.address = LiveAddress(address.host, self._server.port)
        self.app_url = self._server.app_url()

    @property
    def url(self) -> str:
        return f"ws://{self.address}"

    @property
    def server(self) -> Any:
        return self._server

    def describe(self) -> str:
        """What to tell the person watching: the address and how to open it."""
        return (f"live: {self.url} (Foxglove: open connection > Foxglove WebSocket; or "
                f"{self.app_url})")

    def stop(self) -> None:
        self._server.stop()


class FirstSubscriber(foxglove.ServerListener):
    """A server listener that notes the first subscription of any client; the SDK's base
    class answers every other callback (a client leaving, its parameters) with nothing."""

    def __init__(self) -> None:
        self.subscribed = threading.Event()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.subscribed.set()


@dataclass(frozen=True)
class ServeReport:
    url: str
    messages: int  # wire messages played
    wall_s: float
    stopped: bool  # interrupted before the end


def serve_log(run: RunLog, address: LiveAddress, *, speed: float = 1.0,
              announce: Callable[[str], None] = print, wait_s: float | None = None,
              grace_s: float = 0.5, linger_s: float = 1.0) -> ServeReport:
    """Play a logged run to Foxglove: its wire messages, in log-time order at `speed`
    times the recorded pace (0: as fast as possible), go through the recorder's views
    (`swarm.runlog.recording.Recorder`) onto a live server, so a log written with or
    without views plays the same topics as a live run. Playing starts when a client first
    subscribes, `grace_s` after its first subscription (an app subscribes to its panels'
    topics one after the other), or after at most `wait_s` seconds when given; Ctrl-C
    stops it."""
    meta = run.metadata() if RUN_METADATA in run.metadata_names() else {}
    channels = ChannelLog()
    first = FirstSubscriber()
    try:
        keys = Keys(str(meta.get("run_id", "replay")))
    except ValueError:
        keys = Keys("replay")
    rec = Recorder(channels, keys, views=LIGHT)  # as `swarm run --live` serves a run
    server = LiveServer(channels.context, address, name=f"swarm-map replay {keys.run_id}",
                        server_listener=first)
    stop = StopFlag()
    played, started = 0, time.monotonic()
    try:
        announce(server.describe())
        announce("waiting for a client to subscribe")
        # the channels exist before the first message, so that a client can subscribe
        for _topic, _ns, payload in run.iter_raw(topics=[Topics.WORLD_INFO]):
            rec.handle_stripped(Topics.stripped_key(Topics.WORLD_INFO), payload)
            break
        if rec.settings is None:
            raise ValueError("the log has no world/info message of its run, so no settings "
                             "to draw its views from")
        deadline = None if wait_s is None else time.monotonic() + wait_s
        while not first.subscribed.wait(0.1):
            if stop.is_set() or (deadline is not None and time.monotonic() > deadline):
                break
        if first.subscribed.is_set():
            time.sleep(grace_s)
        started = time.monotonic()
        t0: int | None = None
        for topic, ns, payload in run.iter_raw():
            if stop.is_set():
                break
            if not Topics.is_raw(topic) or topic == Topics.WORLD_INFO:
                continue
            if speed > 0:
                t0 = ns if t0 is None else t0
                ahead = started + (ns - t0) / 1e9 / speed - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
            rec.handle_stripped(Topics.stripped_key(topic), payload)
            played += 1
        if not stop.is_set():
            rec.finish()
            time.sleep(linger_s)  # what the server still holds for its clients goes out
    finally:
        server.stop()
        stop.restore()
    return ServeReport(server.url, played, time.monotonic() - started, stop.is_set())
