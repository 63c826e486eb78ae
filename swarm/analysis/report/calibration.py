"""How far one reading of the paper's open choices sits from the paper: every cell of
Tables 2-9, the gap per table with its standard error, and the claims that hold.

A cell is one of the paper's means beside ours (Table 2: a strategy; Tables 3, 4, 6, 7 and
9: one robot of one setting; Tables 5 and 8: a robot count with or without integration).
The gap of a set of cells is the mean of |ours - paper| over them. Its standard error treats
each of our means as independent with standard error sd/sqrt(n), so that
SE(gap) = sqrt(sum se_c^2) / cells; the paper's figures are taken as exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from swarm.analysis.paper import radius_averages
from swarm.analysis.report.claims import (
    PER_ROBOT_TABLES,
    claim_growth,
    claim_integration,
    claim_strategy,
)
from swarm.analysis.statistics import ALPHA, as_measured, welch

TABLES = ("2", "3", "4", "5", "6", "7", "8", "9")
CLAIMS = ("strategy", "integration ias-ss", "integration uniform", "growth", "radius decay")
# [m] the farthest peak that still counts as the paper's shape: its Table 9 peaks at 16 m,
# nearly as high at 24 m, and decays beyond
DECAY_PEAK_MAX = 24.0


@dataclass(frozen=True)
class Cell:
    table: str
    label: str
    ours: float
    se: float | None  # standard error of our mean (None below two trials)
    paper: float

    @property
    def gap(self) -> float:
        return abs(self.ours - self.paper)


def _se(cell: dict[str, Any]) -> float | None:
    sd, n = cell.get("sd"), cell.get("n") or 0
    return None if sd is None or n < 2 else float(sd) / math.sqrt(n)


def cells(stats: dict[str, Any], paper: dict[str, Any]) -> list[Cell]:
    """Every cell of Tables 2-9 that both our statistics and the paper have."""
    tables = paper["tables"]
    out: list[Cell] = []
    st = stats.get("strategy")
    if st:
        for k in ("ias-ss", "uniform"):
            c = st["table2"][k]
            if c["mean"] is not None:
                out.append(Cell("2", k, c["mean"], _se(c), tables["2"]["rows"][k]["mean"]))
    it = stats.get("integration")
    if it:
        for num, strategy, side in PER_ROBOT_TABLES:
            for n in it["counts"]:
                theirs = tables[num]["rows"].get(str(n))
                ours = it["per_robot"][strategy][side].get(str(n))
                if not theirs or not ours:
                    continue
                for i, (c, p) in enumerate(zip(ours, theirs, strict=False)):
                    if c["mean"] is not None:
                        out.append(Cell(num, f"{n} robots, R{i + 1}", c["mean"], _se(c), p[0]))
        for num, strategy in (("5", "uniform"), ("8", "ias-ss")):
            for n in it["counts"]:
                pr = tables[num]["rows"].get(str(n))
                if not pr:
                    continue
                for side in ("yes", "no"):
                    if n == 1 and side == "no":
                        continue  # a lone robot merges nothing: one run, one cell
                    c = it["averages"][strategy][str(n)][side]
                    if c["mean"] is not None:
                        out.append(Cell(num, f"{n} robots, integration {side}", c["mean"],
                                        _se(c), pr[side]["mean"]))
    rad = stats.get("radius")
    if rad:
        for r, entry in rad.items():
            theirs = tables["9"]["rows"].get(f"{float(r):g}")
            if not theirs:
                continue
            for i, (c, p) in enumerate(zip(entry["robots"], theirs, strict=False)):
                if c["mean"] is not None:
                    out.append(Cell("9", f"R={r} m, R{i + 1}", c["mean"], _se(c), p[0]))
    return out


def gap(cs: Sequence[Cell]) -> tuple[float | None, float | None]:
    """Mean absolute gap of some cells and its standard error (None without cells; the
    error None when a cell has fewer than two trials)."""
    if not cs:
        return None, None
    m = sum(c.gap for c in cs) / len(cs)
    ses = [c.se for c in cs if c.se is not None]
    if len(ses) < len(cs):
        return m, None
    return m, math.sqrt(sum(e * e for e in ses)) / len(cs)


def _by_radius(rows: Sequence[dict[str, Any]]
               ) -> tuple[dict[float, list[float]], dict[float, float], float | None]:
    """The radius suite's robot means per radius (in the explored measure the tables read),
    their mean per radius, and the best radius (None below two radii)."""
    by: dict[float, list[float]] = {}
    for r in map(as_measured, rows):
        if r["suite"] == "radius" and r["status"] == "ok":
            by.setdefault(float(r["radius"]), []).append(float(r["robot_mean_explored"]))
    means = {rad: sum(v) / len(v) for rad, v in by.items()}
    best = max(sorted(means), key=lambda rad: means[rad]) if len(means) >= 2 else None
    return by, means, best


def radius_decay(rows: Sequence[dict[str, Any]]) -> tuple[bool | None, str]:
    """Table 9's shape: the best radius is at most 24 m and the largest radius explores
    less than the best, one-sided Welch p < ALPHA over the trials' robot means."""
    by, means, best = _by_radius(rows)
    if best is None:
        return None, "fewer than two radii were run"
    last = max(by)
    tied = sorted(rad for rad in means if means[rad] == means[best])
    if best > DECAY_PEAK_MAX or last in tied:
        paper = radius_averages()
        where = (f"the best radius is {best:g} m" if len(tied) == 1 else
                 "the best radii are " + ", ".join(f"{rad:g}" for rad in tied) + " m alike")
        return False, (f"{where} ({means[best]:.2f}); the paper peaks at "
                       f"{max(paper, key=lambda r: paper[r]):g} m and decays beyond "
                       f"{DECAY_PEAK_MAX:g} m")
    test = welch(by[best], by[last])
    if test["p_one"] is None:
        return None, f"peak at {best:g} m, too few trials for a test"
    ok = test["p_one"] < ALPHA
    return ok, (f"peak at {best:g} m ({means[best]:.2f}), {last:g} m: {means[last]:.2f}, "
                f"one-sided p = {test['p_one']:.3g}")


