"""Coverage against time, read from the trials' logs: each robot's explored sectors after
every map snapshot, the team's and the survivors' union of them, and their mean and sd
over the trials of a strategy (Figures 9-10) or of a faults condition."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.experiment.execute import Outcome
from swarm.analysis.experiment.plan import COMPARED, Trial
from swarm.core import metrics
from swarm.core.geometry import Pose2D
from swarm.core.keys import Topics
from swarm.core.messages import MapSnapshot, Truth
from swarm.core.snapshot import TileMap, decode_tiles
from swarm.runlog.reader import open_run
from swarm.runlog.summary import run_header


def explored_by_snapshot(run_dir: Path) -> Iterator[tuple[int, dict[int, np.ndarray], int]]:
    """(tick, {robot: its explored sectors}, sector count) after each map snapshot of a run's
    log, from the snapshots and the true start poses alone."""
    log = open_run(run_dir)
    _, s, world = run_header(log)
    starts: dict[int, Pose2D] = {}
    maps: dict[int, TileMap] = {}
    sectors: dict[int, np.ndarray] = {}
    # the start poses first: a snapshot of tick 0 may be logged before the truth of tick 0
    for _topic, _ns, payload in log.iter_raw(topics=[Topics.WORLD_TRUTH]):
        for k, x, y, th in Truth.decode(payload).starts:
            starts.setdefault(k, Pose2D(x, y, th))
        if len(starts) == s.robots:
            break
    topics = [Topics.robot_map(k) for k in range(s.robots)]
    for topic, _ns, payload in log.iter_raw(topics=topics):
        msg = MapSnapshot.decode(payload, sender=int(topic.split("/")[3]))
        tm = maps.setdefault(msg.robot, TileMap(s.tile_cells, s.cell_size, s.rho))
        tm.apply(decode_tiles(msg.tiles, s.tile_cells, s.max_message_bytes), msg.keyframe,
                 msg.map_time)
        if msg.robot in starts:
            trace, corner = tm.dense("trace")
            sectors[msg.robot] = metrics.explored_sectors(trace, corner, s.cell_size,
                                                          starts[msg.robot], world)
            yield msg.t, sectors, world.n_sectors


def team_curve(run_dir: Path) -> list[tuple[int, float]]:
    """[(tick, team explored fraction)] from a run's log: the union of the robots' explored
    sectors at each map snapshot (cached in the run directory as team_curve.json)."""
    cache = run_dir / "team_curve.json"
    if cache.exists():
        return [(int(t), float(f)) for t, f in json.loads(cache.read_text())]
    points: dict[int, float] = {}
    for t, sectors, _ in explored_by_snapshot(run_dir):
        points[t] = float(np.mean(np.logical_or.reduce(list(sectors.values()))))
    curve = sorted(points.items())
    cache.write_text(json.dumps(curve))
    return curve


def curve_stats(trials: Sequence[Trial], outcomes: dict[str, Outcome],
                suite: str = "strategy") -> dict[str, Any]:
    """Per strategy: mean and sd over trials of each robot's and the team's explored
    fraction at every logged tick that all trials have."""
    out: dict[str, Any] = {}
    for st in COMPARED:
        lines_of_trials: list[dict[str, dict[int, float]]] = []
        robots = 0
        for t in trials:
            o = outcomes[t.key]
            if t.suite != suite or t.settings.strategy != st or o.status != "ok":
                continue
            assert o.summary is not None
            robots = t.settings.robots
            lines = {f"robot {k}": {int(a): float(b) for a, b in
                                    o.summary.get("curves", {}).get(str(k), [])}
                     for k in range(robots)}
            lines["team"] = dict(team_curve(o.run_dir))
            lines_of_trials.append(lines)
        if not lines_of_trials:
            out[st] = {"n": 0, "ticks": [], "lines": {}}
            continue
        common = set.intersection(*(set(line) for lt in lines_of_trials
                                    for line in lt.values()))
        ticks = sorted(common)
        stats_of: dict[str, Any] = {}
        for name in [*(f"robot {k}" for k in range(robots)), "team"]:
            v = np.array([[lt[name][t] for t in ticks] for lt in lines_of_trials])
            stats_of[name] = {"mean": v.mean(axis=0).round(5).tolist(),
                              "sd": (v.std(axis=0, ddof=1).round(5).tolist()
                                     if len(v) > 1 else [0.0] * len(ticks))}
        out[st] = {"n": len(lines_of_trials), "ticks": ticks, "lines": stats_of}
    return out


def fault_curve(run_dir: Path, survivors: Sequence[int]) -> list[tuple[int, float, float]]:
    """[(tick, team explored fraction, survivors' explored fraction)] at each map snapshot
    of a run's log: the union of every robot's explored sectors (a dead robot's last map
    counts) and that of the robots never killed (cached as fault_curve.json)."""
    cache = run_dir / "fault_curve.json"
    if cache.exists():
        return [(int(t), float(a), float(b)) for t, a, b in json.loads(cache.read_text())]
    points: dict[int, tuple[float, float]] = {}
    for tick, sectors, n_sectors in explored_by_snapshot(run_dir):
        none = np.zeros(n_sectors, dtype=bool)
        team = np.logical_or.reduce([none, *sectors.values()])
        alive = np.logical_or.reduce([none, *(v for k, v in sectors.items() if k in survivors)])
        points[tick] = (float(team.mean()), float(alive.mean()))
    curve = [(t, a, b) for t, (a, b) in sorted(points.items())]
    cache.write_text(json.dumps(curve))
    return curve


def _steps(line: dict[int, tuple[float, float]], ticks: Sequence[int], i: int) -> list[float]:
    """Value i of a curve at each of `ticks`: that of its last point at or before it."""
    own = sorted(line)
    at = np.searchsorted(own, ticks, side="right") - 1
    return [line[own[j]][i] for j in at]


def fault_curves(trials: Sequence[Trial], outcomes: dict[str, Outcome]) -> dict[str, Any]:
    """Per condition of the faults suite: mean and sd over its trials of the team's and the
    survivors' explored fraction at every logged tick."""
    out: dict[str, Any] = {}
    for cond in dict.fromkeys(t.condition for t in trials if t.suite == "faults"):
        lines: list[dict[int, tuple[float, float]]] = []
        for t in trials:
            o = outcomes[t.key]
            if t.suite != "faults" or t.condition != cond or o.status != "ok":
                continue
            assert o.summary is not None
            killed = {int(k) for k in o.summary.get("faults", {}).get("robots", {})}
            survivors = [k for k in range(t.settings.robots) if k not in killed]
            lines.append({tk: (a, b) for tk, a, b in fault_curve(o.run_dir, survivors)})
        if not lines:
            out[cond] = {"n": 0, "ticks": []}
            continue
        # every trial's curve is a step function between its snapshots, which fall on
        # other ticks in each trial (staggered by robot id, and the killed robots differ):
        # each is read at every tick any of them has, from the first all of them have
        start = max(min(line) for line in lines)
        ticks = sorted({tk for line in lines for tk in line if tk >= start})
        entry: dict[str, Any] = {"n": len(lines), "ticks": ticks}
        for i, name in enumerate(("team", "survivors")):
            v = np.array([_steps(line, ticks, i) for line in lines])
            entry[name] = {"mean": v.mean(axis=0).round(5).tolist(),
                           "sd": (v.std(axis=0, ddof=1).round(5).tolist() if len(v) > 1
                                  else [0.0] * len(ticks))}
        out[cond] = entry
    return out
