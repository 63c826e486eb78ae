"""`swarm experiment`: the paper's experiments (Tables 2-9, Figures 5-11) as suites of runs.

A suite is a plan of trials: the settings of each, with the seed of trial i derived from
(base seed, i), so a suite is reproducible and every condition of trial i shares its seed
(with/without integration pair up for the paired t-test). Every trial is a real
`swarm run` (its own router, world, recorder and agents, its own run id); `jobs` of them
run at once in threads. A run lives in OUT/runs/<name>/ and is reused by any later trial
with the very same settings (resume, and runs shared between suites of `all`). A failed
run is retried once and, if it fails again, reported as failed, never dropped.

The figures of a trial come from its summary.json; `analyse` computes every table's
statistics from the trial rows alone (what trials.csv holds), so they can be re-checked
from the CSV. The markdown report and plots are in `swarm.analysis.report`.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import shutil
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm.core.settings import Settings, SettingsError

SUITES = ("strategy", "integration", "radius", "maps")
STRATEGIES = ("ias-ss", "uniform")
# what a suite sets itself; --set must not (use --world and --iterations for those two)
FIXED_KEYS = ("world", "robots", "strategy", "integration", "iterations")
FIGURE_RUNS = (  # (figure set, default world, robot count field of Scale)
    ("fig5", "rooms1", "map_robots"),
    ("fig7-8", "rooms2", "map_robots"),
    ("fig11", "rooms1", "fig11_robots"),
)
ROBOT_FIGURES = ("explored", "visited", "mapped", "accuracy", "integrations", "bytes_sent")
_SUMMARY_KEYS = {"explored": "explored_fraction", "visited": "visited_fraction",
                 "mapped": "mapped_area_fraction", "accuracy": "map_accuracy",
                 "integrations": "integrations", "bytes_sent": "bytes_sent"}


class ExperimentError(ValueError):
    """A bad suite, scale or setting; the message says which."""


class Interrupted(Exception):
    """Ctrl-C during a suite: finished runs are kept and the next call resumes."""


@dataclass(frozen=True)
class Scale:
    """How big a suite is: the paper's scale by default; tests shrink the lists."""

    trials: int = 10
    iterations: int = 1000
    robot_counts: tuple[int, ...] = (1, 2, 3, 4, 5)  # integration suite (Tables 3-8)
    radii: tuple[float, ...] = (4.0, 8.0, 16.0, 24.0, 32.0, 40.0)  # [m] radius suite (Table 9)
    radius_robots: int = 5  # radius suite
    map_robots: int = 3  # Figures 5, 7, 8
    fig11_robots: int = 5  # Figure 11


@dataclass(frozen=True)
class Trial:
    """One trial of a suite: a condition, a trial number and the settings of its run."""

    suite: str
    condition: str
    index: int
    settings: Settings

    @property
    def run(self) -> Settings:
        """The settings of this trial's run (`run_settings`)."""
        return run_settings(self.settings)

    @property
    def key(self) -> str:
        return settings_key(self.run)

    @property
    def name(self) -> str:
        """Run directory name: readable settings, then the hash of all of them."""
        s = self.run
        return (f"{Path(s.world).stem}-n{s.robots}-{s.strategy}-"
                f"{'int' if s.integration else 'local'}-R{s.radius:g}-s{s.seed}-{self.key}")


@dataclass
class Outcome:
    """What became of one run (shared by every trial with its settings)."""

    key: str
    run_dir: Path
    status: str  # "ok" or "failed"
    reused: bool
    attempts: int
    wall_s: float | None  # [s] our clock around the successful (or last) attempt
    summary: dict[str, Any] | None
    error: str = ""


@dataclass
class ExperimentResult:
    suite: str
    out: Path
    report: Path
    rows: list[dict[str, Any]]
    stats: dict[str, Any]
    wall_s: float
    ran: int
    reused: int
    failed: list[str] = field(default_factory=list)


# -- the plan ----------------------------------------------------------------------------

