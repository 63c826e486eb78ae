"""The faults suite's statistics: coverage and retention per condition, paired against the
no-fault trials of the same seeds, and the coverage curves with the fault ticks.

Everything but the curves comes from the trial rows alone (trials.csv); the curves are read
from the trials' logs.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.experiment.execute import Outcome
from swarm.analysis.experiment.plan import Trial
from swarm.analysis.experiment.stats import mean_sd, paired

FIGURES = ("team_explored", "team_explored_survivors", "retention", "retention_min",
           "retention_merged", "recovered", "lost_sectors")


def _pairs(a: dict[int, float | None], b: dict[int, float | None]) -> dict[str, Any]:
    """Paired t-test of a against b over the trials both have, with the mean difference."""
    x: list[float] = []
    y: list[float] = []
    for i in sorted(set(a) & set(b)):
        u, v = a[i], b[i]
        if u is not None and v is not None:
            x.append(float(u))
            y.append(float(v))
    d = np.subtract(x, y)
    out = {**paired(x, y), "diff": float(d.mean()) if x else None,
           "constant": bool(len(d) > 1 and np.ptp(d) < 1e-12 and np.any(d != 0))}
    if out["constant"]:  # every pair differs by the same amount: t is infinite, p meaningless
        out.update(t=None, p=None, p_one=None)
    return out


def fault_stats(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per condition (in the suite's order): its plan and ticks, mean and sd of every
    figure, and paired tests of the team's and the survivors' coverage against the no-fault
    condition with the same robots and, for a restart, against the same kill without it."""
    order: list[str] = []
    by_cond: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r["condition"] not in by_cond:
            order.append(r["condition"])
        by_cond.setdefault(r["condition"], []).append(r)
    conditions: dict[str, Any] = {}
    for cond in order:
        rs = by_cond[cond]
        ok = [r for r in rs if r["status"] == "ok"]
        first = rs[0]
        c: dict[str, Any] = {
            "robots": first["robots"], "faults": first["faults"] or "",
            "kills": first["kills"] or 0, "kill_at": first["kill_at"],
            "restart_at": first["restart_at"], "n": len(ok), "failed": len(rs) - len(ok),
            "failed_restarts": sum(r["failed_restarts"] or 0 for r in ok),
        }
        for f in FIGURES:
            c[f] = mean_sd(r[f] for r in ok)
        conditions[cond] = c
    value = {cond: {f: {r["trial"]: r[f] for r in by_cond[cond] if r["status"] == "ok"}
                    for f in ("team_explored", "team_explored_survivors")}
             for cond in order}
    for cond, c in conditions.items():
        base = f"{c['robots']}/none"
        if not c["faults"] or base not in value:
            continue
        c["vs_none"] = {f: _pairs(value[cond][f], value[base]["team_explored"])
                        for f in ("team_explored", "team_explored_survivors")}
        if c["restart_at"] is not None:
            kill_only = next((k for k, o in conditions.items() if o["robots"] == c["robots"]
                              and o["kills"] == c["kills"] and o["kill_at"] == c["kill_at"]
                              and o["restart_at"] is None and o["faults"]), None)
            if kill_only is not None:
                c["vs_kill"] = {"condition": kill_only, **{
                    f: _pairs(value[cond][f], value[kill_only][f])
                    for f in ("team_explored", "team_explored_survivors")}}
    return {"order": order, "conditions": conditions}


def fault_curve(run_dir: Path, survivors: Sequence[int]) -> list[tuple[int, float, float]]:
    """[(tick, team explored fraction, survivors' explored fraction)] at each map snapshot
    of a run's log: the union of every robot's explored sectors (a dead robot's last map
    counts) and that of the robots never killed (cached as fault_curve.json)."""
    cache = run_dir / "fault_curve.json"
    if cache.exists():
        return [(int(t), float(a), float(b)) for t, a, b in json.loads(cache.read_text())]
    from swarm.analysis.experiment.stats import explored_by_snapshot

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
