"""`swarm experiment`: plan, run (or reuse), tabulate and report a suite of the paper's experiments."""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.experiment.cluster import Cluster, TrialJob, open_cluster
from swarm.analysis.experiment.curves import curve_stats, fault_curves
from swarm.analysis.experiment.execute import (
    RunFn,
    default_run,
    default_timeout,
    execute,
    trial_launch,
)
from swarm.analysis.experiment.plan import (
    SURVEILLANCE_SCALE,
    ExperimentError,
    Scale,
    base_settings,
    override_key,
    plan,
    suites_of,
)
from swarm.analysis.experiment.stats import analyse
from swarm.analysis.experiment.table import read_csv, trial_row, write_csv
from swarm.analysis.paper import paper_scale
from swarm.analysis.report.markdown import write_report
from swarm.analysis.report.record import BESIDE
from swarm.core.settings import Settings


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


def command_line(suite: str, scale: Scale, world: str | None, overrides: Sequence[str],
                 jobs: int, out: Path, cluster: str | None = None) -> str:
    """The `swarm experiment` command that reproduces (and resumes) this suite."""
    parts = ["swarm", "experiment", suite, "--trials", str(scale.trials), "--iterations",
             str(scale.iterations), *(["--cluster", cluster] if cluster else
                                      ["--jobs", str(jobs)])]
    if world:
        parts += ["--world", world]
    for o in overrides:
        parts += ["--set", o]
    default = Scale()
    hidden = (("integration", "robot_counts", "--robot-counts"), ("radius", "radii", "--radii"),
              ("radius", "radius_robots", "--radius-robots"),
              ("maps", "map_robots", "--map-robots"), ("maps", "fig11_robots", "--fig11-robots"),
              ("faults", "fault_robots", "--robots"), ("faults", "kills", "--kills"),
              ("faults", "kill_at", "--kill-at"), ("faults", "restart_at", "--restart-at"))
    for used_by, name, flag in hidden:
        value = getattr(scale, name)
        if used_by not in suites_of(suite):
            continue
        if value != getattr(default, name):
            text = (",".join(v if isinstance(v, str) else f"{v:g}" for v in value)
                    if isinstance(value, tuple) else str(value or "none"))
            parts += [flag, text]
    return " ".join([*parts, "--out", out_text(out)])


def out_text(out: Path) -> str:
    """--out as a report records it: relative to the working directory, never a path of
    the machine it ran on."""
    return os.path.relpath(Path(out).resolve())


def beside_of(out: Path) -> dict[str, list[dict[str, Any]]]:
    """The trials of the readings kept beside OUT (record.BESIDE), for its report."""
    here = Path(out).resolve()
    return {name: read_csv(here.parent / name / "trials.csv") for name in BESIDE
            if here.name != name and (here.parent / name / "trials.csv").exists()}


