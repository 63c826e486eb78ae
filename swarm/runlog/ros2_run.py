"""The log of a run of ROS 2 robots (`swarm agent --ros2-robot` without a world server).

No world serves `world/info` or `world/truth` there: the recorder is given the settings
(`swarm record --config`) and writes them as the run's header with a `ros2_robots` record
instead of a world. What such a log holds is each robot's senses as its agent built them
(odometry poses, resampled scans, rendezvous), its shares, commands, map snapshots, status
counters and events; what it cannot hold is anything the world's truth gives: where the
robots really were, so no explored fraction, map accuracy, visited sectors, collisions,
exploration time or surveillance interval. `summarize_robots` gives the figures the log
does hold, with those set to None and `ground_truth` saying why.
"""

from __future__ import annotations

import textwrap
from typing import Any

from swarm.core.errors import MessageError
from swarm.core.keys import Topics
from swarm.core.maps import layers_digest
from swarm.core.messages import Event, MapSnapshot, Status
from swarm.core.settings import Settings
from swarm.core.snapshot import TileMap, decode_tiles
from swarm.runlog.reader import RunLog
from swarm.runlog.recording import ROBOTS_RUN, head_tick

LOG_KEY = "log"  # as swarm.runlog.inspection's report

NO_TRUTH = ("none: a run of ROS 2 robots has no world server, so the log holds no ground "
            "truth; explored and visited fractions, map accuracy, collisions, exploration "
            "time and surveillance interval are not available")
UNAVAILABLE = ("explored_fraction", "explored_mapped_fraction", "mapped_area_fraction",
               "map_accuracy", "visited_fraction", "collisions")


def is_robots_log(log: RunLog) -> bool:
    return ROBOTS_RUN in log.metadata_names()


def _robots_seen(log: RunLog, s: Settings) -> dict[int, dict[str, Any]]:
    """Per robot: its ticks (first, last, how many senses), last status and last map."""
    seen: dict[int, dict[str, Any]] = {}
    maps: dict[int, TileMap] = {}
    topics = [t for t in log.topics()
              if any(Topics.is_robot_channel(t, leaf) for leaf in ("sense", "status", "map"))]
    for topic, _ns, payload in log.iter_raw(topics=topics):
        k = Topics.sender_of(topic)
        r = seen.setdefault(k, {"ticks": set(), "status": {}, "last_map": None})
        try:
            if Topics.is_robot_channel(topic, "sense"):
                t = head_tick(payload)
                if t is not None:
                    r["ticks"].add(t)
            elif Topics.is_robot_channel(topic, "status"):
                r["status"] = dict(Status.decode(payload, sender=k).counters)
            else:
                msg = MapSnapshot.decode(payload, sender=k)
                tm = maps.setdefault(k, TileMap(s.tile_cells, s.cell_size, s.rho))
                tm.apply(decode_tiles(msg.tiles, s.tile_cells, s.max_message_bytes),
                         msg.keyframe, msg.map_time)
                r["last_map"] = msg.t
        except MessageError:
            continue  # the receivers counted it; the log keeps the bytes
    for k, tm in maps.items():
        seen[k]["digest"] = layers_digest(tm.layers())
    return seen


