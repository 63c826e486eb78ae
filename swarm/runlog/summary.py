"""A run's figures (docs/design.md, the log), computed from its MCAP log alone.

Everything here reads the raw wire channels (`/zenoh/...`): the world's truth, each robot's
map snapshots (rebuilt tile by tile, exactly as published), its status counters and the
events. `summarize` gives the `summary.json` of `swarm run`; `swarm inspect` calls the same.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from swarm.core import metrics
from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.keys import Topics
from swarm.core.maps import layers_digest
from swarm.core.messages import Event, MapSnapshot, Sense, Status, Truth
from swarm.core.settings import Settings
from swarm.core.snapshot import TileMap, decode_tiles
from swarm.core.world import World, load_world, parse_world, rasterise
from swarm.runlog.field_metrics import FieldMetrics
from swarm.runlog.reader import RunLog, open_run
from swarm.runlog.run_table import table  # noqa: F401 - where its callers import it from


@dataclass
class RunData:
    """What the summary needs, gathered in one pass over the log."""

    settings: Settings
    world: World
    run_id: str
    starts: dict[int, Pose2D] = field(default_factory=dict)
    maps: dict[int, TileMap] = field(default_factory=dict)
    curves: dict[int, list[tuple[int, float]]] = field(default_factory=dict)
    trace_sectors: dict[int, metrics.TraceSectors] = field(default_factory=dict)  # for the curves
    status: dict[int, dict[str, Any]] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    visits: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (t, sectors bool)
    collisions: dict[int, int] = field(default_factory=dict)
    alive: dict[int, bool] = field(default_factory=dict)
    dead_ticks: dict[int, int] = field(default_factory=dict)  # ticks a robot sensed nothing
    trajectories: dict[int, list[tuple[float, float]]] = field(default_factory=dict)
    own_sectors: dict[int, np.ndarray] = field(default_factory=dict)  # visited in person
    # per tick: each robot's (sector, alive) in the truth, and the robots the world's senses
    # list (their own sense, a neighbour row, a share plan entry): the fault figures
    track: dict[int, dict[int, tuple[int, bool]]] = field(default_factory=dict)
    listed: dict[int, set[int]] = field(default_factory=dict)
    ticks: int = 0
    wall_time_s: float | None = None
    field_figures: dict[str, Any] | None = None  # Explore-Bench's (runlog/field_metrics.py)


def run_header(log: RunLog) -> tuple[str, Settings, World]:
    """(run id, settings, world) of a logged run: its `run` metadata and `world.toml`."""
    meta = dict(log.metadata())
    run_id = str(meta.pop("run_id", ""))
    settings = Settings.from_dict(meta)
    att = log.attachments()
    world = (parse_world(att["world.toml"].decode(), "world.toml") if "world.toml" in att
             else load_world(settings.world))
    return run_id, settings, world


def load(log: RunLog, *, curves: bool = True, field_figures: bool = True) -> RunData:
    """One pass over a run's log, the field's metrics (if `field_figures`) fed in it."""
    run_id, settings, world = run_header(log)
    data = RunData(settings, world, run_id)
    field = FieldMetrics(settings, world) if field_figures else None
    for k in range(settings.robots):
        data.collisions[k] = 0
        data.alive[k] = True
        data.trajectories[k] = []
    # the start poses first: a snapshot and the truth of the same tick share a log time,
    # and their order in the file must not change the curves
    for _topic, _ns, payload in log.iter_raw(topics=[Topics.WORLD_TRUTH]):
        try:
            for k, x, y, th in Truth.decode(payload).starts:
                data.starts.setdefault(k, Pose2D(x, y, th))
            break
        except MessageError:
            continue
    topics = [t for t in log.topics() if t in (Topics.WORLD_TRUTH, Topics.WORLD_EVENTS)
              or any(Topics.is_robot_channel(t, leaf) for leaf in ("map", "status", "sense"))]
    truths: set[int] = set()  # a resumed world puts its last tick's truth again
    for topic, _ns, payload in log.iter_raw(topics=topics):
        try:
            if topic == Topics.WORLD_TRUTH:
                truth = Truth.decode(payload)
                if truth.t not in truths:
                    truths.add(truth.t)
                    _truth(data, truth)
                    if field is not None:
                        field.truth(truth)
            elif topic == Topics.WORLD_EVENTS:
                data.events.append(Event.decode(payload))
            elif Topics.is_robot_channel(topic, "sense"):
                _listed(data, payload, Topics.sender_of(topic))
                if field is not None:
                    field.sense(payload, Topics.sender_of(topic))
            elif Topics.is_robot_channel(topic, "status"):
                st = Status.decode(payload, sender=Topics.sender_of(topic))
                data.status[st.robot] = dict(st.counters)
                if field is not None:
                    field.status(st)
            elif Topics.is_robot_channel(topic, "map"):
                _snapshot(data, MapSnapshot.decode(payload, sender=Topics.sender_of(topic)), curves)
        except MessageError:
            continue  # counted by the process that received it; the log keeps the bytes
    for ev in data.events:
        if ev.source == "world" and ev.kind in ("end", "stopped"):
            try:
                data.ticks = max(data.ticks, int(json.loads(ev.text)["ticks"]))
            except (ValueError, KeyError, TypeError):
                pass
    try:
        rec = log.metadata("recorder")
        if rec.get("wall_time_s") is not None:
            data.wall_time_s = float(rec["wall_time_s"])
    except KeyError:
        pass
    if data.wall_time_s is None:  # a restarted recorder did not see the start: the world's
        data.wall_time_s = _world_wall(data.events)
    data.field_figures = None if field is None else field.figures()
    return data


def _listed(data: RunData, payload: bytes, robot: int) -> None:
    """Who a logged sense to `robot` lists (its robot, neighbour rows, share plan), read
    without `Sense.decode`, whose validation of every laser range is not needed here; a
    malformed one, or one whose robot is not its key's, lists nobody."""
    try:
        m = msgpack.unpackb(payload, raw=False)
        if not isinstance(m, dict) or m.get("type") != Sense.TYPE or m.get("robot") != robot:
            return
        t = m["t"]
        names = {robot, *(int(row[0]) for row in m["neighbours"]),
                 *map(int, m["share_to"]), *map(int, m["await_from"])}
        if type(t) is not int or t < 0:
            return
    except Exception:  # not ours to judge here: the receiver counted it
        return
    data.listed.setdefault(t, set()).update(names)


