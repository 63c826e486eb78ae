"""The recorder process: every message of a run into one MCAP file (docs/design.md, the log).

What it writes is `swarm.runlog.recording.Recorder`'s: each wire message raw on
`/zenoh/<key>` and, with views, the run's Foxglove topics (`swarm.runlog.views`), light or
full (`swarm.runlog.view_modes`). The file is flushed at least once a wall-clock second; a
restarted recorder first repairs the segments a killed one left, then writes the next
segment (`run.1.mcap`, ...). `--live` serves the views over the Foxglove WebSocket
protocol as they are written (`swarm.runtime.live`). Without views (`swarm record --views
none`) only the wire channels, the metadata and the attachment go into the file; `swarm
log views` adds the views later.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import foxglove

from swarm.core.errors import MessageError
from swarm.core.keys import Keys
from swarm.core.messages import FaultStep, RunInfo, Status
from swarm.core.settings import Settings
from swarm.runlog.reader import BrokenLogError, check_segment, next_segment_path, segment_paths
from swarm.runlog.recording import Recorder
from swarm.runlog.recover import RecoveryReport, recover
from swarm.runlog.view_modes import CHUNK_COMPRESSION, LIGHT, ViewOptions
from swarm.runlog.writer import RunWriter
from swarm.runtime.atomic import write_atomic
from swarm.runtime.live import LiveAddress, LiveServer
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import Presence, declare_token
from swarm.runtime.transport.session import StopFlag, open_session

log = logging.getLogger("swarm.recorder")

BATCH_S = 0.03  # [s] the recorder sleeps this long after each batch it writes


class Receipts:
    """The tick of each robot's last status this process received, served on
    `recorder/receipt`: the world's clock has a planned victim killed only once the
    snapshot and status it put last are here (an agent puts its snapshot first, on the
    same route). Kept in zenoh's callbacks, so a recorder whose queue lags still answers."""

    def __init__(self, z: Any, keys: Keys):
        self.keys = keys
        self.latest: dict[int, int] = {}
        self._sub = z.declare_subscriber(keys.all_status, self._on_status)
        self._q = z.declare_queryable(keys.recorder_receipt, self._on_query)

    def _on_status(self, sample: Any) -> None:
        k = self.keys.robot_of(str(sample.key_expr))
        try:
            st = Status.decode(sample.payload.to_bytes(), sender=k)
        except MessageError:
            return  # the main loop logs and counts it
        if st.t > self.latest.get(st.robot, -1):
            self.latest[st.robot] = st.t

    def _on_query(self, query: Any) -> None:
        try:
            ask = FaultStep.decode(query.payload.to_bytes() if query.payload else b"")
            if ask.action != "receipt":
                raise MessageError("value", f"{ask.action} is not a receipt")
            have = self.latest.get(ask.robot, -1)
            query.reply(query.key_expr, FaultStep(t=have, robot=ask.robot, action="receipt",
                                                  ok=have >= ask.t).encode())
        except MessageError as err:
            log.warning("dropped a query on %s: %s", self.keys.strip(str(query.key_expr)), err)
            query.reply_err(f"receipt refused: {err}".encode())
        except Exception as exc:  # never raise out of a callback
            log.exception("receipt handler failed: %s", exc)

    def close(self) -> None:
        self._q.undeclare()
        self._sub.undeclare()


def repair_segments(base: Path) -> list[tuple[Path, RecoveryReport]]:
    """Recover, in place, every segment of a run whose writer was killed.

    Each repaired file keeps every complete message up to its break; the original is
    replaced atomically only once the recovered copy is finished.
    """
    repaired = []
    for path in segment_paths(base):
        try:
            check_segment(path)
        except BrokenLogError:
            tmp = path.with_suffix(".recovering")
            report = recover(path, tmp)
            os.replace(tmp, path)
            repaired.append((path, report))
    return repaired


def robots_gone(presence: Presence, seen: set[str], settings: Settings | None,
                finished: set[int] | None) -> bool | None:
    """A run without a world is over once every robot's agent came and went (`seen`
    gathers the agents present so far): True when each put its last tick's sense, None
    when none is left but some stopped short (killed, and perhaps restarted soon), False
    while agents remain."""
    alive = {a for a in presence.alive() if a.startswith("robot/")}
    seen |= alive
    if settings is None or len(seen) < settings.robots or alive:
        return False
    return True if finished is None or len(finished) >= settings.robots else None


