"""Every table's statistics from the trial rows alone, so they can be re-checked from the CSV."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from swarm.analysis.experiment.faults import fault_stats
from swarm.analysis.experiment.plan import COMPARED, STRATEGIES
from swarm.analysis.experiment.versus import EXPLORATION, SURVEILLANCE, versus
from swarm.analysis.statistics import (
    PAPER_SUITES,
    as_measured,
    failed_count,
    mean_sd,
    measures,
    ok_rows,
    paired,
    trend,
    welch,
)


def _per_robot(rows: Sequence[dict[str, Any]], robots: int) -> list[dict[str, Any]]:
    return [mean_sd(r[f"r{k}_explored"] for r in rows) for k in range(robots)]


def analyse(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Every table's statistics from the trial rows alone (as read back from trials.csv).

    The unit of a test is a trial: its robots' mean explored fraction at the end, in the
    measure its `explored_measure` column names (`as_measured`).
    """
    out: dict[str, Any] = {}
    by_suite: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_suite.setdefault(r["suite"], []).append(as_measured(r))
    if any(name in by_suite for name in PAPER_SUITES):
        out["explored_measure"] = " ".join(measures(rows))
    if "strategy" in by_suite:
        rs = by_suite["strategy"]
        t2: dict[str, Any] = {}
        for st in COMPARED:
            ok = ok_rows(rs, strategy=st)
            robots = max((r["robots"] for r in ok), default=0)
            t2[st] = {**mean_sd(r["robot_mean_explored"] for r in ok),
                      "robots": _per_robot(ok, robots),
                      "team": mean_sd(r["team_explored"] for r in ok),
                      "failed": failed_count(rs, strategy=st)}
        t2["test"] = welch([r["robot_mean_explored"] for r in ok_rows(rs, strategy="ias-ss")],
                           [r["robot_mean_explored"] for r in ok_rows(rs, strategy="uniform")])
        out["strategy"] = {"table2": t2, "versus": versus(rs, EXPLORATION)}
    if "surveillance" in by_suite:
        out["surveillance"] = versus(by_suite["surveillance"], SURVEILLANCE)
    if "integration" in by_suite:
        out["integration"] = _integration(by_suite["integration"])
    if "radius" in by_suite:
        rs = by_suite["radius"]
        radii = sorted({r["radius"] for r in rs})
        out["radius"] = {f"{rad:g}": {
            "robots": _per_robot(ok_rows(rs, radius=rad), max(r["robots"] for r in rs)),
            "average": mean_sd(r["robot_mean_explored"] for r in ok_rows(rs, radius=rad)),
            "team": mean_sd(r["team_explored"] for r in ok_rows(rs, radius=rad)),
            "integrations": mean_sd(
                float(np.mean([r[f"r{k}_integrations"] for k in range(r["robots"])]))
                for r in ok_rows(rs, radius=rad)),
            # ticks stood still for merges (`merge_cost_*`), per robot
            "stood_still": mean_sd(
                float(np.mean([r.get(f"r{k}_stood_still") or 0 for k in range(r["robots"])]))
                for r in ok_rows(rs, radius=rad)),
            "failed": failed_count(rs, radius=rad)} for rad in radii}
    if "maps" in by_suite:
        out["maps"] = {r["condition"]: {"status": r["status"], "run_dir": r["run_dir"]}
                       for r in by_suite["maps"]}
    if "faults" in by_suite:
        out["faults"] = fault_stats(by_suite["faults"])
    return out


def _integration(rs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Tables 3, 4, 6, 7 (per robot), 5 and 8 (averages, paired t-tests) and the trend of
    coverage with the number of robots."""
    counts = sorted({r["robots"] for r in rs})
    per_robot: dict[str, Any] = {}
    averages: dict[str, Any] = {}
    trends: dict[str, Any] = {}
    for st in STRATEGIES:
        per_robot[st] = {"yes": {}, "no": {}}
        averages[st] = {}
        trends[st] = {}
        for n in counts:
            side: dict[str, Any] = {}
            for label, on in (("yes", True), ("no", False)):
                ok = ok_rows(rs, strategy=st, robots=n, integration=on)
                cells = _per_robot(ok, n)
                per_robot[st][label][str(n)] = cells
                sds = [c["sd"] for c in cells if c["sd"] is not None]
                side[label] = {**mean_sd(r["robot_mean_explored"] for r in ok),
                               "sd_robots": float(np.mean(sds)) if sds else None,
                               "failed": failed_count(rs, strategy=st, robots=n, integration=on)}
            yes = {r["trial"]: r["robot_mean_explored"]
                   for r in ok_rows(rs, strategy=st, robots=n, integration=True)}
            no = {r["trial"]: r["robot_mean_explored"]
                  for r in ok_rows(rs, strategy=st, robots=n, integration=False)}
            both = sorted(set(yes) & set(no))
            side["test"] = paired([yes[i] for i in both], [no[i] for i in both])
            averages[st][str(n)] = side
        for label, on in (("yes", True), ("no", False)):
            ok = ok_rows(rs, strategy=st, integration=on)
            trends[st][label] = {**trend([r["robots"] for r in ok],
                                         [r["robot_mean_explored"] for r in ok]),
                                 "means": {str(n): averages[st][str(n)][label]["mean"]
                                           for n in counts}}
    return {"counts": counts, "per_robot": per_robot, "averages": averages,
            "trend": trends}