def directions(stats: dict[str, Any], rows: Sequence[dict[str, Any]]) -> dict[str, bool | None]:
    """Whether each claim's effect points the paper's way, significant or not (None: not
    run). At a few trials a test can miss p < ALPHA on a real effect; a reading only loses
    a claim in `choose` when the effect itself turns."""
    out: dict[str, bool | None] = dict.fromkeys(CLAIMS)
    try:
        if "strategy" in stats:
            t2 = stats["strategy"]["table2"]
            out["strategy"] = t2["ias-ss"]["mean"] > t2["uniform"]["mean"]
        if "integration" in stats:
            it = stats["integration"]
            for st in ("ias-ss", "uniform"):
                sides = [it["averages"][st][str(n)] for n in it["counts"] if n >= 2]
                out[f"integration {st}"] = (all(s["yes"]["mean"] > s["no"]["mean"]
                                                for s in sides) if sides else None)
            slopes = [it["trend"][st]["yes"]["slope"] for st in ("ias-ss", "uniform")]
            out["growth"] = None if None in slopes else all(s > 0 for s in slopes)
    except (KeyError, TypeError):  # a mean missing: no direction either
        pass
    _, means, best = _by_radius(rows)
    if best is not None:
        out["radius decay"] = best <= DECAY_PEAK_MAX and means[max(means)] < means[best]
    return out


def claims(stats: dict[str, Any], rows: Sequence[dict[str, Any]]) -> dict[str, bool | None]:
    """The report's claims and Table 9's decay: True holds, False fails, None undecided."""
    out: dict[str, bool | None] = dict.fromkeys(CLAIMS)
    if "strategy" in stats:
        out["strategy"] = claim_strategy(stats["strategy"])[0]
    if "integration" in stats:
        it = stats["integration"]
        out["integration ias-ss"] = claim_integration(it, "ias-ss")[0]
        out["integration uniform"] = claim_integration(it, "uniform")[0]
        out["growth"] = claim_growth(it)[0]
    if "radius" in stats:
        out["radius decay"] = radius_decay(rows)[0]
    return out


# the choice rules: which readings may be chosen, by the claims that hold under the baseline
RULES = {
    "claims-hold": "every claim that holds under the baseline still holds",
    "effects-point": "every claim that holds under the baseline still holds or still points "
                     "the paper's way short of p < 0.05; a reading loses it only when its "
                     "effect turns",
}