def record(conf, run_id: str, out: Path, *, quiet_after_end: float = 0.2,
           linger_after_end: float = 3.0, restart_patience: float = 60.0,
           info_timeout: float = 120.0, ready_file: Path | None = None,
           views: ViewOptions | None = LIGHT, live: LiveAddress | None = None,
           announce: Callable[[str], None] | None = None,
           settings: Settings | None = None) -> int:
    """Record run `run_id` into `out` (a file path or a directory) until the run ends.

    `views=None` writes the wire channels only (see the module's doc). `live` serves the
    Foxglove topics over the Foxglove WebSocket protocol as they are written (`views`, or
    light ones without: they stay out of the file then), and `announce` is told its
    address.

    `ready_file` is written once the recorder listens, so that a launcher can hold the
    clock back until then (a run's first ticks are not lost to a slow start); it holds JSON
    {"segment": the file's name, "live": the ws:// URL or null, "app_url": ...}. After the
    world's `end`, it stops once no agent is left (each publishes its last snapshot and
    status before it goes) and `quiet_after_end` [s] passed without a message, or after
    `linger_after_end` [s] whatever agents remain.

    `settings`: a run without a world server (ROS 2 robots): the log starts with them, and
    the run ends once every robot's agent has been seen and none is left, each having put
    its last tick; a robot that stopped short is waited for `restart_patience` [s] (a
    killed agent that its supervisor restarts resumes from its checkpoint).
    """
    stop = StopFlag()
    server: LiveServer | None = None
    try:
        keys = Keys(run_id)
        out = Path(out)
        if out.suffix != ".mcap":
            out.mkdir(parents=True, exist_ok=True)
            out = out / "run.mcap"
        else:
            out.parent.mkdir(parents=True, exist_ok=True)
        for path, report in repair_segments(out):
            log.warning("repaired %s: kept %d messages, stopped at %s", path, report.kept,
                        report.stopped_at)
        path = next_segment_path(out) if out.exists() else out
        context = foxglove.Context()
        # the server first: an address it cannot serve on stops the recorder before it
        # opens a session or a file
        if live is not None:
            server = LiveServer(context, live, name=f"swarm-map {run_id}")
            if announce is not None:
                announce(server.describe())
        mode = "none" if views is None else views.mode
        if views is None and server is not None:
            views = LIGHT
        with open_session(conf) as z, RunWriter(
                path, views=mode != "none", context=context,
                compression=CHUNK_COMPRESSION[mode]) as writer:
            rec = Recorder(writer, keys, views=views)
            robots_run = settings is not None
            if settings is not None:
                rec.set_robots_run(settings)
            seen: set[str] = set()
            # subscribe first: whoever sees the token may rely on being recorded
            # the recorder is where nothing may be lost: a deep queue for a slow disk or a
            # burst, and beyond it zenoh is held back rather than a message dropped
            box = Mailbox(z, keys.everything, capacity=1 << 20)
            receipts = Receipts(z, keys)
            presence = Presence(z, keys.prefix)
            token = declare_token(z, keys.prefix, "recorder")
            if ready_file is not None:
                write_atomic(Path(ready_file), json.dumps({
                    "segment": path.name, "live": server.url if server else None,
                    "app_url": server.app_url if server else None}).encode())
            started = time.monotonic()
            last_ask = 0.0
            end_seen_at: float | None = None
            ended_token = None
            short_since: float | None = None
            last_item_at = time.monotonic()
            try:
                while not stop.is_set():
                    if rec.settings is None and time.monotonic() - last_ask > 0.5:
                        last_ask = time.monotonic()
                        for reply in z.get(keys.info, timeout=1.0):
                            if reply.ok is not None:
                                try:
                                    rec.set_info(RunInfo.decode(reply.ok.payload.to_bytes()))
                                except MessageError as err:
                                    log.warning("bad run info: %s", err)
                        if rec.settings is None and time.monotonic() - started > info_timeout:
                            log.error("no world server answered %s within %.0f s", keys.info,
                                      info_timeout)
                    gone = robots_run and end_seen_at is None and \
                        robots_gone(presence, seen, rec.settings, rec.finished)
                    if gone is None and settings is not None:  # one stopped short: a restart?
                        if short_since is None:
                            short_since = time.monotonic()
                            log.warning("no agent left, but robots %s did not reach their "
                                        "last tick; waiting %.0f s for them to come back",
                                        sorted(set(range(settings.robots))
                                               - (rec.finished or set())), restart_patience)
                        gone = time.monotonic() - short_since > restart_patience
                    else:
                        short_since = None if gone is False else short_since
                    if gone:
                        rec.ended, end_seen_at = True, time.monotonic()
                    item = box.get(timeout=0.05)
                    if item is not None:
                        rec.handle(*item)
                        for extra in box.drain():
                            rec.handle(*extra)
                        # nothing waits on the log: let messages gather for a moment, so
                        # that the zenoh threads queue them without waking this thread
                        # for each one (a 5-robot tick sends a dozen)
                        time.sleep(BATCH_S)
                        if rec.ended and end_seen_at is None:
                            end_seen_at = time.monotonic()
                            ended_token = declare_token(z, keys.prefix, Keys.RECORDER_ENDED)
                        last_item_at = time.monotonic()
                    elif end_seen_at is not None:
                        now = time.monotonic()
                        agents = [a for a in presence.alive() if a.startswith("robot/")]
                        if (not agents and now - last_item_at > quiet_after_end) or \
                                now - end_seen_at > linger_after_end:
                            break
                    writer.maybe_flush()
                for extra in box.drain():
                    rec.handle(*extra)
                rec.finish()
            finally:
                box.close()
                receipts.close()
                presence.close()
                token.undeclare()
                if ended_token is not None:
                    ended_token.undeclare()
            wall = (round(rec.ended_wall - rec.started_wall, 3)
                    if rec.started_wall is not None and rec.ended_wall is not None else None)
            every = (views.interval(rec.settings) if views is not None and mode != "none"
                     and rec.settings is not None else None)
            writer.add_metadata("recorder", {"messages": rec.messages, "wall_time_s": wall,
                                             "undecodable": json.dumps(rec.rejected),
                                             "segment": path.name, "ended": rec.ended,
                                             "views": mode, "view_every": every})
        return 0
    finally:
        if server is not None:
            server.stop()
        stop.restore()