def _truth(data: RunData, msg: Truth) -> None:
    for k, x, y, th in msg.starts:
        data.starts.setdefault(k, Pose2D(x, y, th))
    visits = np.zeros(data.world.n_sectors, dtype=bool)
    data.track[msg.t] = {r.robot: (int(r.sector), bool(r.alive)) for r in msg.robots}
    for r in msg.robots:
        if r.sector >= 0 and r.alive:
            visits[r.sector] = True
            own = data.own_sectors.get(r.robot)
            if own is None:
                own = data.own_sectors[r.robot] = np.zeros(data.world.n_sectors, dtype=bool)
            own[r.sector] = True
        if r.collided:
            data.collisions[r.robot] = data.collisions.get(r.robot, 0) + 1
        if not r.alive:
            data.dead_ticks[r.robot] = data.dead_ticks.get(r.robot, 0) + 1
        data.alive[r.robot] = r.alive
        data.trajectories.setdefault(r.robot, []).append((r.x, r.y))
    data.visits.append((msg.t, visits))
    data.ticks = max(data.ticks, msg.t + 1)


def _snapshot(data: RunData, msg: MapSnapshot, curves: bool) -> None:
    s = data.settings
    tm = data.maps.setdefault(msg.robot, TileMap(s.tile_cells, s.cell_size, s.rho))
    tiles = decode_tiles(msg.tiles, s.tile_cells, s.max_message_bytes)
    tm.apply(tiles, msg.keyframe, msg.map_time)
    if curves and msg.robot in data.starts:
        cache = data.trace_sectors.setdefault(msg.robot, metrics.TraceSectors())
        changed = {(tx, ty) for layer, tx, ty, _ in tiles if layer == "trace"}
        frac = cache.explored(tm.tiles["trace"], tm.tile_cells, tm.cell_size, changed,
                              msg.keyframe, data.starts[msg.robot], data.world)
        data.curves.setdefault(msg.robot, []).append((msg.t, frac))


