"""`swarm experiment calibrate --plan FILE`: a calibration run as a committed plan says.

Every reading of the plan is scored at its trials; the layout families are scored for
their range and never chosen; the choice follows the plan's score, claims and rule, and
is checked on the held-out worlds against the printed reading on the same seeds. A plan
that changed after the run began gets no choice. OUT/plans.json keeps every plan run into
OUT with its outcome, so that a changed rule shows as a second plan beside the first.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from swarm.analysis.experiment.calibrate import (
    Reading,
    RunSuites,
    _suite_runner,
    add_trial_records,
    open_defaults,
    reading_of,
)
from swarm.analysis.experiment.calplan import Plan, head_commit
from swarm.analysis.experiment.plan import ExperimentError, Scale
from swarm.analysis.experiment.suite import out_text, run_experiment
from swarm.analysis.experiment.table import read_csv
from swarm.analysis.paper import load_paper
from swarm.analysis.report.calibration import Score, by_tables, choose, score
from swarm.analysis.report.calibration_report import write_calibration_report
from swarm.analysis.statistics import ALPHA, paired

# (reading, world, trials, OUT) -> each trial's robot mean explored fraction, by trial index
HeldOut = Callable[[Reading, str, int, Path], dict[int, float]]


def _held_out_runner(iterations: int, jobs: int, progress: bool,
                     echo: Callable[[str], None]) -> HeldOut:
    """IAS-SS with integration, the strategy suite's 3 robots, on a world never scored."""
    def run(r: Reading, world: str, trials: int, where: Path) -> dict[int, float]:
        done = read_csv(where / "trials.csv") if (where / "trials.csv").exists() else []
        res = run_experiment("strategy", scale=Scale(trials=trials, iterations=iterations,
                                                     strategies=("ias-ss",)),
                             world=world, overrides=list(r.sets), out=where, jobs=jobs,
                             progress=progress, echo=echo, done=done)
        if res.failed:
            raise ExperimentError(f"held-out world {world}, reading {r.name}: "
                                  f"{len(res.failed)} runs failed twice (see {where})")
        return {int(row["trial"]): float(row["robot_mean_explored"]) for row in res.rows
                if row["status"] == "ok" and row["strategy"] == "ias-ss"}

    return run


def held_out_check(plan: Plan, chosen: Reading, printed: Reading, out: Path,
                   run: HeldOut) -> dict[str, Any]:
    """The chosen reading against the printed one on each held-out world, paired by seed:
    whether it explores significantly less (one-sided p < ALPHA) on any."""
    worlds: dict[str, Any] = {}
    for w in plan.held_out:
        a = run(chosen, w, plan.held_out_trials, out / "held-out" / chosen.slug / w)
        b = run(printed, w, plan.held_out_trials, out / "held-out" / printed.slug / w)
        both = sorted(set(a) & set(b))
        test = paired([b[i] for i in both], [a[i] for i in both])  # printed > chosen?
        worlds[w] = {"chosen": sum(a[i] for i in both) / max(1, len(both)),
                     "printed": sum(b[i] for i in both) / max(1, len(both)),
                     "n": len(both), "p_less": test["p_one"],
                     "less": test["p_one"] is not None and test["p_one"] < ALPHA}
    return {"reading": chosen.name, "printed": printed.name, "worlds": worlds,
            "passes": not any(v["less"] for v in worlds.values())}