def summarize_robots(log: RunLog) -> dict[str, Any]:
    """The `summary.json` of a run of ROS 2 robots: what the log holds, truth figures None."""
    meta = dict(log.metadata())
    run_id = str(meta.pop("run_id", ""))
    s = Settings.from_dict(meta)
    seen = _robots_seen(log, s)
    events: list[Event] = []
    for _topic, _ns, payload in log.iter_raw(topics=[Topics.WORLD_EVENTS]):
        try:
            events.append(Event.decode(payload))
        except MessageError:
            continue
    rejected: dict[str, int] = {}
    robots: dict[str, Any] = {}
    for k in range(s.robots):
        r = seen.get(k, {"ticks": set(), "status": {}, "last_map": None})
        st, ticks = r["status"], sorted(r["ticks"])
        for name, n in st.items():
            if name.startswith("rejected.") and n:
                rejected[name[9:]] = rejected.get(name[9:], 0) + int(n)
        robots[str(k)] = {
            **dict.fromkeys(UNAVAILABLE), "alive": None,
            "ticks": len(ticks), "first_tick": ticks[0] if ticks else None,
            "last_tick": ticks[-1] if ticks else None, "last_map_tick": r["last_map"],
            "map_digest": r.get("digest"),
            **{n: int(st.get(n, 0)) for n in ("integrations", "shares_sent", "bytes_sent",
                                              "bytes_received", "full_map_bytes",
                                              "stood_still")},
            "stops": sum(ev.kind == "robot-stop" and ev.robot == k for ev in events),
            "guards": sum(ev.kind == "robot-guard" and ev.robot == k for ev in events),
            "share_kbit_s": (8 * st.get("bytes_sent", 0) / (len(ticks) * s.dt) / 1e3
                             if ticks else None),
        }
    try:
        wall = log.metadata("recorder").get("wall_time_s")
    except KeyError:
        wall = None
    return {
        "run_id": run_id, "seed": s.seed, "config": s.to_dict(),
        "iterations": max((r["ticks"] for r in robots.values()), default=0),
        "wall_time_s": wall, "ground_truth": NO_TRUTH, "robots": robots,
        "team": {"explored_fraction": None, "exploration_time": None,
                 "surveillance_interval": None,
                 "integrations": sum(r["integrations"] for r in robots.values())},
        "rejected_messages": {"total": sum(rejected.values()), "by_reason": rejected},
        "events": sorted([[ev.t, ev.kind, ev.source, ev.robot] for ev in events],
                         key=lambda e: (e[0], e[2])),
        "field": None, "curves": {},
    }


def inspect_robots(log: RunLog) -> dict[str, Any]:
    """`swarm inspect`'s report of a run of ROS 2 robots: the summary and what the file holds."""
    report = summarize_robots(log)
    report[LOG_KEY] = {"ros2_robots": True,
                       "segments": [{"path": str(p), "bytes": p.stat().st_size}
                                    for p in log.segments],
                       "topics": dict(sorted(log.topics().items())),
                       "metadata": log.metadata_names(), "attachments": sorted(log.attachments())}
    return report


def robots_report_text(report: dict[str, Any]) -> str:
    """`swarm inspect` of a run of ROS 2 robots, for people."""
    lg = report[LOG_KEY]
    lines = [f"run {report['run_id'] or '(no id)'}  (ROS 2 robots, no world server)"]
    lines += [f"  file      {seg['path']}" for seg in lg["segments"]]
    lines += textwrap.wrap("no ground truth: " + report["ground_truth"].removeprefix("none: "),
                           96,
                           initial_indent="  ", subsequent_indent="    ")
    lines += ["", f"topics ({len(lg['topics'])}):"]
    lines += [f"  {t}  {n}" for t, n in lg["topics"].items()]
    lines += ["", "robots:"]
    for k, r in report["robots"].items():
        span = ("no tick" if r["first_tick"] is None
                else f"ticks {r['first_tick']}..{r['last_tick']} ({r['ticks']} run)")
        lines.append(f"  robot {k}: {span}, {r['integrations']} integrations, "
                     f"{r['shares_sent']} shares sent ({r['bytes_sent'] / 1e3:.0f} kB), "
                     f"{r['stops']} stops, {r['guards']} stop-distance holds")
    rej = report["rejected_messages"]
    lines.append(f"rejected messages: {rej['total']}"
                 + (" (" + ", ".join(f"{k} {n}" for k, n in sorted(rej["by_reason"].items()))
                    + ")" if rej["total"] else ""))
    lines.append(f"events: {len(report['events'])}")
    return "\n".join(lines)
