"""trials.csv: one row per trial, the figures of its summary.json, written and read back typed."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.experiment.execute import Outcome
from swarm.analysis.experiment.plan import Trial
from swarm.core.faults import parse_fault_plan
from swarm.core.settings import Settings
from swarm.runlog.field_metrics import CSV_COLUMNS, csv_figures

# `explored` is the sectors of the trace layer, `explored_mapped` those the occupancy map
# represents (the two readings of `explored_measure`); `mapped` is the free area known
ROBOT_FIGURES = ("explored", "explored_mapped", "visited", "mapped", "accuracy",
                 "integrations", "bytes_sent", "stood_still")


_SUMMARY_KEYS = {"explored": "explored_fraction", "explored_mapped": "explored_mapped_fraction",
                 "visited": "visited_fraction", "mapped": "mapped_area_fraction",
                 "accuracy": "map_accuracy", "integrations": "integrations",
                 "bytes_sent": "bytes_sent", "stood_still": "stood_still"}


BASE_COLUMNS = ("suite", "condition", "trial", "seed", "world", "robots", "strategy",
                "integration", "radius", "iterations", "status", "reused", "attempts",
                "wall_s", "run_wall_s", "team_explored", "exploration_time",
                "surveillance_interval", "robot_mean_explored", "team_explored_mapped",
                "robot_mean_explored_mapped", "explored_measure", *CSV_COLUMNS)


# the faults suite's (from summary.faults.robots): the plan, the ticks it resolves to, the
# killed robots, the survivors' explored fraction and the killed robots' figures averaged
FAULT_COLUMNS = ("faults", "kills", "kill_at", "restart_at", "killed",
                 "team_explored_survivors", "retention", "retention_min", "retention_merged",
                 "recovered", "lost_sectors", "dropped_at", "failed_restarts")


# the frontier strategy's (from summary.robots.K.strategy): robots that ran out of frontiers
# and steered by IAS-SS, the mean first tick they did, the share of robot-ticks steered so;
# for every strategy, the robots' mean explored fraction at half the run
STRATEGY_COLUMNS = ("fallback_robots", "fallback_at", "fallback_share", "half_explored",
                    "si_visited", "unvisited")


TAIL_COLUMNS = ("settings_key", "run_dir", "run_id", "overrides", "error")


_INT = {"trial", "seed", "robots", "iterations", "attempts", "exploration_time",
        "time_to_90", "time_to_99",
        "surveillance_interval", "kills", "kill_at", "restart_at", "lost_sectors",
        "dropped_at", "failed_restarts", "fallback_robots", "si_visited", "unvisited"}


_BOOL = {"integration", "reused"}


_TEXT = {"suite", "condition", "world", "strategy", "status", "settings_key", "run_dir",
         "run_id", "overrides", "error", "faults", "killed", "explored_measure", "worker"}


def columns(max_robots: int, faults: bool = False, strategies: bool = False,
            workers: bool = False) -> list[str]:
    """trials.csv's columns; `workers`: the Dask worker of each run too (`--cluster`)."""
    per_robot = [f"r{k}_{f}" for k in range(max_robots) for f in ROBOT_FIGURES]
    return [*BASE_COLUMNS, *(FAULT_COLUMNS if faults else ()),
            *(STRATEGY_COLUMNS if strategies else ()), *per_robot, *TAIL_COLUMNS,
            *(("worker",) if workers else ())]