def run_plan(plan: Plan, *, out: Path, jobs: int = 1, progress: bool = True,
             echo: Callable[[str], None] = print, run_suites: RunSuites | None = None,
             held_out: HeldOut | None = None) -> dict[str, Any]:
    """Run, score and choose as `plan` says; writes OUT/calibration.json, OUT/plans.json,
    OUT/report.md and OUT/gaps.png. ExperimentError after writing them if the plan file
    changed during the run (no choice is written then)."""
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    code = head_commit(plan.path)
    echo(f"calibrate: plan {plan.name} ({plan.path}, sha256 {plan.sha256[:12]}, "
         + (f"commit {plan.commit[:12]})" if plan.commit else "NOT committed as it is)"))
    run = run_suites or _suite_runner(plan.iterations, jobs, progress, echo)
    paper = load_paper()
    readings = [Reading(p.name, reading_of(p.sets).sets, p.worlds) for p in plan.readings]
    family = {p.name: p.family for p in plan.readings}
    scores: dict[str, Score] = {}
    for r in readings:
        echo(f"calibrate: reading {r.name} ({plan.trials} trials, plan {plan.name})")
        stats, rows = run(r, plan.trials, out / r.slug)
        scores[r.name] = score(stats, rows, paper)
    ranked = {n: (by_tables(s) if plan.score == "tables" else s) for n, s in scores.items()
              if not family[n]}
    baseline = next(r.name for r in readings if not r.sets and not r.worlds)
    changes = {r.name: len(r.sets) + len(r.worlds) for r in readings}
    by_name = {r.name: r for r in readings}
    printed = Reading("printed", reading_of(plan.printed).sets)
    excluded: list[str] = []
    checks: list[dict[str, Any]] = []
    measure = "mean of the tables' gaps" if plan.score == "tables" else "gap"
    chosen, why = choose(ranked, changes, baseline, plan.rule, plan.claims, measure)
    runner = held_out or _held_out_runner(plan.iterations, jobs, progress, echo)
    while plan.held_out:
        check = held_out_check(plan, by_name[chosen], printed, out, runner)
        checks.append(check)
        if check["passes"] or chosen == baseline:
            break
        excluded.append(chosen)
        chosen, why = choose({n: s for n, s in ranked.items() if n not in excluded},
                             changes, baseline, plan.rule, plan.claims, measure)
    unchanged = plan.unchanged()
    outcome = (f"`{chosen}`" if unchanged else "no choice: the plan file changed during "
               "the run")
    record = {"name": plan.name, "path": out_text(plan.path), "sha256": plan.sha256,
              "commit": plan.commit, "rule": plan.rule, "score": plan.score,
              "claims": list(plan.claims), "code": code, "outcome": outcome}
    plans = _plans(out, record)
    result: dict[str, Any] = {
        "iterations": plan.iterations, "trials": plan.trials, "screen_trials": 0,
        "jobs": jobs, "baseline": baseline, "chosen": chosen if unchanged else baseline,
        "why": why if unchanged else "no choice: the plan file changed during the run",
        "choice_written": unchanged, "rule": plan.rule, "score": plan.score,
        "plan": record, "plans": plans, "excluded_by_held_out": excluded,
        "held_out": checks,
        "readings": {r.name: {"sets": list(r.sets), "worlds": dict(r.worlds),
                              "family": family[r.name], "stage": "plan",
                              "trials": plan.trials, **scores[r.name].to_dict()}
                     for r in readings},
        "screen": {}, "defaults": open_defaults(),
        "wall_s": round(time.monotonic() - started, 1),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
    }
    add_trial_records(out, result)
    (out / "calibration.json").write_text(json.dumps(result, indent=1))
    report = write_calibration_report(out, result)
    echo(f"chosen reading: {outcome}\nreport: {report}")
    if not unchanged:
        raise ExperimentError(f"--plan: {plan.path} changed after the run began (sha256 "
                              f"{plan.sha256[:12]} at the start): no choice written; commit "
                              "the new plan under a new name and run it")
    return result


def _plans(out: Path, record: dict[str, Any]) -> list[dict[str, Any]]:
    """Every plan run into OUT, this one's entry replaced by its latest outcome."""
    path = out / "plans.json"
    try:
        plans: Sequence[dict[str, Any]] = json.loads(path.read_text())
    except (OSError, ValueError):
        plans = []
    kept = [p for p in plans if (p["name"], p["sha256"]) != (record["name"], record["sha256"])]
    kept.append(record)
    path.write_text(json.dumps(kept, indent=1))
    return kept