def run_experiment(suite: str, *, scale: Scale = Scale(), world: str | None = None,
                   overrides: Sequence[str] = (), out: Path | None = None, jobs: int = 1,
                   timeout: float | None = None, progress: bool = True,
                   echo: Callable[[str], None] = print,
                   run_fn: RunFn = default_run, views: str = "none",
                   zygote: bool = True, cluster: Any = None,
                   done: Sequence[dict[str, Any]] = ()) -> ExperimentResult:
    """Plan, run (or reuse), tabulate and report a suite; writes OUT/trials.csv,
    OUT/stats.json, OUT/report.md and OUT/*.png.

    Trials log the wire channels only unless `views` is light or full (the wire channels
    are everything the tables and figures read; `swarm log views` adds the Foxglove topics
    to any trial's log afterwards).
    With `zygote`, every trial's processes are forked from one interpreter that has loaded
    their modules (`swarm.runtime.zygote`), instead of each starting a fresh one: the same runs.
    With `cluster` (`local`, `ssh:INVENTORY` or a scheduler address, or an open
    `cluster.Cluster`, left open), the trials are tasks of a Dask cluster
    (`swarm.analysis.experiment.cluster`) instead of `jobs` threads here. A trial whose
    settings have a finished row in `done` (an earlier trials.csv, committed without its
    runs) is not run again: its row is taken as it is."""
    import datetime
    import os
    import platform

    names = suites_of(suite)
    base = base_settings(scale.iterations, overrides)
    if views == "none" and "snapshot_layers" not in map(override_key, overrides):
        # between keyframes the snapshots carry the trace only, which is what the tables
        # and curves read (the final maps come whole): the same figures for less CPU
        base = base.replace(snapshot_layers="trace")
    trials = plan(suite, scale, base, world)
    finished = {r["settings_key"]: r for r in done if r.get("status") == "ok"}
    out = Path(out) if out is not None else Path("runs") / f"experiment-{suite}"
    out.mkdir(parents=True, exist_ok=True)
    distinct = len({t.key for t in trials})
    pool, owned = None, False
    if cluster is not None:
        owned = not isinstance(cluster, Cluster)
        pool = open_cluster(cluster, echo) if owned else cluster
        cluster = pool.spec
        jobs = len(pool.workers())
    echo(f"experiment {suite}: {len(trials)} trials, {distinct} distinct runs, "
         f"{jobs} at a time{f' on --cluster {cluster}' if pool else ''}, into {out}")
    started = time.monotonic()
    when = datetime.datetime.now().astimezone().isoformat(timespec="seconds")

    def limit(s: Settings) -> float:
        return timeout or default_timeout(s)

    from swarm.runtime.launcher import CHILD_MAIN, CHILD_PRELOAD
    from swarm.runtime.zygote import LazyZygote

    # started by the first real launch (on a cluster, each worker has its own)
    spawner = LazyZygote(CHILD_MAIN, CHILD_PRELOAD) if zygote and pool is None else None
    remote = None
    if pool is not None:
        job = TrialJob(timeout, views, zygote)
        remote = lambda todo, runs, done: pool.run(todo, runs, job, done)  # noqa: E731
    try:
        outcomes = execute([t for t in trials if t.key not in finished], out, jobs=jobs, progress=progress, echo=echo,
                           run_fn=lambda s, launch: run_fn(s, trial_launch(
                               launch, limit(s), views, spawner)), remote=remote)
    finally:
        if spawner is not None:
            spawner.close()
        if pool is not None and owned:
            pool.close()
    if spawner is not None and spawner.error:
        echo(f"{spawner.error}: every process started a fresh interpreter instead")
    run_phase = time.monotonic() - started
    # trials that share a run (a lone robot with and without integration) share its figures,
    # never its settings: those columns are the trial's own, as trial_row writes them
    rows = [trial_row(t, outcomes[t.key], out) if t.key in outcomes else
            {**finished[t.key], "suite": t.suite, "condition": t.condition, "trial": t.index,
             "integration": t.settings.integration,
             "explored_measure": t.settings.explored_measure, "reused": True}
            for t in trials]
    write_csv(rows, out / "trials.csv", workers=pool is not None)
    stats = analyse(read_csv(out / "trials.csv"))
    if "strategy" in names:
        stats["strategy"]["curves"] = curve_stats([t for t in trials if t.key in outcomes],
                                                  outcomes)
    if "faults" in names:
        stats["faults"]["curves"] = fault_curves([t for t in trials if t.key in outcomes],
                                                 outcomes)
    ran = [o for o in outcomes.values() if not o.reused]
    walls = [o.wall_s for o in ran if o.wall_s is not None and o.status == "ok"]
    failed = sorted(o.run_dir.name for o in outcomes.values() if o.status != "ok")
    # the paper's scale, or the surveillance suite's own default (the paper has no such table)
    full = SURVEILLANCE_SCALE if suite == "surveillance" else paper_scale()
    meta: dict[str, Any] = {
        "suite": suite, "suites": list(names), "started": when, "run_dir_from": "cwd",
        "command": command_line(suite, scale, world, overrides, jobs, out, cluster),
        "scale": {k: (list(v) if isinstance(v, tuple) else v)
                  for k, v in scale.__dict__.items()},
        "full_scale": list(full), "paper_scale": scale.trials >= full[0]
        and scale.iterations >= full[1],
        "base_seed": base.seed, "overrides": list(overrides), "world": world, "jobs": jobs,
        **({"cluster": cluster} if cluster else {}),
        "zygote": ("on the workers" if zygote else "off") if pool else
        "off" if spawner is None else (
            spawner.error or ("used" if spawner.zygote is not None else "not needed")),
        "settings": base.to_dict(),
        "trials": len(trials), "distinct_runs": distinct, "ran": len(ran),
        "reused": len(outcomes) - len(ran) + len({t.key for t in trials} & set(finished)),
        "failed": failed,
        "retried": sorted(o.run_dir.name for o in outcomes.values() if o.attempts > 1),
        "run_phase_s": round(run_phase, 1), "run_wall_sum_s": round(sum(walls), 1),
        "run_wall_mean_s": round(float(np.mean(walls)), 2) if walls else None,
        "all_runs_wall_sum_s": round(sum(o.wall_s or 0.0 for o in outcomes.values()), 1),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, load "
                   + " ".join(f"{x:.1f}" for x in os.getloadavg()),
    }
    meta["total_s"] = round(time.monotonic() - started, 1)
    report = write_report(out, stats, rows, meta, beside_of(out))
    meta["total_s"] = round(time.monotonic() - started, 1)
    (out / "stats.json").write_text(json.dumps({"meta": meta, "stats": stats}, indent=1))
    echo(f"{len(ran)} runs done, {meta['reused']} reused, {len(failed)} failed; "
         f"runs {run_phase:.0f} s, total {meta['total_s']:.0f} s")
    echo(f"report: {report}\ntrials: {out / 'trials.csv'}")
    return ExperimentResult(suite, out, report, rows, stats, meta["total_s"], len(ran),
                            meta["reused"], failed)


