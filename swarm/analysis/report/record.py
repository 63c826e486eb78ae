"""The reproduction record, from trials.csv rows alone: the gap to the paper per table, the
mean over the cells with and without Table 2, their standard errors by a seeded bootstrap
over whole trials, and Table 9's saturation (merges per robot, identical runs by radius).

A cell is one of the paper's means beside ours, as in `report.calibration.cells`. The
bootstrap draws trial indices with replacement; trial i of every condition shares its
seed, so a drawn index brings every run of that seed along: cells of one trial move
together, and a run that several conditions repeat (Table 9 beyond saturation) is one
draw, not several independent ones.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm.analysis.paper import load_paper
from swarm.analysis.report.claims import PER_ROBOT_TABLES, markdown_table
from swarm.analysis.statistics import as_measured

TABLES = ("2", "3", "4", "5", "6", "7", "8", "9")
BOOTSTRAP_DRAWS = 4000
BOOTSTRAP_SEED = 20260  # fixed, so the report's standard errors are the same on every build


@dataclass(frozen=True)
class TrialCell:
    table: str
    label: str
    paper: float
    values: dict[int, float]  # trial index -> our value in that trial


def _ok(rows: Sequence[dict[str, Any]], **match: Any) -> list[dict[str, Any]]:
    return [r for r in rows if r["status"] == "ok" and all(r[k] == v for k, v in match.items())]


def trial_cells(rows: Sequence[dict[str, Any]], paper: dict[str, Any] | None = None
                ) -> list[TrialCell]:
    """Every cell of Tables 2-9 that both the rows and the paper have, with our value per
    trial (the explored measure each row names)."""
    tables = (paper or load_paper())["tables"]
    rows = [as_measured(r) for r in rows]
    out: list[TrialCell] = []

    def add(table: str, label: str, theirs: float, sel: list[dict[str, Any]], col: str) -> None:
        vals = {int(r["trial"]): float(r[col]) for r in sel if r.get(col) is not None}
        if vals:
            out.append(TrialCell(table, label, float(theirs), vals))

    for k in ("ias-ss", "uniform"):
        add("2", k, tables["2"]["rows"][k]["mean"], _ok(rows, suite="strategy", strategy=k),
            "robot_mean_explored")
    counts = sorted({int(r["robots"]) for r in rows if r["suite"] == "integration"})
    for num, strategy, side in PER_ROBOT_TABLES:
        for n in counts:
            theirs = tables[num]["rows"].get(str(n))
            sel = _ok(rows, suite="integration", strategy=strategy, robots=n,
                      integration=side == "yes")
            for i, p in enumerate(theirs or []):
                add(num, f"{n} robots, R{i + 1}", p[0], sel, f"r{i}_explored")
    for num, strategy in (("5", "uniform"), ("8", "ias-ss")):
        for n in counts:
            pr = tables[num]["rows"].get(str(n))
            for side in ("yes", "no"):
                if pr and not (n == 1 and side == "no"):  # a lone robot: one run, one cell
                    add(num, f"{n} robots, integration {side}", pr[side]["mean"],
                        _ok(rows, suite="integration", strategy=strategy, robots=n,
                            integration=side == "yes"), "robot_mean_explored")
    for rad in sorted({float(r["radius"]) for r in rows if r["suite"] == "radius"}):
        for i, p in enumerate(tables["9"]["rows"].get(f"{rad:g}", [])):
            add("9", f"R={rad:g} m, R{i + 1}", p[0], _ok(rows, suite="radius", radius=rad),
                f"r{i}_explored")
    return out


def _summaries(gaps: np.ndarray, tables: Sequence[str]) -> dict[str, np.ndarray]:
    """Per-table gap, the cell mean with and without Table 2 and the mean of the tables'
    gaps, from |ours - paper| per cell (the last axis)."""
    t = np.asarray(tables)
    out = {f"table {k}": gaps[..., t == k].mean(axis=-1) for k in TABLES if (t == k).any()}
    out["cells"] = gaps.mean(axis=-1)
    if (t == "2").any() and (t != "2").any():
        out["cells without Table 2"] = gaps[..., t != "2"].mean(axis=-1)
    per = [out[f"table {k}"] for k in TABLES if f"table {k}" in out]
    out["tables"] = np.mean(per, axis=0)
    return out


def gap_record(rows: Sequence[dict[str, Any]], draws: int = BOOTSTRAP_DRAWS,
               seed: int = BOOTSTRAP_SEED) -> dict[str, Any]:
    """Each gap figure (per table, over the cells, without Table 2, over the tables) with
    its bootstrap standard error over whole trials, and the number of cells behind it."""
    cs = trial_cells(rows)
    if not cs:
        return {}
    trials = sorted({i for c in cs for i in c.values})
    v = np.full((len(cs), len(trials)), np.nan)
    for j, c in enumerate(cs):
        for i, x in c.values.items():
            v[j, trials.index(i)] = x
    paper = np.array([c.paper for c in cs])
    point = _summaries(np.abs(np.nanmean(v, axis=1) - paper), [c.table for c in cs])
    idx = np.random.default_rng(seed).integers(0, len(trials), size=(draws, len(trials)))
    with warnings.catch_warnings():  # a draw with no trial of a cell: nan, left out
        warnings.simplefilter("ignore", RuntimeWarning)
        drawn = np.nanmean(v[:, idx], axis=2).T  # draws x cells
        boot = _summaries(np.abs(drawn - paper), [c.table for c in cs])
        se = {k: float(np.nanstd(b, ddof=1)) if len(trials) > 1 else None
              for k, b in boot.items()}
    tabs = [c.table for c in cs]
    count = {f"table {k}": tabs.count(k) for k in TABLES if k in tabs}
    count.update({"cells": len(cs), "cells without Table 2": len(cs) - tabs.count("2"),
                  "tables": len(count)})
    return {"trials": len(trials), "draws": draws, "seed": seed,
            "figures": {k: {"gap": float(point[k]), "se": se[k], "cells": count[k]}
                        for k in point}}


def _fingerprint(r: dict[str, Any]) -> tuple[Any, ...]:
    """Every per-robot figure of a row: equal fingerprints of one seed are the same run."""
    return tuple(r[k] for k in sorted(r) if k[:1] == "r" and k[1:2].isdigit())


def saturation(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Table 9 by radius: merges per robot (mean and the most any robot made), and how many
    trials have every per-robot figure equal to the same seed's at another radius."""
    rs = _ok(rows, suite="radius")
    by: dict[int, dict[float, dict[str, Any]]] = {}
    for r in rs:
        by.setdefault(int(r["trial"]), {})[float(r["radius"])] = r
    out: dict[str, Any] = {"distinct": len({(int(r["trial"]), _fingerprint(r)) for r in rs}),
                           "runs": len(rs)}
    for rad in sorted({float(r["radius"]) for r in rs}):
        mine = [r for r in rs if float(r["radius"]) == rad]
        merges = [[r[f"r{k}_integrations"] for k in range(int(r["robots"]))] for r in mine]
        same = sum(1 for t, at in by.items() if rad in at and any(
            _fingerprint(at[rad]) == _fingerprint(o) for x, o in at.items() if x != rad))
        out[f"{rad:g}"] = {"trials": len(mine), "merges_mean": float(np.mean(merges)),
                           "merges_max": int(np.max(merges)), "identical": same}
    return out