@dataclass(frozen=True)
class Score:
    """One reading against the paper."""

    gap: float | None
    se: float | None
    per_table: dict[str, tuple[float | None, float | None]]
    claims: dict[str, bool | None]
    cells: int
    directions: dict[str, bool | None] = field(default_factory=dict)

    def keeps(self, claim: str, rule: str = "effects-point") -> bool:
        """Under RULES' `claims-hold`: the claim holds; under `effects-point`: it holds, or
        points the paper's way without reaching p < ALPHA at these trials."""
        if rule not in RULES:
            raise ValueError(f"choice rule {rule!r}: one of {', '.join(RULES)}")
        return bool(self.claims.get(claim) or (rule == "effects-point"
                                               and self.directions.get(claim)))

    @property
    def held(self) -> int:
        return sum(1 for v in self.claims.values() if v)

    def to_dict(self) -> dict[str, Any]:
        return {"gap": self.gap, "se": self.se, "cells": self.cells, "held": self.held,
                "claims": self.claims, "directions": self.directions,
                "per_table": {t: {"gap": g, "se": s} for t, (g, s) in self.per_table.items()}}


def score(stats: dict[str, Any], rows: Sequence[dict[str, Any]], paper: dict[str, Any]) -> Score:
    cs = cells(stats, paper)
    g, se = gap(cs)
    per = {t: gap([c for c in cs if c.table == t]) for t in TABLES}
    return Score(g, se, per, claims(stats, rows), len(cs), directions(stats, rows))


def score_of(d: dict[str, Any]) -> Score:
    """A Score back from its `to_dict` (calibration.json)."""
    return Score(d["gap"], d["se"], {t: (v["gap"], v["se"]) for t, v in d["per_table"].items()},
                 dict(d["claims"]), int(d["cells"]), dict(d.get("directions", {})))


def by_tables(s: Score) -> Score:
    """The same reading ranked by the mean of its tables' gaps, each table counted once
    (the plans' `score = "tables"`), its error from the tables' errors."""
    gs = [g for g, _ in s.per_table.values() if g is not None]
    ses = [e for _, e in s.per_table.values() if e is not None]
    if not gs or len(gs) < len(s.per_table):
        return Score(None, None, s.per_table, s.claims, s.cells, s.directions)
    se = math.sqrt(sum(e * e for e in ses)) / len(ses) if len(ses) == len(gs) else None
    return Score(sum(gs) / len(gs), se, s.per_table, s.claims, s.cells, s.directions)


def choose(scores: dict[str, Score], changes: dict[str, int],
           baseline: str, rule: str = "effects-point",
           claims: Sequence[str] = CLAIMS, measure: str = "gap") -> tuple[str, str]:
    """The one reading for every suite, and why.

    Eligible: every claim that holds under the baseline still holds, or still points the
    paper's way where a few trials leave its test short of p < ALPHA (`experiment all` at
    the paper's scale is the test of the reading chosen). Among them the lowest
    gap wins, but a reading whose gap is within two standard errors of the best's counts as
    as good, and of those the one with the fewest changes from today's defaults is taken
    (the baseline first), so that noise never moves a default. `measure` names the score
    in the reason (a plan scored by tables: "mean of the tables' gaps")."""
    base = scores[baseline]
    kept = [n for n, s in scores.items() if s.gap is not None
            and all(s.keeps(c, rule) for c in claims if base.claims[c])]
    claim = "every claim" if rule == "claims-hold" else "the effect of every claim"
    keep, keeps = f"keep {claim}", f"keeps {claim}"
    if not kept:
        return baseline, f"no reading {keeps} that holds under today's defaults"
    if kept == [baseline]:
        return baseline, (f"the only reading that {keeps} that holds under today's "
                          f"defaults (rule {rule})")
    best = min(kept, key=lambda n: (scores[n].gap, changes[n], n))
    b = scores[best]
    tie = [n for n in kept if scores[n].gap - b.gap  # type: ignore[operator]
           <= 2 * math.hypot(scores[n].se or 0.0, b.se or 0.0)]
    pick = min(tie, key=lambda n: (n != baseline, changes[n], scores[n].gap, n))
    if pick == best:
        why = (f"the lowest {measure} ({_pm(b)}) of the readings that {keep} today's "
               "defaults hold, and no reading with fewer changes comes within two standard "
               "errors of it")
    else:
        p = scores[pick]
        why = (f"within two standard errors of the lowest {measure} ({best}: {_pm(b)}) at "
               f"{_pm(p)}, of the readings that {keep} today's defaults hold, with fewer "
               "changes from today's defaults")
    return pick, why


def _pm(s: Score) -> str:
    return f"{s.gap:.3f}" + ("" if s.se is None else f" ± {s.se:.3f}")
