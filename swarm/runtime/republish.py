"""Publish a logged run's wire messages again over Zenoh, under a new run id.

Every `/zenoh/<key>` message of the log goes out on `swarm/<new run id>/<key>`, byte for
byte, in log-time order (file order within a tick), at `speed` times the recorded pace
(log time is simulated time) or as fast as possible (`speed` 0). The `world/info`
queryable answers with a `RunInfo` built from the log's metadata and `world.toml`
attachment, so a recorder (`swarm record --run-id NEW`) writes a complete log of the
replay; the world's `end` event is among the messages, so that recorder stops by itself.
Without an endpoint to connect to, a router is started (`swarm router`, a child process).
Zenoh, the transport and tqdm are imported only when a run is republished, so that reading
a log through this module (`run_info`) loads no process library.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from swarm.core.keys import Keys, Topics, check_run_id
from swarm.core.messages import RunInfo
from swarm.core.world import load_world
from swarm.runlog.reader import RunLog

log = logging.getLogger("swarm.republish")

__all__ = ["RepublishReport", "republish", "republish_run", "run_info", "start_router",
           "stop_router"]

@dataclass(frozen=True)
class RepublishReport:
    run_id: str
    endpoint: str
    messages: int
    wall_s: float
    stopped: bool  # interrupted before the end


def run_info(log_: RunLog, run_id: str, tick: int = 0) -> RunInfo:
    """The `world/info` answer of the logged run, under `run_id`."""
    meta = dict(log_.metadata())
    meta.pop("run_id", None)
    att = log_.attachments()
    world = (att["world.toml"].decode() if "world.toml" in att
             else load_world(str(meta.get("world", "rooms1"))).source)
    return RunInfo(run_id=run_id, settings=meta, world=world, tick=tick)


def start_router(listen: str | None = None, timeout: float = 20.0
                 ) -> tuple[subprocess.Popen, str]:
    """`swarm router` as a child process (a fresh interpreter, never a fork); its endpoint."""
    from swarm.runtime.transport.config import free_tcp_endpoint

    endpoint = listen or free_tcp_endpoint()
    ready = Path(tempfile.mkdtemp(prefix="swarm-replay-")) / "router.ready"
    proc = subprocess.Popen([sys.executable, "-m", "swarm", "router", "--listen", endpoint,
                             "--ready-file", str(ready)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + timeout
    while not ready.exists():
        if proc.poll() is not None:
            err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
            raise RuntimeError(f"the router exited at start: {err.strip()[-500:]}")
        if time.monotonic() > deadline:
            stop_router(proc)
            raise RuntimeError(f"the router did not start within {timeout:.0f} s")
        time.sleep(0.02)
    ready.unlink()
    ready.parent.rmdir()
    return proc, endpoint


def stop_router(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stderr:
        proc.stderr.close()


def republish(log_: RunLog, conf, run_id: str, *, speed: float = 1.0,
              wait_recorder: float | None = None, linger: float = 1.0, endpoint: str = "",
              progress: bool = True, announce: Callable[[str], None] | None = None
              ) -> RepublishReport:
    """Publish the log's wire messages under `run_id` on a session opened from `conf`.

    `wait_recorder` [s]: first wait for a recorder's liveliness token of the new run (it
    subscribes before announcing itself, so nothing is missed). `linger` [s]: keep the
    session (and `world/info`) up after the last message so that it is delivered.
    """
    from tqdm import tqdm

    from swarm.runtime.transport.presence import Presence, declare_token
    from swarm.runtime.transport.session import StopFlag, open_session, put

    check_run_id(run_id)
    keys = Keys(run_id)
    info = run_info(log_, run_id)
    state = {"tick": 0}
    topics = sorted(t for t in log_.topics() if Topics.is_raw(t))
    total = sum(n for t, n in log_.topics().items() if Topics.is_raw(t))
    stop = StopFlag()
    sent = 0
    started = time.monotonic()
    try:
        with open_session(conf) as z:

            def on_info(query) -> None:
                try:
                    reply = RunInfo(run_id=info.run_id, settings=info.settings,
                                    world=info.world, tick=state["tick"])
                    query.reply(query.key_expr, reply.encode())
                except Exception as exc:  # never raise out of a callback
                    log.exception("info handler failed: %s", exc)

            queryable = z.declare_queryable(keys.info, on_info)
            token = declare_token(z, keys.prefix, "replay")
            try:
                if announce is not None:
                    announce(f"republishing {total} messages as run {run_id} on "
                             f"{endpoint or 'the configured endpoints'}"
                             + (" (as fast as possible)" if speed <= 0 else f" at {speed:g}x"))
                if wait_recorder:
                    with Presence(z, keys.prefix) as presence:
                        if not presence.wait_for("recorder", wait_recorder):
                            raise TimeoutError(f"no recorder of run {run_id} appeared within "
                                               f"{wait_recorder:g} s")
                started = time.monotonic()
                first_ns: int | None = None
                with tqdm(total=total, unit="msg", desc=f"replay {run_id}", leave=False,
                          disable=not progress, file=sys.stderr) as bar:
                    for topic, ns, payload in log_.iter_raw(topics=topics):
                        if stop.is_set():
                            break
                        if first_ns is None:
                            first_ns = ns
                        if speed > 0:
                            delay = started + (ns - first_ns) / 1e9 / speed - time.monotonic()
                            if delay > 0 and stop.wait(delay):
                                break
                        state["tick"] = int(round(ns / 1e9 / float(info.settings.get("dt",
                                                                                       0.1))))
                        put(z, keys.prefix + Topics.stripped_key(topic), payload)
                        sent += 1
                        bar.update()
                wall = time.monotonic() - started
                if not stop.is_set():
                    stop.wait(linger)
            finally:
                token.undeclare()
                queryable.undeclare()
        return RepublishReport(run_id, endpoint, sent, round(wall, 3), stop.is_set())
    finally:
        stop.restore()


def republish_run(log_: RunLog, run_id: str, *, connect: str | None = None,
                  listen: str | None = None, mode: str = "peer",
                  zenoh_config: str | None = None, speed: float = 1.0,
                  wait_recorder: float | None = None, progress: bool = True,
                  announce: Callable[[str], None] | None = None) -> RepublishReport:
    """`republish`, connecting to `connect` or else to a router started for the purpose."""
    from swarm.runtime.transport.config import zenoh_config as make_config

    router = None
    endpoint = connect
    if endpoint is None:
        router, endpoint = start_router(listen)
        if announce is not None:
            announce(f"router: {endpoint} (connect live tools and recorders here)")
    try:
        conf = make_config(mode=mode, connect=[endpoint], config_file=zenoh_config)
        return republish(log_, conf, run_id, speed=speed, wait_recorder=wait_recorder,
                         endpoint=endpoint, progress=progress, announce=announce)
    finally:
        if router is not None:
            stop_router(router)