def _fmt(f: dict[str, Any]) -> str:
    return f"{f['gap']:.3f} ± " + ("-" if f["se"] is None else f"{f['se']:.4f}")


def section_record(rec: dict[str, Any]) -> list[str]:
    """The report's account of how far our means are from the paper's, table by table
    (`rec`: `gap_record` of our rows)."""
    if not rec:
        return []
    f = rec["figures"]
    per = [k for k in f if k.startswith("table ")]
    lines = ["## How far from the paper", "",
             "Gap: the mean of |ours - paper| over a set of cells (a cell is one of the paper's "
             "means beside ours). Standard error: the sd of that figure over "
             f"{rec['draws']} bootstrap draws of whole trials (seed {rec['seed']}; trial i of "
             "every condition shares its seed, so a draw keeps the cells of one trial together "
             "and counts a run that several conditions repeat once).", ""]
    lines += markdown_table(["cells", "count", "gap ± SE"],
                            [[k.replace("table", "Table"), str(f[k]["cells"]), _fmt(f[k])]
                             for k in per]
                            + [["all cells", str(f["cells"]["cells"]), _fmt(f["cells"])]]
                            + ([["all cells but Table 2", str(f["cells without Table 2"]["cells"]),
                                 _fmt(f["cells without Table 2"])]]
                               if "cells without Table 2" in f else [])
                            + [[f"mean of the {len(per)} tables' gaps", str(len(per)),
                                _fmt(f["tables"])]])
    worst = max(per, key=lambda k: f[k]["gap"])
    lines += ["", f"The mean over all {f['cells']['cells']} cells ({f['cells']['gap']:.3f}) is "
              f"carried by the one-room tables, which hold most of the cells; "
              f"{worst.replace('table', 'Table')} ({f[worst]['cells']} cells) is "
              f"{f[worst]['gap']:.3f} off, and the mean of the tables' gaps, each table "
              f"counted once, is {f['tables']['gap']:.3f}.", ""]
    return lines


