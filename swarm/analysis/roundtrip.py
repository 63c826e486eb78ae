"""The Zenoh round trip to another process, as `swarm bench --core` reports it."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

from swarm.runtime.transport.config import TransportError, free_tcp_endpoint, zenoh_config
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import Presence, declare_token
from swarm.runtime.transport.session import StopFlag, open_session, publisher


def echo_peer(connect: list[str], prefix: str, shared_memory: bool, seconds: float) -> None:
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
        "from swarm.analysis.roundtrip import echo_peer; "
        f"echo_peer({[listen]!r}, {prefix!r}, {shared_memory!r}, 120.0)"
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
