"""`swarm experiment calibrate`: the paper's open readings scored against its Tables 2-9.

A reading is a set of settings (`--set` pairs) applied to every suite. Without `--readings`
the calibration runs in two stages: each open choice alone around today's defaults, at
`screen_trials` trials; then today's defaults, the best single choice and the greedy
combinations of the choices that narrowed the gap, at `trials`. One reading is chosen for
every suite (`report.calibration.choose`); none is chosen per table.
"""

from __future__ import annotations

import json
import os
import platform
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.analysis.experiment.plan import STRATEGIES, ExperimentError, Scale
from swarm.analysis.experiment.suite import run_experiment
from swarm.analysis.experiment.table import read_csv
from swarm.analysis.paper import load_paper
from swarm.analysis.report.calibration import Score, choose, score
from swarm.analysis.report.calibration_report import write_calibration_report
from swarm.analysis.report.record import gap_record, saturation
from swarm.core.settings import Settings, SettingsError

SUITES = ("strategy", "integration", "radius")  # Tables 2, 3-8 and 9

# one open choice at a time (docs/design.md, the readings): the first stage's grid, less
# the choices that are already the defaults (`single_choices`)
SINGLE_CHOICES: tuple[tuple[str, ...], ...] = (
    ("dt=0.15",),
    ("dt=0.25",),
    ("read_point=margin",),
    ("steering=rate", "turn_profile=arc"),
    ("steering=jump", "turn_profile=jump"),
    ("reflex_distance=1.0",),
    ("choice=argmax",),
    ("explored_measure=mapped",),  # the same runs as the baseline's, read as mapped sectors
)
COMBOS = 2  # greedy unions in the second stage: with 4 trials each, the call fits 90 min


@dataclass(frozen=True)
class Reading:
    """A named set of `key=value` settings (empty: today's defaults)."""

    name: str
    sets: tuple[str, ...]
    worlds: tuple[tuple[str, str], ...] = ()  # (suite, world) in place of the paper's

    @property
    def slug(self) -> str:
        return self.name.replace("/", "_").replace(" ", "").replace(":", "_")


BASELINE = Reading("today", ())


def reading_of(sets: Sequence[str], name: str | None = None) -> Reading:
    """A reading, its settings checked and in canonical form (ExperimentError if bad)."""
    pairs = tuple(sorted(s.strip() for s in sets if s.strip()))
    keys = [p.split("=", 1)[0].strip().replace("-", "_") for p in pairs]
    if len(set(keys)) != len(keys):
        raise ExperimentError(f"--readings: a setting appears twice in {', '.join(pairs)}")
    try:
        s = Settings().with_overrides(list(pairs))
    except SettingsError as exc:
        raise ExperimentError(f"--readings: {exc}") from None
    canonical = tuple(f"{k}={_text(getattr(s, k))}" for k in keys)
    return Reading(name or (",".join(canonical) if canonical else BASELINE.name), canonical)


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return f"{v:g}" if isinstance(v, float) else str(v)


def parse_readings(text: str) -> list[Reading]:
    """`--readings`: a TOML file (`[[reading]]` tables with `name` and `set`, a table of
    settings), or `;`-separated readings of `,`-separated `key=value` pairs."""
    path = Path(text)
    if path.suffix == ".toml" or path.is_file():
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ExperimentError(f"--readings: cannot read {text}: {exc}") from None
        entries = data.get("reading")
        if not isinstance(entries, list) or not entries:
            raise ExperimentError(f"--readings: {text} has no [[reading]] tables")
        out = []
        for i, e in enumerate(entries):
            if not isinstance(e, dict) or not isinstance(e.get("set", {}), dict):
                raise ExperimentError(f"--readings: {text}, reading {i + 1}: `set` must be "
                                      "a table of settings")
            sets = [f"{k}={_text(v)}" for k, v in e.get("set", {}).items()]
            name = e.get("name")
            if name is not None and not isinstance(name, str):
                raise ExperimentError(f"--readings: {text}, reading {i + 1}: `name` must be "
                                      "a string")
            out.append(reading_of(sets, name))
    else:
        out = [reading_of(group.split(",")) for group in text.split(";") if group.strip()]
    if not out:
        raise ExperimentError("--readings: no reading given")
    names = [r.name for r in out]
    if len(set(names)) != len(names):
        raise ExperimentError("--readings: two readings have the same name")
    return out


