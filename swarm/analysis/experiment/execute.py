"""Running a plan's trials: each a real `swarm run`, `jobs` at a time, reused when already done.

A run lives in OUT/runs/<name>/. A failed run is retried once and, if it fails again,
reported as failed, never dropped.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.analysis.experiment.plan import Trial
from swarm.core.faults import parse_fault_plan
from swarm.core.settings import Settings


class Interrupted(Exception):
    """Ctrl-C during a suite: finished runs are kept and the next call resumes."""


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
    worker: str = ""  # the Dask worker that ran it (`--cluster`)


RunFn = Callable[..., tuple[int, dict[str, Any] | None]]
# runs trials elsewhere (`cluster.Cluster.run`): (trials, OUT/runs, done with each Outcome)
Remote = Callable[[Sequence[Trial], Path, Callable[[Outcome], None]], None]


def default_run(settings: Settings, launch: Any) -> tuple[int, dict[str, Any] | None]:
    """One trial as a real run of the launcher: its exit code and summary."""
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
                   record.get("wall_s"), summary, worker=record.get("worker", ""))


def run_trial(trial: Trial, runs: Path, run_fn: RunFn = default_run,
              timeout: float | None = None) -> Outcome:
    """Run one trial's settings, retrying once; the failed attempts' directories are kept
    beside it as <name>.failed-<attempt> for a look at their logs."""
    from swarm.runtime.launcher import Launch, new_run_id

    run_dir = runs / trial.name
    s = trial.run
    faults = parse_fault_plan(trial.faults, s.robots, s.iterations, s.seed) if trial.faults \
        else []
    errors: list[str] = []
    wall = None
    for attempt in (1, 2):
        if run_dir.exists():
            shutil.rmtree(run_dir)  # an unfinished or stale run of these settings
        started = time.monotonic()
        try:
            code, summary = run_fn(trial.run, Launch(
                out=run_dir, run_id=new_run_id(trial.run), quiet=True, progress=False,
                timeout=timeout, draw_maps=False,  # `swarm replay --render` draws one
                faults=faults))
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
                 "faults": trial.faults, "errors": errors}, indent=1))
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


def execute(trials: Sequence[Trial], out: Path, *, jobs: int = 1, run_fn: RunFn = default_run,
            timeout: float | None = None, progress: bool = True,
            echo: Callable[[str], None] = print,
            remote: Remote | None = None) -> dict[str, Outcome]:
    """Run every distinct setting of `trials` (reusing finished runs); key -> Outcome.

    With jobs == 1 the runs happen in this thread, so Ctrl-C reaches the launcher, which
    stops its processes cleanly; with more, Ctrl-C cancels the runs not yet started and
    waits for the running ones. With `remote`, it runs them instead (`jobs` unused).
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
        if remote is not None:
            remote(todo, runs, done)
        elif jobs <= 1:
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


def default_timeout(s: Settings) -> float:
    """[s] wall limit of one run: generous, so only a hung run hits it."""
    return 120.0 + 0.5 * s.iterations * s.robots


def trial_launch(launch: Any, seconds: float, views: str = "none", zygote: Any = None) -> Any:
    """A trial's launch options: its wall limit (unless one is set), its views, its
    zygote, and checkpoints only with a fault plan (its restarts resume from them; a
    failed trial is run again from the start)."""
    import dataclasses

    return dataclasses.replace(launch, timeout=launch.timeout or seconds, views=views,
                               checkpoints=bool(launch.faults), zygote=zygote)