def saturation_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Table 9's saturation: why its shape cannot show in these runs."""
    sat = saturation(rows)
    distinct, runs = sat.pop("distinct", 0), sat.pop("runs", 0)
    if not sat:
        return []
    cap = max(s["merges_max"] for s in sat.values())
    full = [r for r, s in sat.items() if s["identical"] == s["trials"]]
    lines = ["Table 9 is **not reproduced**: beyond the radius at which every pair of robots "
             "merges at every chance, the radius changes nothing.", ""]
    lines += markdown_table(
        ["radius", "merges per robot (mean)", "most merges of a robot", "trials identical to "
         "the same seed at another radius"],
        [[f"{r} m", f"{s['merges_mean']:.2f}", str(s["merges_max"]),
          f"{s['identical']} of {s['trials']}"] for r, s in sat.items()])
    lines += ["", f"Identical: every per-robot figure of trials.csv equal (explored, mapped, "
              f"accuracy, merges, bytes sent). Merges reach {cap} per robot, the most any robot "
              "made at any radius"
              + (f"; from {full[0]} m on every trial is the same run as at the other "
                 "saturated radii, so the best of those radii is a tie-break among equal "
                 "values, not a peak" if full else "")
              + f". Of the table's {runs} runs, {distinct} are distinct; the standard errors "
              "above draw each trial whole, so a repeated run counts once.", ""]
    return lines


# other readings of the paper kept beside docs/results/all, by their folder's name
BESIDE = {"paper-exchange": "the paper's own exchange (`exchange=paper`, "
                            "`pheromone_share_step=1`: one share per peer, the pheromone cell "
                            "by cell), which the defaults' broadcast of 4 x 4-cell blocks "
                            "departs from to save bandwidth"}


def beside_lines(rows: Sequence[dict[str, Any]], ours: dict[str, Any],
                 other: Sequence[dict[str, Any]], name: str, what: str) -> list[str]:
    """Another reading's gaps beside ours: ours over all trials (`ours`, `gap_record` of
    `rows`), ours over the other's trials only (the same seeds, so the pair differs only in
    the reading), and the other's."""
    theirs = gap_record(other)
    if not theirs:
        return []
    picked = {int(r["trial"]) for r in other}
    same = gap_record([r for r in rows if int(r["trial"]) in picked])
    keys = [k for k in theirs["figures"] if k.startswith("table ")] + [
        "cells", "cells without Table 2", "tables"]
    label = {"cells": "all cells", "cells without Table 2": "all cells but Table 2",
             "tables": "mean of the tables' gaps"}

    def cell(rec: dict[str, Any], k: str) -> str:
        f = rec.get("figures", {}).get(k)
        return _fmt(f) if f else "-"

    return [f"## Beside it: {name}", "",
            f"The same suites under {what} ([{name}/report.md](../{name}/report.md), "
            f"{theirs['trials']} trials, trial i on the same seed as ours; its report gives the "
            "claims at its trials), gap ± bootstrap SE:",
            ""] + markdown_table(
        ["cells", f"ours, {ours['trials']} trials", f"ours, the same {same['trials']} trials",
         name],
        [[label.get(k, k.replace("table", "Table")), cell(ours, k), cell(same, k),
          cell(theirs, k)] for k in keys]) + [""]