def combinations(ranked: Sequence[Reading], limit: int) -> list[Reading]:
    """Greedy unions of single-choice readings, best first: the best, the best two, ...,
    skipping a reading that sets a key an earlier one already set."""
    out: list[Reading] = []
    sets: list[str] = []
    keys: set[str] = set()
    for r in ranked:
        ks = {p.split("=", 1)[0] for p in r.sets}
        if ks & keys:
            continue
        keys |= ks
        sets += r.sets
        if len(out) < limit and len(sets) > len(r.sets):
            out.append(reading_of(sets))
    return out


def single_choices(defaults: Settings | None = None) -> list[Reading]:
    """The first stage's readings: each choice of SINGLE_CHOICES that differs from the
    defaults, so that the grid goes on screening the alternatives once a default moves."""
    base = defaults or Settings()
    out = []
    for c in SINGLE_CHOICES:
        r = reading_of(c)
        if base.with_overrides(list(r.sets)) != base:
            out.append(r)
    return out


def open_defaults() -> dict[str, str]:
    """The defaults of the settings the grid varies: what `today` stands for in a report."""
    keys = sorted({p.split("=", 1)[0] for c in SINGLE_CHOICES for p in c})
    s = Settings()
    return {k: _text(getattr(s, k)) for k in keys}


RunSuites = Callable[[Reading, int, Path], tuple[dict[str, Any], list[dict[str, Any]]]]


def calibrate(*, out: Path, trials: int = 4, screen_trials: int = 2, iterations: int = 1000,
              readings: Sequence[Reading] | None = None, combos: int = COMBOS, jobs: int = 1,
              progress: bool = True, echo: Callable[[str], None] = print,
              run_suites: RunSuites | None = None) -> dict[str, Any]:
    """Run, score and report; writes OUT/calibration.json, OUT/report.md and OUT/gaps.png."""
    def load() -> str:
        return " ".join(f"{x:.1f}" for x in os.getloadavg())

    paper = load_paper()
    out.mkdir(parents=True, exist_ok=True)
    load_at_start = load()
    started = time.monotonic()
    run = run_suites or _suite_runner(iterations, jobs, progress, echo)
    scores: dict[str, Score] = {}
    stage_of: dict[str, str] = {}
    reading_by: dict[str, Reading] = {}
    ntrials: dict[str, int] = {}
    runs_wall: dict[str, float] = {}  # run -> its own wall seconds, whenever it ran

    def go(r: Reading, n: int, stage: str) -> Score:
        echo(f"calibrate: reading {r.name} ({n} trials, {stage})")
        stats, rows = run(r, n, out / r.slug)
        for row in rows:  # a run shared by several readings counts once
            runs_wall[str(row.get("run_dir") or id(row))] = float(row.get("run_wall_s") or 0.0)
        s = score(stats, rows, paper)
        scores[r.name], stage_of[r.name], reading_by[r.name], ntrials[r.name] = s, stage, r, n
        return s

    if readings is None:
        singles = single_choices()
        base = go(BASELINE, screen_trials, "screen")
        for r in singles:
            go(r, screen_trials, "screen")
        better = sorted((r for r in singles if (scores[r.name].gap or 1.0) < (base.gap or 1.0)),
                        key=lambda r: (scores[r.name].gap, r.name))
        final = [BASELINE, *better[:1], *combinations(better, combos)]
        screened = dict(scores)
        scores.clear()
        for r in final:
            go(r, trials, "final")
        screen = {n: {"sets": list(reading_by[n].sets), "trials": screen_trials,
                      **s.to_dict()} for n, s in screened.items()}
    else:
        final = list(readings)
        if BASELINE.name not in {r.name for r in final} and not any(not r.sets for r in final):
            final.insert(0, BASELINE)
        for r in final:
            go(r, trials, "given")
        screen = {}
    baseline = next(r.name for r in final if not r.sets)
    changes = {r.name: len(r.sets) for r in final}
    chosen, why = choose(scores, changes, baseline)
    result: dict[str, Any] = {
        "iterations": iterations, "trials": trials, "screen_trials": screen_trials,
        "jobs": jobs, "baseline": baseline, "chosen": chosen, "why": why,
        "rule": "effects-point",
        "readings": {r.name: {"sets": list(r.sets), "stage": stage_of[r.name],
                              "trials": ntrials[r.name], **scores[r.name].to_dict()}
                     for r in final},
        "screen": screen,
        "defaults": open_defaults(),
        "wall_s": round(time.monotonic() - started, 1),
        "runs": len(runs_wall), "runs_wall_s": round(sum(runs_wall.values()), 1),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, load average "
                   f"{load_at_start} at the start and {load()} at the end",
    }
    (out / "calibration.json").write_text(json.dumps(result, indent=1))
    report = write_calibration_report(out, result)
    echo(f"chosen reading: {chosen} ({why})\nreport: {report}")
    return result