def fault_figures(data: RunData, final: dict[int, np.ndarray]) -> tuple[dict[str, Any],
                                                                        float | None]:
    """Per killed robot (one with a `death` event): the tick of its fault, the first tick
    at which the world's senses stop listing it (`dropped_at`), the sectors it visited in
    person before (truth), `retention` (the share of those that a survivor's final trace
    layer holds; survivors: robots that never died), `retention_merged` (the share that
    survivors hold although none of them walked it: what integration saved), the sectors
    no survivor has (`lost_sectors`) and, if it came back, `recovered` (the share its own
    final map holds). Second: the explored fraction over the survivors (None: none died)."""
    n = data.world.n_sectors
    died: dict[int, int] = {}
    for ev in data.events:
        if ev.kind == "death" and ev.robot >= 0:
            died.setdefault(ev.robot, ev.t)
    if not died:
        return {}, None
    survivors = [k for k in range(data.settings.robots) if k not in died]
    none = np.zeros(n, dtype=bool)
    union = np.logical_or.reduce([none, *(final[k] for k in survivors if k in final)])
    walked = np.logical_or.reduce([none, *(data.own_sectors[k] for k in survivors
                                           if k in data.own_sectors)])
    ticks = sorted(data.track)
    out: dict[str, Any] = {}
    for k, death in sorted(died.items()):
        fault = next((ev.t for ev in data.events if ev.kind == "fault" and ev.robot == k
                      and ev.reason in ("kill", "restart") and ev.t <= death), None)
        since = death if fault is None else fault
        if data.listed:
            dropped = next((t for t in ticks if t >= since and k not in data.listed.get(t, ())),
                           None)
        else:  # a log without the senses: the truth's alive flag
            dropped = next((t for t in ticks if t >= since
                            and not data.track[t].get(k, (-1, False))[1]), None)
        end = dropped if dropped is not None else data.ticks
        visited = np.zeros(n, dtype=bool)
        for t in ticks:
            if t >= end:
                break
            sec, alive = data.track[t].get(k, (-1, False))
            if alive and sec >= 0:
                visited[sec] = True
        back = any(ev.kind in ("rejoin", "restart") and ev.robot == k and ev.t >= death
                   for ev in data.events)
        count = int(visited.sum())
        fig: dict[str, Any] = {
            "fault_tick": fault, "death_tick": death, "dropped_at": dropped,
            "visited_before": count,
            "retention": float((visited & union).sum() / count) if count else None,
            "retention_merged": (float((visited & union & ~walked).sum() / count) if count
                                 else None),
            "lost_sectors": [int(x) for x in np.flatnonzero(visited & ~union)],
            "restarted": back, "recovered": None,
        }
        if back and count and k in final:
            fig["recovered"] = float((visited & final[k]).sum() / count)
        out[str(k)] = fig
    team = float(union.mean()) if survivors else 0.0
    return out, team


def share_kbit_s(bytes_sent: float, ticks: int, dt: float) -> float | None:
    """Share bit rate [kbit/s] in simulated time: the bits of `bytes_sent` over the run's
    `ticks * dt` simulated seconds (what a radio would carry); None for an empty run."""
    return 8 * bytes_sent / (ticks * dt) / 1e3 if ticks > 0 and dt > 0 else None