def run_settings(s: Settings) -> Settings:
    """The settings a trial's run needs. A lone robot has nobody to merge with, so it never
    reads `integration`: with one robot, integration on and off are one run (the same
    figures to the last digit, which sessions 2-6 measured on all 20 such pairs)."""
    return s.replace(integration=False) if s.robots == 1 else s


def settings_key(s: Settings) -> str:
    """12 hex digits naming a run's settings exactly (equal settings, equal key)."""
    text = json.dumps(s.to_dict(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def trial_seed(base: int, index: int) -> int:
    """Seed of trial `index` of a suite: a child of the base seed's experiment stream."""
    from swarm.core.seeding import EXPERIMENT_STREAM, seed_sequence

    return int(seed_sequence(base, EXPERIMENT_STREAM, index).generate_state(1)[0])


def override_key(pair: str) -> str:
    """The setting a --set KEY=VALUE names (`snapshot-layers` is `snapshot_layers`)."""
    return pair.split("=", 1)[0].strip().replace("-", "_")


def base_settings(iterations: int, overrides: Sequence[str] = ()) -> Settings:
    """The settings every trial starts from: defaults, then --set (never a suite's keys)."""
    for pair in overrides:
        key = override_key(pair)
        if key in FIXED_KEYS:
            hint = {"world": "--world", "iterations": "--iterations"}.get(key)
            raise ExperimentError(f"--set {key}: the suites set it themselves"
                                  + (f"; use {hint}" if hint else ""))
    try:
        return Settings().replace(iterations=iterations).with_overrides(list(overrides))
    except SettingsError as exc:
        raise ExperimentError(str(exc)) from None


def suites_of(suite: str) -> tuple[str, ...]:
    if suite == "all":
        return SUITES
    if suite not in SUITES:
        raise ExperimentError(f"unknown suite {suite!r}: one of {', '.join(SUITES)}, all")
    return (suite,)


def plan(suite: str, scale: Scale, base: Settings, world: str | None = None) -> list[Trial]:
    """Every trial of a suite (`all`: of every suite), trial-major so that a partial suite
    stays balanced across conditions."""
    from swarm.core.world import WorldError, load_world

    if scale.trials < 1 or scale.iterations < 1:
        raise ExperimentError("trials and iterations must be at least 1")
    if world is not None:
        try:
            load_world(world)
        except WorldError as exc:
            raise ExperimentError(str(exc)) from None
    trials: list[Trial] = []
    for name in suites_of(suite):
        conditions = _conditions(name, scale, world)
        count = 1 if name == "maps" else scale.trials
        for i in range(count):
            seed = trial_seed(base.seed, i)
            for cond, changes in conditions:
                try:
                    s = base.replace(seed=seed, **changes)
                except SettingsError as exc:
                    raise ExperimentError(f"{name} suite, {cond}: {exc}") from None
                trials.append(Trial(name, cond, i, s))
    return trials


def _conditions(suite: str, scale: Scale, world: str | None) -> list[tuple[str, dict]]:
    """(condition label, settings it changes) of one suite."""
    if suite == "strategy":
        return [(st, {"world": world or "rooms2", "robots": 3, "strategy": st,
                      "integration": True}) for st in STRATEGIES]
    if suite == "integration":
        return [(f"{st}/{n}/{'yes' if on else 'no'}",
                 {"world": world or "rooms1", "robots": n, "strategy": st, "integration": on})
                for st in ("uniform", "ias-ss") for n in scale.robot_counts
                for on in (True, False)]
    if suite == "radius":
        return [(f"R={r:g}", {"world": world or "empty", "robots": scale.radius_robots,
                              "strategy": "ias-ss", "integration": True, "radius": float(r)})
                for r in scale.radii]
    return [(f"{fig}/{'integrated' if on else 'local'}",
             {"world": world or w, "robots": getattr(scale, attr), "strategy": "ias-ss",
              "integration": on})
            for fig, w, attr in FIGURE_RUNS for on in (True, False)]


# -- running -----------------------------------------------------------------------------

RunFn = Callable[..., tuple[int, dict[str, Any] | None]]


def _default_run(settings: Settings, launch: Any) -> tuple[int, dict[str, Any] | None]:
    from swarm.runtime import launcher

    return launcher.run(settings, launch)


def _problem(s: Settings, code: int, summary: dict[str, Any] | None) -> str | None:
    """Why a run does not count (None: it does)."""
    if code != 0:
        return f"exit code {code}"
    if summary is None:
        return "no summary"
    if summary.get("config") != s.to_dict():
        return "summary settings differ from the trial's"
    if int(summary.get("iterations", 0)) < s.iterations:
        return f"stopped at tick {summary.get('iterations')} of {s.iterations}"
    robots = summary.get("robots", {})
    if len(robots) != s.robots or any(r.get("explored_fraction") is None
                                      for r in robots.values()):
        return "a robot has no map in the log"
    return None


def reusable(trial: Trial, run_dir: Path) -> Outcome | None:
    """A finished run of exactly these settings in `run_dir`, or None."""
    try:
        record = json.loads((run_dir / "experiment.json").read_text())
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if record.get("key") != trial.key or _problem(trial.run, 0, summary) is not None:
        return None
    return Outcome(trial.key, run_dir, "ok", True, int(record.get("attempts", 1)),
                   record.get("wall_s"), summary)


def run_trial(trial: Trial, runs: Path, run_fn: RunFn = _default_run,
              timeout: float | None = None) -> Outcome:
    """Run one trial's settings, retrying once; the failed attempts' directories are kept
    beside it as <name>.failed-<attempt> for a look at their logs."""
    from swarm.runtime.launcher import Launch, new_run_id

    run_dir = runs / trial.name
    errors: list[str] = []
    wall = None
    for attempt in (1, 2):
        if run_dir.exists():
            shutil.rmtree(run_dir)  # an unfinished or stale run of these settings
        started = time.monotonic()
        try:
            code, summary = run_fn(trial.run, Launch(
                out=run_dir, run_id=new_run_id(trial.run), quiet=True, progress=False,
                timeout=timeout, draw_maps=False))  # `swarm replay --render` draws one
        except Exception as exc:  # a crash of one run must not end the suite
            code, summary = -1, None
            errors.append(f"attempt {attempt}: {type(exc).__name__}: {exc}")
        wall = round(time.monotonic() - started, 3)
        if code == 130:
            raise Interrupted(trial.name)
        problem = _problem(trial.run, code, summary)
        if problem is None:
            # checkpoints only serve restarts within a run; they are most of its bytes
            shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
            (run_dir / "experiment.json").write_text(json.dumps(
                {"key": trial.key, "attempts": attempt, "wall_s": wall,
                 "errors": errors}, indent=1))
            return Outcome(trial.key, run_dir, "ok", False, attempt, wall, summary,
                           "; ".join(errors))
        if not errors or not errors[-1].startswith(f"attempt {attempt}:"):
            errors.append(f"attempt {attempt}: {problem}")
        failed = runs / f"{trial.name}.failed-{attempt}"
        if failed.exists():
            shutil.rmtree(failed)
        if run_dir.exists():
            run_dir.rename(failed)
    return Outcome(trial.key, runs / f"{trial.name}.failed-2", "failed", False, 2, wall, None,
                   "; ".join(errors))


def execute(trials: Sequence[Trial], out: Path, *, jobs: int = 1, run_fn: RunFn = _default_run,
            timeout: float | None = None, progress: bool = True,
            echo: Callable[[str], None] = print) -> dict[str, Outcome]:
    """Run every distinct setting of `trials` (reusing finished runs); key -> Outcome.

    With jobs == 1 the runs happen in this thread, so Ctrl-C reaches the launcher, which
    stops its processes cleanly; with more, Ctrl-C cancels the runs not yet started and
    waits for the running ones.
    """
    from tqdm import tqdm

    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    unique: dict[str, Trial] = {}
    for t in trials:
        unique.setdefault(t.key, t)
    outcomes: dict[str, Outcome] = {}
    todo: list[Trial] = []
    for key, t in unique.items():
        found = reusable(t, runs / t.name)
        if found is not None:
            outcomes[key] = found
        else:
            todo.append(t)
    if outcomes:
        echo(f"reusing {len(outcomes)} of {len(unique)} runs already in {runs} "
             "(same settings)")
    bar = tqdm(total=len(todo), unit="run", desc="trials", disable=not progress,
               dynamic_ncols=True, file=sys.stderr)
    failed = 0

    def done(o: Outcome) -> None:
        nonlocal failed
        outcomes[o.key] = o
        if o.status != "ok":
            failed += 1
            tqdm.write(f"trial failed twice: {o.run_dir.name}: {o.error}", file=sys.stderr)
        bar.set_postfix(failed=failed, refresh=False)
        bar.update(1)

    try:
        if jobs <= 1:
            try:
                for t in todo:
                    done(run_trial(t, runs, run_fn, timeout))
            except KeyboardInterrupt:  # between runs (during one, the launcher stops it)
                raise Interrupted("Ctrl-C") from None
        else:
            _parallel(todo, runs, jobs, run_fn, timeout, done)
    finally:
        bar.close()
    return outcomes


def _parallel(todo: Sequence[Trial], runs: Path, jobs: int, run_fn: RunFn,
              timeout: float | None, done: Callable[[Outcome], None]) -> None:
    pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="trial")
    pending: set[Future] = {pool.submit(run_trial, t, runs, run_fn, timeout) for t in todo}
    try:
        while pending:
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for f in finished:
                done(f.result())
    except KeyboardInterrupt:
        print("\ninterrupted: waiting for the running trials to stop", file=sys.stderr)
        pool.shutdown(wait=True, cancel_futures=True)
        raise Interrupted("Ctrl-C") from None
    pool.shutdown(wait=True)


# -- trial rows (trials.csv) ----------------------------------------------------------------

BASE_COLUMNS = ("suite", "condition", "trial", "seed", "world", "robots", "strategy",
                "integration", "radius", "iterations", "status", "reused", "attempts",
                "wall_s", "run_wall_s", "team_explored", "exploration_time",
                "surveillance_interval", "robot_mean_explored")
TAIL_COLUMNS = ("settings_key", "run_dir", "run_id", "overrides", "error")
_INT = {"trial", "seed", "robots", "iterations", "attempts", "exploration_time",
        "surveillance_interval"}
_BOOL = {"integration", "reused"}
_TEXT = {"suite", "condition", "world", "strategy", "status", "settings_key", "run_dir",
         "run_id", "overrides", "error"}


def columns(max_robots: int) -> list[str]:
    per_robot = [f"r{k}_{f}" for k in range(max_robots) for f in ROBOT_FIGURES]
    return [*BASE_COLUMNS, *per_robot, *TAIL_COLUMNS]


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
        "settings_key": trial.key, "error": o.error,
        "run_dir": str(o.run_dir.relative_to(out)) if o.run_dir.is_relative_to(out)
        else str(o.run_dir),
        "overrides": json.dumps({k: v for k, v in s.to_dict().items()
                                 if k not in named and v != defaults[k]}, sort_keys=True),
    }
    sm = o.summary if o.status == "ok" else None
    if sm is not None:
        team = sm.get("team", {})
        explored = [sm["robots"][str(k)]["explored_fraction"] for k in range(s.robots)]
        row.update(run_id=sm.get("run_id"), run_wall_s=sm.get("wall_time_s"),
                   team_explored=team.get("explored_fraction"),
                   exploration_time=team.get("exploration_time"),
                   surveillance_interval=team.get("surveillance_interval"),
                   robot_mean_explored=float(np.mean(explored)))
        for k in range(s.robots):
            r = sm["robots"][str(k)]
            for f in ROBOT_FIGURES:
                row[f"r{k}_{f}"] = r.get(_SUMMARY_KEYS[f])
    return row