def _suite_runner(iterations: int, jobs: int, progress: bool,
                  echo: Callable[[str], None]) -> RunSuites:
    """Each reading's Table suites as real runs, in OUT/<reading>/<suite>/, whose `runs`
    all link to OUT/runs: a run is reused wherever it was made, and a trial any reading's
    trials.csv in OUT already holds is taken from it, so a reading run again with more
    trials only runs the new ones, and readings that differ only in what the tables read
    (`explored_measure`) or in another suite's world share every run."""
    def run(r: Reading, trials: int, where: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        stats: dict[str, Any] = {}
        rows: list[dict[str, Any]] = []
        cache = where.parent / "runs"
        cache.mkdir(parents=True, exist_ok=True)
        for suite in SUITES:
            link = where / suite / "runs"
            if not link.exists() and not link.is_symlink():
                link.parent.mkdir(parents=True, exist_ok=True)
                link.symlink_to(cache.resolve(), target_is_directory=True)
            # a trial in a trials.csv already here, this reading's or another's (committed
            # without its runs), is not run again: its settings key names the run
            done = [row for f in sorted(where.parent.glob(f"*/{suite}/trials.csv"))
                    for row in read_csv(f)]
            # the paper's two strategies: Table 2 has no frontier row to score
            res = run_experiment(suite, scale=Scale(trials=trials, iterations=iterations,
                                                    strategies=STRATEGIES),
                                 world=dict(r.worlds).get(suite), overrides=list(r.sets),
                                 out=where / suite, jobs=jobs, progress=progress, echo=echo,
                                 done=done)
            if res.failed:
                raise ExperimentError(f"reading {r.name}, {suite} suite: {len(res.failed)} "
                                      f"runs failed twice (see {where / suite})")
            stats.update(res.stats)
            rows += read_csv(where / suite / "trials.csv")
        return stats, rows

    return run


def add_trial_records(out: Path, result: dict[str, Any]) -> dict[str, Any]:
    """Each reading of `result` that has its suites' trials.csv in OUT/<reading>/ gets
    `bootstrap` (its gap figures with standard errors from resampling whole trials) and
    `saturation` (Table 9's merges and identical runs by radius)."""
    for name, r in result["readings"].items():
        slug = Reading(name, tuple(r.get("sets", ()))).slug
        rows = [row for f in sorted((Path(out) / slug).glob("*/trials.csv"))
                for row in read_csv(f)]
        if rows:
            rec = gap_record(rows)
            if rec:
                r["bootstrap"] = {"trials": rec["trials"], "draws": rec["draws"],
                                  "seed": rec["seed"], **rec["figures"]}
            r["saturation"] = saturation(rows)
    return result


def rebuild_report(out: Path, echo: Callable[[str], None] = print) -> Path:
    """OUT/report.md and OUT/gaps.png again from OUT/calibration.json, without a run."""
    try:
        result = json.loads((Path(out) / "calibration.json").read_text())
    except (OSError, ValueError) as exc:
        raise ExperimentError(f"--report-only: {out} needs the calibration.json of an "
                              f"earlier calibration ({exc})") from None
    report = write_calibration_report(Path(out), add_trial_records(Path(out), result))
    echo(f"report: {report} (rebuilt from {Path(out) / 'calibration.json'})")
    return report