def summarize_data(data: RunData) -> dict[str, Any]:
    s = data.settings
    truth = rasterise(data.world, s.cell_size)
    robots: dict[str, Any] = {}
    explored: list[np.ndarray] = []
    in_map: list[np.ndarray] = []  # the mapped reading of explored (`explored_measure`)
    final: dict[int, np.ndarray] = {}
    deaths = {k: 0 for k in range(s.robots)}
    restarts = {k: 0 for k in range(s.robots)}
    rejected: dict[str, int] = {}
    for ev in data.events:
        if ev.kind == "death" and ev.robot in deaths:
            deaths[ev.robot] += 1
        elif ev.kind == "restart" and ev.robot in restarts:
            restarts[ev.robot] += 1
        elif ev.kind == "rejected":
            rejected[ev.reason] = rejected.get(ev.reason, 0) + 1
    for st in data.status.values():  # what the robots' own logic refused (no event each)
        for name, n in st.items():
            if name.startswith("rejected.") and n:
                reason = name[len("rejected."):]
                rejected[reason] = rejected.get(reason, 0) + int(n)
    for k in range(s.robots):
        tm = data.maps.get(k)
        start = data.starts.get(k)
        st = data.status.get(k, {})
        fig: dict[str, Any] = {
            "explored_fraction": None, "explored_mapped_fraction": None,
            "mapped_area_fraction": None, "map_accuracy": None,
            "visited_fraction": (float(data.own_sectors[k].mean()) if k in data.own_sectors
                                 else 0.0),
            "integrations": int(st.get("integrations", 0)),
            "shares_sent": int(st.get("shares_sent", 0)),
            "bytes_sent": int(st.get("bytes_sent", 0)),
            "bytes_received": int(st.get("bytes_received", 0)),
            "full_map_bytes": int(st.get("full_map_bytes", 0)),
            "stood_still": int(st.get("stood_still", 0)),
            "collisions": int(data.collisions.get(k, 0)),
            "alive": bool(data.alive.get(k, False)),
            "deaths": deaths[k], "restarts": restarts[k], "map_digest": None,
        }
        own = {name[len("strategy."):]: int(n) for name, n in st.items()
               if name.startswith("strategy.")}
        if own:  # what a strategy counted itself (frontier: plans, IAS-SS fallback)
            fig["strategy"] = own
        if tm is not None and start is not None:
            layers = tm.layers()
            trace, tc = layers["trace"]
            occ, oc = layers["occupancy"]
            sectors = metrics.explored_sectors(trace, tc, s.cell_size, start, data.world)
            explored.append(sectors)
            final[k] = sectors
            fig["explored_fraction"] = float(sectors.mean())
            mapped = metrics.mapped_sectors(occ, oc, s.cell_size, start, truth,
                                            data.world.n_sectors, s.mapped_threshold)
            in_map.append(mapped)
            fig["explored_mapped_fraction"] = float(mapped.mean())
            fig["mapped_area_fraction"] = float(metrics.mapped_area_fraction(
                occ, oc, s.cell_size, start, truth))
            acc = metrics.map_accuracy(occ, oc, s.cell_size, start, truth)
            fig["map_accuracy"] = None if np.isnan(acc) else float(acc)
            fig["map_digest"] = layers_digest(layers)
        fig["share_kbit_s"] = share_kbit_s(fig["bytes_sent"], data.ticks, s.dt)
        robots[str(k)] = fig
    stalled, late, stalls, holds = 0, {}, [], []
    for ev in data.events:
        if ev.source == "world" and ev.kind in ("end", "stopped"):
            try:
                end = json.loads(ev.text)
                stalled = int(end.get("stalled_ticks", 0))
                late = {int(k): int(v) for k, v in end.get("lost", {}).items()}
                stalls = [[int(t), float(w)] for t, w in end.get("stalls", [])]
                holds = [[int(t), str(a), int(k), float(w)]
                         for t, a, k, w in end.get("fault_holds", [])]
            except (ValueError, TypeError, AttributeError):
                pass
    fault_kinds = ("fault", "death", "restart", "rejoin", "resume", "world-lost", "late",
                   "recorder-lost", "recorder-back", "resync", "freeze", "thaw",
                   "restart-failed", "thaw-failed", "fault-failed")
    per_fault, survivors_explored = fault_figures(data, final)
    faults = {
        # by tick, then the world's before the others', then by source: each process's own
        # events keep their order, but how two processes' interleave in the log is timing
        # (two planned restarts at one tick: the world's events and each agent's `restart`)
        "events": sorted([[ev.t, ev.kind, ev.source, ev.robot] for ev in data.events
                          if ev.kind in fault_kinds],
                         key=lambda e: (e[0], e[2] != "world", e[2])),
        "stalled_ticks": stalled,
        "clock_stalls": stalls,  # [tick, wall seconds] of ticks that took over 0.5 s
        "fault_holds": holds,  # [tick, action, robot, wall s] the clock held for a fault
        "sensing_lost_ticks": {str(k): int(data.dead_ticks.get(k, 0) + late.get(k, 0))
                               for k in range(s.robots)},
        "robots": per_fault,  # per killed robot: retention, recovered, dropped_at, ...
        "failed": [[ev.t, ev.kind, ev.robot] for ev in data.events
                   if ev.kind in ("restart-failed", "thaw-failed", "fault-failed")],
        "timeouts": timeouts(data.events),
    }
    visits = (np.array([v for _, v in sorted(data.visits, key=lambda p: p[0])])
              if data.visits else np.zeros((0, data.world.n_sectors), dtype=bool))
    se = metrics.exploration_time(visits) if len(visits) else None
    seen = visits.any(axis=0)
    return {
        "run_id": data.run_id,
        "seed": s.seed,
        "config": s.to_dict(),
        "iterations": int(data.ticks),
        "wall_time_s": data.wall_time_s,
        "robots": robots,
        "team": {
            "explored_fraction": (metrics.team_explored_fraction(explored) if explored else 0.0),
            "explored_mapped_fraction": (metrics.team_explored_fraction(in_map) if in_map
                                         else 0.0),
            # over the robots that never died (None: nobody did); the line above is the union
            "explored_fraction_survivors": survivors_explored,
            "exploration_time": None if se is None else int(se),
            "surveillance_interval": (int(metrics.surveillance_interval(visits))
                                      if len(visits) else None),
            # SI over the sectors some robot reached, and how many none did: a run that
            # leaves one sector unvisited has SI = its length, whatever it did elsewhere
            "surveillance_interval_visited": (int(metrics.surveillance_interval(
                visits[:, seen])) if len(visits) else None),
            "sectors_unvisited": int((~seen).sum()) if len(visits) else None,
            # the mean robot's share bit rate in simulated time [kbit/s]
            "share_kbit_s_per_robot": share_kbit_s(
                sum(r["bytes_sent"] for r in robots.values()) / max(s.robots, 1),
                data.ticks, s.dt),
        },
        "rejected_messages": {"total": sum(rejected.values()), "by_reason": rejected},
        "faults": faults,
        "field": data.field_figures,
        "curves": {str(k): [[t, f] for t, f in v] for k, v in sorted(data.curves.items())},
    }