def write_csv(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    max_robots = max((int(r["robots"]) for r in rows), default=0)
    cols = columns(max_robots)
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
                elif k in _INT or k.endswith(("_integrations", "_bytes_sent")):
                    row[k] = int(v)
                else:
                    row[k] = float(v)
            rows.append(row)
    return rows


# -- statistics --------------------------------------------------------------------------------

def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def mean_sd(values: Iterable[float]) -> dict[str, Any]:
    """n, mean and sample standard deviation (ddof 1; None below two values)."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    return {"n": int(len(v)), "mean": _num(float(v.mean())) if len(v) else None,
            "sd": _num(float(v.std(ddof=1))) if len(v) > 1 else None}


def _quiet(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run a test without scipy's warnings about near-constant samples (the figures say it)."""
    import functools
    import warnings

    @functools.wraps(fn)
    def wrapped(*args: Any, **kw: Any) -> Any:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return fn(*args, **kw)

    return wrapped


@_quiet
def welch(a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    """Unpaired t-test with unequal variances (Welch), a against b: t, df, two-sided p
    and the one-sided p of 'a > b' (the paper's test: t_cal against the one-sided t table)."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return {"t": None, "df": None, "p": None, "p_one": None, "n": [len(a), len(b)]}
    two = stats.ttest_ind(a, b, equal_var=False)
    one = stats.ttest_ind(a, b, equal_var=False, alternative="greater")
    return {"t": _num(two.statistic), "df": _num(getattr(two, "df", float("nan"))),
            "p": _num(two.pvalue), "p_one": _num(one.pvalue), "n": [len(a), len(b)]}


@_quiet
def paired(a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    """Paired t-test of a against b (same seeds): t, df, two-sided p, one-sided p of a > b."""
    from scipy import stats

    n = len(a)
    if n < 2 or np.all(np.asarray(a) == np.asarray(b)):
        return {"t": None, "df": n - 1 if n else None, "p": None, "p_one": None, "n": n,
                "identical": bool(n and np.all(np.asarray(a) == np.asarray(b)))}
    two = stats.ttest_rel(a, b)
    one = stats.ttest_rel(a, b, alternative="greater")
    return {"t": _num(two.statistic), "df": n - 1, "p": _num(two.pvalue),
            "p_one": _num(one.pvalue), "n": n, "identical": False}


@_quiet
def trend(x: Sequence[float], y: Sequence[float]) -> dict[str, Any]:
    """Least-squares slope of y on x with the one-sided p of a positive slope."""
    from scipy import stats

    if len(set(x)) < 2 or len(x) < 3:
        return {"slope": None, "p": None, "p_one": None, "r": None, "n": len(x)}
    two = stats.linregress(x, y)
    one = stats.linregress(x, y, alternative="greater")
    return {"slope": _num(two.slope), "p": _num(two.pvalue), "p_one": _num(one.pvalue),
            "r": _num(two.rvalue), "n": len(x)}


def _ok(rows: Iterable[dict[str, Any]], **match: Any) -> list[dict[str, Any]]:
    return [r for r in rows if r["status"] == "ok"
            and all(r[k] == v for k, v in match.items())]


def _per_robot(rows: Sequence[dict[str, Any]], robots: int) -> list[dict[str, Any]]:
    return [mean_sd(r[f"r{k}_explored"] for r in rows) for k in range(robots)]


def _failed(rows: Iterable[dict[str, Any]], **match: Any) -> int:
    return sum(1 for r in rows if r["status"] != "ok"
               and all(r[k] == v for k, v in match.items()))


def analyse(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Every table's statistics from the trial rows alone (as read back from trials.csv).

    The unit of a test is a trial: its robots' mean explored fraction at the end.
    """
    out: dict[str, Any] = {}
    by_suite: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_suite.setdefault(r["suite"], []).append(r)
    if "strategy" in by_suite:
        rs = by_suite["strategy"]
        t2: dict[str, Any] = {}
        for st in STRATEGIES:
            ok = _ok(rs, strategy=st)
            robots = max((r["robots"] for r in ok), default=0)
            t2[st] = {**mean_sd(r["robot_mean_explored"] for r in ok),
                      "robots": _per_robot(ok, robots),
                      "team": mean_sd(r["team_explored"] for r in ok),
                      "failed": _failed(rs, strategy=st)}
        t2["test"] = welch([r["robot_mean_explored"] for r in _ok(rs, strategy="ias-ss")],
                           [r["robot_mean_explored"] for r in _ok(rs, strategy="uniform")])
        out["strategy"] = {"table2": t2}
    if "integration" in by_suite:
        out["integration"] = _integration(by_suite["integration"])
    if "radius" in by_suite:
        rs = by_suite["radius"]
        radii = sorted({r["radius"] for r in rs})
        out["radius"] = {f"{rad:g}": {
            "robots": _per_robot(_ok(rs, radius=rad), max(r["robots"] for r in rs)),
            "average": mean_sd(r["robot_mean_explored"] for r in _ok(rs, radius=rad)),
            "team": mean_sd(r["team_explored"] for r in _ok(rs, radius=rad)),
            "integrations": mean_sd(
                float(np.mean([r[f"r{k}_integrations"] for k in range(r["robots"])]))
                for r in _ok(rs, radius=rad)),
            "failed": _failed(rs, radius=rad)} for rad in radii}
    if "maps" in by_suite:
        out["maps"] = {r["condition"]: {"status": r["status"], "run_dir": r["run_dir"]}
                       for r in by_suite["maps"]}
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
                ok = _ok(rs, strategy=st, robots=n, integration=on)
                cells = _per_robot(ok, n)
                per_robot[st][label][str(n)] = cells
                sds = [c["sd"] for c in cells if c["sd"] is not None]
                side[label] = {**mean_sd(r["robot_mean_explored"] for r in ok),
                               "sd_robots": float(np.mean(sds)) if sds else None,
                               "failed": _failed(rs, strategy=st, robots=n, integration=on)}
            yes = {r["trial"]: r["robot_mean_explored"]
                   for r in _ok(rs, strategy=st, robots=n, integration=True)}
            no = {r["trial"]: r["robot_mean_explored"]
                  for r in _ok(rs, strategy=st, robots=n, integration=False)}
            both = sorted(set(yes) & set(no))
            side["test"] = paired([yes[i] for i in both], [no[i] for i in both])
            averages[st][str(n)] = side
        for label, on in (("yes", True), ("no", False)):
            ok = _ok(rs, strategy=st, integration=on)
            trends[st][label] = {**trend([r["robots"] for r in ok],
                                         [r["robot_mean_explored"] for r in ok]),
                                 "means": {str(n): averages[st][str(n)][label]["mean"]
                                           for n in counts}}
    return {"counts": counts, "per_robot": per_robot, "averages": averages,
            "trend": trends}


# -- exploration curves (Figures 9-10) -------------------------------------------------------

def team_curve(run_dir: Path) -> list[tuple[int, float]]:
    """[(tick, team explored fraction)] from a run's log: the union of the robots' explored
    sectors at each map snapshot (cached in the run directory as team_curve.json)."""
    cache = run_dir / "team_curve.json"
    if cache.exists():
        return [(int(t), float(f)) for t, f in json.loads(cache.read_text())]
    from swarm.core import metrics
    from swarm.core.codec import TileMap, decode_tiles
    from swarm.core.geometry import Pose2D
    from swarm.core.messages import MapSnapshot, Truth
    from swarm.runlog.mcaplog import open_run
    from swarm.runlog.summary import run_header

    log = open_run(run_dir)
    _, s, world = run_header(log)
    starts: dict[int, Pose2D] = {}
    maps: dict[int, TileMap] = {}
    sectors: dict[int, np.ndarray] = {}
    points: dict[int, float] = {}
    topics = ["/zenoh/world/truth", *(f"/zenoh/robot/{k}/map" for k in range(s.robots))]
    for topic, _ns, payload in log.iter_raw(topics=topics):
        if topic == "/zenoh/world/truth":
            for k, x, y, th in Truth.decode(payload).starts:
                starts.setdefault(k, Pose2D(x, y, th))
            continue
        msg = MapSnapshot.decode(payload, sender=int(topic.split("/")[3]))
        tm = maps.setdefault(msg.robot, TileMap(s.tile_cells, s.cell_size, s.rho))
        tm.apply(decode_tiles(msg.tiles, s.tile_cells, s.max_message_bytes), msg.keyframe,
                 msg.map_time)
        if msg.robot in starts:
            trace, corner = tm.dense("trace")
            sectors[msg.robot] = metrics.explored_sectors(trace, corner, s.cell_size,
                                                          starts[msg.robot], world)
            points[msg.t] = float(np.mean(np.logical_or.reduce(list(sectors.values()))))
    curve = sorted(points.items())
    cache.write_text(json.dumps(curve))
    return curve


def curve_stats(trials: Sequence[Trial], outcomes: dict[str, Outcome],
                suite: str = "strategy") -> dict[str, Any]:
    """Per strategy: mean and sd over trials of each robot's and the team's explored
    fraction at every logged tick that all trials have."""
    out: dict[str, Any] = {}
    for st in STRATEGIES:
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


# -- the whole suite ---------------------------------------------------------------------------

def command_line(suite: str, scale: Scale, world: str | None, overrides: Sequence[str],
                 jobs: int, out: Path) -> str:
    """The `swarm experiment` command that reproduces (and resumes) this suite."""
    parts = ["swarm", "experiment", suite, "--trials", str(scale.trials), "--iterations",
             str(scale.iterations), "--jobs", str(jobs)]
    if world:
        parts += ["--world", world]
    for o in overrides:
        parts += ["--set", o]
    default = Scale()
    hidden = (("integration", "robot_counts", "--robot-counts"), ("radius", "radii", "--radii"),
              ("radius", "radius_robots", "--radius-robots"),
              ("maps", "map_robots", "--map-robots"), ("maps", "fig11_robots", "--fig11-robots"))
    for used_by, name, flag in hidden:
        value = getattr(scale, name)
        if used_by not in suites_of(suite):
            continue
        if value != getattr(default, name):
            parts += [flag, ",".join(f"{v:g}" for v in value) if isinstance(value, tuple)
                      else str(value)]
    return " ".join([*parts, "--out", str(out)])


def default_timeout(s: Settings) -> float:
    """[s] wall limit of one run: generous, so only a hung run hits it."""
    return 120.0 + 0.5 * s.iterations * s.robots


def run_experiment(suite: str, *, scale: Scale = Scale(), world: str | None = None,
                   overrides: Sequence[str] = (), out: Path | None = None, jobs: int = 1,
                   timeout: float | None = None, progress: bool = True,
                   echo: Callable[[str], None] = print,
                   run_fn: RunFn = _default_run, views: bool = False,
                   zygote: bool = True) -> ExperimentResult:
    """Plan, run (or reuse), tabulate and report a suite; writes OUT/trials.csv,
    OUT/stats.json, OUT/report.md and OUT/*.png.

    Trials log the wire channels only unless `views` (everything the tables and figures
    read; `swarm log views` adds the Foxglove topics to any trial's log afterwards).
    With `zygote`, every trial's processes are forked from one interpreter that has loaded
    their modules (`swarm.runtime.zygote`), instead of each starting a fresh one: the same runs."""
    import datetime
    import os
    import platform

    names = suites_of(suite)
    base = base_settings(scale.iterations, overrides)
    if not views and "snapshot_layers" not in map(override_key, overrides):
        # between keyframes the snapshots carry the trace only, which is what the tables
        # and curves read (the final maps come whole): the same figures for 10 % less CPU
        base = base.replace(snapshot_layers="trace")
    trials = plan(suite, scale, base, world)
    out = Path(out) if out is not None else Path("runs") / f"experiment-{suite}"
    out.mkdir(parents=True, exist_ok=True)
    distinct = len({t.key for t in trials})
    echo(f"experiment {suite}: {len(trials)} trials, {distinct} distinct runs, "
         f"{jobs} at a time, into {out}")
    started = time.monotonic()
    when = datetime.datetime.now().astimezone().isoformat(timespec="seconds")

    def limit(s: Settings) -> float:
        return timeout or default_timeout(s)

    from swarm.runtime.zygote import LazyZygote

    spawner = LazyZygote() if zygote else None  # started by the first real launch
    try:
        outcomes = execute(trials, out, jobs=jobs, progress=progress, echo=echo,
                           run_fn=lambda s, launch: run_fn(s, _trial_launch(
                               launch, limit(s), views, spawner)))
    finally:
        if spawner is not None:
            spawner.close()
    if spawner is not None and spawner.error:
        echo(f"{spawner.error}: every process started a fresh interpreter instead")
    run_phase = time.monotonic() - started
    rows = [trial_row(t, outcomes[t.key], out) for t in trials]
    write_csv(rows, out / "trials.csv")
    stats = analyse(read_csv(out / "trials.csv"))
    if "strategy" in names:
        stats["strategy"]["curves"] = curve_stats(trials, outcomes)
    ran = [o for o in outcomes.values() if not o.reused]
    walls = [o.wall_s for o in ran if o.wall_s is not None and o.status == "ok"]
    failed = sorted(o.run_dir.name for o in outcomes.values() if o.status != "ok")
    meta = {
        "suite": suite, "suites": list(names), "started": when,
        "command": command_line(suite, scale, world, overrides, jobs, out),
        "scale": {k: (list(v) if isinstance(v, tuple) else v)
                  for k, v in scale.__dict__.items()},
        "paper_scale": scale.trials >= 10 and scale.iterations >= 1000,
        "base_seed": base.seed, "overrides": list(overrides), "world": world, "jobs": jobs,
        "zygote": "off" if spawner is None else (
            spawner.error or ("used" if spawner.zygote is not None else "not needed")),
        "settings": base.to_dict(),
        "trials": len(trials), "distinct_runs": distinct, "ran": len(ran),
        "reused": len(outcomes) - len(ran), "failed": failed,
        "retried": sorted(o.run_dir.name for o in outcomes.values() if o.attempts > 1),
        "run_phase_s": round(run_phase, 1), "run_wall_sum_s": round(sum(walls), 1),
        "run_wall_mean_s": round(float(np.mean(walls)), 2) if walls else None,
        "all_runs_wall_sum_s": round(sum(o.wall_s or 0.0 for o in outcomes.values()), 1),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, load "
                   + " ".join(f"{x:.1f}" for x in os.getloadavg()),
    }
    from swarm.analysis.report import write_report

    meta["total_s"] = round(time.monotonic() - started, 1)
    report = write_report(out, stats, rows, meta)
    meta["total_s"] = round(time.monotonic() - started, 1)
    (out / "stats.json").write_text(json.dumps({"meta": meta, "stats": stats}, indent=1))
    echo(f"{len(ran)} runs done, {meta['reused']} reused, {len(failed)} failed; "
         f"runs {run_phase:.0f} s, total {meta['total_s']:.0f} s")
    echo(f"report: {report}\ntrials: {out / 'trials.csv'}")
    return ExperimentResult(suite, out, report, rows, stats, meta["total_s"], len(ran),
                            meta["reused"], failed)


def _trial_launch(launch: Any, seconds: float, views: bool = False, zygote: Any = None) -> Any:
    """A trial's launch options: its wall limit (unless one is set), its views, its
    zygote, and no checkpoints (a trial restarts no process; a failed one is run again
    from the start)."""
    import dataclasses

    return dataclasses.replace(launch, timeout=launch.timeout or seconds, views=views,
                               checkpoints=False, zygote=zygote)