def rebuild_report(suite: str, out: Path, echo: Callable[[str], None] = print) -> Path:
    """OUT/report.md and OUT/stats.json again from OUT/trials.csv, without a run: every
    statistic recomputed, the run's facts (command, machine, times) and the curves and map
    figures, which need the runs' logs, taken from the OUT/stats.json of the call that ran."""
    out = Path(out)
    try:
        old = json.loads((out / "stats.json").read_text())
        rows = read_csv(out / "trials.csv")
    except (OSError, ValueError) as exc:
        raise ExperimentError(f"--report-only: {out} needs the trials.csv and stats.json of "
                              f"an earlier call ({exc})") from None
    meta, before = dict(old["meta"]), old["stats"]
    if meta.get("suite") != suite:
        raise ExperimentError(f"--report-only: {out} holds the {meta.get('suite')} suite, "
                              f"not {suite}")
    stats = analyse(rows)
    for name in ("strategy", "faults"):
        if name in stats and "curves" in before.get(name, {}):
            stats[name]["curves"] = before[name]["curves"]
    full = SURVEILLANCE_SCALE if suite == "surveillance" else paper_scale()
    meta.setdefault("full_scale", list(full))
    # the command as it ran, its --out as the directory the trials are in now
    meta["command"] = re.sub(r"--out \S+", f"--out {out_text(out)}", meta["command"])
    meta["rebuilt"] = f"swarm experiment {suite} --report-only --out {out_text(out)}"
    if "maps" in stats and "map_figures" not in meta:
        meta["map_figures"] = _figures_in(out / "report.md")
    report = write_report(out, stats, rows, meta, beside_of(out))
    (out / "stats.json").write_text(json.dumps({"meta": meta, "stats": stats}, indent=1))
    echo(f"report: {report} (rebuilt from {out / 'trials.csv'})")
    return report


def _figures_in(report: Path) -> list[list[str]]:
    """The map figures an earlier report.md shows, as (file, caption), where its stats.json
    predates recording them."""
    text = report.read_text() if report.exists() else ""
    return [[f, c] for c, f in re.findall(r"^!\[(Figure (?:5|7|8|11) [^\]]*)\]\((\S+\.png)\)",
                                         text, re.M)]
