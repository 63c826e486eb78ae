"""IAS-SS against the other strategies on the same seeds, figure by figure, from the trial
rows alone: the strategy suite (exploration) and the surveillance suite (SE and SI)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from swarm.analysis.experiment.plan import COMPARED
from swarm.analysis.statistics import ALPHA, failed_count, mean_sd, ok_rows, paired

# (column, what it measures, whether higher is better)
EXPLORATION = (
    ("robot_mean_explored", "explored fraction per robot at the end", True),
    ("half_explored", "explored fraction per robot at half the run", True),
    ("team_explored", "team explored fraction (union) at the end", True),
    ("exploration_time", "SE, ticks until every sector was visited", False),
)
SURVEILLANCE = (
    ("exploration_time", "SE, ticks until every sector was visited", False),
    ("surveillance_interval", "SI, the longest wait of a sector between two visits", False),
    ("si_visited", "SI over the sectors some robot reached", False),
    ("unvisited", "sectors never visited", False),
    ("team_explored", "team explored fraction (union) at the end", True),
)


def _value(row: dict[str, Any], column: str) -> float | None:
    """A trial's figure; an SE never reached counts as the run's length (a lower bound)."""
    v = row.get(column)
    if v is None and column == "exploration_time" and row["status"] == "ok":
        return float(row["iterations"])
    return None if v is None else float(v)


def versus(rows: Sequence[dict[str, Any]], figures: Sequence[tuple[str, str, bool]],
           base: str = "ias-ss") -> dict[str, Any]:
    """Per strategy: each figure's mean and sd; per other strategy: per figure, the paired
    test of `base` against it over the trials both finished, and who is better (`base`,
    the other, or None when p >= 0.05 two-sided)."""
    present = [st for st in COMPARED if any(r["strategy"] == st for r in rows)]
    out: dict[str, Any] = {"strategies": present, "figures": [list(f) for f in figures],
                           "cells": {}, "tests": {}}
    for st in present:
        ok = ok_rows(rows, strategy=st)
        cells: dict[str, Any] = {"failed": failed_count(rows, strategy=st), "n": len(ok)}
        for col, _, _ in figures:
            cells[col] = mean_sd(_value(r, col) for r in ok)
        cells["se_reached"] = sum(1 for r in ok if r.get("exploration_time") is not None)
        if st == "frontier":
            cells["fallback"] = {
                "robots": sum(int(r.get("fallback_robots") or 0) for r in ok),
                "of": sum(int(r["robots"]) for r in ok),
                "at": mean_sd(r.get("fallback_at") for r in ok),
                "share": mean_sd(r.get("fallback_share") for r in ok)}
        out["cells"][st] = cells
    mine = {r["trial"]: r for r in ok_rows(rows, strategy=base)}
    for other in present:
        if other == base:
            continue
        theirs = {r["trial"]: r for r in ok_rows(rows, strategy=other)}
        tests: dict[str, Any] = {}
        for col, _, higher in figures:
            both = [i for i in sorted(set(mine) & set(theirs))
                    if _value(mine[i], col) is not None and _value(theirs[i], col) is not None]
            a = [float(_value(mine[i], col) or 0.0) for i in both]
            b = [float(_value(theirs[i], col) or 0.0) for i in both]
            test = paired(a, b)
            gaps = {x - y for x, y in zip(a, b, strict=True)}
            diff = (sum(a) - sum(b)) / len(a) if a else None
            # significant, or (no test possible) the same gap in every one of 2+ trials
            sure = (test["p"] is not None and test["p"] < ALPHA) or (
                test["p"] is None and len(a) >= 2 and len(gaps) == 1)
            better = None
            if sure and diff:
                better = base if (diff > 0) == higher else other
            tests[col] = {**test, "diff": diff, "better": better}
        out["tests"][other] = tests
    return out