def summarize(path: str | Path) -> dict[str, Any]:
    """`summary.json` figures of the run logged at `path` (file or run directory)."""
    from swarm.runlog.ros2_run import is_robots_log, summarize_robots

    log = open_run(path)
    return summarize_robots(log) if is_robots_log(log) else summarize_data(load(log))


FIGURES = ("explored_fraction", "explored_mapped_fraction", "mapped_area_fraction",
           "map_accuracy", "integrations", "shares_sent", "bytes_sent", "full_map_bytes",
           "stood_still", "collisions", "alive", "deaths", "restarts")


def _world_wall(events: list[Event]) -> float | None:
    """The seconds from the clock's start to the world's end event, as the world timed them."""
    for ev in reversed(events):
        if ev.source == "world" and ev.kind in ("end", "stopped"):
            try:
                return float(json.loads(ev.text)["wall_s"])
            except (ValueError, KeyError, TypeError):
                return None
    return None


def timeouts(events: list[Event]) -> int:
    """Events at which a wall-clock patience, not the run's inputs, decided what happened
    (docs/design.md, what a timeout costs): a run with any is not reproducible."""
    return sum(1 for ev in events if ev.kind in ("share-timeout", "late", "restart-failed",
                                                  "thaw-failed", "fault-failed")
               or (ev.kind == "recorder-lost" and ev.reason == "timeout"))


def comparable(summary: dict[str, Any]) -> dict[str, Any]:
    """The parts of a summary that a same-seed run must reproduce exactly."""
    out = {k: v for k, v in summary.items() if k not in ("wall_time_s", "run_id")}
    out = json.loads(json.dumps(out, sort_keys=True))
    out.get("faults", {}).pop("injected", None)  # the launcher's own record, not the log's
    out.get("faults", {}).pop("clock_stalls", None)  # wall-clock durations
    out.get("faults", {}).pop("fault_holds", None)  # wall-clock durations
    out.get("config", {}).pop("realtime", None)  # pacing: when ticks happen, not what they do
    out.get("config", {}).pop("snapshot_layers", None)  # what the log keeps between keyframes
    return out