def strategy_figures(s: Settings, summary: dict[str, Any]) -> dict[str, Any]:
    """The strategy columns of a finished trial."""
    robots = [summary["robots"][str(k)] for k in range(s.robots)]
    half = []
    for k in range(s.robots):
        curve = [f for t, f in summary.get("curves", {}).get(str(k), []) if t <= s.iterations // 2]
        half.append(curve[-1] if curve else 0.0)
    team = summary.get("team", {})
    row: dict[str, Any] = {"half_explored": float(np.mean(half)),
                           "si_visited": team.get("surveillance_interval_visited"),
                           "unvisited": team.get("sectors_unvisited")}
    if s.strategy == "frontier":
        own = [r.get("strategy", {}) for r in robots]
        at = [o["fallback_at"] for o in own if "fallback_at" in o]
        row.update(fallback_robots=len(at), fallback_at=_mean(at),
                   fallback_share=float(np.mean([o.get("fallback_ticks", 0) for o in own]))
                   / s.iterations)
    return row


def _mean(values: Sequence[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def fault_figures(trial: Trial, summary: dict[str, Any] | None) -> dict[str, Any]:
    """A fault trial's columns: its plan's ticks, then what its summary says of the robots
    it killed (None where the run failed)."""

    s = trial.run
    plan = parse_fault_plan(trial.faults, s.robots, s.iterations, s.seed) if trial.faults \
        else []
    kills = sorted(f.robot for f in plan if f.action == "kill")
    row: dict[str, Any] = {
        "faults": trial.faults, "kills": len(kills),
        "kill_at": min((f.tick for f in plan if f.action == "kill"), default=None),
        "restart_at": min((f.tick for f in plan if f.action == "restart"), default=None),
        "killed": " ".join(map(str, kills)),
    }
    if summary is None:
        return row
    figs = [f for k, f in summary.get("faults", {}).get("robots", {}).items()
            if int(k) in kills]
    retention = [f["retention"] for f in figs]
    team = summary.get("team", {})
    row.update(
        team_explored_survivors=(team.get("explored_fraction_survivors") if kills
                                 else team.get("explored_fraction")),
        retention=_mean(retention),
        retention_min=min((x for x in retention if x is not None), default=None),
        retention_merged=_mean([f.get("retention_merged") for f in figs]),
        recovered=_mean([f["recovered"] for f in figs if f["restarted"]]),
        lost_sectors=sum(len(f["lost_sectors"]) for f in figs) if figs else None,
        dropped_at=max((f["dropped_at"] for f in figs if f["dropped_at"] is not None),
                       default=None),
        failed_restarts=sum(1 for e in summary.get("faults", {}).get("failed", [])
                            if e[1] == "restart-failed"))
    return row


def run_dir_text(run_dir: Path) -> str:
    """A run's folder as trials.csv records it: relative to the working directory, so that
    `swarm replay RUN_DIR` works from where the command ran; absolute when outside it."""
    here = Path.cwd().resolve()
    where = run_dir.resolve()
    return str(where.relative_to(here)) if where.is_relative_to(here) else str(where)


def trial_row(trial: Trial, o: Outcome, out: Path) -> dict[str, Any]:
    """One CSV row: the trial's settings and figures (None where a run failed)."""
    s = trial.settings
    defaults = Settings().to_dict()
    named = {"seed", "world", "robots", "strategy", "integration", "radius", "iterations"}
    row: dict[str, Any] = {
        "suite": trial.suite, "condition": trial.condition, "trial": trial.index,
        "seed": s.seed, "world": s.world, "robots": s.robots, "strategy": s.strategy,
        "integration": s.integration, "radius": s.radius, "iterations": s.iterations,
        "status": o.status, "reused": o.reused, "attempts": o.attempts, "wall_s": o.wall_s,
        "explored_measure": s.explored_measure,
        "settings_key": trial.key, "error": o.error, "worker": o.worker,
        "run_dir": run_dir_text(o.run_dir),
        "overrides": json.dumps({k: v for k, v in s.to_dict().items()
                                 if k not in named and v != defaults[k]}, sort_keys=True),
    }
    sm = o.summary if o.status == "ok" else None
    if sm is not None:
        team = sm.get("team", {})
        explored = [sm["robots"][str(k)]["explored_fraction"] for k in range(s.robots)]
        in_map = [sm["robots"][str(k)].get("explored_mapped_fraction") for k in range(s.robots)]
        row.update(run_id=sm.get("run_id"), run_wall_s=sm.get("wall_time_s"),
                   team_explored=team.get("explored_fraction"),
                   exploration_time=team.get("exploration_time"),
                   surveillance_interval=team.get("surveillance_interval"),
                   robot_mean_explored=float(np.mean(explored)),
                   team_explored_mapped=team.get("explored_mapped_fraction"),
                   robot_mean_explored_mapped=_mean(in_map), **csv_figures(sm))
        for k in range(s.robots):
            r = sm["robots"][str(k)]
            for f in ROBOT_FIGURES:
                row[f"r{k}_{f}"] = r.get(_SUMMARY_KEYS[f])
    if trial.suite == "faults":
        row.update(fault_figures(trial, sm))
    if sm is not None and trial.suite in ("strategy", "surveillance"):
        row.update(strategy_figures(s, sm))
    return row


def write_csv(rows: Sequence[dict[str, Any]], path: Path, workers: bool = False) -> Path:
    max_robots = max((int(r["robots"]) for r in rows), default=0)
    cols = columns(max_robots, faults=any(r["suite"] == "faults" for r in rows),
                   strategies=any(r["suite"] in ("strategy", "surveillance") for r in rows),
                   workers=workers)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: ("" if r.get(c) is None else r[c]) for c in cols})
    return path


def read_csv(path: Path) -> list[dict[str, Any]]:
    """trials.csv back as typed rows (empty cells -> None)."""
    rows = []
    with open(path, newline="") as f:
        for raw in csv.DictReader(f):
            row: dict[str, Any] = {}
            for k, v in raw.items():
                if v == "" and k not in _TEXT:
                    row[k] = None
                elif k in _TEXT:
                    row[k] = v
                elif k in _BOOL:
                    row[k] = v == "True"
                elif k in _INT or k.endswith(("_integrations", "_bytes_sent", "_stood_still")):
                    row[k] = int(v)
                else:
                    row[k] = float(v)
            rows.append(row)
    return rows
