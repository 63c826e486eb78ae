"""The faults suite's statistics: coverage and retention per condition, paired against the
no-fault trials of the same seeds, from the trial rows alone (trials.csv); the coverage
curves, read from the trials' logs, are `swarm.analysis.experiment.curves`'."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from swarm.analysis.statistics import mean_sd, paired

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
